// rubble-sim: the local runner (one scene on this machine, no server).
//
//   rubble-sim settle [--blocks N] [--size small|large] [--seed S] [--threads T] [--time SECONDS]
//       A bed of blocks dropped into a box settles under gravity; prints a summary.
//
// Shear-box subcommands (packing, shear runs from TOML, summaries) arrive with the shear-box
// issue; see README.md.
#include <chrono>
#include <cstdio>
#include <string>

#include <unistd.h>

#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include "rubble/bed.hpp"
#include "rubble/error.hpp"
#include "rubble/version.hpp"

namespace {

int run_settle(int blocks, const std::string& size, std::uint64_t seed, int threads, double sim_time,
               double length) {
  using namespace rubble;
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
  const auto t0 = std::chrono::steady_clock::now();
  // Progress on a terminal only; quiet when piped or in CI.
  const bool tty = isatty(STDERR_FILENO) != 0;
  const std::uint64_t report = std::max<std::uint64_t>(1, steps / 50);
  for (std::uint64_t s = 0; s < steps; s += report) {
    world.run(std::min(report, steps - s));
    if (tty) {
      std::fprintf(stderr, "\r  t = %.3f / %.3f s   KE = %.3e J   ", world.time(), sim_time,
                   world.kinetic_energy());
    }
  }
  if (tty) std::fprintf(stderr, "\n");
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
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

int main(int argc, char** argv) {
  CLI::App app{"rubble-sim: run one DEM scene locally"};
  app.require_subcommand(1);
  int blocks = 60;
  std::string size = "small";
  std::uint64_t seed = 1;
  int threads = 1;
  double sim_time = 0.5;
  double length = 0.3;
  CLI::App* settle = app.add_subcommand("settle", "drop a bed of blocks into a box and let it settle");
  settle->add_option("--blocks", blocks, "number of blocks")->capture_default_str();
  settle->add_option("--size", size, "block size class: small (30x20 mm) or large (60x40 mm)")->capture_default_str();
  settle->add_option("--seed", seed, "random seed of the placement")->capture_default_str();
  settle->add_option("--threads", threads, "threads of one step")->capture_default_str();
  settle->add_option("--time", sim_time, "simulated time, s")->capture_default_str();
  settle->add_option("--length", length, "box length, m")->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  try {
    if (*settle) return run_settle(blocks, size, seed, threads, sim_time, length);
  } catch (const rubble::Error& e) {
    fmt::print(stderr, "rubble-sim: {}: {}\n", rubble::to_string(e.code()), e.what());
    return 2;
  }
  return 0;
}
