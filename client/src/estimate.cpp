// The cost of a campaign before and while it runs (docs/performance.md, "Knowing the cost"):
// rubble submit FILE --dry-run --estimate [--workers N] [--calibration F], and the model's part
// of rubble status. The model is rubble/cost_model.hpp; its rates come from the calibration
// beside the build (rubble-sim calibrate) or, without one, the development machine's.
#include <algorithm>
#include <filesystem>
#include <map>
#include <set>
#include <vector>

#include <fmt/format.h>

#include "commands.hpp"
#include "estimate.hpp"
#include "output.hpp"
#include "rubble/campaign.hpp"
#include "rubble/config.hpp"
#include "rubble/wire.hpp"

namespace rubble::client {
namespace {

std::string hours(double core_seconds) { return fmt::format("{:.4g}", core_seconds / 3600.0); }

std::string steps(double n) { return fmt::format("{:.3g}", n); }

}  // namespace

CostCalibration load_calibration(const std::string& path) {
  if (!path.empty()) return read_calibration(path);  // asked for: it must be there
  const std::string beside = default_calibration_path();
  if (std::filesystem::exists(beside)) return read_calibration(beside);
  return builtin_calibration();
}

std::string describe(const CostCalibration& c) {
  return fmt::format("{}, measured on {} at {} (rubble {})",
                     c.source.empty() ? "the development machine's (built in; `rubble-sim calibrate` measures this one)"
                                      : c.source,
                     c.host, c.created, c.engine_version);
}

double run_cost_seconds(const v1::Run& run, const CostCalibration& c) {
  if (run.kind() == v1::JOB_KIND_PACKING)
    return estimate_packing(packing_params_from_json(run.parameters_json()), c).core_seconds;
  return estimate_run(shear_run_params_from_json(run.parameters_json()), c).core_seconds();
}

double remaining_fraction(const v1::Run& run) {
  if (run.state() != v1::RUN_STATE_RUNNING) return 1.0;
  const v1::Progress& p = run.progress();
  if (p.phase() != "shearing" || !(p.max_shear_displacement() > 0.0)) return 1.0;
  return std::clamp(1.0 - p.shear_displacement() / p.max_shear_displacement(), 0.0, 1.0);
}

int estimate_command(const std::string& file, const std::string& calibration_path, int workers) {
  if (workers < 1 || workers > 100000)
    throw Error(ErrorCode::invalid_input, fmt::format("--workers = {} is outside [1, 100000]", workers),
                ErrorSubject{"--workers", fmt::format("{}", workers), "workers"});
  const ExpandedCampaign campaign = load_campaign(file);
  const CostCalibration cal = load_calibration(calibration_path);
  fmt::print("campaign \"{}\": {} configurations x {} packing seeds = {} shear runs, from {} distinct packings\n",
             printable(campaign.spec.name()), campaign.spec.configurations_size(),
             campaign.spec.packing_seeds_size(), campaign.runs(), campaign.distinct_packings);
  fmt::print("cost model: docs/performance.md, \"Knowing the cost\"; rates: {}\n", printable(describe(cal)));

  struct Row {
    std::size_t runs = 0;
    double particle_steps = 0.0, seconds = 0.0, longest = 0.0;
  };
  std::map<std::string, Row> by_set, by_class;
  std::vector<std::string> set_order;
  std::map<std::string, PackingCost> packings;  // distinct packings, by canonical parameters
  double longest_packing = 0.0;
  for (const v1::Configuration& conf : campaign.spec.configurations()) {
    for (const std::uint64_t seed : campaign.spec.packing_seeds()) {
      const ShearRunParams p = wire::to_engine(conf.parameters(), seed, conf.name());
      const RunCost r = estimate_run(p, cal);
      if (!by_set.count(conf.group())) set_order.push_back(conf.group());
      // Weak ice apart: below the calibration's cohesion the class's table raises the price.
      const std::string cls = r.cost_class + (p.packing.box_length > 0.6 + 1e-9 ? ", L > 0.6 m" : ", L = 0.6 m") +
                              (p.breakage.enabled() && p.breakage.internal_cohesion < kCalibrationCohesion
                                   ? fmt::format(", c < {:g} kPa", kCalibrationCohesion / 1e3)
                                   : "");
      for (Row* row : {&by_set[conf.group()], &by_class[cls]}) {
        ++row->runs;
        row->particle_steps += r.particle_steps();
        row->seconds += r.core_seconds();
        row->longest = std::max(row->longest, r.core_seconds());
      }
      const std::string key = to_canonical_json(p.packing);
      if (!packings.count(key)) {
        packings[key] = estimate_packing(p.packing, cal);
        longest_packing = std::max(longest_packing, packings[key].core_seconds);
      }
    }
  }
  Row total, packing_row;
  for (const auto& [key, k] : packings) {
    ++packing_row.runs;
    packing_row.particle_steps += k.particle_steps;
    packing_row.seconds += k.core_seconds;
    packing_row.longest = std::max(packing_row.longest, k.core_seconds);
  }
  Table t({"set", "runs", "particle-steps", "core-hours", "longest run, h"}, {false, true, true, true, true});
  for (const std::string& name : set_order) {
    const Row& r = by_set[name];
    t.add({printable(name), fmt::format("{}", r.runs), steps(r.particle_steps), hours(r.seconds), hours(r.longest)});
    total.runs += r.runs;
    total.particle_steps += r.particle_steps;
    total.seconds += r.seconds;
    total.longest = std::max(total.longest, r.longest);
  }
  t.add({"packings", fmt::format("{}", packing_row.runs), steps(packing_row.particle_steps), hours(packing_row.seconds),
         hours(packing_row.longest)});
  t.add({"total", fmt::format("{}", total.runs + packing_row.runs), steps(total.particle_steps + packing_row.particle_steps),
         hours(total.seconds + packing_row.seconds), hours(std::max(total.longest, packing_row.longest))});
  t.print();
  fmt::print("by class (one thread per run):\n");
  Table k({"class", "runs", "particle-steps", "core-hours", "per run, h"}, {false, true, true, true, true});
  for (const auto& [name, r] : by_class)
    k.add({name, fmt::format("{}", r.runs), steps(r.particle_steps), hours(r.seconds),
           hours(r.seconds / static_cast<double>(std::max<std::size_t>(1, r.runs)))});
  k.print();
  // The critical path: a run cannot start before its packing, and cannot be shared out.
  const double all = total.seconds + packing_row.seconds;
  const double critical = longest_packing + total.longest;
  for (const int n : std::set<int>{1, workers}) {
    const double wall = std::max(all / n, critical);
    fmt::print("wall time on {} worker{} (one core each): {} (total / workers {}, critical path {}: longest packing + "
               "longest run)\n",
               n, n == 1 ? "" : "s", format_duration(wall), format_duration(all / n), format_duration(critical));
  }
  return exit_ok;
}

}  // namespace rubble::client
