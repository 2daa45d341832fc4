// rubble report CAMPAIGN -o DIR [--no-records] [--csv-only] [--python PATH]
//
// The numbers come from the server (GetAnalysis, ListRuns) and, for the S–δ records and the
// cumulative breakage against δ, from the runs' HDF5 files (DownloadArtifact, /series and
// /summary read with the HDF5 C API). Everything plotted is
// written as CSV first; client/report/figures.py then draws the figures from those CSVs alone
// (matplotlib, Agg). The files are made in a staging directory inside DIR and moved into place
// only when all of them exist, so a failed report writes nothing.
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <stdexcept>
#include <string>
#include <tuple>
#include <utility>
#include <vector>

#include <fmt/format.h>

#include "commands.hpp"
#include "output.hpp"
#include "rubble/error.hpp"
#include "rubble/h5io.hpp"

#ifndef RUBBLE_REPORT_SCRIPT_DEFAULT
#define RUBBLE_REPORT_SCRIPT_DEFAULT "client/report/figures.py"
#endif

extern char** environ;

namespace rubble::client {
namespace {

namespace fs = std::filesystem;

// The reference cohesion of docs/model.md, "Parameters of the study": the breakage panel of the S–δ
// figure shows the finite cohesion nearest to it.
constexpr double kReferenceCohesion = 250e3;  // Pa

[[noreturn]] void fail(const std::string& message) { throw Error(ErrorCode::io, message); }
// Python or the figure script unusable: "rubble: error: ...", status 1.
[[noreturn]] void fail_python(const std::string& message) { throw std::runtime_error(message); }

// ---- the figure script ---------------------------------------------------------------------

std::string script_path() {
  const char* env = std::getenv("RUBBLE_REPORT_SCRIPT");
  return env != nullptr && *env != '\0' ? env : RUBBLE_REPORT_SCRIPT_DEFAULT;
}

// Runs `python script args...` with the client's stdout and stderr; returns its exit status.
int run_python(const std::string& python, const std::string& script, const std::vector<std::string>& args) {
  std::vector<std::string> argv_s = {python, script};
  argv_s.insert(argv_s.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& a : argv_s) argv.push_back(a.data());
  argv.push_back(nullptr);
  pid_t pid = 0;
  const int rc = posix_spawn(&pid, python.c_str(), nullptr, nullptr, argv.data(), environ);
  if (rc != 0) fail_python(fmt::format("cannot run {}: {} (give another interpreter with --python, or use --csv-only)",
                                python, std::strerror(rc)));
  int status = 0;
  while (waitpid(pid, &status, 0) < 0) {
    if (errno != EINTR) fail_python(fmt::format("waiting for {}: {}", python, std::strerror(errno)));
  }
  if (WIFEXITED(status)) return WEXITSTATUS(status);
  return 128 + (WIFSIGNALED(status) ? WTERMSIG(status) : 0);
}

// figures.py --check exits 0 when matplotlib imports, 3 (with a message) when it does not.
void check_python(const std::string& python, const std::string& script) {
  if (!fs::is_regular_file(script))
    fail_python(fmt::format("the figure script {} does not exist (set RUBBLE_REPORT_SCRIPT to client/report/figures.py, "
                     "or use --csv-only)",
                     script));
  if (::access(python.c_str(), X_OK) != 0)
    fail_python(fmt::format("cannot run {}: {} (give a Python 3 with matplotlib by --python or RUBBLE_PYTHON, or use "
                     "--csv-only)",
                     python, std::strerror(errno)));
  const int rc = run_python(python, script, {"--check"});
  if (rc == 3)
    fail_python(fmt::format("matplotlib is not available to {} (install python3-matplotlib, or use --csv-only)", python));
  if (rc != 0) fail_python(fmt::format("{} {} --check failed with status {}", python, script, rc));
}

// ---- staging -------------------------------------------------------------------------------

// DIR/.rubble-report.XXXXXX: removed with everything in it unless committed; DIR itself is
// removed too when this report created it and nothing else is in it.
class Staging {
 public:
  explicit Staging(const fs::path& dir) : dir_(dir) {
    std::error_code ec;
    if (fs::exists(dir, ec) && !fs::is_directory(dir, ec))
      throw Error(ErrorCode::invalid_input, fmt::format("-o {}: exists and is not a directory", dir.string()));
    created_dir_ = fs::create_directories(dir, ec);
    if (ec) fail(fmt::format("cannot create {}: {}", dir.string(), ec.message()));
    std::string pattern = (dir / ".rubble-report.XXXXXX").string();
    if (::mkdtemp(pattern.data()) == nullptr) {
      const int e = errno;
      cleanup_dir();
      fail(fmt::format("cannot create a directory in {}: {}", dir.string(), std::strerror(e)));
    }
    path_ = pattern;
  }
  Staging(const Staging&) = delete;
  Staging& operator=(const Staging&) = delete;
  ~Staging() {
    std::error_code ec;
    if (!path_.empty()) fs::remove_all(path_, ec);
    if (!committed_) cleanup_dir();
  }

  const fs::path& path() const { return path_; }

  // Moves every regular file of the staging directory into DIR (replacing files of the same
  // name); returns their names, sorted.
  std::vector<std::string> commit() {
    std::vector<std::string> names;
    for (const auto& e : fs::directory_iterator(path_))
      if (e.is_regular_file()) names.push_back(e.path().filename().string());
    std::sort(names.begin(), names.end());
    for (const auto& n : names) {
      std::error_code ec;
      fs::rename(path_ / n, dir_ / n, ec);
      if (ec) fail(fmt::format("cannot move {} into {}: {}", n, dir_.string(), ec.message()));
    }
    committed_ = true;
    return names;
  }

 private:
  void cleanup_dir() {
    std::error_code ec;
    if (created_dir_ && fs::is_empty(dir_, ec)) fs::remove(dir_, ec);
  }

  fs::path dir_, path_;
  bool created_dir_ = false, committed_ = false;
};

// ---- CSV -----------------------------------------------------------------------------------

class CsvFile {
 public:
  CsvFile(const fs::path& path, const std::vector<std::string>& header) : path_(path), out_(path) {
    if (!out_) fail(fmt::format("cannot write {}", path.string()));
    row(header);
  }
  void row(const std::vector<std::string>& cells) { out_ << csv_line(cells); }
  void close() {
    out_.close();
    if (!out_) fail(fmt::format("cannot write {}", path_.string()));
  }

 private:
  fs::path path_;
  std::ofstream out_;
};

std::string count(std::int64_t n) { return fmt::format("{}", n); }
std::string joined(const google::protobuf::RepeatedPtrField<std::string>& names) {
  std::string s;
  for (const auto& n : names) {
    if (!s.empty()) s += ';';
    s += n;
  }
  return s;
}

double quantity(const v1::Run& r, const std::string& name) {
  return name == "mean_shear_resistance" ? r.result().window().mean_shear_resistance()
                                         : r.result().window().max_shear_strength();
}

// ---- the data ------------------------------------------------------------------------------

struct Data {
  v1::CampaignAnalysis analysis;
  std::vector<v1::Run> runs;  // succeeded shear runs, campaign order
  std::map<std::string, const v1::ConfigurationSummary*> configuration;
  std::map<std::string, std::vector<const v1::Run*>> runs_of;  // by configuration name
};

std::vector<v1::Run> succeeded_shear_runs(Session& s, const std::string& campaign_id) {
  v1::ListRunsRequest request;
  request.set_campaign_id(campaign_id);
  request.set_kind(v1::JOB_KIND_SHEAR);
  request.set_state(v1::RUN_STATE_SUCCEEDED);
  request.set_page_size(1000);
  std::vector<v1::Run> runs;
  do {
    v1::ListRunsResponse r = s.call(&v1::RunService::Stub::ListRuns, s.runs(), request);
    for (auto& run : *r.mutable_runs()) runs.push_back(std::move(run));
    request.set_page_token(r.next_page_token());
  } while (!request.page_token().empty());
  return runs;
}

std::vector<std::string> configuration_cells(const v1::ConfigurationSummary& c) {
  return {c.configuration(), c.group(), c.size(), exact(c.box_length()), exact(c.pressure()), exact(c.cohesion())};
}

void write_configurations(const fs::path& dir, const Data& d) {
  std::vector<std::string> header = {"configuration", "group", "size", "box_length_m", "pressure_Pa", "cohesion_Pa",
                                     "succeeded"};
  const std::pair<const char*, const char*> quantities[] = {{"mean_shear_force", "_N"},
                                                            {"max_shear_force", "_N"},
                                                            {"mean_shear_resistance", "_Pa"},
                                                            {"max_shear_strength", "_Pa"},
                                                            {"breakage_events", ""},
                                                            {"breakage_events_before_shearing", ""},
                                                            {"breakage_events_during_shearing", ""}};
  for (const auto& [q, unit] : quantities)
    for (const char* s : {"_mean", "_sd"}) header.push_back(std::string(q) + s + unit);
  CsvFile f(dir / "configurations.csv", header);
  for (const auto& c : d.analysis.configurations()) {
    std::vector<std::string> row = configuration_cells(c);
    row.push_back(count(c.succeeded()));
    for (const v1::Statistic* s : {&c.mean_shear_force(), &c.max_shear_force(), &c.mean_shear_resistance(),
                                   &c.max_shear_strength(), &c.breakage_events(),
                                   &c.breakage_events_before_shearing(), &c.breakage_events_during_shearing()}) {
      row.push_back(s->n() > 0 ? exact(s->mean()) : "");
      row.push_back(s->n() > 0 ? exact(s->sd()) : "");
    }
    f.row(row);
  }
  f.close();
}

void write_runs(const fs::path& dir, const Data& d) {
  CsvFile f(dir / "runs.csv",
            {"run_id", "configuration", "group", "size", "box_length_m", "pressure_Pa", "cohesion_Pa", "packing_seed",
             "mean_shear_force_N", "max_shear_force_N", "mean_shear_resistance_Pa", "max_shear_strength_Pa",
             "breakage_events", "breakage_events_before_shearing", "breakage_events_during_shearing"});
  for (const auto& r : d.runs) {
    const auto it = d.configuration.find(r.configuration());
    if (it == d.configuration.end()) continue;
    const v1::WindowStatistics& w = r.result().window();
    std::vector<std::string> row = configuration_cells(*it->second);
    row.erase(row.begin());
    row.insert(row.begin(), {r.id(), r.configuration()});
    row.insert(row.end(), {count(static_cast<std::int64_t>(r.packing_seed())), exact(w.mean_shear_force()),
                           exact(w.max_shear_force()), exact(w.mean_shear_resistance()),
                           exact(w.max_shear_strength()),
                           count(static_cast<std::int64_t>(r.result().breakage_events()))});
    // Empty for a result stored without the split (docs/service.md, schema version 2).
    const v1::RunResult& x = r.result();
    const bool split = x.has_breakage_events_before_shearing() && x.has_breakage_events_during_shearing();
    row.push_back(split ? count(static_cast<std::int64_t>(x.breakage_events_before_shearing())) : "");
    row.push_back(split ? count(static_cast<std::int64_t>(x.breakage_events_during_shearing())) : "");
    f.row(row);
  }
  f.close();
}

void write_mohr_coulomb(const fs::path& dir, const Data& d) {
  CsvFile fits(dir / "mohr_coulomb.csv",
               {"key", "group", "quantity", "points", "cohesion_Pa", "cohesion_se_Pa", "friction_angle_deg",
                "friction_angle_se_deg", "r_squared", "configurations"});
  CsvFile points(dir / "mohr_coulomb_points.csv",
                 {"key", "quantity", "group", "configuration", "run_id", "packing_seed", "pressure_Pa",
                  "shear_stress_Pa"});
  for (const auto& m : d.analysis.mohr_coulomb()) {
    std::string group;
    if (m.configurations_size() > 0) {
      const auto c = d.configuration.find(m.configurations(0));
      if (c != d.configuration.end()) group = c->second->group();
    }
    fits.row({m.key(), group, m.quantity(), count(m.points()), exact(m.cohesion()), exact(m.cohesion_se()),
              exact(m.friction_angle()), exact(m.friction_angle_se()), exact(m.r_squared()),
              joined(m.configurations())});
    for (const auto& name : m.configurations()) {
      const auto c = d.configuration.find(name);
      const auto rs = d.runs_of.find(name);
      if (c == d.configuration.end() || rs == d.runs_of.end()) continue;
      for (const v1::Run* r : rs->second) {
        const double y = quantity(*r, m.quantity());
        if (!std::isfinite(y)) continue;  // as the fit has it
        points.row({m.key(), m.quantity(), c->second->group(), name, r->id(),
                    count(static_cast<std::int64_t>(r->packing_seed())), exact(c->second->pressure()), exact(y)});
      }
    }
  }
  fits.close();
  points.close();
}

void write_strength_effect(const fs::path& dir, const Data& d) {
  CsvFile fits(dir / "strength_effect.csv", {"key", "quantity", "points", "a_Pa", "b_Pa", "b_se_Pa", "c0_Pa",
                                             "c0_se_Pa", "converged", "size", "configurations"});
  CsvFile points(dir / "strength_effect_points.csv",
                 {"key", "quantity", "size", "configuration", "run_id", "packing_seed", "cohesion_Pa", "value_Pa",
                  "normalised"});
  for (const auto& f : d.analysis.strength_effect()) {
    std::string size;
    for (const auto& name : f.configurations()) {
      const auto c = d.configuration.find(name);
      if (c == d.configuration.end()) continue;
      if (size.empty()) size = c->second->size();
      const auto rs = d.runs_of.find(name);
      if (rs == d.runs_of.end()) continue;
      for (const v1::Run* r : rs->second) {
        const double y = quantity(*r, f.quantity());
        if (!std::isfinite(y)) continue;
        points.row({f.key(), f.quantity(), c->second->size(), name, r->id(),
                    count(static_cast<std::int64_t>(r->packing_seed())), exact(c->second->cohesion()), exact(y),
                    exact(y / f.a())});
      }
    }
    fits.row({f.key(), f.quantity(), count(f.points()), exact(f.a()), exact(f.b()), exact(f.b_se()), exact(f.c0()),
              exact(f.c0_se()), f.converged() ? "true" : "false", size, joined(f.configurations())});
  }
  fits.close();
  points.close();
}

void write_box_length(const fs::path& dir, const Data& d) {
  CsvFile fits(dir / "box_length_effect.csv",
               {"key", "quantity", "points", "block_width_m", "a_Pa", "a_se_Pa", "b_Pa", "b_se_Pa", "k", "k_se",
                "residual_sd_Pa", "converged", "friction_intercept_deg", "friction_intercept_se_deg",
                "friction_slope_deg", "friction_slope_se_deg", "friction_r_squared"});
  CsvFile points(dir / "box_length_effect_points.csv",
                 {"key", "quantity", "box_length_m", "x", "cohesion_Pa", "cohesion_se_Pa", "friction_angle_deg",
                  "friction_angle_se_deg", "mohr_coulomb_key"});
  for (const auto& b : d.analysis.box_length_effect()) {
    std::vector<std::string> row = {b.key(), b.quantity(), count(b.points()), exact(b.block_width())};
    const std::vector<std::string> cells = box_length_fit_cells(b);
    row.insert(row.end(), cells.begin(), cells.end());
    fits.row(row);
    for (int k = 0; k < b.points(); ++k)
      points.row({b.key(), b.quantity(), exact(b.box_length(k)), exact(b.x(k)), exact(b.cohesion(k)),
                  exact(b.cohesion_se(k)), exact(b.friction_angle(k)), exact(b.friction_angle_se(k)),
                  b.mohr_coulomb_key(k)});
  }
  fits.close();
  points.close();
}

// ---- S–δ records ---------------------------------------------------------------------------

// One size class's S–δ figure: the runs of a configuration without breakage (c = ∞) and of the
// configuration with the finite cohesion nearest the reference, both from one family (same
// group, box length and pressure).
struct RecordSet {
  std::string size;
  std::vector<std::pair<std::string, const v1::ConfigurationSummary*>> panels;  // ("no_breakage"|"breakage", c)
};

std::vector<RecordSet> choose_records(const Data& d) {
  struct Family {
    std::string size, group;
    double box_length = 0.0, pressure = 0.0;
    int position = 0;
    const v1::ConfigurationSummary* intact = nullptr;
    const v1::ConfigurationSummary* breaking = nullptr;
  };
  std::vector<Family> families;
  std::vector<std::string> sizes;
  int position = 0;
  for (const auto& c : d.analysis.configurations()) {
    ++position;
    if (c.succeeded() == 0) continue;
    if (std::find(sizes.begin(), sizes.end(), c.size()) == sizes.end()) sizes.push_back(c.size());
    auto it = std::find_if(families.begin(), families.end(), [&](const Family& f) {
      return f.size == c.size() && f.group == c.group() && f.box_length == c.box_length() && f.pressure == c.pressure();
    });
    if (it == families.end()) {
      families.push_back(Family{c.size(), c.group(), c.box_length(), c.pressure(), position, nullptr, nullptr});
      it = families.end() - 1;
    }
    if (std::isinf(c.cohesion())) {
      if (it->intact == nullptr) it->intact = &c;
    } else if (it->breaking == nullptr || std::abs(c.cohesion() - kReferenceCohesion) <
                                              std::abs(it->breaking->cohesion() - kReferenceCohesion)) {
      it->breaking = &c;
    }
  }
  std::vector<RecordSet> sets;
  for (const auto& size : sizes) {
    const Family* best = nullptr;
    const auto rank = [](const Family& f) {
      return std::make_tuple(f.intact != nullptr && f.breaking != nullptr ? 0 : 1, f.box_length, f.pressure, f.position);
    };
    for (const auto& f : families)
      if (f.size == size && (best == nullptr || rank(f) < rank(*best))) best = &f;
    if (best == nullptr) continue;
    RecordSet s{size, {}};
    if (best->intact) s.panels.emplace_back("no_breakage", best->intact);
    if (best->breaking) s.panels.emplace_back("breakage", best->breaking);
    sets.push_back(std::move(s));
  }
  return sets;
}

// What the report reads from one run's HDF5 file.
struct RunFile {
  std::vector<double> delta;     // /series/shear_displacement, m
  std::vector<double> force;     // /series/shear_force, N
  std::vector<double> breakage;  // /series/breakage_count: cumulative events at each sample's end
  std::uint64_t before = 0;      // /summary breakage_events_before_shearing
};

// The configurations of the cumulative-breakage figures: those with breakage (finite c) and a
// succeeded run, in campaign order.
std::vector<const v1::ConfigurationSummary*> breaking_configurations(const Data& d) {
  std::vector<const v1::ConfigurationSummary*> out;
  for (const auto& c : d.analysis.configurations())
    if (std::isfinite(c.cohesion()) && d.runs_of.count(c.configuration()) > 0) out.push_back(&c);
  return out;
}

// One S–δ record to draw: a run and the panel of its size class's figure.
struct RecordRun {
  std::string panel;
  const v1::ConfigurationSummary* configuration = nullptr;
  const v1::Run* run = nullptr;
};

std::vector<RecordRun> record_runs(const Data& d) {
  std::vector<RecordRun> out;
  for (const RecordSet& set : choose_records(d))
    for (const auto& [panel, c] : set.panels) {
      const auto rs = d.runs_of.find(c->configuration());
      if (rs == d.runs_of.end()) continue;
      for (const v1::Run* r : rs->second) out.push_back(RecordRun{panel, c, r});
    }
  return out;
}

// Downloads each run's file once (verified like `fetch`), reads what the report needs, deletes it.
std::map<std::string, RunFile> fetch_run_files(Session& s, const fs::path& dir, const std::vector<const v1::Run*>& runs) {
  std::map<std::string, RunFile> files;
  if (runs.empty()) return files;
  const fs::path fetched = dir / "fetch";
  fs::create_directories(fetched);
  fmt::print(stderr, "fetching {} artifacts for the S–δ records and the cumulative breakage ...\n", runs.size());
  for (std::size_t k = 0; k < runs.size(); ++k) {
    const v1::Run& r = *runs[k];
    const fs::path h5 = fetched / (r.id() + ".h5");
    {
      v1::DownloadArtifactRequest request;
      request.set_run_id(r.id());
      auto ctx = s.context(std::chrono::minutes(30));
      auto reader = s.runs().DownloadArtifact(ctx.get(), request);
      s.check(net::download_to_file(*ctx, *reader, h5.string()));
    }
    fmt::print(stderr, "  [{}/{}] {} ({}, seed {}): {} bytes\n", k + 1, runs.size(), printable(r.id().substr(0, 12)),
               printable(r.configuration()), r.packing_seed(), fs::file_size(h5));
    // The one reader of run files (format and version checked, every series of one length).
    RunSeries stored = read_run_series(h5.string());
    RunFile f;
    f.delta = std::move(stored.series.shear_displacement);
    f.force = std::move(stored.series.shear_force);
    f.breakage.assign(stored.series.breakage_count.begin(), stored.series.breakage_count.end());
    f.before = stored.breakage_events_before_shearing;
    files.emplace(r.id(), std::move(f));
    fs::remove(h5);
  }
  fs::remove_all(fetched);
  return files;
}

void write_records(const fs::path& dir, const std::vector<RecordRun>& plan, const std::map<std::string, RunFile>& files) {
  CsvFile f(dir / "shear_force_records.csv",
            {"size", "panel", "configuration", "group", "box_length_m", "pressure_Pa", "cohesion_Pa", "run_id",
             "packing_seed", "shear_displacement_m", "shear_force_N"});
  for (const RecordRun& p : plan) {
    const auto it = files.find(p.run->id());
    if (it == files.end()) continue;
    const RunFile& rf = it->second;
    const v1::ConfigurationSummary& c = *p.configuration;
    for (std::size_t i = 0; i < rf.delta.size(); ++i)
      f.row({c.size(), p.panel, c.configuration(), c.group(), exact(c.box_length()), exact(c.pressure()),
             exact(c.cohesion()), p.run->id(), count(static_cast<std::int64_t>(p.run->packing_seed())),
             exact(rf.delta[i]), exact(rf.force[i])});
  }
  f.close();
}

// Mean and sample standard deviation (0 for one value), as GetAnalysis has them.
std::pair<double, double> mean_sd(const std::vector<double>& x) {
  double mean = 0.0;
  for (double v : x) mean += v;
  mean /= static_cast<double>(x.size());
  double ss = 0.0;
  for (double v : x) ss += (v - mean) * (v - mean);
  return {mean, x.size() > 1 ? std::sqrt(ss / static_cast<double>(x.size() - 1)) : 0.0};
}

// Per breaking configuration, the mean over its packings of the cumulative breakage count
// against δ: sample 0 is δ = 0, the events before shearing (/summary); sample k >= 1 the
// k-th sample of /series (breakage_count at its end, so it includes the events before shearing).
void write_cumulative_breakage(const fs::path& dir, const Data& d, const std::map<std::string, RunFile>& files) {
  CsvFile f(dir / "cumulative_breakage.csv",
            {"configuration", "group", "size", "box_length_m", "pressure_Pa", "cohesion_Pa", "runs", "sample",
             "shear_displacement_m", "breakage_count_mean", "breakage_count_sd"});
  for (const v1::ConfigurationSummary* c : breaking_configurations(d)) {
    std::vector<const RunFile*> rf;
    for (const v1::Run* r : d.runs_of.at(c->configuration())) {
      const auto it = files.find(r->id());
      if (it != files.end()) rf.push_back(&it->second);
    }
    if (rf.empty()) continue;
    const std::vector<std::string> cells = configuration_cells(*c);
    const auto row = [&](std::size_t runs, std::size_t sample, double delta, const std::vector<double>& counts) {
      std::vector<std::string> r = cells;
      const auto [mean, sd] = mean_sd(counts);
      r.insert(r.end(), {count(static_cast<std::int64_t>(runs)), count(static_cast<std::int64_t>(sample)),
                         exact(delta), exact(mean), exact(sd)});
      f.row(r);
    };
    std::vector<double> before;
    for (const RunFile* x : rf) before.push_back(static_cast<double>(x->before));
    if (!before.empty()) row(before.size(), 0, 0.0, before);
    // The runs of a configuration share the sampling grid (same Δδ, δ̇, Δt); a shorter series
    // limits the samples averaged.
    std::size_t samples = rf.front()->delta.size();
    for (const RunFile* x : rf) samples = std::min(samples, x->delta.size());
    for (const RunFile* x : rf)
      if (x->delta.size() != samples) {
        fmt::print(stderr, "note: {}: the runs' series differ in length; the first {} samples are averaged\n",
                   printable(c->configuration()), samples);
        break;
      }
    for (std::size_t k = 0; k < samples; ++k) {
      std::vector<double> delta, counts;
      for (const RunFile* x : rf) {
        delta.push_back(x->delta[k]);
        counts.push_back(x->breakage[k]);
      }
      // δ of the sample: the runs' common value (their mean should they differ in the last digits).
      const bool same = std::all_of(delta.begin(), delta.end(), [&](double v) { return v == delta.front(); });
      row(rf.size(), k + 1, same ? delta.front() : mean_sd(delta).first, counts);
    }
  }
  f.close();
}

}  // namespace

int report_command(Session& s, const ReportOptions& o) {
  if (o.output_dir.empty()) throw Error(ErrorCode::invalid_input, "-o DIR is required");
  const std::string script = script_path();
  // Everything that can be refused is asked before anything is written.
  v1::GetAnalysisRequest get;
  get.set_id(o.campaign_id);
  Data d;
  d.analysis = s.call(&v1::CampaignService::Stub::GetAnalysis, s.campaigns(), get);
  v1::GetCampaignRequest get_campaign;
  get_campaign.set_id(o.campaign_id);
  const v1::Campaign campaign = s.call(&v1::CampaignService::Stub::GetCampaign, s.campaigns(), get_campaign);
  d.runs = succeeded_shear_runs(s, o.campaign_id);
  if (o.figures) check_python(o.python, script);

  for (const auto& c : d.analysis.configurations()) d.configuration[c.configuration()] = &c;
  for (const auto& r : d.runs) d.runs_of[r.configuration()].push_back(&r);
  fmt::print(stderr, "campaign {} \"{}\": {}, {} of {} shear runs succeeded\n", printable(campaign.id()),
             printable(campaign.name()),
             campaign_state_name(campaign.state()), campaign.shear_runs().succeeded(), campaign.shear_runs().total());
  if (campaign.state() != v1::CAMPAIGN_STATE_DONE)
    fmt::print(stderr, "note: the campaign is not done; the report covers the runs that have succeeded so far\n");

  Staging staging{fs::path(o.output_dir)};
  const fs::path& dir = staging.path();
  write_configurations(dir, d);
  write_runs(dir, d);
  write_mohr_coulomb(dir, d);
  write_strength_effect(dir, d);
  write_box_length(dir, d);
  // The HDF5 files: the S–δ records' runs and every run of a configuration with breakage, each
  // fetched once.
  std::vector<RecordRun> records;
  std::map<std::string, RunFile> files;
  if (o.records) {
    records = record_runs(d);
    std::vector<const v1::Run*> wanted;
    const auto want = [&](const v1::Run* r) {
      if (std::find(wanted.begin(), wanted.end(), r) == wanted.end()) wanted.push_back(r);
    };
    for (const RecordRun& p : records) want(p.run);
    for (const v1::ConfigurationSummary* c : breaking_configurations(d))
      for (const v1::Run* r : d.runs_of.at(c->configuration())) want(r);
    files = fetch_run_files(s, dir, wanted);
  }
  write_records(dir, records, files);
  write_cumulative_breakage(dir, d, files);
  if (!o.records) fmt::print(stderr, "note: --no-records: no S–δ records or cumulative breakage fetched or drawn\n");

  if (o.figures) {
    const int rc = run_python(o.python, script, {dir.string()});
    if (rc != 0) fail_python(fmt::format("{} {} failed with status {}; nothing was written", o.python, script, rc));
  }
  const std::vector<std::string> written = staging.commit();
  std::size_t figures = 0;
  for (const auto& n : written) {
    fmt::print("{}\n", (fs::path(o.output_dir) / n).string());
    if (n.size() > 4 && n.compare(n.size() - 4, 4, ".png") == 0) ++figures;
  }
  fmt::print(stderr, "{} files written to {} ({} figures as PNG and SVG, {} CSV)\n", written.size(), o.output_dir,
             figures, written.size() - 2 * figures);
  return exit_ok;
}

}  // namespace rubble::client
