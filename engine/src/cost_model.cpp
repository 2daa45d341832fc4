#include "rubble/cost_model.hpp"

#include <sched.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string_view>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "rubble/contact_law.hpp"
#include "rubble/error.hpp"
#include "rubble/read_file.hpp"

namespace rubble {
namespace detail {
extern const std::string_view cost_calibration_json_text;  // cost_calibration.cpp (generated)
}

namespace {

constexpr const char* kFormat = "rubble-cost-calibration-1";

// The block areas of the named sizes (docs/model.md, "Parameters of the study").
constexpr double kSmallArea = 0.030 * 0.020, kLargeArea = 0.060 * 0.040;

const CostRates& rates_of(const CostCalibration& c, const std::string& key) {
  const auto it = c.classes.find(key);
  if (it == c.classes.end())
    throw Error(ErrorCode::invalid_input,
                fmt::format("the cost calibration{} has no rates for class '{}' (rubble-sim calibrate measures them)",
                            c.source.empty() ? "" : " " + c.source, key),
                ErrorSubject{"classes", key, ""});
  return it->second;
}

double blocks_in_box(const PackingParams& p, double porosity) {
  const double v_block = p.block.width * p.block.height * p.block.thickness;
  const double filled = p.fills_to_height() ? 1.0 - porosity : 1.0 - p.target_porosity;
  return filled * p.box_length * p.box_height * p.box_thickness() / v_block;
}

std::string size_of(const PackingParams& p) {
  if (p.size_class == "small" || p.size_class == "large") return p.size_class;
  const double a = p.block.width * p.block.height;
  return std::abs(std::log(a / kSmallArea)) <= std::abs(std::log(a / kLargeArea)) ? "small" : "large";
}

double number(const nlohmann::json& j, const char* key, const std::string& where, const std::string& source) {
  if (!j.contains(key) || !j.at(key).is_number())
    throw Error(ErrorCode::invalid_input,
                fmt::format("cost calibration {}: '{}{}' is missing or not a number", source, where, key),
                ErrorSubject{where + key, j.contains(key) ? j.at(key).dump() : "", ""});
  const double v = j.at(key).get<double>();
  if (!std::isfinite(v) || v < 0.0)
    throw Error(ErrorCode::invalid_input,
                fmt::format("cost calibration {}: '{}{}' = {} must be finite and >= 0", source, where, key, v),
                ErrorSubject{where + key, fmt::format("{}", v), ""});
  return v;
}

}  // namespace

CohesionPoint at_cohesion(const CostRates& r, double cohesion) {
  const auto& t = r.by_cohesion;
  CohesionPoint one;  // the class itself: every factor 1, its own growth
  one.cohesion = cohesion;
  one.growth_per_metre = r.growth_per_metre;
  if (t.empty() || !(cohesion < kCalibrationCohesion)) return one;
  // Between the table's last point and the class at its measured cohesion, towards the class.
  std::vector<CohesionPoint> points(t.begin(), t.end());
  if (points.back().cohesion < kCalibrationCohesion) {
    one.cohesion = kCalibrationCohesion;
    points.push_back(one);
  }
  if (!(cohesion > points.front().cohesion)) return points.front();
  std::size_t i = 1;
  while (points[i].cohesion < cohesion) ++i;
  if (points[i].cohesion == cohesion) return points[i];
  const CohesionPoint &a = points[i - 1], &b = points[i];
  const double s = std::log(cohesion / a.cohesion) / std::log(b.cohesion / a.cohesion);
  auto mix = [s](double x, double y) { return x + s * (y - x); };
  CohesionPoint m;
  m.cohesion = cohesion;
  m.particle_steps_before = mix(a.particle_steps_before, b.particle_steps_before);
  m.particles_at_shearing = mix(a.particles_at_shearing, b.particles_at_shearing);
  m.growth_per_metre = mix(a.growth_per_metre, b.growth_per_metre);
  m.ns_before_shearing = mix(a.ns_before_shearing, b.ns_before_shearing);
  m.ns_shearing = mix(a.ns_shearing, b.ns_shearing);
  return m;
}

std::string cost_class(const ShearRunParams& p, bool breaking) {
  return size_of(p.packing) + (breaking ? "/breaking" : "/intact");
}

double nominal_time_step(const ShearRunParams& p) {
  const Fidelity& f = p.fidelity;
  if (!(f.time_step_fraction > 0.0)) return f.time_step;
  const BlockSpec& b = p.packing.block;
  const double area = b.width * b.height;
  const double mass = p.engine.density * area * b.thickness;
  return f.time_step_fraction * critical_time_step(p.engine.youngs_modulus, p.engine.damping_ratio, area,
                                                   std::max(b.width, b.height) * b.thickness, mass);
}

RunCost estimate_run(const ShearRunParams& p, const CostCalibration& c) {
  const bool breaking = p.breakage.enabled();
  RunCost r;
  r.cost_class = cost_class(p, breaking);
  const CostRates& rates = rates_of(c, r.cost_class);
  const CostRates& intact = rates_of(c, cost_class(p, false));
  const double dt = nominal_time_step(p);
  if (!(dt > 0.0))
    throw Error(ErrorCode::invalid_input, fmt::format("fidelity.time_step = {} s: no cost without a time step", dt),
                ErrorSubject{"fidelity.time_step", fmt::format("{}", dt), "s"});
  const Fidelity& f = p.fidelity;
  const double mode_factor = f.mode == "polyhedron" ? c.polyhedron_factor : 1.0;
  // The cohesion's part; an intact run: every factor 1, no growth.
  const CohesionPoint q = breaking ? at_cohesion(rates, p.breakage.internal_cohesion) : CohesionPoint{};
  r.particles = blocks_in_box(p.packing, rates.porosity);
  r.particle_steps_before = r.particles * rates.before_shearing_time / dt * q.particle_steps_before;
  // At most 2^generation_limit pieces of a block (a particle breaks while its generation is
  // below the limit): a growth measured over the first 10 cm cannot run away over 0.4 m.
  const double most = breaking ? std::ldexp(1.0, std::clamp(p.breakage.generation_limit, 0, 64)) : 1.0;
  r.mean_particles =
      r.particles * std::min(most, q.particles_at_shearing + 0.5 * q.growth_per_metre * f.max_shear_displacement);
  r.particle_steps_shearing = r.mean_particles * f.max_shear_displacement / (f.shear_rate * dt);
  // The breakage check's share of a particle-step scales with how often it runs.
  const int k = std::max(1, f.breakage_check_interval);
  auto at_length = [&](const CostRates& x, double ns) {
    return ns * (1.0 + (x.factor_at_3m - 1.0) * std::max(0.0, p.packing.box_length - 0.6) / 2.4);
  };
  const double i_shear = at_length(intact, intact.ns_shearing), i_before = at_length(intact, intact.ns_before_shearing);
  const double ns_shear =
      breaking ? i_shear + (at_length(rates, rates.ns_shearing * q.ns_shearing) - i_shear) / k : i_shear;
  const double ns_before =
      breaking ? i_before + (at_length(rates, rates.ns_before_shearing * q.ns_before_shearing) - i_before) / k
               : i_before;
  r.seconds_before = 1e-9 * mode_factor * ns_before * r.particle_steps_before;
  r.seconds_shearing = 1e-9 * mode_factor * ns_shear * r.particle_steps_shearing;
  return r;
}

PackingCost estimate_packing(const PackingParams& p, const CostCalibration& c) {
  PackingCost k;
  k.cost_class = size_of(p) + "/intact";
  const CostRates& rates = rates_of(c, k.cost_class);
  k.blocks = static_cast<double>(p.block_count());
  k.particle_steps = k.blocks * rates.packing_steps * std::pow(p.box_length / 0.6, c.packing_length_exponent);
  k.core_seconds = 1e-9 * rates.ns_packing * k.particle_steps * (p.layers > 1 ? c.polyhedron_factor : 1.0);
  return k;
}

int auto_threads(double blocks, int cores) noexcept {
  const double n = std::floor(blocks / kParticlesPerThread);
  return static_cast<int>(std::clamp(n, 1.0, static_cast<double>(std::max(1, cores))));
}

int available_cores() noexcept {
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof set, &set) != 0) return 1;
  return std::max(1, CPU_COUNT(&set));
}

std::string to_json(const CostCalibration& c) {
  nlohmann::ordered_json j;
  j["format"] = kFormat;
  j["host"] = c.host;
  j["created"] = c.created;
  j["engine_version"] = c.engine_version;
  j["polyhedron_factor"] = c.polyhedron_factor;
  j["packing_length_exponent"] = c.packing_length_exponent;
  nlohmann::ordered_json classes = nlohmann::ordered_json::object();
  for (const auto& [key, r] : c.classes) {
    classes[key] = {{"porosity", r.porosity},
                    {"growth_per_metre", r.growth_per_metre},
                    {"before_shearing_time", r.before_shearing_time},
                    {"ns_before_shearing", r.ns_before_shearing},
                    {"ns_shearing", r.ns_shearing},
                    {"factor_at_3m", r.factor_at_3m},
                    {"packing_steps", r.packing_steps},
                    {"ns_packing", r.ns_packing}};
    if (!r.by_cohesion.empty()) {
      nlohmann::ordered_json t = nlohmann::ordered_json::array();
      for (const CohesionPoint& q : r.by_cohesion)
        t.push_back({{"cohesion", q.cohesion},
                     {"particle_steps_before", q.particle_steps_before},
                     {"particles_at_shearing", q.particles_at_shearing},
                     {"growth_per_metre", q.growth_per_metre},
                     {"ns_before_shearing", q.ns_before_shearing},
                     {"ns_shearing", q.ns_shearing}});
      classes[key]["by_cohesion"] = t;
    }
  }
  j["classes"] = classes;
  return j.dump(2) + "\n";
}

CostCalibration calibration_from_json(const std::string& text, const std::string& source) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const std::exception& e) {
    throw Error(ErrorCode::invalid_input, fmt::format("cost calibration {} is not JSON: {}", source, e.what()));
  }
  if (!j.is_object() || j.value("format", "") != kFormat)
    throw Error(ErrorCode::invalid_input,
                fmt::format("cost calibration {}: 'format' must be \"{}\"", source, kFormat),
                ErrorSubject{"format", j.is_object() ? j.value("format", "") : "", ""});
  CostCalibration c;
  c.source = source;
  c.host = j.value("host", "");
  c.created = j.value("created", "");
  c.engine_version = j.value("engine_version", "");
  c.polyhedron_factor = number(j, "polyhedron_factor", "", source);
  c.packing_length_exponent = number(j, "packing_length_exponent", "", source);
  if (!j.contains("classes") || !j.at("classes").is_object() || j.at("classes").empty())
    throw Error(ErrorCode::invalid_input, fmt::format("cost calibration {}: 'classes' is missing or empty", source),
                ErrorSubject{"classes", "", ""});
  for (const auto& [key, v] : j.at("classes").items()) {
    const std::string where = "classes." + key + ".";
    CostRates r;
    r.porosity = number(v, "porosity", where, source);
    r.growth_per_metre = number(v, "growth_per_metre", where, source);
    r.before_shearing_time = number(v, "before_shearing_time", where, source);
    r.ns_before_shearing = number(v, "ns_before_shearing", where, source);
    r.ns_shearing = number(v, "ns_shearing", where, source);
    r.factor_at_3m = v.contains("factor_at_3m") ? number(v, "factor_at_3m", where, source) : 1.0;
    r.packing_steps = number(v, "packing_steps", where, source);
    r.ns_packing = number(v, "ns_packing", where, source);
    if (v.contains("by_cohesion")) {
      const nlohmann::json& t = v.at("by_cohesion");
      if (!t.is_array())
        throw Error(ErrorCode::invalid_input,
                    fmt::format("cost calibration {}: '{}by_cohesion' must be an array of points", source, where),
                    ErrorSubject{where + "by_cohesion", t.dump(), ""});
      for (std::size_t i = 0; i < t.size(); ++i) {
        const std::string at = fmt::format("{}by_cohesion[{}].", where, i);
        if (!t[i].is_object())
          throw Error(ErrorCode::invalid_input, fmt::format("cost calibration {}: '{}' must be an object", source, at),
                      ErrorSubject{at, t[i].dump(), ""});
        CohesionPoint q;
        q.cohesion = number(t[i], "cohesion", at, source);
        q.particle_steps_before = number(t[i], "particle_steps_before", at, source);
        q.particles_at_shearing = number(t[i], "particles_at_shearing", at, source);
        q.growth_per_metre = number(t[i], "growth_per_metre", at, source);
        q.ns_before_shearing = number(t[i], "ns_before_shearing", at, source);
        q.ns_shearing = number(t[i], "ns_shearing", at, source);
        if (!(q.cohesion > 0.0) || (!r.by_cohesion.empty() && !(q.cohesion > r.by_cohesion.back().cohesion)))
          throw Error(ErrorCode::invalid_input,
                      fmt::format("cost calibration {}: '{}cohesion' = {} Pa must be > 0 and above the point before it",
                                  source, at, q.cohesion),
                      ErrorSubject{at + "cohesion", fmt::format("{}", q.cohesion), "Pa"});
        r.by_cohesion.push_back(q);
      }
    }
    if (!(r.porosity < 1.0))
      throw Error(ErrorCode::invalid_input,
                  fmt::format("cost calibration {}: '{}porosity' = {} must be below 1", source, where, r.porosity),
                  ErrorSubject{where + "porosity", fmt::format("{}", r.porosity), "1"});
    c.classes[key] = r;
  }
  return c;
}

CostCalibration read_calibration(const std::string& path) {
  CostCalibration c = calibration_from_json(read_file(path, "cost calibration", ErrorCode::invalid_input), path);
  // A file from before the table over c (or one that dropped it) takes the built-in table: it is
  // physics and ratios, not the machine's rates, and without it a weak ice is priced as 250 kPa.
  const CostCalibration builtin = builtin_calibration();
  for (auto& [key, rates] : c.classes)
    if (rates.by_cohesion.empty() && builtin.classes.count(key)) rates.by_cohesion = builtin.classes.at(key).by_cohesion;
  return c;
}

void write_calibration(const std::string& path, const CostCalibration& c) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::trunc);
    out << to_json(c);
    out.flush();
    if (!out) throw Error(ErrorCode::io, fmt::format("cannot write the cost calibration {}", tmp));
  }
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) throw Error(ErrorCode::io, fmt::format("cannot move {} to {}: {}", tmp, path, ec.message()));
}

CostCalibration builtin_calibration() {
  CostCalibration c = calibration_from_json(std::string(detail::cost_calibration_json_text),
                                            "built in (engine/presets/cost-calibration.json)");
  c.source = "";
  return c;
}

std::string default_calibration_path() {
  constexpr const char* kName = "cost-calibration.json";
  std::error_code ec;
  const std::filesystem::path self = std::filesystem::read_symlink("/proc/self/exe", ec);
  return ec ? std::string(kName) : (self.parent_path() / kName).string();
}

}  // namespace rubble
