#include "rubble/shear_box.hpp"

#include "shear_box_detail.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <type_traits>

#include <fmt/format.h>

#include "rubble/error.hpp"
#include "rubble/spatial_order.hpp"

namespace rubble {

namespace {
// A stored packing is released again until a release moves no block more than this fraction of
// a block height (a quarter of the 1 % that the tests allow a released packing over 0.2 s), or
// than kReleaseDriftFloor: the elastic rebalancing of the overlaps when the friction springs
// restart moves blocks by micrometres whatever their size.
constexpr double kReleaseDrift = 0.0025;
constexpr double kReleaseDriftFloor = 2.5e-5;  // m
}  // namespace

// ---- the box ---------------------------------------------------------------------------------

namespace {

constexpr double kWallThickness = 0.05;  // m; thicker than any block, so nothing tunnels through

}  // namespace

// ---- shared with the shear test (shear_box_detail.hpp) -------------------------------------

namespace detail {

void require_continue(const ProgressCallback& progress, const Progress& p) {
  if (progress && !progress(p))
    throw Error(ErrorCode::cancelled, fmt::format("cancelled during {} at t = {:.4f} s", p.phase, p.time));
}

void add_particles(PrismWorld& world, const std::vector<PackedParticle>& particles, double thickness) {
  for (const PackedParticle& p : particles)
    world.add_particle(ConvexPolygon(p.vertices.begin(), p.vertices.end()), thickness, p.velocity,
                       p.angular_velocity);
}

void add_particles(World<PolyhedronMode>& world, const std::vector<PackedParticle>& particles, double thickness) {
  for (const PackedParticle& p : particles) {
    if (p.in_3d()) {
      world.add_particle(to_polytope(ConvexPolyhedron::convex_hull(p.solid.corners), p.solid.base), thickness,
                         p.solid.velocity, p.solid.angular_velocity);
    } else {
      world.add_particle(extruded_polytope(ConvexPolygon(p.vertices.begin(), p.vertices.end()), 0.0, thickness),
                         thickness, PolyhedronMode::lift(p.velocity), Vec3(0.0, 0.0, p.angular_velocity));
    }
  }
}

PackingRegion packing_region(const PackingParams& p) {
  PackingRegion r;
  if (p.layers == 1) {
    const double diag = std::hypot(p.block.width, p.block.height);
    const double solid_area = p.block_count() * p.block.width * p.block.height;
    r.fill_height = std::max(p.box_height, solid_area / (0.25 * p.box_length)) + diag;
    r.wall_top = r.fill_height + 2.0 * diag;
  } else {
    // In 3D at 15 % solid fraction: randomly turned blocks jam sooner than flat ones
    // (at a fifth solid fraction, 39 of 42 large blocks found a place in a 0.24 m box two blocks thick).
    const double diag = std::hypot(p.block.width, p.block.height, p.block.thickness);
    const double solid = p.layers * p.block_count() * p.block.width * p.block.height * p.block.thickness;
    r.fill_height = std::max(p.box_height, solid / (0.15 * p.box_length * p.box_thickness())) + diag;
    r.wall_top = r.fill_height + 2.0 * diag;
  }
  return r;
}

std::uint64_t steps_for(double seconds, double dt) {
  return static_cast<std::uint64_t>(std::ceil(seconds / dt - 1e-9));
}

double largest_point_speed(const PrismWorld& world) {
  double top = 0.0;
  for (std::size_t i = 0; i < world.particle_count(); ++i) {
    double r2 = 0.0;
    for (const Vec2& v : world.body_shapes()[i]) r2 = std::max(r2, v.squaredNorm());
    top = std::max(top, world.velocities()[i].norm() + std::abs(world.angular_velocities()[i]) * std::sqrt(r2));
  }
  return top;
}

double largest_point_speed(const World<PolyhedronMode>& world) {
  double top = 0.0;
  for (std::size_t i = 0; i < world.particle_count(); ++i)
    top = std::max(top, world.velocities()[i].norm() +
                            world.angular_velocities()[i].norm() * PolyhedronMode::radius(world.body_shapes()[i]));
  return top;
}

}  // namespace detail

using namespace detail;

namespace {
// The seven walls of the box, from their rectangles in the box plane (`slab` makes a mode's wall
// of one): the same layout in both modes. No point of the box plane lies inside two of them
// (polyhedron mode's front and back walls meet them beyond the specimen's faces): each flange starts
// where its end wall ends (x = L + w, x = −w), so a block pressed on an end wall near the shear
// plane, or lying on the shear plane over an end wall's top, meets one wall, not two (flanges
// that overlapped the end walls pushed with twice the wall's stiffness in those 5 cm). The
// flanges are as long as the box, whatever δ_max (δ_max < L): the run to 2 cm and the run to
// 0.4 m have the same walls, so the same preparation bit for bit.
template <class W, class Slab>
ShearBoxWalls add_box_walls(W& world, double length, double height, double top, Slab slab) {
  const double w = kWallThickness;
  const double half = 0.5 * height;
  const double flange = length;
  const auto rest = W::Vec::Zero().eval();
  ShearBoxWalls b;
  b.top = top;
  // Lower half: floor and end walls up to the shear plane, and the flange beyond the right end
  // wall that carries the upper half's overhang (its top face in the shear plane).
  b.floor = world.add_driven_wall("floor", slab(-w, -w, length + w, 0.0), rest);
  b.lower_left = world.add_driven_wall("lower left wall", slab(-w, 0.0, 0.0, half), rest);
  b.lower_right = world.add_driven_wall("lower right wall", slab(length, 0.0, length + w, half), rest);
  b.lower_flange = world.add_driven_wall("lower flange", slab(length + w, half - w, length + w + flange, half), rest);
  // Upper half: end walls from the shear plane up, and the flange left of the left end wall that
  // slides over the lower half's exposed top (its bottom face in the shear plane).
  b.upper_left = world.add_driven_wall("upper left wall", slab(-w, half, 0.0, top), rest);
  b.upper_right = world.add_driven_wall("upper right wall", slab(length, half, length + w, top), rest);
  b.upper_flange = world.add_driven_wall("upper flange", slab(-w - flange, half, -w, half + w), rest);
  return b;
}
}  // namespace

ShearBoxWalls add_shear_box(World<PolyhedronMode>& world, double length, double height, double top,
                            double thickness) {
  const double w = kWallThickness;
  // The walls of prism mode, deeper than the specimen on both sides.
  ShearBoxWalls b = add_box_walls(world, length, height, top, [&](double x0, double y0, double x1, double y1) {
    return extruded_polytope(ConvexPolygon::box(x0, y0, x1, y1), -w, thickness + w);
  });
  // Front and back: fixed, spanning both halves and their travel (they carry no shear force of
  // the box: the shear force is the x force on the upper half's walls and the lid).
  const double x0 = -length - 2.0 * w, x1 = 2.0 * length + 2.0 * w;
  // Frictionless: they stand for the box plane of prism mode, which holds the blocks in it and
  // takes no tangential force. With the material's wall friction (0.3) on them, the pseudo-2D
  // specimen was 12-33 % stronger than in prism mode (docs/performance.md, "Polyhedron against
  // prism mode"): the blocks' out-of-plane tilt presses them onto these walls.
  const std::uint32_t front =
      world.add_fixed_wall("front wall", extruded_polytope(ConvexPolygon::box(x0, -w, x1, top), -w, 0.0));
  const std::uint32_t back = world.add_fixed_wall(
      "back wall", extruded_polytope(ConvexPolygon::box(x0, -w, x1, top), thickness, thickness + w));
  world.set_boundary_friction(front, 0.0);
  world.set_boundary_friction(back, 0.0);
  return b;
}

ShearBoxWalls add_shear_box(PrismWorld& world, double length, double height, double top) {
  return add_box_walls(world, length, height, top, &ConvexPolygon::box);
}

// ---- porosity --------------------------------------------------------------------------------

namespace {
// φ of the shapes for which `counts(i)` holds; every prism `thickness(i)` thick.
template <class Shapes, class Thickness, class Counts>
PorosityMeasurement porosity_of(const Shapes& shapes, Thickness thickness, Counts counts, double box_length,
                                double bin_width) {
  require_positive("porosity bin width", bin_width, "m");
  const int bins = std::max(1, static_cast<int>(std::lround(box_length / bin_width)));
  const double dx = box_length / bins;
  std::vector<double> highest(static_cast<std::size_t>(bins), 0.0);
  PorosityMeasurement m;
  for (std::size_t i = 0; i < shapes.size(); ++i) {
    if (!counts(i)) continue;
    const ConvexPolygon& s = shapes[i];
    m.solid_volume += area(s) * thickness(i);
    const Aabb2 bb = bounding_box(s);
    const int b0 = std::clamp(static_cast<int>(std::floor(bb.lo.x() / dx)), 0, bins - 1);
    const int b1 = std::clamp(static_cast<int>(std::floor(bb.hi.x() / dx)), 0, bins - 1);
    for (int b = b0; b <= b1; ++b) {
      if (bb.hi.y() <= highest[static_cast<std::size_t>(b)]) continue;
      // The particle's highest point inside the strip [b dx, (b + 1) dx].
      const ConvexPolygon strip = clip_by_halfplane(
          clip_by_halfplane(s, Vec2(b * dx, 0.0), Vec2(-1.0, 0.0)), Vec2((b + 1) * dx, 0.0), Vec2(1.0, 0.0));
      for (const Vec2& v : strip) highest[static_cast<std::size_t>(b)] = std::max(highest[static_cast<std::size_t>(b)], v.y());
    }
  }
  double sum = 0.0;
  for (double h : highest) sum += h;
  m.surface_height = sum / bins;
  return m;
}
double porosity_value(const PorosityMeasurement& m, double box_length, double thickness) {
  return m.surface_height > 0.0 ? 1.0 - m.solid_volume / (box_length * m.surface_height * thickness) : 1.0;
}
}  // namespace

PorosityMeasurement measure_porosity(const PrismWorld& world, double box_length, double thickness,
                                     double bin_width) {
  PorosityMeasurement m = porosity_of(
      world.world_shapes(), [&](std::size_t i) { return world.thicknesses()[i]; }, [](std::size_t) { return true; },
      box_length, bin_width);
  m.porosity = porosity_value(m, box_length, thickness);
  return m;
}

PorosityMeasurement measure_porosity(const World<PolyhedronMode>& world, double box_length, double thickness,
                                     double bin_width) {
  const BasePlane plane = BasePlane::from_normal(Vec3::UnitZ());
  std::vector<ConvexPolygon> outlines;
  outlines.reserve(world.particle_count());
  std::vector<double> volumes;
  volumes.reserve(world.particle_count());
  for (const Polytope& s : world.world_shapes()) {
    outlines.push_back(project_outline(to_polyhedron(s), plane));
    volumes.push_back(PolyhedronMode::measure(s));
  }
  // Each outline on the box plane carries its body's volume (a turned block's mean thickness in
  // its own base plane is not its depth across the box).
  PorosityMeasurement m = porosity_of(
      outlines, [&](std::size_t i) { return volumes[i] / area(outlines[i]); }, [](std::size_t) { return true; },
      box_length, bin_width);
  m.porosity = porosity_value(m, box_length, thickness);
  return m;
}

PorosityMeasurement measure_porosity(const std::vector<ConvexPolygon>& shapes, double box_length,
                                     double thickness, double bin_width) {
  PorosityMeasurement m = porosity_of(
      shapes, [&](std::size_t) { return thickness; }, [](std::size_t) { return true; }, box_length, bin_width);
  m.porosity = porosity_value(m, box_length, thickness);
  return m;
}

// ---- packing ---------------------------------------------------------------------------------

namespace {

std::vector<PackedParticle> extract_particles(const PrismWorld& world) {
  std::vector<PackedParticle> out(world.particle_count());
  for (std::size_t i = 0; i < out.size(); ++i) {
    const ConvexPolygon& s = world.world_shapes()[i];
    out[i].vertices.assign(s.begin(), s.end());
    out[i].velocity = world.velocities()[i];
    out[i].angular_velocity = world.angular_velocities()[i];
  }
  return out;
}

// In 3D: the bodies, and their outlines and in-plane motion on the box plane.
std::vector<PackedParticle> extract_particles(const World<PolyhedronMode>& world) {
  const BasePlane plane = BasePlane::from_normal(Vec3::UnitZ());
  std::vector<PackedParticle> out(world.particle_count());
  for (std::size_t i = 0; i < out.size(); ++i) {
    const Polytope& s = world.world_shapes()[i];
    const ConvexPolygon outline = project_outline(to_polyhedron(s), plane);
    out[i].vertices.assign(outline.begin(), outline.end());
    out[i].velocity = world.velocities()[i].head<2>();
    out[i].angular_velocity = world.angular_velocities()[i].z();
    out[i].solid.corners = s.vertices;
    out[i].solid.velocity = world.velocities()[i];
    out[i].solid.angular_velocity = world.angular_velocities()[i];
    out[i].solid.base = s.base;
  }
  return out;
}

// Steps `world` in chunks until the kinetic energy per particle falls below `ke` (after at least
// `min_time`) or `time_limit` passes. Returns the simulated time.
template <class W>
double settle_phase(W& world, const std::string& phase, double min_time, double time_limit,
                    double ke, const ProgressCallback& progress, double porosity = 0.0) {
  const double dt = world.params().time_step;
  const SettleResult r = settle(
      world, SettleOptions{.max_steps = steps_for(time_limit, dt),
                           .ke_per_particle = ke,
                           .check_every = std::max<std::uint64_t>(1, steps_for(0.01, dt)),
                           .min_steps = steps_for(min_time, dt),
                           .after_chunk = [&] {
                             require_continue(progress, Progress{.phase = phase, .time = world.time(),
                                                                 .porosity = porosity, .steps = world.step_count(),
                                                                 .particles = world.particle_count()});
                           }});
  return static_cast<double>(r.steps) * dt;
}

}  // namespace

namespace {

struct Rest {
  double time = 0.0;   // s simulated
  double speed = 0.0;  // largest point speed at the end, m/s
  bool reached = false;
};

// Steps `world` in chunks of 0.01 s until no particle point moves faster than `rest_speed`
// (after at least `min_time`) or `time_limit` passes. Time-based, so a time step lowered by the
// adaptive fragment rule on the way changes nothing.
template <class W>
Rest come_to_rest(W& world, const std::string& phase, double min_time, double time_limit,
                  double rest_speed, const ProgressCallback& progress, double porosity) {
  const double t0 = world.time();
  Rest r;
  while (world.time() - t0 < time_limit - 0.5 * world.time_step()) {
    const double left = std::min(0.01, time_limit - (world.time() - t0));
    world.run(std::max<std::uint64_t>(1, steps_for(left, world.time_step())));
    require_continue(progress, Progress{.phase = phase, .time = world.time(), .porosity = porosity,
                                        .steps = world.step_count(), .particles = world.particle_count(),
                                        .breakage_events = world.breakage_events().size()});
    r.speed = largest_point_speed(world);
    if (world.time() - t0 >= min_time - 0.5 * world.time_step() && r.speed < rest_speed) {
      r.reached = true;
      break;
    }
  }
  r.time = world.time() - t0;
  return r;
}

// A packed particle's solid volume and the height of its centroid: a prism `thickness` thick,
// or (deposited in 3D) the hull of its corners.
struct PackedSolid {
  ConvexPolygon outline;  // on the box plane
  double volume = 0.0;    // m^3
  double height = 0.0;    // centroid y, m
};
PackedSolid packed_solid(const PackedParticle& p, double thickness) {
  PackedSolid s;
  s.outline = ConvexPolygon(p.vertices.begin(), p.vertices.end());
  if (p.in_3d()) {
    const MassProperties3 m = mass_properties(ConvexPolyhedron::convex_hull(p.solid.corners));
    s.volume = m.volume;
    s.height = m.centroid.y();
  } else {
    s.volume = area(s.outline) * thickness;
    s.height = centroid(s.outline).y();
  }
  return s;
}

// φ of a packing's particles (those for which `counts(i)` holds) in a box `box_thickness` deep:
// each outline carries the particle's volume (a prism exactly `thickness` thick).
template <class Counts>
PorosityMeasurement packed_porosity(const std::vector<PackedSolid>& solids, const std::vector<PackedParticle>& particles,
                                    double thickness, double box_length, double box_thickness, double bin,
                                    Counts counts) {
  std::vector<ConvexPolygon> outlines;
  outlines.reserve(solids.size());
  for (const PackedSolid& s : solids) outlines.push_back(s.outline);
  PorosityMeasurement m = porosity_of(
      outlines,
      [&](std::size_t i) { return particles[i].in_3d() ? solids[i].volume / area(solids[i].outline) : thickness; },
      counts, box_length, bin);
  m.porosity = porosity_value(m, box_length, box_thickness);
  return m;
}

// Fill mode: removes the particles whose centroid lies above the cut level that puts the
// surface h_s of the rest closest to `height`. Removing from the top takes no support from the
// particles that stay. Returns the number removed.
std::size_t strike_off(std::vector<PackedParticle>& particles, double height, double box_length, double thickness,
                       double box_thickness, double bin) {
  std::vector<PackedSolid> solids;
  std::vector<double> heights;
  for (const PackedParticle& p : particles) {
    solids.push_back(packed_solid(p, thickness));
    heights.push_back(solids.back().height);
  }
  std::vector<double> levels = heights;
  std::sort(levels.begin(), levels.end());
  auto surface_at = [&](double cut) {
    return packed_porosity(solids, particles, thickness, box_length, box_thickness, bin,
                           [&](std::size_t i) { return heights[i] <= cut; })
        .surface_height;
  };
  // h_s grows with the cut level: the first level whose surface reaches `height`, or the one
  // below it, whichever is closer.
  std::size_t lo = 0, hi = levels.size() - 1;
  if (surface_at(levels[hi]) > height) {
    while (lo < hi) {
      const std::size_t mid = (lo + hi) / 2;
      if (surface_at(levels[mid]) >= height) hi = mid; else lo = mid + 1;
    }
    if (lo > 0 && std::abs(surface_at(levels[lo - 1]) - height) <= std::abs(surface_at(levels[lo]) - height)) --lo;
  } else {
    lo = hi;
  }
  const double cut = levels[lo];
  std::vector<PackedParticle> kept;
  for (std::size_t i = 0; i < particles.size(); ++i)
    if (heights[i] <= cut) kept.push_back(std::move(particles[i]));
  const std::size_t removed = particles.size() - kept.size();
  particles = std::move(kept);
  return removed;
}

// ---- the packing, step by step (make_packing) --------------------------------------------

// The box of a packing: L, H, the block thickness t, the box's thickness B = layers t (m) and
// the porosity bins' width (the larger block side, m).
struct PackingBox {
  double L, H, t, B, bin;
};
PackingBox box_of(const PackingParams& params) {
  return {params.box_length, params.box_height, params.block.thickness, params.box_thickness(),
          std::max(params.block.width, params.block.height)};
}

// Simulated work of the preparation's worlds, summed.
struct Work {
  std::uint64_t steps = 0, particle_steps = 0;
  template <class W>
  void add(const W& world) {
    steps += world.counters().steps;
    particle_steps += world.counters().particle_steps;
  }
};

template <class W>
constexpr bool kFlat = std::is_same_v<W, PrismWorld>;

// The packing's worlds: prism mode in the pseudo-2D box, polyhedron mode (World<PolyhedronMode>)
// in a box several blocks thick. A world of either with the box (no flanges) and `particles`.
template <class W>
ShearBoxWalls packing_box(W& world, const PackingParams& params, const std::vector<PackedParticle>& particles) {
  const PackingRegion region = packing_region(params);
  ShearBoxWalls walls;
  if constexpr (kFlat<W>) {
    walls = add_shear_box(world, params.box_length, params.box_height, region.wall_top);
  } else {
    walls = add_shear_box(world, params.box_length, params.box_height, region.wall_top, params.box_thickness());
  }
  add_particles(world, particles, params.block.thickness);
  return walls;
}

// A uniformly random rotation (Shoemake's method, from three uniform numbers).
Eigen::Quaterniond random_rotation(Rng& rng) {
  const double u1 = rng.uniform(), u2 = rng.uniform(0.0, 2.0 * M_PI), u3 = rng.uniform(0.0, 2.0 * M_PI);
  const double a = std::sqrt(1.0 - u1), b = std::sqrt(u1);
  return Eigen::Quaterniond(b * std::cos(u3), a * std::sin(u2), a * std::cos(u2), b * std::sin(u3));
}

// `count` blocks at random positions inside [0, L] x [0, y1] x [0, B], none overlapping another
// (rejection sampling): `turned`, at uniformly random orientations (a box several blocks thick);
// otherwise turned about z only, as prism mode places them. Each block's base plane is its own
// w x h face (the box plane for a block that is not turned). Returns the number placed.
int place_random_solids(World<PolyhedronMode>& world, Rng& rng, int count, const BlockSpec& block, double L,
                        double y1, double B, bool turned, int max_attempts_per_block = 2000) {
  const Polytope body = extruded_polytope(ConvexPolygon::rectangle(block.width, block.height), -0.5 * block.thickness,
                                          0.5 * block.thickness);
  std::vector<Polytope> placed;
  std::vector<Aabb3> boxes;
  Polytope shape;
  int n = 0;
  for (int k = 0; k < count; ++k) {
    bool ok = false;
    for (int attempt = 0; attempt < max_attempts_per_block && !ok; ++attempt) {
      const Eigen::Quaterniond q = turned ? random_rotation(rng)
                                          : Eigen::Quaterniond(Eigen::AngleAxisd(rng.uniform(0.0, 2.0 * M_PI), Vec3::UnitZ()));
      PolyhedronMode::place(body, Vec3::Zero(), q, shape);
      const Aabb3 e = bounding_box(shape);
      if (e.hi.x() - e.lo.x() >= L || e.hi.y() - e.lo.y() >= y1 || e.hi.z() - e.lo.z() > B) continue;
      const Vec3 c(rng.uniform(-e.lo.x(), L - e.hi.x()), rng.uniform(-e.lo.y(), y1 - e.hi.y()),
                   rng.uniform(-e.lo.z(), B - e.hi.z()));
      PolyhedronMode::place(body, c, q, shape);
      const Aabb3 box = bounding_box(shape);
      bool clear = true;
      for (std::size_t j = 0; j < placed.size() && clear; ++j)
        clear = !box.overlaps(boxes[j]) || !(polytope_overlap(shape, placed[j]).volume > 0.0);
      if (!clear) continue;
      placed.push_back(shape);
      boxes.push_back(box);
      world.add_particle(shape, block.thickness);
      ok = true;
      ++n;
    }
    if (!ok) break;
  }
  return n;
}

// 1. Random placement and deposition at the deposition friction, under the drag.
template <class W>
std::vector<PackedParticle> deposit(const PackingParams& params, int n, const ProgressCallback& progress,
                                    Packing& result, Work& work) {
  const PackingRegion region = packing_region(params);
  const auto [L, H, t, B, bin] = box_of(params);
  EngineParams e = params.engine;
  e.friction_particle = params.deposition_friction;
  e.friction_wall = params.deposition_friction;
  e.global_damping = params.deposition_damping;
  W world(e);
  packing_box(world, params, {});
  Rng rng(params.seed);
  int placed = 0;
  if constexpr (kFlat<W>) {
    placed = place_random_blocks(world, rng, n, params.block, 0.0, L, 0.0, region.fill_height);
  } else {
    placed = place_random_solids(world, rng, n, params.block, L, region.fill_height, B, params.layers > 1);
  }
  if (placed < n)
    throw Error(ErrorCode::invalid_input,
                fmt::format("only {} of {} blocks could be placed without overlap in the {} m long box", placed, n, L));
  result.blocks_placed = static_cast<std::uint64_t>(placed);
  // Fall time of the highest block, then until the bed is still.
  const double fall = std::sqrt(2.0 * region.fill_height / std::max(1e-9, -e.gravity.y()));
  result.deposition_time = settle_phase(world, "deposition", fall, params.deposition_time_limit,
                                        params.settle_kinetic_energy, progress);
  result.porosity_after_deposition = measure_porosity(world, L, B, bin).porosity;
  std::vector<PackedParticle> particles = extract_particles(world);
  work.add(world);
  return particles;
}

// 2. Vibration at the deposition friction, in bursts of whole cycles, each followed by
//    settling: for vibration_time (fill mode), or until the target porosity is reached.
template <class W>
std::vector<PackedParticle> vibrate(const PackingParams& params, std::vector<PackedParticle> particles,
                                    const ProgressCallback& progress, Packing& result, Work& work) {
  const auto [L, H, t, B, bin] = box_of(params);
  EngineParams prep = params.engine;
  prep.friction_particle = params.deposition_friction;
  prep.friction_wall = params.deposition_friction;
  W world(prep);
  const ShearBoxWalls walls = packing_box(world, params, particles);
  const auto along_x = [](double a) {
    if constexpr (kFlat<W>) return Vec2(a, 0.0); else return Vec3(a, 0.0, 0.0);
  };
  const std::uint32_t moving[] = {walls.floor, walls.lower_left, walls.lower_right, walls.lower_flange,
                                  walls.upper_left, walls.upper_right, walls.upper_flange};
  const double dt = params.engine.time_step;
  double porosity = result.porosity_after_deposition;
  // Aim inside the tolerance band, not at its edge: the last settling moves φ a little.
  const double goal = params.target_porosity + 0.5 * params.porosity_tolerance;
  const double burst = params.fills_to_height() ? std::min(params.vibration_burst, params.vibration_time)
                                                 : params.vibration_burst;
  const int cycles_per_burst = std::max(1, static_cast<int>(std::lround(burst * params.vibration_frequency)));
  const std::uint64_t burst_steps =
      std::max<std::uint64_t>(1, static_cast<std::uint64_t>(std::llround(cycles_per_burst / (params.vibration_frequency * dt))));
  auto more = [&]() {
    if (params.fills_to_height()) return result.vibration_time < params.vibration_time - 0.5 * dt;
    return porosity > goal && result.vibration_time < params.vibration_time_limit;
  };
  while (more()) {
    for (std::uint32_t b : moving)
      world.set_boundary_oscillation(b, along_x(params.vibration_amplitude), params.vibration_frequency);
    const std::uint64_t chunk = std::max<std::uint64_t>(1, steps_for(0.01, dt));
    for (std::uint64_t done = 0; done < burst_steps;) {
      const std::uint64_t k = std::min(chunk, burst_steps - done);
      world.run(k);
      done += k;
      require_continue(progress, Progress{.phase = "vibration", .time = world.time(), .porosity = porosity,
                                          .steps = world.step_count(), .particles = world.particle_count()});
    }
    result.vibration_time += static_cast<double>(burst_steps) * dt;
    for (std::uint32_t b : moving) world.set_boundary_oscillation(b, along_x(0.0), 0.0);
    result.settle_time += settle_phase(world, "settling", 0.02, params.settle_time_limit,
                                       params.settle_kinetic_energy, progress, porosity);
    porosity = measure_porosity(world, L, B, bin).porosity;
  }
  result.settle_time += settle_phase(world, "settling", 0.02, params.settle_time_limit,
                                     params.settle_kinetic_energy, progress, porosity);
  particles = extract_particles(world);
  work.add(world);
  return particles;
}

// 4. At rest at the material's own friction, without drag: what the shear test starts from.
//    A stored packing keeps poses and velocities, not the contacts' tangential springs, so
//    whoever loads it starts with every friction force at zero: blocks held on a slope by
//    friction alone slip (millimetres, measured) until their springs build up again. So the
//    bed is released again from its stored form until a release moves nothing: no block
//    more than kReleaseDrift of a block height.
// Returns the last release's rest record; `particles` become the bed at rest.
template <class W>
Rest bring_to_rest(const PackingParams& params, std::vector<PackedParticle>& particles,
                   const ProgressCallback& progress, Packing& result, Work& work) {
  const auto [L, H, t, B, bin] = box_of(params);
  constexpr int kMaxReleases = 8;
  const double drift_limit = std::max(kReleaseDrift * params.block.height, kReleaseDriftFloor);
  Rest rest;
  double drift = 0.0;
  for (int release = 0; release < kMaxReleases; ++release) {
    W world(params.engine);
    packing_box(world, params, particles);
    const auto start = world.positions();
    const Rest r = come_to_rest(world, "settling", 0.05, params.settle_time_limit, params.rest_speed, progress,
                                measure_porosity(world, L, B, bin).porosity);
    rest.time += r.time;
    rest.speed = r.speed;
    rest.reached = r.reached;
    drift = 0.0;
    for (std::size_t i = 0; i < start.size(); ++i) drift = std::max(drift, (world.positions()[i] - start[i]).norm());
    particles = extract_particles(world);
    work.add(world);
    ++result.rest_releases;
    if (r.reached && drift < drift_limit) break;
  }
  result.rest_time = rest.time;
  result.rest_speed = rest.speed;
  result.rest_drift = drift;
  return rest;
}

// The particles renumbered along a Hilbert curve through their centres on the box plane (the
// mean of the outline's corners). The engine's threads own contiguous ranges of the particle
// index, so in this order each thread owns one region of the bed and few contacts join
// particles of two threads; deposition numbers the blocks in the random order they were
// placed. Applied to the deposited bed (vibration and the releases run in it) and to the
// stored packing, so that a run's particle k is the packing's particle k.
std::vector<PackedParticle> in_spatial_order(std::vector<PackedParticle> particles) {
  std::vector<Vec2> centres;
  centres.reserve(particles.size());
  for (const PackedParticle& p : particles) {
    Vec2 c = Vec2::Zero();
    for (const Vec2& v : p.vertices) c += v;
    centres.push_back(c / static_cast<double>(std::max<std::size_t>(1, p.vertices.size())));
  }
  std::vector<PackedParticle> out;
  out.reserve(particles.size());
  for (std::size_t k : spatial_order(centres)) out.push_back(std::move(particles[k]));
  return out;
}

}  // namespace

namespace {
// The packing in a world of type W: prism mode's, or (box.layers > 1) polyhedron mode's with
// layers x block_count() blocks.
template <class W>
Packing prepare(const PackingParams& params, const ProgressCallback& progress) {
  Packing result;
  result.params = params;
  const int n = params.block_count() * params.layers;
  const auto [L, H, t, B, bin] = box_of(params);
  Work work;

  std::vector<PackedParticle> particles = in_spatial_order(deposit<W>(params, n, progress, result, work));
  particles = vibrate<W>(params, std::move(particles), progress, result, work);
  // 3. Fill mode: the excess is struck off the top, so that the surface lies at H.
  if (params.fills_to_height()) result.blocks_removed = strike_off(particles, H, L, t, B, bin);
  const Rest rest = bring_to_rest<W>(params, particles, progress, result, work);
  particles = in_spatial_order(std::move(particles));

  std::vector<PackedSolid> solids;
  for (const PackedParticle& p : particles) solids.push_back(packed_solid(p, t));
  const PorosityMeasurement m = packed_porosity(solids, particles, t, L, B, bin, [](std::size_t) { return true; });
  result.porosity = m.porosity;
  result.surface_height = m.surface_height;
  result.particles = std::move(particles);
  result.steps = work.steps;
  result.particle_steps = work.particle_steps;
  // A bed that still creeps by a few hundredths of a millimetre per release after kMaxReleases
  // is kept (measured: small blocks, seed 1, 0.07 mm, 0.35 % of a block height): at rest by the
  // speed criterion, its last drift recorded. Storing the contacts' springs with the packing
  // would remove the creep at its cause.
  if (!rest.reached)
    throw Error(ErrorCode::invalid_input,
                fmt::format("the packing (seed {}) did not come to rest at the material's friction mu_c = {} within "
                            "packing.settle_time_limit = {} s: a particle still moves at {:.3g} m/s, above "
                            "packing.rest_speed = {} m/s",
                            params.seed, params.engine.friction_particle, params.settle_time_limit, rest.speed,
                            params.rest_speed));
  if (params.fills_to_height()) {
    if (std::abs(m.surface_height - H) > params.block.height)
      throw Error(ErrorCode::invalid_input,
                  fmt::format("the packing (seed {}) came to rest with its surface at h_s = {:.4f} m, more than one "
                              "block height ({} m) from box.height = {} m",
                              params.seed, m.surface_height, params.block.height, H));
  } else if (std::abs(m.porosity - params.target_porosity) > params.porosity_tolerance) {
    throw Error(ErrorCode::invalid_input,
                fmt::format("packing.porosity = {} could not be reached: at rest at the material's friction mu_c = {} "
                            "the bed of {} blocks has porosity {:.4f} (packing.porosity_tolerance = {}); a looser "
                            "target needs preparation that does not collapse when the aids are removed. Leave "
                            "packing.porosity out to fill the box to its height instead",
                            params.target_porosity, params.engine.friction_particle, n, m.porosity,
                            params.porosity_tolerance));
  }
  result.reached_target = true;
  return result;
}
}  // namespace

// A box several blocks thick (box.layers > 1, polyhedron mode) is packed in 3D: layers x
// block_count() blocks placed at random orientations, deposited, vibrated and brought to rest
// in World<PolyhedronMode>, exactly as prism mode packs its box.
Packing make_packing(const PackingParams& params, const ProgressCallback& progress) {
  validate(params);
  if (params.layers == 1) return prepare<PrismWorld>(params, progress);
  return prepare<World<PolyhedronMode>>(params, progress);
}

Packing make_packing_in_3d(const PackingParams& params, const ProgressCallback& progress) {
  validate(params);
  return prepare<World<PolyhedronMode>>(params, progress);
}

}  // namespace rubble
