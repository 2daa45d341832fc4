#include "rubble/shear_box.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

#include <fmt/format.h>

#include "rubble/error.hpp"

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

// Lids and end walls are separated by this clearance at each end, m: the lid follows the upper
// half exactly in x, and a lid as long as the box would touch both end walls.
constexpr double kLidClearance = 1.0e-3;

void require_continue(const ProgressCallback& progress, const Progress& p) {
  if (progress && !progress(p))
    throw Error(ErrorCode::cancelled, fmt::format("cancelled during {} at t = {:.4f} s", p.phase, p.time));
}

}  // namespace

ShearBoxWalls add_shear_box(PrismWorld& world, double length, double height, double top,
                            double flange_length) {
  const double w = kWallThickness;
  const double half = 0.5 * height;
  const auto slab = &ConvexPolygon::box;
  const Vec2 rest{0.0, 0.0};
  ShearBoxWalls b;
  b.top = top;
  // Lower half: floor and end walls up to the shear plane, and the flange beyond x = L that
  // carries the upper half's overhang (its top face in the shear plane).
  b.floor = world.add_driven_wall("floor", slab(-w, -w, length + w, 0.0), rest);
  b.lower_left = world.add_driven_wall("lower left wall", slab(-w, 0.0, 0.0, half), rest);
  b.lower_right = world.add_driven_wall("lower right wall", slab(length, 0.0, length + w, half), rest);
  b.lower_flange = world.add_driven_wall("lower flange", slab(length, half - w, length + flange_length + w, half), rest);
  // Upper half: end walls from the shear plane up, and the flange left of x = 0 that slides over
  // the lower half's exposed top (its bottom face in the shear plane).
  b.upper_left = world.add_driven_wall("upper left wall", slab(-w, half, 0.0, top), rest);
  b.upper_right = world.add_driven_wall("upper right wall", slab(length, half, length + w, top), rest);
  b.upper_flange = world.add_driven_wall("upper flange", slab(-flange_length - w, half, 0.0, half + w), rest);
  return b;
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

void add_particles(PrismWorld& world, const std::vector<PackedParticle>& particles, double thickness) {
  for (const PackedParticle& p : particles)
    world.add_particle(ConvexPolygon(p.vertices.begin(), p.vertices.end()), thickness, p.velocity,
                       p.angular_velocity);
}

// Height of the walls of the packing box, m: the random placement region (at a quarter solid
// fraction, loose enough for rejection sampling to succeed quickly) plus a margin.
struct PackingRegion {
  double fill_height = 0.0;
  double wall_top = 0.0;
};
PackingRegion packing_region(const PackingParams& p) {
  const double diag = std::hypot(p.block.width, p.block.height);
  PackingRegion r;
  const double solid_area = p.block_count() * p.block.width * p.block.height;
  r.fill_height = std::max(p.box_height, solid_area / (0.25 * p.box_length)) + diag;
  r.wall_top = r.fill_height + 2.0 * diag;
  return r;
}

std::uint64_t steps_for(double seconds, double dt) {
  return static_cast<std::uint64_t>(std::ceil(seconds / dt - 1e-9));
}

// Steps `world` in chunks until the kinetic energy per particle falls below `ke` (after at least
// `min_time`) or `time_limit` passes. Returns the simulated time.
double settle_phase(PrismWorld& world, const std::string& phase, double min_time, double time_limit,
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

// The largest speed of any particle point, |v| + |ω| r (r the farthest vertex from the
// centroid), m/s.
double largest_point_speed(const PrismWorld& world) {
  double top = 0.0;
  for (std::size_t i = 0; i < world.particle_count(); ++i) {
    double r2 = 0.0;
    for (const Vec2& v : world.body_shapes()[i]) r2 = std::max(r2, v.squaredNorm());
    top = std::max(top, world.velocities()[i].norm() + std::abs(world.angular_velocities()[i]) * std::sqrt(r2));
  }
  return top;
}

struct Rest {
  double time = 0.0;   // s simulated
  double speed = 0.0;  // largest point speed at the end, m/s
  bool reached = false;
};

// Steps `world` in chunks of 0.01 s until no particle point moves faster than `rest_speed`
// (after at least `min_time`) or `time_limit` passes. Time-based, so a time step lowered by the
// adaptive fragment rule on the way changes nothing.
Rest come_to_rest(PrismWorld& world, const std::string& phase, double min_time, double time_limit,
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

// Fill mode: removes the particles whose centroid lies above the cut level that puts the
// surface h_s of the rest closest to `height`. Removing from the top takes no support from the
// particles that stay. Returns the number removed.
std::size_t strike_off(std::vector<PackedParticle>& particles, double height, double box_length, double thickness,
                       double bin) {
  std::vector<ConvexPolygon> shapes;
  std::vector<double> heights;
  for (const PackedParticle& p : particles) {
    shapes.emplace_back(p.vertices.begin(), p.vertices.end());
    heights.push_back(centroid(shapes.back()).y());
  }
  std::vector<double> levels = heights;
  std::sort(levels.begin(), levels.end());
  auto surface_at = [&](double cut) {
    return porosity_of(
               shapes, [&](std::size_t) { return thickness; }, [&](std::size_t i) { return heights[i] <= cut; },
               box_length, bin)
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

// The box of a packing: L, H, t (m) and the porosity bins' width (the larger block side, m).
struct PackingBox {
  double L, H, t, bin;
};
PackingBox box_of(const PackingParams& params) {
  return {params.box_length, params.box_height, params.block.thickness,
          std::max(params.block.width, params.block.height)};
}

// Simulated work of the preparation's worlds, summed.
struct Work {
  std::uint64_t steps = 0, particle_steps = 0;
  void add(const PrismWorld& world) {
    steps += world.counters().steps;
    particle_steps += world.counters().particle_steps;
  }
};

// 1. Random placement and deposition at the deposition friction, under the drag.
std::vector<PackedParticle> deposit(const PackingParams& params, int n, const ProgressCallback& progress,
                                    Packing& result, Work& work) {
  const PackingRegion region = packing_region(params);
  const auto [L, H, t, bin] = box_of(params);
  std::vector<PackedParticle> particles;
  EngineParams e = params.engine;
  e.friction_particle = params.deposition_friction;
  e.friction_wall = params.deposition_friction;
  e.global_damping = params.deposition_damping;
  PrismWorld world(e);
  add_shear_box(world, L, H, region.wall_top, 0.0);
  Rng rng(params.seed);
  const int placed = place_random_blocks(world, rng, n, params.block, 0.0, L, 0.0, region.fill_height);
  if (placed < n)
    throw Error(ErrorCode::invalid_input,
                fmt::format("only {} of {} blocks could be placed without overlap in the {} m long box", placed, n, L));
  result.blocks_placed = static_cast<std::uint64_t>(placed);
  // Fall time of the highest block, then until the bed is still.
  const double fall = std::sqrt(2.0 * region.fill_height / std::max(1e-9, -e.gravity.y()));
  result.deposition_time = settle_phase(world, "deposition", fall, params.deposition_time_limit,
                                        params.settle_kinetic_energy, progress);
  result.porosity_after_deposition = measure_porosity(world, L, t, bin).porosity;
  particles = extract_particles(world);
  work.add(world);
  return particles;
}

// 2. Vibration at the deposition friction, in bursts of whole cycles, each followed by
//    settling: for vibration_time (fill mode), or until the target porosity is reached.
std::vector<PackedParticle> vibrate(const PackingParams& params, std::vector<PackedParticle> particles,
                                    const ProgressCallback& progress, Packing& result, Work& work) {
  const PackingRegion region = packing_region(params);
  const auto [L, H, t, bin] = box_of(params);
  EngineParams prep = params.engine;
  prep.friction_particle = params.deposition_friction;
  prep.friction_wall = params.deposition_friction;
  PrismWorld world(prep);
  const ShearBoxWalls walls = add_shear_box(world, L, H, region.wall_top, 0.0);
  add_particles(world, particles, t);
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
      world.set_boundary_oscillation(b, Vec2(params.vibration_amplitude, 0.0), params.vibration_frequency);
    const std::uint64_t chunk = std::max<std::uint64_t>(1, steps_for(0.01, dt));
    for (std::uint64_t done = 0; done < burst_steps;) {
      const std::uint64_t k = std::min(chunk, burst_steps - done);
      world.run(k);
      done += k;
      require_continue(progress, Progress{.phase = "vibration", .time = world.time(), .porosity = porosity,
                                          .steps = world.step_count(), .particles = world.particle_count()});
    }
    result.vibration_time += static_cast<double>(burst_steps) * dt;
    for (std::uint32_t b : moving) world.set_boundary_oscillation(b, Vec2(0.0, 0.0), 0.0);
    result.settle_time += settle_phase(world, "settling", 0.02, params.settle_time_limit,
                                       params.settle_kinetic_energy, progress, porosity);
    porosity = measure_porosity(world, L, t, bin).porosity;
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
Rest bring_to_rest(const PackingParams& params, std::vector<PackedParticle>& particles,
                   const ProgressCallback& progress, Packing& result, Work& work) {
  const PackingRegion region = packing_region(params);
  const auto [L, H, t, bin] = box_of(params);
  constexpr int kMaxReleases = 8;
  const double drift_limit = std::max(kReleaseDrift * params.block.height, kReleaseDriftFloor);
  Rest rest;
  double drift = 0.0;
  for (int release = 0; release < kMaxReleases; ++release) {
    PrismWorld world(params.engine);
    add_shear_box(world, L, H, region.wall_top, 0.0);
    add_particles(world, particles, t);
    const std::vector<Vec2> start = world.positions();
    const Rest r = come_to_rest(world, "settling", 0.05, params.settle_time_limit, params.rest_speed, progress,
                                measure_porosity(world, L, t, bin).porosity);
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

}  // namespace

Packing make_packing(const PackingParams& params, const ProgressCallback& progress) {
  validate(params);
  Packing result;
  result.params = params;
  const int n = params.block_count();
  const auto [L, H, t, bin] = box_of(params);
  Work work;

  std::vector<PackedParticle> particles = deposit(params, n, progress, result, work);
  particles = vibrate(params, std::move(particles), progress, result, work);
  // 3. Fill mode: the excess is struck off the top, so that the surface lies at H.
  if (params.fills_to_height()) result.blocks_removed = strike_off(particles, H, L, t, bin);
  const Rest rest = bring_to_rest(params, particles, progress, result, work);

  std::vector<ConvexPolygon> shapes;
  for (const PackedParticle& p : particles) shapes.emplace_back(p.vertices.begin(), p.vertices.end());
  const PorosityMeasurement m = measure_porosity(shapes, L, t, bin);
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

// ---- the shear test --------------------------------------------------------------------------

namespace {

// A contact law of overlapping rigid blocks holds while overlaps stay small against the blocks.
// Past half the smaller side of a block the crushed volume the law keeps in the overlaps is no
// longer ice that exists (P = 1 MPa against σ_p = 1 MPa reached metres, V / A_c of crushed
// slivers): stop with a clear error rather than report numbers from that state. 5-6 % is typical
// of the study's pressures; unbreakable blocks (c = ∞) of the dense specimens filled to the box
// height jam across the shear plane at the peaks of S and crush a corner 10 mm into a neighbour
// (a quarter of a large block's side, the limit before «7»: 3 of 5 large-block seeds at
// 5.75 kPa stopped there).
constexpr double kOverlapLimitFraction = 0.5;

void check_overlap(const PrismWorld& world, double depth, const ShearRunParams& p, const char* phase, double delta) {
  const double limit = kOverlapLimitFraction * std::min(p.packing.block.width, p.packing.block.height);
  if (!(depth <= limit))
    throw Error(ErrorCode::numerical_blowup,
                fmt::format("the largest overlap depth {:.4g} m exceeds half the blocks' smaller side ({:.4g} m) "
                            "during {} (t = {:.4f} s, δ = {:.4f} m): the contacts are crushed beyond what the contact "
                            "law represents (loading.pressure = {} Pa against material.plastic_limit = {} Pa); "
                            "lower the pressure or raise the plastic limit (the deepest contact now: {})",
                            depth, limit, phase, world.time(), delta, p.confining_pressure, p.engine.plastic_limit,
                            world.describe_deepest_contact()));
}

// Love–Weber mean stress of every particle from its contacts, compression positive, Pa.
std::vector<double> mean_stresses(const PrismWorld& world, std::uint64_t& contacts_visited) {
  const std::size_t n = world.particle_count();
  std::vector<double> trace(n, 0.0);
  for (const auto& c : world.pairs()) {
    if (!c.active) continue;
    ++contacts_visited;
    // c.force acts on j; -c.force on i.
    trace[c.i] += (c.point - world.positions()[c.i]).dot(-c.force);
    if (!c.with_boundary()) trace[c.j] += (c.point - world.positions()[c.j]).dot(c.force);
  }
  std::vector<double> p(n);
  for (std::size_t i = 0; i < n; ++i) {
    const double a = area(world.world_shapes()[i]);
    p[i] = -0.5 * trace[i] / (a * world.thicknesses()[i]);
  }
  return p;
}

// Snapshot work is counted in the summary: none of it happens when snapshots are off.
ParticleSnapshot take_snapshot(const PrismWorld& world, double delta, ShearRunSummary& work) {
  ParticleSnapshot s;
  s.shear_displacement = delta;
  s.time = world.time();
  const std::size_t n = world.particle_count();
  s.id = world.ids();
  s.generation = world.generations();
  s.position = world.positions();
  s.velocity = world.velocities();
  s.angular_velocity = world.angular_velocities();
  s.mean_stress = mean_stresses(world, work.snapshot_contacts);
  ++work.snapshots;
  work.snapshot_particles += n;
  s.vertex_offset.reserve(n + 1);
  s.vertex_offset.push_back(0);
  for (const ConvexPolygon& shape : world.world_shapes()) {
    s.vertices.insert(s.vertices.end(), shape.begin(), shape.end());
    s.vertex_offset.push_back(static_cast<std::uint32_t>(s.vertices.size()));
  }
  s.boundary_offset.push_back(0);
  for (const auto& b : world.boundaries()) {
    s.boundary_vertices.insert(s.boundary_vertices.end(), b.world_shape.begin(), b.world_shape.end());
    s.boundary_offset.push_back(static_cast<std::uint32_t>(s.boundary_vertices.size()));
  }
  return s;
}

// ---- the shear test, phase by phase (run_shear_test) --------------------------------------

// The engine parameters of the run: its material, and Δt from the fidelity (a fraction of the
// critical step is measured on the packing itself: it depends on the particles only).
EngineParams run_engine_params(const Packing& packing, const ShearRunParams& params) {
  const Fidelity& fid = params.fidelity;
  EngineParams e = params.engine;
  e.time_step = fid.time_step;
  if (fid.time_step_fraction > 0.0) {
    PrismWorld probe(e);
    add_particles(probe, packing.particles, params.packing.block.thickness);
    e.time_step = fid.time_step_fraction * probe.critical_time_step();
  }
  return e;
}

// What the phases share: the world, its walls, the lid (-1: none) and its loads.
struct ShearScene {
  PrismWorld& world;
  const ShearBoxWalls& walls;
  int lid = -1;
  double full_load = 0.0;   // P L t, N at δ = 0 in both load modes
  double start_load = 0.0;  // the lid's weight, or P L t when that is less, N
  double overlap_limit = 0.0;
  double lid_height() const {
    return lid < 0 ? 0.0 : world.boundary(static_cast<std::uint32_t>(lid)).position.y() - 0.5 * lid_thickness;
  }
  double lid_thickness = 0.0;
};

// Release: the packing comes to rest at the run's own material (breakage active) before the
// lid is placed. A packing made with the same material is at rest already and this takes
// 0.02 s; another material (the E = 10 GPa case) rebalances its overlaps here. Returns the time.
double release(PrismWorld& world, const Packing& packing, const ShearRunParams& params,
               const ProgressCallback& progress) {
  const Rest rest = come_to_rest(world, "release", 0.02, params.packing.settle_time_limit, params.packing.rest_speed,
                                 progress, packing.porosity);
  if (!rest.reached)
    throw Error(ErrorCode::numerical_blowup,
                fmt::format("the packing did not come to rest at the run's material within packing.settle_time_limit "
                            "= {} s: a particle still moves at {:.3g} m/s, above packing.rest_speed = {} m/s",
                            params.packing.settle_time_limit, rest.speed, params.packing.rest_speed));
  return rest.time;
}

// The lid, resting on the highest particle point, when there is a confining pressure: with
// P = 0 there is nothing for it to do (the engine models only what the scene requires).
void place_lid(ShearScene& sc, const ShearRunParams& params) {
  const double L = params.packing.box_length;
  if (!(params.confining_pressure > 0.0)) return;
  double top = 0.0;
  for (const ConvexPolygon& s : sc.world.world_shapes()) top = std::max(top, bounding_box(s).hi.y());
  const ConvexPolygon plate = ConvexPolygon::box(kLidClearance, top, L - kLidClearance, top + params.lid_thickness);
  sc.lid = static_cast<int>(sc.world.add_lid("lid", plate, params.lid_mass, sc.start_load));
  sc.world.set_lid_follow(static_cast<std::uint32_t>(sc.lid), static_cast<int>(sc.walls.upper_left));
  sc.world.set_lid_rotation_free(static_cast<std::uint32_t>(sc.lid), params.lid_rotation == LidRotation::free);
}

// Consolidation: the load grows linearly from the lid's own weight to P L t over the ramp
// time (applied at once, N would drop the lid onto the rubble like a hammer: a 1 kg lid under
// 138 N starts at 14 g), then holds until the lid (or, without one, the bed) is at rest.
// Time-based throughout: the adaptive fragment rule may lower Δt on the way. Returns the time.
double consolidate(ShearScene& sc, const Packing& packing, const ShearRunParams& params,
                   const ProgressCallback& progress) {
  PrismWorld& world = sc.world;
  const int lid = sc.lid;
  const double t0 = world.time();
  const double ramp = params.consolidation_ramp_time;
  const double end = ramp + params.consolidation_time_limit;
  const double min_end = ramp + params.consolidation_min_time;
  const double n = static_cast<double>(world.particle_count());
  while (world.time() - t0 < end - 0.5 * world.time_step()) {
    const double chunk_end = std::min(world.time() - t0 + 0.005, end);
    while (world.time() - t0 < chunk_end - 0.5 * world.time_step()) {
      if (lid >= 0 && world.time() - t0 < ramp + world.time_step()) {
        // N at the end of this step.
        const double f = ramp <= 0.0 ? 1.0 : std::min(1.0, (world.time() - t0 + world.time_step()) / ramp);
        world.set_lid_load(static_cast<std::uint32_t>(lid), sc.start_load + (sc.full_load - sc.start_load) * f);
      }
      world.step();
      if (world.max_overlap_depth() > sc.overlap_limit)
        check_overlap(world, world.max_overlap_depth(), params, "consolidation", 0.0);
    }
    check_overlap(world, world.max_overlap_depth(), params, "consolidation", 0.0);
    require_continue(progress, Progress{.phase = "consolidation", .time = world.time(),
                                        .max_shear_displacement = params.fidelity.max_shear_displacement,
                                        .porosity = packing.porosity, .steps = world.step_count(),
                                        .particles = world.particle_count(),
                                        .breakage_events = world.breakage_events().size()});
    if (world.time() - t0 < min_end - 0.5 * world.time_step()) continue;
    const bool lid_still = lid < 0 || world.boundary(static_cast<std::uint32_t>(lid)).current_velocity.norm() < params.lid_rest_velocity;
    if (lid_still && world.kinetic_energy() / n < params.packing.settle_kinetic_energy) break;
  }
  return world.time() - t0;
}

// Shearing: the upper half moves at δ̇; samples are interval means over Δδ, into result.series
// (and result.snapshots).
void shear(ShearScene& sc, const Packing& packing, const ShearRunParams& params, const ProgressCallback& progress,
           ShearRunResult& result) {
  PrismWorld& world = sc.world;
  const ShearBoxWalls& walls = sc.walls;
  const int lid = sc.lid;
  const Fidelity& fid = params.fidelity;
  const double L = params.packing.box_length;
  const double t = params.packing.block.thickness;
  const double P = params.confining_pressure;
  const double overlap_limit = sc.overlap_limit;
  const std::uint32_t upper[] = {walls.upper_left, walls.upper_right, walls.upper_flange};
  for (std::uint32_t b : upper) world.set_boundary_velocity(b, Vec2(fid.shear_rate, 0.0));
  const double x0 = world.boundary(walls.upper_left).position.x();
  // Sample k ends with the step that brings the shearing time closest to (k + 1) Δδ / δ̇ (at
  // least one step per sample): δ stays on the sampling grid to within half a step, also when
  // the adaptive fragment rule changes Δt. Samples are time-weighted interval means.
  const double shear_t0 = world.time();
  const auto samples = static_cast<std::size_t>(std::ceil(fid.max_shear_displacement / fid.sample_interval - 1e-9));
  auto sample_end_time = [&](std::size_t k) {
    return std::min(fid.max_shear_displacement, static_cast<double>(k + 1) * fid.sample_interval) / fid.shear_rate;
  };
  const double load_constant = P * L * t;
  double next_snapshot = 0.0;
  ShearSeries& s = result.series;
  auto delta_now = [&]() { return world.boundary(walls.upper_left).position.x() - x0; };
  auto normal_load = [&](double delta) {
    return params.load_mode == LoadMode::area ? P * (L - delta) * t : load_constant;
  };
  if (params.snapshot_interval > 0.0) {
    result.snapshots.push_back(take_snapshot(world, 0.0, result.summary));
    next_snapshot = params.snapshot_interval;
  }
  for (std::size_t k = 0; k < samples; ++k) {
    double sum_s = 0.0, sum_n = 0.0, sum_h = 0.0, sum_r = 0.0, sum_f = 0.0, sum_ke = 0.0, max_ov = 0.0;
    double span = 0.0;  // s of this sample
    const double end = sample_end_time(k);
    do {
      const double delta = delta_now();
      const double load = normal_load(delta);
      if (lid >= 0) world.set_lid_load(static_cast<std::uint32_t>(lid), load);
      world.set_shear_displacement(delta);
      const double dt = world.time_step();
      world.step();
      double fx = 0.0;
      for (std::uint32_t b : upper) fx += world.boundary(b).contact_force.x();
      if (lid >= 0) fx += world.boundary(static_cast<std::uint32_t>(lid)).contact_force.x();
      span += dt;
      sum_s += -fx * dt;
      sum_n += (lid >= 0 ? load : 0.0) * dt;
      sum_h += sc.lid_height() * dt;
      sum_r += (lid >= 0 ? world.boundary(static_cast<std::uint32_t>(lid)).orientation : 0.0) * dt;
      sum_f += -world.boundary(walls.floor).contact_force.y() * dt;
      sum_ke += world.kinetic_energy() * dt;
      max_ov = std::max(max_ov, world.max_overlap_depth());
      // At once, so that the message names the contact as it is crushed.
      if (max_ov > overlap_limit) check_overlap(world, max_ov, params, "shearing", delta_now());
    } while (world.time() - shear_t0 < end - 0.5 * world.time_step());
    check_overlap(world, max_ov, params, "shearing", delta_now());
    const double m = span;
    const double delta = delta_now();
    s.shear_displacement.push_back(delta);
    s.time.push_back(world.time());
    s.shear_force.push_back(sum_s / m);
    s.shear_area.push_back((L - delta) * t);
    s.shear_stress.push_back(s.shear_force.back() / s.shear_area.back());
    s.normal_load.push_back(sum_n / m);
    s.lid_height.push_back(sum_h / m);
    s.lid_rotation.push_back(sum_r / m);
    s.floor_force.push_back(sum_f / m);
    s.kinetic_energy.push_back(sum_ke / m);
    s.max_overlap.push_back(max_ov);
    s.particle_count.push_back(world.particle_count());
    s.breakage_count.push_back(world.breakage_events().size());
    // On the nominal sample grid, so that rounding of δ to whole steps cannot skip a snapshot.
    const double nominal = std::min(fid.max_shear_displacement, static_cast<double>(k + 1) * fid.sample_interval);
    if (params.snapshot_interval > 0.0 && nominal >= next_snapshot - 0.5 * fid.sample_interval) {
      result.snapshots.push_back(take_snapshot(world, delta, result.summary));
      next_snapshot += params.snapshot_interval;
    }
    require_continue(progress, Progress{.phase = "shearing", .time = world.time(), .shear_displacement = delta,
                                        .max_shear_displacement = fid.max_shear_displacement,
                                        .porosity = packing.porosity, .steps = world.step_count(),
                                        .particles = world.particle_count(),
                                        .breakage_events = world.breakage_events().size()});
  }
}

// The run's summary from its series, events and counters (result.summary's consolidation
// values are set already).
void summarise(const ShearScene& sc, const Packing& packing, const ShearRunParams& params, ShearRunResult& result) {
  const PrismWorld& world = sc.world;
  const int lid = sc.lid;
  const ShearSeries& s = result.series;
  result.events = world.breakage_events();
  ShearRunSummary& sum = result.summary;
  const double window = std::min(params.analysis_window, s.shear_displacement.back());
  sum.window = window_statistics(s.shear_displacement, s.shear_force, s.shear_area, window);
  sum.window.window = params.analysis_window;
  sum.breakage_events = result.events.size();
  sum.breakage_events_during_shearing = sum.breakage_events - sum.breakage_events_before_shearing;
  sum.final_particles = world.particle_count();
  sum.porosity = packing.porosity;
  sum.dilation = lid < 0 ? 0.0 : s.lid_height.back() - sum.lid_height_consolidated;
  sum.steps = world.step_count();
  sum.particle_steps = world.counters().particle_steps;
  sum.engine = world.counters();
  sum.breakage = world.breakage_counters();
  sum.geometry_dimension = PrismMode::dim;
  sum.lids = lid < 0 ? 0 : 1;
}

}  // namespace

ShearRunResult run_shear_test(const Packing& packing, const ShearRunParams& params,
                              const ProgressCallback& progress) {
  validate(params);
  if (const std::string d = packing_difference(packing.params, params.packing); !d.empty())
    throw Error(ErrorCode::invalid_input, fmt::format("the packing was made with other parameters ({})", d));
  if (packing.particles.empty()) throw Error(ErrorCode::invalid_input, "the packing has no particles");

  ShearRunResult result;
  result.params = params;
  const Fidelity& fid = params.fidelity;
  const double L = params.packing.box_length;
  const double H = params.packing.box_height;
  const double t = params.packing.block.thickness;

  const EngineParams e = run_engine_params(packing, params);
  BreakageParams breakage = params.breakage;
  breakage.check_interval = fid.breakage_check_interval;
  breakage.mesh_spacing = fid.mesh_spacing;

  PrismWorld world(e);
  const PackingRegion region = packing_region(params.packing);
  const ShearBoxWalls walls = add_shear_box(world, L, H, region.wall_top, fid.max_shear_displacement);
  add_particles(world, packing.particles, t);
  world.set_breakage(breakage);
  world.set_fragment_time_step(parse_fragment_time_step(fid.fragment_time_step, "fidelity.fragment_time_step"));
  result.summary.fragment_time_step = fid.fragment_time_step;
  result.summary.initial_particles = world.particle_count();

  ShearScene sc{.world = world, .walls = walls};
  sc.overlap_limit = kOverlapLimitFraction * std::min(params.packing.block.width, params.packing.block.height);
  sc.full_load = params.confining_pressure * L * t;
  sc.start_load = std::min(sc.full_load, params.lid_mass * -e.gravity.y());
  sc.lid_thickness = params.lid_thickness;

  result.summary.release_time = release(world, packing, params, progress);
  place_lid(sc, params);
  result.summary.consolidation_time = consolidate(sc, packing, params, progress);
  result.summary.lid_height_consolidated = sc.lid_height();
  result.summary.porosity_consolidated =
      measure_porosity(world, L, t, std::max(params.packing.block.width, params.packing.block.height)).porosity;
  result.summary.time_step = e.time_step;  // the nominal Δt; breakage.smallest_time_step the smallest used
  result.summary.critical_time_step = world.critical_time_step();
  result.summary.shear_start_time = world.time();
  result.summary.breakage_events_before_shearing = world.breakage_events().size();

  shear(sc, packing, params, progress, result);
  summarise(sc, packing, params, result);
  return result;
}

}  // namespace rubble
