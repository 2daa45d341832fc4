#include "rubble/shear_box.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

#include <fmt/format.h>

#include "rubble/error.hpp"

namespace rubble {

// ---- validation ------------------------------------------------------------------------------

int PackingParams::block_count() const {
  const double v_block = block.width * block.height * block.thickness;
  return static_cast<int>(std::lround((1.0 - target_porosity) * box_length * box_height * block.thickness / v_block));
}

void validate(const PackingParams& p) {
  require_range("particles.width", p.block.width, "m", 1.0e-3, 1.0);
  require_range("particles.height", p.block.height, "m", 1.0e-3, 1.0);
  require_range("box.thickness", p.block.thickness, "m", 1.0e-3, 1.0);
  require_range("box.length", p.box_length, "m", 0.05, 50.0);
  require_range("box.height", p.box_height, "m", 0.02, 10.0);
  const double diag = std::hypot(p.block.width, p.block.height);
  if (p.box_length < 2.0 * diag)
    throw Error(ErrorCode::invalid_input,
                fmt::format("box.length = {} m is smaller than two block diagonals ({:.4g} m for a {} x {} m block)",
                            p.box_length, 2.0 * diag, p.block.width, p.block.height));
  if (p.box_height < 2.0 * diag)
    throw Error(ErrorCode::invalid_input,
                fmt::format("box.height = {} m is smaller than two block diagonals ({:.4g} m for a {} x {} m block)",
                            p.box_height, 2.0 * diag, p.block.width, p.block.height));
  require_range("packing.porosity", p.target_porosity, "1", 0.05, 0.8);
  require_range("packing.porosity_tolerance", p.porosity_tolerance, "1", 1.0e-4, 0.2);
  require_range("packing.deposition_friction", p.deposition_friction, "1", 0.0, 10.0);
  require_range("packing.deposition_damping", p.deposition_damping, "1/s", 0.0, 1000.0);
  require_range("packing.vibration_amplitude", p.vibration_amplitude, "m", 0.0, 0.5 * p.block.height);
  require_range("packing.vibration_frequency", p.vibration_frequency, "Hz", 0.1, 1000.0);
  require_range("packing.vibration_burst", p.vibration_burst, "s", 1.0e-3, 100.0);
  require_range("packing.vibration_time_limit", p.vibration_time_limit, "s", 0.0, 1000.0);
  require_range("packing.deposition_time_limit", p.deposition_time_limit, "s", 0.01, 1000.0);
  require_range("packing.settle_time_limit", p.settle_time_limit, "s", 0.01, 1000.0);
  require_range("packing.settle_kinetic_energy", p.settle_kinetic_energy, "J", 1.0e-15, 1.0);
  const int n = p.block_count();
  if (n < 2 || n > 2'000'000)
    throw Error(ErrorCode::invalid_input,
                fmt::format("the box holds n = round((1 - porosity) L H / (w h)) = {} blocks; allowed 2 to 2000000", n));
  validate(p.engine);
}

void validate(const Fidelity& f) {
  if (f.mode != "prism")
    throw Error(ErrorCode::invalid_input,
                fmt::format("fidelity.mode = '{}' is not available; allowed: prism", f.mode));
  require_range("fidelity.time_step", f.time_step, "s", 1.0e-9, 1.0e-2);
  require_range("fidelity.time_step_fraction", f.time_step_fraction, "1", 0.0, 0.7);
  if (f.time_step_fraction != 0.0) require_range("fidelity.time_step_fraction", f.time_step_fraction, "1", 0.01, 0.7);
  require_range("fidelity.shear_rate", f.shear_rate, "m/s", 1.0e-4, 10.0);
  require_range("fidelity.breakage_check_interval", f.breakage_check_interval, "steps", 1, 100000);
  require_range("fidelity.mesh_spacing", f.mesh_spacing, "1 (fraction of w)", 1.0e-3, 1.0);
  require_range("fidelity.sample_interval", f.sample_interval, "m", 1.0e-6, 0.1);
  require_range("fidelity.max_shear_displacement", f.max_shear_displacement, "m", 1.0e-4, 10.0);
  if (f.sample_interval > f.max_shear_displacement)
    throw Error(ErrorCode::invalid_input,
                fmt::format("fidelity.sample_interval = {} m is larger than fidelity.max_shear_displacement = {} m",
                            f.sample_interval, f.max_shear_displacement));
}

void validate(const ShearRunParams& p) {
  validate(p.packing);
  validate(p.engine);
  validate(p.fidelity);
  validate(p.breakage);
  require_range("loading.pressure", p.confining_pressure, "Pa", 0.0, 1.0e8);
  require_range("loading.lid_mass", p.lid_mass, "kg", 1.0e-3, 1.0e4);
  require_range("loading.lid_thickness", p.lid_thickness, "m", 1.0e-3, 1.0);
  require_range("loading.consolidation_time_limit", p.consolidation_time_limit, "s", 0.0, 1000.0);
  require_range("loading.consolidation_min_time", p.consolidation_min_time, "s", 0.0, 1000.0);
  require_range("loading.load_ramp_time", p.consolidation_ramp_time, "s", 0.0, 100.0);
  require_range("loading.lid_rest_velocity", p.lid_rest_velocity, "m/s", 1.0e-9, 10.0);
  require_range("analysis.window", p.analysis_window, "m", 1.0e-4, 10.0);
  require_range("output.snapshot_interval", p.snapshot_interval, "m", 0.0, 10.0);
  if (p.fidelity.max_shear_displacement >= p.packing.box_length)
    throw Error(ErrorCode::invalid_input,
                fmt::format("fidelity.max_shear_displacement = {} m must be below box.length = {} m",
                            p.fidelity.max_shear_displacement, p.packing.box_length));
  if (p.analysis_window > p.fidelity.max_shear_displacement + 1e-12)
    throw Error(ErrorCode::invalid_input,
                fmt::format("analysis.window = {} m is beyond fidelity.max_shear_displacement = {} m",
                            p.analysis_window, p.fidelity.max_shear_displacement));
  if (p.snapshot_interval > 0.0 && p.snapshot_interval < p.fidelity.sample_interval)
    throw Error(ErrorCode::invalid_input,
                fmt::format("output.snapshot_interval = {} m is below fidelity.sample_interval = {} m",
                            p.snapshot_interval, p.fidelity.sample_interval));
}

std::string packing_difference(const PackingParams& a, const PackingParams& b) {
  auto d = [](const char* field, double x, double y) -> std::string {
    return std::memcmp(&x, &y, sizeof x) == 0 ? std::string{} : fmt::format("{}: {} vs {}", field, x, y);
  };
  std::string r;
  auto first = [&](std::string s) { if (r.empty()) r = std::move(s); };
  if (a.size_class != b.size_class) first(fmt::format("particles.size: {} vs {}", a.size_class, b.size_class));
  first(d("particles.width", a.block.width, b.block.width));
  first(d("particles.height", a.block.height, b.block.height));
  first(d("box.thickness", a.block.thickness, b.block.thickness));
  first(d("box.length", a.box_length, b.box_length));
  first(d("box.height", a.box_height, b.box_height));
  if (a.seed != b.seed) first(fmt::format("packing.seed: {} vs {}", a.seed, b.seed));
  first(d("packing.porosity", a.target_porosity, b.target_porosity));
  first(d("packing.porosity_tolerance", a.porosity_tolerance, b.porosity_tolerance));
  first(d("packing.deposition_friction", a.deposition_friction, b.deposition_friction));
  first(d("packing.deposition_damping", a.deposition_damping, b.deposition_damping));
  first(d("packing.vibration_amplitude", a.vibration_amplitude, b.vibration_amplitude));
  first(d("packing.vibration_frequency", a.vibration_frequency, b.vibration_frequency));
  first(d("packing.vibration_burst", a.vibration_burst, b.vibration_burst));
  first(d("packing.vibration_time_limit", a.vibration_time_limit, b.vibration_time_limit));
  first(d("packing.deposition_time_limit", a.deposition_time_limit, b.deposition_time_limit));
  first(d("packing.settle_time_limit", a.settle_time_limit, b.settle_time_limit));
  first(d("packing.settle_kinetic_energy", a.settle_kinetic_energy, b.settle_kinetic_energy));
  // Every engine parameter that shapes the packing (threads and parallel_min_items do not).
  const EngineParams& x = a.engine;
  const EngineParams& y = b.engine;
  first(d("packing material density", x.density, y.density));
  first(d("packing material youngs_modulus", x.youngs_modulus, y.youngs_modulus));
  first(d("packing material plastic_limit", x.plastic_limit, y.plastic_limit));
  first(d("packing material damping_ratio", x.damping_ratio, y.damping_ratio));
  first(d("packing material tangential_stiffness_ratio", x.tangential_stiffness_ratio, y.tangential_stiffness_ratio));
  first(d("packing material friction_particle", x.friction_particle, y.friction_particle));
  first(d("packing material friction_wall", x.friction_wall, y.friction_wall));
  first(d("packing time_step", x.time_step, y.time_step));
  first(d("packing time_step_safety", x.time_step_safety, y.time_step_safety));
  first(d("packing gravity x", x.gravity.x(), y.gravity.x()));
  first(d("packing gravity y", x.gravity.y(), y.gravity.y()));
  first(d("packing global_damping", x.global_damping, y.global_damping));
  first(d("packing neighbour_skin", x.neighbour_skin, y.neighbour_skin));
  return r;
}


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

PorosityMeasurement measure_porosity(const PrismWorld& world, double box_length, double thickness,
                                     double bin_width) {
  require_positive("porosity bin width", bin_width, "m");
  const int bins = std::max(1, static_cast<int>(std::lround(box_length / bin_width)));
  const double dx = box_length / bins;
  std::vector<double> highest(static_cast<std::size_t>(bins), 0.0);
  PorosityMeasurement m;
  const auto& shapes = world.world_shapes();
  for (std::size_t i = 0; i < shapes.size(); ++i) {
    const ConvexPolygon& s = shapes[i];
    m.solid_volume += area(s) * world.thicknesses()[i];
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
  m.porosity = m.surface_height > 0.0 ? 1.0 - m.solid_volume / (box_length * m.surface_height * thickness) : 1.0;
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
  const std::uint64_t chunk = std::max<std::uint64_t>(1, steps_for(0.01, dt));
  const std::uint64_t max_steps = steps_for(time_limit, dt);
  const std::uint64_t min_steps = steps_for(min_time, dt);
  const double n = std::max<double>(1.0, static_cast<double>(world.particle_count()));
  std::uint64_t done = 0;
  while (done < max_steps) {
    const std::uint64_t k = std::min(chunk, max_steps - done);
    world.run(k);
    done += k;
    Progress pr{.phase = phase, .time = world.time(), .porosity = porosity, .steps = world.step_count(),
                .particles = world.particle_count()};
    require_continue(progress, pr);
    if (done >= min_steps && world.kinetic_energy() / n < ke) break;
  }
  return static_cast<double>(done) * dt;
}

}  // namespace

Packing make_packing(const PackingParams& params, const ProgressCallback& progress) {
  validate(params);
  Packing result;
  result.params = params;
  const int n = params.block_count();
  const PackingRegion region = packing_region(params);
  const double L = params.box_length;
  const double t = params.block.thickness;
  const double bin = std::max(params.block.width, params.block.height);
  std::uint64_t steps = 0, particle_steps = 0;

  // 1. Random placement and deposition, under the raised deposition friction.
  std::vector<PackedParticle> particles;
  {
    EngineParams e = params.engine;
    e.friction_particle = params.deposition_friction;
    e.friction_wall = params.deposition_friction;
    e.global_damping = params.deposition_damping;
    PrismWorld world(e);
    add_shear_box(world, L, params.box_height, region.wall_top, 0.0);
    Rng rng(params.seed);
    const int placed = place_random_blocks(world, rng, n, params.block, 0.0, L, 0.0, region.fill_height);
    if (placed < n)
      throw Error(ErrorCode::invalid_input,
                  fmt::format("only {} of {} blocks could be placed without overlap in the {} m long box", placed, n, L));
    // Fall time of the highest block, then until the bed is still.
    const double fall = std::sqrt(2.0 * region.fill_height / std::max(1e-9, -e.gravity.y()));
    result.deposition_time = settle_phase(world, "deposition", fall, params.deposition_time_limit,
                                          params.settle_kinetic_energy, progress);
    result.porosity_after_deposition = measure_porosity(world, L, t, bin).porosity;
    particles = extract_particles(world);
    steps += world.counters().steps;
    particle_steps += world.counters().particle_steps;
  }

  // 2. Vibration at the packing material's own friction, in bursts of whole cycles, each followed
  //    by settling and a porosity measurement, until the target is reached or the time is up.
  EngineParams prep = params.engine;
  prep.friction_particle = params.deposition_friction;
  prep.friction_wall = params.deposition_friction;
  PrismWorld world(prep);
  const ShearBoxWalls walls = add_shear_box(world, L, params.box_height, region.wall_top, 0.0);
  add_particles(world, particles, t);
  const std::uint32_t moving[] = {walls.floor, walls.lower_left, walls.lower_right, walls.lower_flange,
                                  walls.upper_left, walls.upper_right, walls.upper_flange};
  const double dt = params.engine.time_step;
  double porosity = result.porosity_after_deposition;
  // Aim inside the tolerance band, not at its edge: the last settling moves φ a little.
  const double goal = params.target_porosity + 0.5 * params.porosity_tolerance;
  const int cycles_per_burst = std::max(1, static_cast<int>(std::lround(params.vibration_burst * params.vibration_frequency)));
  const std::uint64_t burst_steps =
      std::max<std::uint64_t>(1, static_cast<std::uint64_t>(std::llround(cycles_per_burst / (params.vibration_frequency * dt))));
  while (porosity > goal && result.vibration_time < params.vibration_time_limit) {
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
  // 3. Final settling (also when no vibration was needed).
  result.settle_time += settle_phase(world, "settling", 0.02, params.settle_time_limit,
                                     params.settle_kinetic_energy, progress, porosity);
  const PorosityMeasurement m = measure_porosity(world, L, t, bin);
  result.porosity = m.porosity;
  result.surface_height = m.surface_height;
  result.reached_target = std::abs(m.porosity - params.target_porosity) <= params.porosity_tolerance;
  result.particles = extract_particles(world);
  result.steps = steps + world.counters().steps;
  result.particle_steps = particle_steps + world.counters().particle_steps;
  return result;
}

// ---- the shear test --------------------------------------------------------------------------

namespace {

// A contact law of overlapping rigid blocks holds while overlaps stay small against the blocks.
// Past a quarter of the smaller side of a block (5-6 % is typical of the study's pressures;
// P = 1 MPa against σ_p = 1 MPa reached metres, V / A_c of crushed slivers) the crushed volume
// the law keeps in the overlaps is no longer ice that exists: stop with a clear error rather
// than report numbers from that state.
constexpr double kOverlapLimitFraction = 0.25;

void check_overlap(const PrismWorld& world, double depth, const ShearRunParams& p, const char* phase, double delta) {
  const double limit = kOverlapLimitFraction * std::min(p.packing.block.width, p.packing.block.height);
  if (!(depth <= limit))
    throw Error(ErrorCode::numerical_blowup,
                fmt::format("the largest overlap depth {:.4g} m exceeds a quarter of the blocks' smaller side ({:.4g} m) "
                            "during {} (t = {:.4f} s, δ = {:.4f} m): the contacts are crushed beyond what the contact "
                            "law represents (loading.pressure = {} Pa against material.plastic_limit = {} Pa); "
                            "lower the pressure or raise the plastic limit",
                            depth, limit, phase, world.time(), delta, p.confining_pressure, p.engine.plastic_limit));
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
  const double P = params.confining_pressure;

  EngineParams e = params.engine;
  e.time_step = fid.time_step;
  if (fid.time_step_fraction > 0.0) {
    // The critical step depends on the particles only: measure it on the packing itself.
    PrismWorld probe(e);
    add_particles(probe, packing.particles, t);
    e.time_step = fid.time_step_fraction * probe.critical_time_step();
  }
  BreakageParams breakage = params.breakage;
  breakage.check_interval = fid.breakage_check_interval;
  breakage.mesh_spacing = fid.mesh_spacing;

  PrismWorld world(e);
  const PackingRegion region = packing_region(params.packing);
  const ShearBoxWalls walls = add_shear_box(world, L, H, region.wall_top, fid.max_shear_displacement);
  add_particles(world, packing.particles, t);
  world.set_breakage(breakage);
  result.summary.initial_particles = world.particle_count();

  // The lid, resting on the highest particle point, when there is a confining pressure: with
  // P = 0 there is nothing for it to do (the engine models only what the scene requires).
  int lid = -1;
  const double full_load = P * L * t;  // N at δ = 0 in both load modes
  const double lid_weight = params.lid_mass * -e.gravity.y();
  const double start_load = std::min(full_load, lid_weight);
  if (P > 0.0) {
    double top = 0.0;
    for (const ConvexPolygon& s : world.world_shapes()) top = std::max(top, bounding_box(s).hi.y());
    const ConvexPolygon plate = ConvexPolygon::box(kLidClearance, top, L - kLidClearance, top + params.lid_thickness);
    lid = static_cast<int>(world.add_lid("lid", plate, params.lid_mass, start_load));
    world.set_lid_follow(static_cast<std::uint32_t>(lid), static_cast<int>(walls.upper_left));
    world.set_lid_rotation_free(static_cast<std::uint32_t>(lid), params.lid_rotation == LidRotation::free);
  }
  auto lid_height = [&]() {
    return lid < 0 ? 0.0 : world.boundary(static_cast<std::uint32_t>(lid)).position.y() - 0.5 * params.lid_thickness;
  };

  // Consolidation: the load grows linearly from the lid's own weight to P L t over the ramp
  // time (applied at once, N would drop the lid onto the rubble like a hammer: a 1 kg lid under
  // 138 N starts at 14 g), then holds until the lid (or, without one, the bed) is at rest.
  {
    const double dt = e.time_step;
    const std::uint64_t chunk = std::max<std::uint64_t>(1, steps_for(0.005, dt));
    const std::uint64_t max_steps =
        steps_for(params.consolidation_ramp_time, dt) + steps_for(params.consolidation_time_limit, dt);
    const std::uint64_t ramp_steps = steps_for(params.consolidation_ramp_time, dt);
    const std::uint64_t min_steps = ramp_steps + steps_for(params.consolidation_min_time, dt);
    const double n = static_cast<double>(world.particle_count());
    std::uint64_t done = 0;
    while (done < max_steps) {
      const std::uint64_t k = std::min(chunk, max_steps - done);
      for (std::uint64_t j = 0; j < k; ++j, ++done) {
        if (lid >= 0 && done <= ramp_steps) {
          const double f = ramp_steps == 0 ? 1.0 : static_cast<double>(done + 1) / static_cast<double>(ramp_steps + 1);
          world.set_lid_load(static_cast<std::uint32_t>(lid), start_load + (full_load - start_load) * std::min(1.0, f));
        }
        world.step();
      }
      check_overlap(world, world.max_overlap_depth(), params, "consolidation", 0.0);
      require_continue(progress, Progress{.phase = "consolidation", .time = world.time(),
                                          .max_shear_displacement = fid.max_shear_displacement,
                                          .porosity = packing.porosity, .steps = world.step_count(),
                                          .particles = world.particle_count()});
      if (done < min_steps) continue;
      const bool lid_still = lid < 0 || world.boundary(static_cast<std::uint32_t>(lid)).current_velocity.norm() < params.lid_rest_velocity;
      if (lid_still && world.kinetic_energy() / n < params.packing.settle_kinetic_energy) break;
    }
    result.summary.consolidation_time = static_cast<double>(done) * dt;
  }
  result.summary.lid_height_consolidated = lid_height();
  result.summary.porosity_consolidated =
      measure_porosity(world, L, t, std::max(params.packing.block.width, params.packing.block.height)).porosity;
  result.summary.time_step = e.time_step;
  result.summary.critical_time_step = world.critical_time_step();
  result.summary.shear_start_time = world.time();
  result.summary.breakage_events_before_shearing = world.breakage_events().size();

  // Shearing: the upper half moves at δ̇; samples are interval means over Δδ.
  const std::uint32_t upper[] = {walls.upper_left, walls.upper_right, walls.upper_flange};
  for (std::uint32_t b : upper) world.set_boundary_velocity(b, Vec2(fid.shear_rate, 0.0));
  const double x0 = world.boundary(walls.upper_left).position.x();
  const double dt = e.time_step;
  // Sample k ends at step round((k + 1) Δδ / (δ̇ Δt)): δ stays on the sampling grid to within
  // half a step however Δδ / (δ̇ Δt) rounds.
  const double steps_per_metre = 1.0 / (fid.shear_rate * dt);
  const auto samples = static_cast<std::size_t>(std::ceil(fid.max_shear_displacement / fid.sample_interval - 1e-9));
  auto sample_end_step = [&](std::size_t k) {
    const double target = std::min(fid.max_shear_displacement, static_cast<double>(k + 1) * fid.sample_interval);
    return static_cast<std::uint64_t>(std::llround(target * steps_per_metre));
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
  std::uint64_t shear_steps = 0;
  for (std::size_t k = 0; k < samples; ++k) {
    double sum_s = 0.0, sum_n = 0.0, sum_h = 0.0, sum_r = 0.0, sum_f = 0.0, sum_ke = 0.0, max_ov = 0.0;
    const std::uint64_t end = std::max(shear_steps + 1, sample_end_step(k));
    const std::uint64_t steps_in_sample = end - shear_steps;
    for (; shear_steps < end; ++shear_steps) {
      const double delta = delta_now();
      const double load = normal_load(delta);
      if (lid >= 0) world.set_lid_load(static_cast<std::uint32_t>(lid), load);
      world.set_shear_displacement(delta);
      world.step();
      double fx = 0.0;
      for (std::uint32_t b : upper) fx += world.boundary(b).contact_force.x();
      if (lid >= 0) fx += world.boundary(static_cast<std::uint32_t>(lid)).contact_force.x();
      sum_s += -fx;
      sum_n += lid >= 0 ? load : 0.0;
      sum_h += lid_height();
      sum_r += lid >= 0 ? world.boundary(static_cast<std::uint32_t>(lid)).orientation : 0.0;
      sum_f += -world.boundary(walls.floor).contact_force.y();
      sum_ke += world.kinetic_energy();
      max_ov = std::max(max_ov, world.max_overlap_depth());
    }
    check_overlap(world, max_ov, params, "shearing", delta_now());
    const double m = static_cast<double>(steps_in_sample);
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
  return result;
}

}  // namespace rubble
