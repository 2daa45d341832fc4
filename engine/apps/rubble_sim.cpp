// rubble-sim: the local runner (one scene on this machine, no server).
//
//   rubble-sim pack RUN.toml -o PACKING.h5 [--threads N]
//       Makes the packing the run file describes (docs/model.md, "Specimen preparation") and saves it.
//   rubble-sim shear RUN.toml -o RUN.h5 [--packing PACKING.h5] [--preset NAME] [--threads N]
//                    [--checkpoint CK.h5 [--checkpoint-every SECONDS]]
//       Runs one direct shear test; without --packing the packing is made first, in memory.
//       With --checkpoint the run's state is saved every SECONDS of wall time (default 600) and
//       on SIGINT/SIGTERM, to CK.h5 (each replacing the last).
//   rubble-sim shear --resume CK.h5 -o RUN.h5 [RUN.toml [--preset NAME]] [--threads N] [--checkpoint ...]
//       Continues the run of a checkpoint; the run file equals the uninterrupted run's. Given a
//       run file too, its parameters must be the checkpoint's.
//   rubble-sim summary RUN.h5 [--json]
//       Prints the summary stored in a run file.
//   rubble-sim presets
//       Lists the fidelity presets and their knobs.
//   rubble-sim settle [--blocks N] [--size small|large] [--seed S] [--threads T] [--time SECONDS]
//       A bed of blocks dropped into a box settles under gravity; prints a summary.
//
// Exit status (rubble/exit_status.hpp): 0 done, 2 invalid input (nothing written; also a
// checkpoint refused: damaged, truncated, of another engine or other parameters), 6 file error,
// 7 numerical failure, 130 interrupted (SIGINT/SIGTERM; nothing written but the checkpoint). A progress bar is drawn on a terminal
// only; piped or in CI the runner prints the results and nothing else.
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <limits>
#include <memory>
#include <string>

#include <unistd.h>

#include <CLI/CLI.hpp>
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "rubble/bed.hpp"
#include "rubble/checkpointer.hpp"
#include "rubble/config.hpp"
#include "rubble/cost_model.hpp"
#include "rubble/error.hpp"
#include "rubble/exit_status.hpp"
#include "rubble/h5io.hpp"
#include "rubble/shear_box.hpp"
#include "rubble/version.hpp"

namespace {

using namespace rubble;
using Clock = std::chrono::steady_clock;

std::atomic<bool> g_interrupted{false};
extern "C" void on_signal(int) { g_interrupted.store(true); }

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

std::string format_duration(double s) {
  if (!(s >= 0.0) || s > 1e7) return "--:--";
  const auto total = static_cast<long>(s + 0.5);
  if (total >= 3600) return fmt::format("{}:{:02}:{:02}", total / 3600, (total / 60) % 60, total % 60);
  return fmt::format("{:02}:{:02}", total / 60, total % 60);
}

// Progress on a terminal only, redrawn at most five times a second; always honours SIGINT.
class ProgressBar {
 public:
  ProgressBar() : tty_(isatty(STDERR_FILENO) != 0), start_(Clock::now()), last_(start_) {}
  // With checkpoints a signal ends the run through the checkpointer (its last checkpoint
  // first), not through the progress report.
  explicit ProgressBar(bool cancel_on_interrupt) : ProgressBar() { cancel_on_interrupt_ = cancel_on_interrupt; }
  bool operator()(const Progress& p) {
    // (The packing is not checkpointed: a signal while it is made ends the run at once.)
    const bool shear_test_phase = p.phase == "release" || p.phase == "consolidation" || p.phase == "shearing";
    if (g_interrupted.load() && (cancel_on_interrupt_ || !shear_test_phase)) return false;
    if (p.phase == "shearing") {
      // The shearing rate of this machine, from the first sample to the last one seen.
      const auto now = Clock::now();
      if (!shear_seen_) {
        shear_seen_ = true;
        first_shear_ = now;
        first_delta_ = p.shear_displacement;
        first_steps_ = p.steps;
      }
      last_shear_ = now;
      last_delta_ = p.shear_displacement;
      shear_particle_steps_ += static_cast<double>(p.steps - last_steps_seen_) * static_cast<double>(p.particles);
      if (p.steps == first_steps_) shear_particle_steps_ = 0.0;
      last_steps_seen_ = p.steps;
    }
    if (!tty_) return true;
    const auto now = Clock::now();
    if (std::chrono::duration<double>(now - last_).count() < 0.2) return true;
    const double dt = std::chrono::duration<double>(now - last_).count();
    const double rate = static_cast<double>(p.steps - last_steps_) / dt;
    last_ = now;
    last_steps_ = p.steps;
    if (p.phase == "shearing" && p.max_shear_displacement > 0.0) {
      const double frac = p.shear_displacement / p.max_shear_displacement;
      const double per_metre = shear_seconds_per_metre();
      const double eta = per_metre > 0.0 ? per_metre * (p.max_shear_displacement - p.shear_displacement) : -1.0;
      const int width = 30;
      const int filled = std::clamp(static_cast<int>(frac * width), 0, width);
      std::fprintf(stderr, "\r  shearing [%s%s] δ = %.4f / %.3f m  %.3g steps/s  breaks %llu  ETA %s   ",
                   std::string(static_cast<std::size_t>(filled), '#').c_str(),
                   std::string(static_cast<std::size_t>(width - filled), '.').c_str(), p.shear_displacement,
                   p.max_shear_displacement, rate, static_cast<unsigned long long>(p.breakage_events),
                   format_duration(eta).c_str());
    } else {
      std::fprintf(stderr, "\r  %-13s t = %7.3f s  φ = %.4f  %.3g steps/s  elapsed %s          ", p.phase.c_str(),
                   p.time, p.porosity, rate, format_duration(seconds_since(start_)).c_str());
    }
    drawn_ = true;
    return true;
  }
  // Wall time per metre of δ over the shearing seen so far (0 when less than two samples).
  double shear_seconds_per_metre() const {
    const double d = last_delta_ - first_delta_;
    return d > 0.0 ? std::chrono::duration<double>(last_shear_ - first_shear_).count() / d : 0.0;
  }
  double shear_particle_steps_per_second() const {
    const double s = std::chrono::duration<double>(last_shear_ - first_shear_).count();
    return s > 0.0 ? shear_particle_steps_ / s : 0.0;
  }
  ~ProgressBar() {
    if (drawn_) std::fprintf(stderr, "\n");
  }

 private:
  bool tty_;
  Clock::time_point start_, last_;
  bool shear_seen_ = false;
  Clock::time_point first_shear_, last_shear_;
  double first_delta_ = 0.0, last_delta_ = 0.0;
  std::uint64_t first_steps_ = 0, last_steps_seen_ = 0;
  double shear_particle_steps_ = 0.0;
  std::uint64_t last_steps_ = 0;
  bool drawn_ = false;
  bool cancel_on_interrupt_ = true;
};

void apply_threads(ShearRunParams& p, int threads) {
  if (threads <= 0) return;
  require_range("--threads", threads, "threads", 1, 256);
  p.engine.threads = threads;
  p.packing.engine.threads = threads;
}

void print_packing(const Packing& k, double wall) {
  fmt::print("packing: {} blocks ({} x {} x {} mm, {}), L x H = {} x {} m, seed {}\n", k.particles.size(),
             k.params.block.width * 1e3, k.params.block.height * 1e3, k.params.block.thickness * 1e3,
             k.params.size_class, k.params.box_length, k.params.box_height, k.params.seed);
  if (k.params.layers > 1)
    fmt::print("  in 3D                the box {} blocks thick (B = {} m), blocks at random orientations\n",
               k.params.layers, k.params.box_thickness());
  if (k.params.fills_to_height()) {
    fmt::print("  porosity             {:.4f} (box filled to its height: {} blocks deposited, {} struck off); "
               "after deposition {:.4f}\n",
               k.porosity, k.blocks_placed, k.blocks_removed, k.porosity_after_deposition);
  } else {
    fmt::print("  porosity             {:.4f} (target {:.4f} ± {:.4f}); after deposition {:.4f}\n", k.porosity,
               k.params.target_porosity, k.params.porosity_tolerance, k.porosity_after_deposition);
  }
  fmt::print("  surface height       {:.4f} m (box height {} m)\n", k.surface_height, k.params.box_height);
  fmt::print("  simulated            deposition {:.3f} s, vibration {:.3f} s, settling {:.3f} s, at rest after "
             "{:.3f} s more at mu_c = {} (largest speed {:.2g} m/s) ({} steps)\n",
             k.deposition_time, k.vibration_time, k.settle_time, k.rest_time, k.params.engine.friction_particle,
             k.rest_speed, k.steps);
  fmt::print("  wall time            {:.2f} s, {:.3g} particle-steps/s\n", wall,
             static_cast<double>(k.particle_steps) / std::max(wall, 1e-9));
}

int cmd_pack(const std::string& file, const std::string& out, int threads) {
  ShearRunParams p = load_run_file(file);
  apply_threads(p, threads);
  const auto t0 = Clock::now();
  Packing k;
  {
    ProgressBar bar;
    k = make_packing(p.packing, std::ref(bar));
  }
  const double wall = seconds_since(t0);
  write_packing(out, k, to_canonical_json(k.params));
  print_packing(k, wall);
  fmt::print("  written              {}\n", out);
  return 0;
}

void print_summary(const ShearRunSummary& s, const std::string& preset, double wall, double rate) {
  fmt::print("  preset               {}\n", preset);
  fmt::print("  window δ_w           {} m ({} samples)\n", s.window.window, s.window.sample_count);
  fmt::print("  mean shear force S̄   {:.3f} N\n", s.window.mean_shear_force);
  fmt::print("  max shear force Sᵐ   {:.3f} N\n", s.window.max_shear_force);
  fmt::print("  mean resistance τ̄_R  {:.1f} Pa\n", s.window.mean_shear_resistance);
  fmt::print("  max strength τ_Rᵐ    {:.1f} Pa\n", s.window.max_shear_strength);
  fmt::print("  breakage events      {} ({} before shearing, {} during; particles {} -> {})\n", s.breakage_events,
             s.breakage_events_before_shearing, s.breakage_events_during_shearing, s.initial_particles,
             s.final_particles);
  fmt::print("  porosity             {:.4f} of the packing, {:.4f} after consolidation ({:+.4f})\n", s.porosity,
             s.porosity_consolidated, s.porosity_consolidated - s.porosity);
  const BreakageCounters& b = s.breakage;
  fmt::print("  fragment time step   {}: {} fragments mass-scaled (+{:.3g} kg), {} step reductions (smallest "
             "step {:.3e} s), {} splits refused for the step\n",
             s.fragment_time_step, b.mass_scaled_fragments, b.added_mass, b.time_step_reductions,
             b.smallest_time_step, b.refused_time_step);
  fmt::print("  fragments not made   {} particles failed with every admissible plane refused ({} planes refused; "
             "{} failing lines were slivers, no candidates)\n",
             b.refused_failures, b.refused_planes, b.sliver_planes);
  fmt::print("  dilation             {:.3e} m (lid at {:.4f} m after consolidation)\n", s.dilation,
             s.lid_height_consolidated);
  fmt::print("  time step            {:.3e} s (critical {:.3e} s)\n", s.time_step, s.critical_time_step);
  fmt::print("  steps                {} ({} particle-steps)\n", s.steps, s.particle_steps);
  if (wall > 0.0) fmt::print("  wall time            {:.2f} s, {:.3g} particle-steps/s\n", wall, rate);
}

struct ShearOptions {
  std::string file, out, packing_file, preset_name, checkpoint, resume;
  double checkpoint_every = 600.0;
  int threads = 0;
  bool profile = false;
};

// Where the wall time went (--profile): per phase and part of the step (StepProfile).
void print_profile(const RunProfile& p) {
  struct Column {
    const char* name;
    const StepProfile* s;
    std::uint64_t particle_steps;
  };
  const Column cols[] = {{"before shearing", &p.before_shearing, p.particle_steps_before_shearing},
                         {"shearing", &p.shearing, p.particle_steps_shearing}};
  fmt::print("  profile              wall time per part, s (share of the phase)\n");
  fmt::print("    {:<18}", "part");
  for (const Column& c : cols) fmt::print(" {:>24}", c.name);
  fmt::print("\n");
  auto row = [&](const char* name, double StepProfile::*m) {
    fmt::print("    {:<18}", name);
    for (const Column& c : cols) {
      const double t = c.s->total();
      fmt::print(" {:>14.3f} ({:>5.1f} %)", c.s->*m, t > 0.0 ? 100.0 * (c.s->*m) / t : 0.0);
    }
    fmt::print("\n");
  };
  row("integration", &StepProfile::integrate);
  row("neighbours", &StepProfile::neighbours);
  row("contacts", &StepProfile::contacts);
  row("force sums", &StepProfile::forces);
  row("breakage search", &StepProfile::breakage_search);
  row("splits", &StepProfile::splits);
  row("scene (sampling)", &StepProfile::scene);
  fmt::print("    {:<18}", "total");
  for (const Column& c : cols) fmt::print(" {:>14.3f}          ", c.s->total());
  fmt::print("\n    {:<18}", "ns/particle-step");
  for (const Column& c : cols)
    fmt::print(" {:>14.1f}          ",
               c.particle_steps > 0 ? 1e9 * c.s->total() / static_cast<double>(c.particle_steps) : 0.0);
  fmt::print("\n");
}

int cmd_shear(const ShearOptions& o) {
  const auto t0 = Clock::now();
  const std::string started = utc_timestamp();
  ShearCheckpoint from;
  CheckpointMeta from_meta;
  ShearRunParams p;
  if (!o.resume.empty()) {
    from = read_checkpoint(o.resume, &from_meta);
    p = o.file.empty() ? from.params : load_run_file(o.file, o.preset_name);
  } else {
    if (o.file.empty()) throw Error(ErrorCode::invalid_input, "rubble-sim shear needs RUN.toml (or --resume CK.h5)");
    p = load_run_file(o.file, o.preset_name);
  }
  apply_threads(p, o.threads);
  Packing k;
  if (!o.packing_file.empty() && o.resume.empty()) {
    k = read_packing(o.packing_file);
    k.params.engine.threads = p.packing.engine.threads;
  }
  require_range("--checkpoint-every", o.checkpoint_every, "s", 0.0, 1.0e9);
  const bool polyhedra = p.fidelity.mode == PolyhedronMode::name;
  if (polyhedra && !o.checkpoint.empty())
    throw Error(ErrorCode::invalid_input,
                "--checkpoint: fidelity.mode = 'polyhedron' runs have no checkpoints yet (prism mode only)",
                ErrorSubject{"--checkpoint", o.checkpoint, ""});
  std::unique_ptr<Checkpointer> keeper;
  if (!o.checkpoint.empty())
    keeper = std::make_unique<Checkpointer>(Checkpointer::Options{.path = o.checkpoint,
                                                                  .every_seconds = o.checkpoint_every,
                                                                  .stop = &g_interrupted,
                                                                  .prior_wall_time = from_meta.wall_time,
                                                                  .after_write = {},
                                                                  .on_error = [](const std::string& m) {
                                                                    fmt::print(stderr, "\nrubble-sim: warning: {}\n", m);
                                                                  }});
  ShearRunResult r;
  double per_metre = 0.0, shear_rate = 0.0;
  {
    ProgressBar bar(keeper == nullptr);
    ShearRunControl control;
    control.progress = std::ref(bar);
    if (keeper) {
      control.checkpoint_due = [&](std::uint64_t steps) { return keeper->due(steps); };
      control.checkpoint = [&](const ShearCheckpoint& ck) { keeper->write(ck); };
    }
    if (!o.resume.empty()) {
      r = resume_shear_test(from, p, control);
    } else {
      if (o.packing_file.empty()) k = make_packing(p.packing, std::ref(bar));
      if (polyhedra && p.packing.layers == 1) {
        // The study's box is pseudo-2D: its blocks span the box's thickness, a scene prism mode
        // represents exactly. Say so, with the cost measured on this packing; the choice stays.
        const ModeCost cost = measure_mode_cost(k, p);
        fmt::print(stderr,
                   "rubble-sim: note: fidelity.mode = 'polyhedron' in the pseudo-2D box (blocks {} m thick, the box's "
                   "thickness), which prism mode represents exactly; measured on this packing, polyhedron mode costs "
                   "{:.1f}x prism mode per particle-step ({:.0f} ns against {:.0f} ns). Running in polyhedron mode, as "
                   "asked.\n",
                   p.packing.block.thickness, cost.ratio(), cost.polyhedron_ns, cost.prism_ns);
      }
      r = run_shear_test(k, p, control);
    }
    per_metre = bar.shear_seconds_per_metre();
    shear_rate = bar.shear_particle_steps_per_second();
  }
  const double wall = seconds_since(t0);
  RunMeta meta;
  meta.parameters_json = to_canonical_json(p);
  meta.fidelity_json = to_canonical_json(p.fidelity);
  meta.host = host_name();
  meta.started = started;
  meta.wall_time = wall + from_meta.wall_time;
  // The packing's own steps count only when it was made here, in this wall time.
  const std::uint64_t packing_steps = o.packing_file.empty() && o.resume.empty() ? k.particle_steps : 0;
  const std::uint64_t resumed_particle_steps =
      o.resume.empty() ? 0 : static_cast<std::uint64_t>(from.state.ints("world.engine_counters").at(1));
  meta.particle_steps_per_second =
      static_cast<double>(r.summary.particle_steps - resumed_particle_steps + packing_steps) / std::max(wall, 1e-9);
  meta.threads = p.engine.threads;
  meta.resumed_steps = o.resume.empty() ? 0 : from.steps;
  meta.resumed_from = o.resume.empty() ? "" : from_meta.digest;
  write_run(o.out, r, meta);
  fmt::print("shear test: {} blocks ({}), L = {} m, P = {} Pa, c = {} Pa, seed {}\n", r.summary.initial_particles,
             p.packing.size_class, p.packing.box_length, p.confining_pressure, p.breakage.internal_cohesion,
             p.packing.seed);
  if (!o.resume.empty())
    fmt::print("  resumed              from {} at step {} ({}, t = {:.4f} s, δ = {:.4f} m)\n", o.resume, from.steps,
               from.phase, from.time, from.shear_displacement);
  else
    fmt::print("  packing porosity     {:.4f}{}\n", k.porosity,
               o.packing_file.empty() ? "" : " (from " + o.packing_file + ")");
  print_summary(r.summary, p.fidelity.preset, wall, meta.particle_steps_per_second);
  if (per_metre > 0.0)
    fmt::print("  shearing             {:.2f} s per cm of δ, {:.3g} particle-steps/s; δ_max = 0.4 m would take {}\n",
               per_metre * 0.01, shear_rate, format_duration(per_metre * 0.4));
  if (keeper)
    fmt::print("  checkpoints          {} written to {} ({:.3f} s writing){}\n", keeper->written(), o.checkpoint,
               keeper->write_seconds(),
               keeper->failed() > 0 ? fmt::format(", {} could not be written", keeper->failed()) : "");
  fmt::print("  written              {}\n", o.out);
  if (o.profile) print_profile(r.profile);
  // Breakage the time step held back (fidelity.fragment_time_step = "refuse" only): a fragment
  // is then made only when its own critical step is at least Δt / time_step_safety.
  const BreakageCounters& b = r.summary.breakage;
  if (b.refused_time_step > 0)
    fmt::print(stderr,
               "rubble-sim: warning: {} failing planes were refused because a fragment's critical step would be "
               "below fidelity.time_step / {} = {:.3g} s ({} splits made, {} particles left whole); "
               "fidelity.fragment_time_step = \"mass_scaling\" or \"adaptive\" admits them\n",
               b.refused_time_step, p.engine.time_step_safety, r.summary.time_step / p.engine.time_step_safety,
               b.splits, b.refused_failures);
  return 0;
}

int cmd_summary(const std::string& file, bool json) {
  const StoredRunSummary st = read_run_summary(file);
  const ShearRunSummary& s = st.summary;
  if (json) {
    nlohmann::json j;
    j["file"] = file;
    j["preset"] = st.preset;
    j["engine_version"] = st.engine_version;
    j["git_revision"] = st.git_revision;
    j["wall_time"] = st.wall_time;
    j["particle_steps_per_second"] = st.particle_steps_per_second;
    j["samples"] = st.samples;
    j["snapshots"] = st.snapshots;
    j["window"] = s.window.window;
    j["sample_count"] = s.window.sample_count;
    j["mean_shear_force"] = s.window.mean_shear_force;
    j["max_shear_force"] = s.window.max_shear_force;
    j["mean_shear_resistance"] = s.window.mean_shear_resistance;
    j["max_shear_strength"] = s.window.max_shear_strength;
    j["breakage_events"] = s.breakage_events;
    j["breakage_events_before_shearing"] = s.breakage_events_before_shearing;
    j["breakage_events_during_shearing"] = s.breakage_events_during_shearing;
    j["fragment_time_step"] = s.fragment_time_step;
    j["fragment_added_mass"] = s.breakage.added_mass;
    j["mass_scaled_fragments"] = s.breakage.mass_scaled_fragments;
    j["time_step_reductions"] = s.breakage.time_step_reductions;
    j["smallest_time_step"] = s.breakage.smallest_time_step;
    j["breakage_refused_failures"] = s.breakage.refused_failures;
    j["breakage_refused_time_step"] = s.breakage.refused_time_step;
    j["release_time"] = s.release_time;
    j["shear_start_time"] = s.shear_start_time;
    j["initial_particles"] = s.initial_particles;
    j["final_particles"] = s.final_particles;
    j["porosity"] = s.porosity;
    j["lid_height_consolidated"] = s.lid_height_consolidated;
    j["porosity_consolidated"] = s.porosity_consolidated;
    j["dilation"] = s.dilation;
    j["time_step"] = s.time_step;
    j["critical_time_step"] = s.critical_time_step;
    j["consolidation_time"] = s.consolidation_time;
    j["steps"] = s.steps;
    j["particle_steps"] = s.particle_steps;
    j["parameters"] = nlohmann::json::parse(st.parameters_json);
    fmt::print("{}\n", j.dump(2));
    return 0;
  }
  fmt::print("run file {} (rubble {}, {})\n", file, st.engine_version, st.git_revision);
  fmt::print("  samples              {}, snapshots {}\n", st.samples, st.snapshots);
  print_summary(s, st.preset, st.wall_time, st.particle_steps_per_second);
  return 0;
}

int cmd_presets() {
  for (const std::string& name : preset_names()) {
    const Fidelity f = preset(name);
    fmt::print("{:<8} dt {:.2e} s{}  rate {} m/s  check every {} steps  mesh w*{}  sample {} m  δ_max {} m  "
               "small fragments: {}\n",
               name, f.time_step, f.time_step_fraction > 0 ? fmt::format(" (fraction {})", f.time_step_fraction) : "",
               f.shear_rate, f.breakage_check_interval, f.mesh_spacing, f.sample_interval, f.max_shear_displacement,
               f.fragment_time_step);
  }
  return 0;
}

int run_settle(int blocks, const std::string& size, std::uint64_t seed, int threads, double sim_time,
               double length) {
  BlockSpec block;
  if (size == "large") {
    block.width = 0.060;
    block.height = 0.040;
  } else if (size != "small") {
    throw Error(ErrorCode::invalid_input, fmt::format("size = '{}' is not one of: small, large", size));
  }
  require_range("blocks", blocks, "blocks", 1, 100000);
  require_range("time", sim_time, "s", 1e-4, 100.0);
  require_range("length", length, "m", 0.1, 100.0);

  EngineParams params;
  params.threads = threads;
  PrismWorld world(params);
  const double height = 2.0 * length;
  add_open_box(world, length, height);
  Rng rng(seed);
  const int placed = place_random_blocks(world, rng, blocks, block, 0.0, length, 0.0, height);
  if (placed < blocks) {
    throw Error(ErrorCode::invalid_input,
                fmt::format("only {} of {} blocks fit without overlap in a {} m x {} m box", placed, blocks,
                            length, height));
  }
  const double weight = world.total_mass() * 9.81;
  const auto steps = static_cast<std::uint64_t>(sim_time / params.time_step + 0.5);
  const auto t0 = Clock::now();
  const bool tty = isatty(STDERR_FILENO) != 0;
  const std::uint64_t report = std::max<std::uint64_t>(1, steps / 50);
  for (std::uint64_t s = 0; s < steps; s += report) {
    world.run(std::min(report, steps - s));
    if (g_interrupted.load()) throw Error(ErrorCode::cancelled, "interrupted");
    if (tty) {
      std::fprintf(stderr, "\r  t = %.3f / %.3f s   KE = %.3e J   ", world.time(), sim_time,
                   world.kinetic_energy());
    }
  }
  if (tty) std::fprintf(stderr, "\n");
  const double wall = seconds_since(t0);
  const auto& floor = world.boundary(0);
  double top = 0.0;
  for (const auto& s : world.world_shapes()) top = std::max(top, bounding_box(s).hi.y());
  fmt::print("rubble {} ({}) — settling bed\n", rubble::engine_version(), rubble::git_revision());
  fmt::print("  blocks               {} ({} x {} x {} mm), seed {}\n", placed, block.width * 1e3,
             block.height * 1e3, block.thickness * 1e3, seed);
  fmt::print("  box length           {} m\n", length);
  fmt::print("  simulated time       {:.3f} s in {} steps of {:.1e} s (critical {:.3e} s)\n", world.time(),
             world.step_count(), params.time_step, world.critical_time_step());
  fmt::print("  kinetic energy       {:.4e} J\n", world.kinetic_energy());
  fmt::print("  bed height           {:.4f} m\n", top);
  fmt::print("  floor force / weight {:.4f}  (floor {:.3f} N, weight {:.3f} N)\n",
             -floor.contact_force.y() / weight, -floor.contact_force.y(), weight);
  fmt::print("  active contacts      {}\n", world.active_contacts());
  fmt::print("  largest overlap      {:.3e} m\n", world.max_overlap_depth());
  fmt::print("  wall time            {:.2f} s, {:.0f} particle-steps/s on {} thread(s)\n", wall,
             static_cast<double>(world.counters().particle_steps) / wall, threads);
  return 0;
}

}  // namespace

// rubble-sim calibrate: this machine's rates for the cost model, measured on the study's box
// (L = 0.6 m, P = 5.75 kPa, paper preset, one thread) for each class: block size x breakage
// (c = 250 kPa and c = infinity), from a packing of seed 1 and a shear segment of δ = 0 .. SEGMENT.
int cmd_calibrate(const std::string& out_arg, double segment) {
  require_range("--segment", segment, "m", 0.002, 0.4);
  const std::string out = out_arg.empty() ? default_calibration_path() : out_arg;
  CostCalibration cal = builtin_calibration();  // keeps the polyhedron factor (stop 23's benchmark)
  cal.classes.clear();
  cal.host = host_name();
  cal.created = utc_timestamp();
  cal.engine_version = engine_version();
  const auto t_all = Clock::now();
  for (const char* size : {"small", "large"}) {
    ShearRunParams p = parse_run_toml(fmt::format("[particles]\nsize = \"{}\"\n[packing]\nseed = 1\n[fidelity]\n"
                                                  "preset = \"paper\"\nmax_shear_displacement = {}\n"
                                                  "[analysis]\nwindow = {}\n",
                                                  size, segment, segment),
                                      "calibration");
    p.engine.threads = 1;
    p.packing.engine.threads = 1;
    fmt::print(stderr, "calibrate: packing {} blocks (L = {} m, seed 1) ...\n", size, p.packing.box_length);
    const auto t0 = Clock::now();
    const Packing k = make_packing(p.packing);
    const double pack_s = seconds_since(t0);
    const double n0 = static_cast<double>(k.particles.size());
    const double v_block = p.packing.block.width * p.packing.block.height * p.packing.block.thickness;
    const double box = p.packing.box_length * p.packing.box_height * p.packing.box_thickness();
    for (const bool breaking : {true, false}) {
      ShearRunParams q = p;
      q.breakage.internal_cohesion = breaking ? kCalibrationCohesion : std::numeric_limits<double>::infinity();
      fmt::print(stderr, "calibrate: {} blocks, c = {}: shearing to {} m ...\n", size,
                 breaking ? fmt::format("{:g} kPa", kCalibrationCohesion / 1e3) : std::string("inf"),
                 segment);
      const ShearRunResult r = run_shear_test(k, q, ShearRunControl{});
      const RunProfile& prof = r.profile;
      CostRates rates;
      rates.porosity = 1.0 - n0 * v_block / box;  // so that the model gives this packing's count at this L
      const double n_start =
          static_cast<double>(r.summary.initial_particles + r.summary.breakage_events_before_shearing);
      // Growth is physics, not the machine's: it comes from complete runs (the built-in file);
      // a short segment sees the breakage of its first centimetres only (large blocks, seed 1:
      // none in 2 cm, 94 events in 0.4 m). The segment's own count is printed for comparison.
      const double segment_growth =
          breaking ? std::max(0.0, static_cast<double>(r.summary.final_particles) - n_start) / (n_start * segment) : 0.0;
      const std::string key = std::string(size) + (breaking ? "/breaking" : "/intact");
      const CostCalibration builtin = builtin_calibration();
      rates.growth_per_metre = builtin.classes.count(key) ? builtin.classes.at(key).growth_per_metre : segment_growth;
      if (builtin.classes.count(key)) {
        rates.factor_at_3m = builtin.classes.at(key).factor_at_3m;
        rates.by_cohesion = builtin.classes.at(key).by_cohesion;  // ratios to this c: kept
      }
      rates.before_shearing_time = r.summary.shear_start_time;
      rates.ns_before_shearing =
          1e9 * prof.before_shearing.total() / static_cast<double>(std::max<std::uint64_t>(1, prof.particle_steps_before_shearing));
      rates.ns_shearing =
          1e9 * prof.shearing.total() / static_cast<double>(std::max<std::uint64_t>(1, prof.particle_steps_shearing));
      rates.packing_steps = static_cast<double>(k.particle_steps) / static_cast<double>(std::max<std::uint64_t>(1, k.blocks_placed));
      rates.ns_packing = 1e9 * pack_s / static_cast<double>(std::max<std::uint64_t>(1, k.particle_steps));
      fmt::print(stderr,
                 "calibrate: {:<15} {:.0f} blocks, {:.1f} ns per particle-step before shearing, {:.1f} while shearing, "
                 "{:.3g} fragments per block per m of δ (complete runs; this segment: {:.3g})\n",
                 key, n0, rates.ns_before_shearing, rates.ns_shearing, rates.growth_per_metre, segment_growth);
      cal.classes[key] = rates;
    }
  }
  write_calibration(out, cal);
  fmt::print("calibration written to {} ({:.0f} s)\n", out, seconds_since(t_all));
  return 0;
}

int main(int argc, char** argv) {
  CLI::App app{"rubble-sim: run one DEM scene locally (see README.md and docs/parameters.md)"};
  app.require_subcommand(1);

  std::string file, out, packing_file, preset_name;
  int threads = 0;
  bool json = false;
  CLI::App* pack = app.add_subcommand("pack", "make the packing a run file describes and save it (HDF5)");
  pack->add_option("RUN.toml", file, "run parameter file")->required();
  pack->add_option("-o,--output", out, "packing file to write (.h5)")->required();
  pack->add_option("--threads", threads, "threads of one step (results do not depend on it)");

  ShearOptions so;
  CLI::App* shear = app.add_subcommand("shear", "run one direct shear test and save it (HDF5, XDMF)");
  shear->add_option("RUN.toml", so.file, "run parameter file (optional with --resume)");
  shear->add_option("-o,--output", so.out, "run file to write (.h5)")->required();
  auto* packing_option = shear->add_option("--packing", so.packing_file, "start from this saved packing instead of making one");
  shear->add_option("--preset", so.preset_name, "fidelity preset, replacing the file's [fidelity] table");
  shear->add_option("--threads", so.threads, "threads of one step (results do not depend on it)");
  shear->add_option("--checkpoint", so.checkpoint, "save the run's state to this file (HDF5) as it runs and on SIGINT/SIGTERM");
  shear->add_option("--checkpoint-every", so.checkpoint_every, "wall time between checkpoints, s (0: only on a signal)")
      ->capture_default_str();
  shear->add_option("--resume", so.resume, "continue the run of this checkpoint")->excludes(packing_option);
  shear->add_flag("--profile", so.profile,
                  "print where the wall time went, per phase and part of the step (docs/performance.md)");

  CLI::App* summary = app.add_subcommand("summary", "print the summary of a run file");
  summary->add_option("RUN.h5", file, "run file")->required();
  summary->add_flag("--json", json, "print JSON");

  CLI::App* presets = app.add_subcommand("presets", "list the fidelity presets");

  std::string calibration_out;
  double segment = 0.02;
  CLI::App* calibrate = app.add_subcommand(
      "calibrate", "measure this machine's rates for the cost estimate (rubble submit --dry-run --estimate)");
  calibrate->add_option("-o,--output", calibration_out,
                        "calibration file to write (default: cost-calibration.json beside this executable)");
  calibrate->add_option("--segment", segment, "δ sheared per class, m")->capture_default_str();

  int blocks = 60;
  std::string size = "small";
  std::uint64_t seed = 1;
  int settle_threads = 1;
  double sim_time = 0.5;
  double length = 0.3;
  CLI::App* settle = app.add_subcommand("settle", "drop a bed of blocks into a box and let it settle");
  settle->add_option("--blocks", blocks, "number of blocks")->capture_default_str();
  settle->add_option("--size", size, "block size class: small (30x20 mm) or large (60x40 mm)")->capture_default_str();
  settle->add_option("--seed", seed, "random seed of the placement")->capture_default_str();
  settle->add_option("--threads", settle_threads, "threads of one step")->capture_default_str();
  settle->add_option("--time", sim_time, "simulated time, s")->capture_default_str();
  settle->add_option("--length", length, "box length, m")->capture_default_str();
  CLI11_PARSE(app, argc, argv);

  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  try {
    if (*pack) return cmd_pack(file, out, threads);
    if (*shear) return cmd_shear(so);
    if (*summary) return cmd_summary(file, json);
    if (*presets) return cmd_presets();
    if (*calibrate) return cmd_calibrate(calibration_out, segment);
    if (*settle) return run_settle(blocks, size, seed, settle_threads, sim_time, length);
  } catch (const rubble::Error& e) {
    fmt::print(stderr, "rubble-sim: {}: {}\n", rubble::to_string(e.code()), e.what());
    return exit_status_of(e.code());
  } catch (const std::exception& e) {
    fmt::print(stderr, "rubble-sim: error: {}\n", e.what());
    return 1;
  }
  return 0;
}
