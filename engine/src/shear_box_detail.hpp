#pragma once
// What the packing (shear_box.cpp) and the shear test (shear_test.cpp) share: internal to
// rubble_scene.
#include <cstdint>
#include <vector>

#include "rubble/scene_data.hpp"
#include "rubble/polyhedron_mode.hpp"
#include "rubble/world.hpp"

namespace rubble::detail {

// Lids and end walls are separated by this clearance at each end, m: the lid follows the upper
// half exactly in x, and a lid as long as the box would touch both end walls.
inline constexpr double kLidClearance = 1.0e-3;

// Error(cancelled) when the progress callback asks to stop.
void require_continue(const ProgressCallback& progress, const Progress& p);
// The particles of a packing into a world, each `thickness` thick.
void add_particles(PrismWorld& world, const std::vector<PackedParticle>& particles, double thickness);
// Polyhedron mode: each particle extruded over [0, thickness], base plane the box plane.
void add_particles(World<PolyhedronMode>& world, const std::vector<PackedParticle>& particles, double thickness);

// Height of the walls of the packing box, m: the random placement region (at a quarter solid
// fraction, loose enough for rejection sampling to succeed quickly) plus a margin.
struct PackingRegion {
  double fill_height = 0.0;
  double wall_top = 0.0;
};
PackingRegion packing_region(const PackingParams& p);

// Steps of `dt` in `seconds` (rounded up).
std::uint64_t steps_for(double seconds, double dt);
// The largest speed of any particle point, |v| + |ω| r (r the farthest vertex from the
// centroid), m/s.
double largest_point_speed(const PrismWorld& world);
double largest_point_speed(const World<PolyhedronMode>& world);

}  // namespace rubble::detail
