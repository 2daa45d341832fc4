#include "engine_job.hpp"

#include <algorithm>
#include <chrono>
#include <ctime>

#include <unistd.h>

#include "rubble/config.hpp"
#include "rubble/h5io.hpp"
#include "rubble/version.hpp"

namespace rubble::worker {
namespace {

using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

double rate(std::uint64_t particle_steps, double wall) {
  return static_cast<double>(particle_steps) / std::max(wall, 1e-9);
}

// What every result says about the code that produced it and the work it took.
void fill_provenance(v1::RunResult& r, std::uint64_t steps, std::uint64_t particle_steps, double wall) {
  r.set_steps(steps);
  r.set_particle_steps(particle_steps);
  r.set_wall_time(wall);
  r.set_particle_steps_per_second(rate(particle_steps, wall));
  r.set_engine_version(engine_version());
  r.set_git_revision(git_revision());
}

void fill_window(v1::WindowStatistics& w, const WindowStats& s) {
  w.set_window(s.window);
  w.set_sample_count(s.sample_count);
  w.set_mean_shear_force(s.mean_shear_force);
  w.set_max_shear_force(s.max_shear_force);
  w.set_mean_shear_resistance(s.mean_shear_resistance);
  w.set_max_shear_strength(s.max_shear_strength);
}

}  // namespace

JobOutput run_packing_job(const std::string& parameters_json, int threads, const std::string& output_path,
                          const ProgressCallback& progress) {
  PackingParams params = packing_params_from_json(parameters_json);
  params.engine.threads = threads;
  const auto t0 = Clock::now();
  const Packing k = make_packing(params, progress);
  const double wall = seconds_since(t0);
  write_packing(output_path, k, to_canonical_json(k.params));

  JobOutput out;
  out.artifact_path = output_path;
  v1::RunResult& r = out.result;
  r.set_initial_particles(k.particles.size());
  r.set_final_particles(k.particles.size());
  r.set_porosity(k.porosity);
  r.set_reached_target_porosity(k.reached_target);
  r.set_time_step(k.params.engine.time_step);
  fill_provenance(r, k.steps, k.particle_steps, wall);
  return out;
}

JobOutput run_shear_job(const ShearJob& job) {
  ShearRunParams params = shear_run_params_from_json(job.parameters_json);
  params.engine.threads = job.threads;
  params.packing.engine.threads = job.threads;

  const std::string started = utc_timestamp();
  const auto t0 = Clock::now();
  ShearRunResult run;
  std::uint64_t resumed_particle_steps = 0;
  if (job.resume != nullptr) {
    run = resume_shear_test(*job.resume, params, job.control);
    resumed_particle_steps = static_cast<std::uint64_t>(job.resume->state.ints("world.engine_counters").at(1));
  } else {
    Packing packing = read_packing(job.packing_path);
    // Thread counts are not part of a packing's identity; match them so that the engine's check
    // (the packing was made with the run's packing parameters) compares what matters.
    packing.params.engine.threads = job.threads;
    run = run_shear_test(packing, params, job.control);
  }
  const double wall = seconds_since(t0);
  const ShearRunSummary& s = run.summary;

  RunMeta meta;
  meta.parameters_json = to_canonical_json(params);
  meta.fidelity_json = to_canonical_json(params.fidelity);
  meta.host = rubble::host_name();
  meta.started = started;
  // Every attempt's wall time; the speed is this attempt's.
  meta.wall_time = wall + (job.resume != nullptr ? job.resume_meta.wall_time : 0.0);
  meta.particle_steps_per_second = rate(s.particle_steps - resumed_particle_steps, wall);
  meta.threads = job.threads;
  meta.resumed_steps = job.resume != nullptr ? job.resume->steps : 0;
  meta.resumed_from = job.resume != nullptr ? job.resume_meta.digest : "";
  write_run(job.output_path, run, meta);

  JobOutput out;
  out.artifact_path = job.output_path;
  v1::RunResult& r = out.result;
  fill_window(*r.mutable_window(), s.window);
  r.set_breakage_events(s.breakage_events);
  r.set_breakage_events_before_shearing(s.breakage_events_before_shearing);
  r.set_breakage_events_during_shearing(s.breakage_events_during_shearing);
  r.set_initial_particles(s.initial_particles);
  r.set_final_particles(s.final_particles);
  r.set_porosity(s.porosity);
  r.set_porosity_consolidated(s.porosity_consolidated);
  r.set_dilation(s.dilation);
  r.set_time_step(s.time_step);
  r.set_preset(params.fidelity.preset);
  fill_provenance(r, s.steps, s.particle_steps, meta.wall_time);
  r.set_particle_steps_per_second(meta.particle_steps_per_second);
  return out;
}

}  // namespace rubble::worker
