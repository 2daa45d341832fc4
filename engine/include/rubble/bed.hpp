#pragma once
// Scene builders shared by the local runner, the tests and the benchmarks: an open box of
// fixed walls, and beds of rectangular blocks (random placement without overlap, or a jittered
// brick lattice that settles in a few thousand steps).
#include <algorithm>
#include <cstdint>
#include <functional>

#include "rubble/rng.hpp"
#include "rubble/world.hpp"

namespace rubble {

struct BoxWalls {
  std::uint32_t floor = 0;
  std::uint32_t left = 0;
  std::uint32_t right = 0;
};

// Floor (top face at y = 0) and two end walls (inner faces at x = 0 and x = length), each a
// slab of `wall_thickness`, walls rising to `height`. Metres.
BoxWalls add_open_box(PrismWorld& world, double length, double height, double wall_thickness = 0.05);

// Places up to `count` blocks at uniformly random positions and orientations inside
// [x0, x1] x [y0, y1] without overlapping each other (rejection sampling, bounded attempts).
// Returns the number placed.
int place_random_blocks(PrismWorld& world, Rng& rng, int count, const BlockSpec& block, double x0,
                        double x1, double y0, double y1, int max_attempts_per_block = 2000);

// A brick lattice of `columns` x `rows` blocks lying flat, rows offset by half a block, with
// horizontal gaps `gap` (m), starting at height y0, small random rotations up to `jitter` rad.
// Returns the number placed.
int place_brick_bed(PrismWorld& world, Rng& rng, int columns, int rows, const BlockSpec& block,
                    double x0, double y0, double gap, double jitter);

struct SettleResult {
  std::uint64_t steps = 0;
  double kinetic_energy = 0.0;  // J, at the end
  bool settled = false;         // kinetic energy per particle fell below the threshold
};

// The one "step until at rest" loop of the engine (benchmarks, tests and the shear box's
// settling phases): steps in chunks of `check_every` until the kinetic energy per particle is
// below `ke_per_particle` (J) after at least `min_steps` (measured only from then on: the
// result's kinetic_energy is 0 when the loop ends earlier), for at most `max_steps`; calls
// `after_chunk` (when set) after each chunk, before the check (progress, cancellation).
struct SettleOptions {
  std::uint64_t max_steps = 0;
  double ke_per_particle = 0.0;  // J
  std::uint64_t check_every = 500;
  std::uint64_t min_steps = 0;
  std::function<void()> after_chunk;
};
// For a world of either mode.
template <class W>
SettleResult settle(W& world, const SettleOptions& o) {
  SettleResult r;
  const double n = std::max<double>(1.0, static_cast<double>(world.particle_count()));
  while (r.steps < o.max_steps) {
    const std::uint64_t chunk = std::min(o.check_every, o.max_steps - r.steps);
    world.run(chunk);
    r.steps += chunk;
    if (o.after_chunk) o.after_chunk();
    if (r.steps < o.min_steps) continue;  // no energy to measure before the phase may end
    r.kinetic_energy = world.kinetic_energy();
    if (r.kinetic_energy / n < o.ke_per_particle) {
      r.settled = true;
      break;
    }
  }
  return r;
}
inline SettleResult settle(PrismWorld& world, std::uint64_t max_steps, double ke_per_particle,
                           std::uint64_t check_every = 500) {
  return settle(world, SettleOptions{.max_steps = max_steps, .ke_per_particle = ke_per_particle,
                                     .check_every = check_every, .min_steps = 0, .after_chunk = {}});
}

}  // namespace rubble
