// rubble-bench: throughput and memory benchmarks of the DEM step (not a test).
//
//   rubble-bench                      every case
//   rubble-bench --case scale_16000   one case (repeatable); alone, VmHWM is that case's peak
//   rubble-bench --steps-scale 0.05   quick smoke run (all step counts scaled)
//
// Cases
//   bed260_t1, bed260_t2   the shear-box specimen: 260 blocks of 30 x 20 x 40 mm placed at
//                          random over 0.6 x 1.0 m in an open box 0.6 m wide and 1.1 m tall,
//                          settled under global damping (once per process, on one thread), then
//                          loaded into a world with 1 or 2 threads and timed undamped. Both
//                          thread counts time the same state; the engine is bit-identical across
//                          thread counts, so the state hashes after the timed steps agree.
//   bed260_poly_t1         the same settled specimen in polyhedron mode (each block extruded to a
//                          polyhedron, front and back walls at the block thickness), 1 thread;
//                          with bed260_t1 in the same run: the cost ratio polyhedron / prism
//   checkpoint             size, write and read time of a checkpoint of brick beds of 260, 1 300
//                          and 16 000 blocks (docs/hdf5-layout.md, "Checkpoint file")
//   scale_250 ... 16000    jittered brick beds (3 degrees, 1 mm gaps) of exactly N blocks, about
//                          1.5 times as wide as tall, in an open box; collapsed under 5 g, relaxed
//                          under 1 g, then timed undamped: cost per particle-step against N.
//                          On --threads threads (default 1).
//
// Output: one line per case on stdout,
//   bench case=<name> threads=<n> particles=<N> particle_steps_per_s=<x> [key=value ...]
// then `bench case=scaling ...`, `bench case=memory ...` and a human-readable table. The timed
// steps run in ~20 chunks; best_chunk_ns_per_particle_step is the fastest chunk, a figure less
// sensitive to other load on a shared machine than the overall mean.
// Progress goes to stderr.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <memory>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include "rubble/bed.hpp"
#include "rubble/checkpointer.hpp"
#include "rubble/h5io.hpp"
#include "rubble/params.hpp"
#include "rubble/polyhedron_mode.hpp"
#include "rubble/rng.hpp"
#include "rubble/world.hpp"

namespace {

using rubble::PrismWorld;
using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// A field of /proc/self/status in kB (VmHWM, VmRSS), or -1.
long proc_status_kib(const std::string& field) {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind(field + ":", 0) == 0) {
      std::istringstream s(line.substr(field.size() + 1));
      long v = -1;
      s >> v;
      return v;
    }
  }
  return -1;
}

std::uint64_t scaled(std::uint64_t steps, double scale, std::uint64_t minimum) {
  const double s = std::round(static_cast<double>(steps) * scale);
  return std::max<std::uint64_t>(minimum, static_cast<std::uint64_t>(s));
}

struct Options {
  double steps_scale = 1.0;
  std::uint64_t seed = 20240601;
  int scale_threads = 1;
  double max_seconds = 30.0;  // wall-clock cap of one case's timed steps
  std::string state;          // threads_state: a shear run's checkpoint
};

struct Result {
  std::string name;
  int threads = 1;
  std::size_t particles = 0;
  std::uint64_t steps = 0;
  double seconds = 0.0;
  double particle_steps_per_s = 0.0;
  double ns_per_particle_step = 0.0;
  double best_chunk_ns = 0.0;            // ns per particle-step of the fastest of ~20 chunks
  double contacts_per_particle = 0.0;    // active contact pairs per particle (each pair once)
  double candidates_per_particle = 0.0;  // candidate pairs (narrow-phase calls) per particle
  std::uint64_t rebuilds = 0;            // neighbour-list rebuilds during the timed steps
  std::uint64_t settle_steps = 0;
  double settle_seconds = 0.0;
  double ke_per_particle = 0.0;  // J, at the start of the timed steps
  double bed_height = 0.0;       // m, highest particle centre at the start of the timed steps
  double max_depth = 0.0;        // m, deepest overlap (V / A_c) of the last timed step
  double bytes_per_particle = 0.0;
  std::uint64_t hash = 0;  // state hash at the end of the timed steps
  bool settled = false;    // the settling phases ended on their energy thresholds
};

// Times `steps` steps of an already settled world, in chunks, stopping early (and saying so in
// the step count) if the timed steps take longer than `max_seconds`.
template <class W>
void time_steps(W& world, std::uint64_t steps, double max_seconds, Result& r) {
  const std::size_t n = world.particle_count();
  r.particles = n;
  r.ke_per_particle = world.kinetic_energy() / static_cast<double>(std::max<std::size_t>(1, n));
  r.bed_height = 0.0;
  for (const auto& p : world.positions()) r.bed_height = std::max(r.bed_height, p.y());
  const rubble::EngineCounters c0 = world.counters();
  const std::uint64_t chunk = std::max<std::uint64_t>(1, steps / 20);
  r.best_chunk_ns = std::numeric_limits<double>::infinity();
  const auto t0 = Clock::now();
  for (std::uint64_t done = 0; done < steps;) {
    const std::uint64_t k = std::min(chunk, steps - done);
    const auto tc = Clock::now();
    world.run(k);
    r.best_chunk_ns = std::min(r.best_chunk_ns, 1e9 * seconds_since(tc) / static_cast<double>(k * n));
    done += k;
    if (done < steps && seconds_since(t0) > max_seconds) {
      fmt::print(stderr, "[{}] stopped after {} of {} steps: over the {} s cap\n", r.name, done, steps,
                 max_seconds);
      break;
    }
  }
  r.seconds = seconds_since(t0);
  const rubble::EngineCounters& c1 = world.counters();
  const double ps = static_cast<double>(c1.particle_steps - c0.particle_steps);
  r.steps = c1.steps - c0.steps;
  r.particle_steps_per_s = ps / r.seconds;
  r.ns_per_particle_step = 1e9 * r.seconds / ps;
  r.contacts_per_particle = static_cast<double>(c1.contact_evaluations - c0.contact_evaluations) / ps;
  r.candidates_per_particle = static_cast<double>(c1.pair_tests - c0.pair_tests) / ps;
  r.rebuilds = c1.neighbour_rebuilds - c0.neighbour_rebuilds;
  r.bytes_per_particle = static_cast<double>(world.memory_bytes()) / static_cast<double>(n);
  r.hash = world.state_hash();
  r.max_depth = world.max_overlap_depth();
}

void print_case(const Result& r) {
  fmt::print(
      "bench case={} threads={} particles={} particle_steps_per_s={:.0f} ns_per_particle_step={:.1f} "
      "best_chunk_ns_per_particle_step={:.1f} steps={} seconds={:.3f} contacts_per_particle={:.3f} candidates_per_particle={:.3f} rebuilds={} "
      "settle_steps={} settle_s={:.2f} ke_per_particle_j={:.3e} bed_top_m={:.4f} max_depth_m={:.2e} bytes_per_particle={:.0f} "
      "settled={} hash={:016x}\n",
      r.name, r.threads, r.particles, r.particle_steps_per_s, r.ns_per_particle_step, r.best_chunk_ns, r.steps,
      r.seconds,
      r.contacts_per_particle, r.candidates_per_particle, r.rebuilds, r.settle_steps, r.settle_seconds,
      r.ke_per_particle, r.bed_height, r.max_depth, r.bytes_per_particle, r.settled ? 1 : 0, r.hash);
  std::fflush(stdout);
}

const rubble::BlockSpec kBlock{0.030, 0.020, 0.040};

// --- bed260: the shear-box specimen --------------------------------------------------------

// The settled specimen, as plain state: built and settled once per process (on one thread),
// then loaded into a fresh world for every thread count, so that every thread count times
// exactly the same state (the engine is bit-identical across thread counts; the state hash
// at the end of the timed steps is printed to show it).
struct Snapshot {
  double length = 0.0;
  double height = 0.0;
  std::vector<rubble::ConvexPolygon> shapes;  // world coordinates
  std::vector<double> thickness;
  std::vector<rubble::Vec2> velocity;
  std::vector<double> angular_velocity;
  std::uint64_t settle_steps = 0;
  double settle_seconds = 0.0;
  bool settled = false;
};

const Snapshot& specimen(const Options& opt) {
  static std::optional<Snapshot> cache;
  if (cache) return *cache;
  Snapshot snap;
  snap.length = 0.6;
  snap.height = 1.1;
  rubble::EngineParams params;
  params.threads = 1;
  params.time_step = 5.0e-6;
  PrismWorld world(params);
  rubble::add_open_box(world, snap.length, snap.height);
  rubble::Rng rng(opt.seed);
  const int placed = rubble::place_random_blocks(world, rng, 260, kBlock, 0.0, snap.length, 0.0, 1.0);
  fmt::print(stderr, "[bed260] placed {} blocks at random in 0.6 x 1.0 m; settling on 1 thread...\n", placed);
  // A fall from up to 1 m under mild global damping until the bed has come to rest (kinetic
  // energy per particle below 1e-5 J), then stronger damping until it is quiet (1e-7 J, about
  // 3 mm/s; a few blocks balanced on one contact keep toppling slowly, so lower thresholds are
  // not reached). Deterministic: the step counts depend only on the state.
  const auto t0 = Clock::now();
  world.set_global_damping(5.0);
  const rubble::SettleResult s1 = rubble::settle(world, scaled(200000, opt.steps_scale, 200), 1.0e-5, 1000);
  world.set_global_damping(20.0);
  const rubble::SettleResult s2 = rubble::settle(world, scaled(40000, opt.steps_scale, 200), 1.0e-7, 1000);
  snap.settle_steps = world.step_count();
  snap.settle_seconds = seconds_since(t0);
  snap.settled = s1.settled && s2.settled;
  double top = 0.0;
  for (const auto& x : world.positions()) top = std::max(top, x.y());
  fmt::print(stderr, "[bed260] settled: {} + {} steps in {:.1f} s, KE/particle {:.3e} J ({}), top centre at {:.3f} m\n",
             s1.steps, s2.steps, snap.settle_seconds, s2.kinetic_energy / placed,
             s1.settled && s2.settled ? "below thresholds" : "step limit reached", top);
  snap.shapes = world.world_shapes();
  snap.thickness = world.thicknesses();
  snap.velocity = world.velocities();
  snap.angular_velocity = world.angular_velocities();
  cache = std::move(snap);
  return *cache;
}

Result run_bed260(const std::string& name, int threads, const Options& opt) {
  const Snapshot& snap = specimen(opt);
  Result r;
  r.name = name;
  r.threads = threads;
  r.settle_steps = snap.settle_steps;
  r.settle_seconds = snap.settle_seconds;
  r.settled = snap.settled;
  rubble::EngineParams params;
  params.threads = threads;
  params.time_step = 5.0e-6;
  PrismWorld world(params);
  rubble::add_open_box(world, snap.length, snap.height);
  for (std::size_t i = 0; i < snap.shapes.size(); ++i)
    world.add_particle(snap.shapes[i], snap.thickness[i], snap.velocity[i], snap.angular_velocity[i]);
  // The loaded bed has no contact history (tangential springs, plastic volume): let it find it
  // again under damping before the undamped timed steps.
  world.set_global_damping(20.0);
  const auto t0 = Clock::now();
  world.run(scaled(6000, opt.steps_scale, 100));
  world.set_global_damping(0.0);
  fmt::print(stderr, "[{}] loaded the settled bed on {} thread(s), {} warm-up steps in {:.2f} s\n", name,
             threads, world.step_count(), seconds_since(t0));

  const std::uint64_t steps = scaled(40000, opt.steps_scale, 100);
  fmt::print(stderr, "[{}] timing {} steps...\n", name, steps);
  time_steps(world, steps, opt.max_seconds, r);
  return r;
}

// --- bed260_poly_t1: the same settled bed in polyhedron mode ---------------------------------
//
// The settled specimen of bed260, each block extruded to a polyhedron over [0, t], the box's
// walls extruded past it, frictionless front and back walls at z = 0 and z = t (the pseudo-2D box), loaded
// and timed exactly like bed260_t1 on one thread.
Result run_bed260_poly(const std::string& name, const Options& opt) {
  using rubble::Vec3;
  const Snapshot& snap = specimen(opt);
  Result r;
  r.name = name;
  r.threads = 1;
  r.settle_steps = snap.settle_steps;
  r.settle_seconds = snap.settle_seconds;
  r.settled = snap.settled;
  rubble::EngineParams params;
  params.threads = 1;
  params.time_step = 5.0e-6;
  rubble::World<rubble::PolyhedronMode> world(params);
  const double t = kBlock.thickness, w = 0.05, L = snap.length, H = snap.height;
  auto slab = [](double x0, double y0, double x1, double y1, double z0, double z1) {
    return rubble::extruded_polytope(rubble::ConvexPolygon::box(x0, y0, x1, y1), z0, z1);
  };
  world.add_fixed_wall("floor", slab(-w, -w, L + w, 0.0, -w, t + w));
  world.add_fixed_wall("left wall", slab(-w, 0.0, 0.0, H, -w, t + w));
  world.add_fixed_wall("right wall", slab(L, 0.0, L + w, H, -w, t + w));
  // Frictionless, as in the shear box: they stand for prism mode's plane.
  world.set_boundary_friction(world.add_fixed_wall("front wall", slab(-w, -w, L + w, H, -w, 0.0)), 0.0);
  world.set_boundary_friction(world.add_fixed_wall("back wall", slab(-w, -w, L + w, H, t, t + w)), 0.0);
  for (std::size_t i = 0; i < snap.shapes.size(); ++i)
    world.add_particle(rubble::extruded_polytope(snap.shapes[i], 0.0, snap.thickness[i]), snap.thickness[i],
                       Vec3(snap.velocity[i].x(), snap.velocity[i].y(), 0.0), Vec3(0.0, 0.0, snap.angular_velocity[i]));
  world.set_global_damping(20.0);
  const auto t0 = Clock::now();
  world.run(scaled(6000, opt.steps_scale, 100));
  world.set_global_damping(0.0);
  fmt::print(stderr, "[{}] loaded the settled bed in polyhedron mode, {} warm-up steps in {:.2f} s\n", name,
             world.step_count(), seconds_since(t0));
  const std::uint64_t steps = scaled(40000, opt.steps_scale, 100);
  fmt::print(stderr, "[{}] timing {} steps...\n", name, steps);
  time_steps(world, steps, opt.max_seconds, r);
  // How far the blocks left the plane of the box (held by the front and back walls).
  double out = 0.0, tilt = 0.0;
  for (std::size_t i = 0; i < world.particle_count(); ++i) {
    const rubble::Aabb3 b = rubble::bounding_box(world.world_shapes()[i]);
    out = std::max({out, -b.lo.z(), b.hi.z() - snap.thickness[i]});
    tilt = std::max(tilt, world.angular_velocities()[i].head<2>().norm());
  }
  fmt::print(stderr, "[{}] out of the box plane: {:.3g} m at most, |omega_xy| <= {:.3g} rad/s\n", name, out, tilt);
  return r;
}

// --- breakage_overhead: the cost of the breakage check ---------------------------------------
//
// The settled 260-block bed under a lid at P = 11.03 kPa (N = P L t), consolidated; then two
// copies of that state step side by side, in alternating chunks (so that the machine's load
// hits both alike): one without breakage, one with it checked every step at a cohesion high
// enough that nothing breaks (so both do the same contact work). Reported: their throughput
// ratio, and the work the check did (particles checked, candidate planes evaluated).
void run_breakage_overhead(const Options& opt) {
  const Snapshot& snap = specimen(opt);
  rubble::EngineParams params;
  params.threads = 1;
  PrismWorld world(params);
  rubble::add_open_box(world, snap.length, snap.height);
  double top = 0.0;
  for (std::size_t i = 0; i < snap.shapes.size(); ++i) {
    world.add_particle(snap.shapes[i], snap.thickness[i], snap.velocity[i], snap.angular_velocity[i]);
    top = std::max(top, rubble::bounding_box(snap.shapes[i]).hi.y());
  }
  const double pressure = 11.03e3, t = kBlock.thickness;
  const double load = pressure * snap.length * t;
  world.add_lid("lid", rubble::ConvexPolygon{{0.001, top + 0.002}, {snap.length - 0.001, top + 0.002},
                                            {snap.length - 0.001, top + 0.012}, {0.001, top + 0.012}},
                1.0, load);
  world.set_global_damping(20.0);
  const auto t0 = Clock::now();
  world.run(scaled(30000, opt.steps_scale, 200));
  world.set_global_damping(0.0);
  world.run(scaled(2000, opt.steps_scale, 50));
  fmt::print(stderr, "[breakage_overhead] consolidated under N = {:.1f} N in {:.1f} s\n", load, seconds_since(t0));

  // The weakest cohesion of the study's range that breaks nothing over a trial stretch.
  double cohesion = 500e3;
  const std::uint64_t trial = scaled(4000, opt.steps_scale, 50);
  for (;;) {
    PrismWorld probe = world;
    rubble::BreakageParams b;
    b.internal_cohesion = cohesion;
    probe.set_breakage(b);
    probe.run(trial);
    if (probe.breakage_counters().splits == 0) break;
    cohesion *= 2.0;
  }
  PrismWorld off = world;
  PrismWorld on = world;
  rubble::BreakageParams b;
  b.internal_cohesion = cohesion;
  on.set_breakage(b);
  const std::uint64_t chunk = scaled(2000, opt.steps_scale, 20);
  const int chunks = 10;
  double t_off = 0.0, t_on = 0.0;
  for (int k = 0; k < chunks; ++k) {
    auto c0 = Clock::now();
    off.run(chunk);
    t_off += seconds_since(c0);
    c0 = Clock::now();
    on.run(chunk);
    t_on += seconds_since(c0);
  }
  const double steps = static_cast<double>(chunk) * chunks;
  const double n = static_cast<double>(world.particle_count());
  const auto& bc = on.breakage_counters();
  const double checks_per_step = static_cast<double>(bc.particle_checks) / static_cast<double>(bc.passes);
  const double candidates_per_check =
      bc.particle_checks > 0 ? static_cast<double>(bc.candidates) / static_cast<double>(bc.particle_checks) : 0.0;
  fmt::print("bench case=breakage_overhead particles={} ratio_on_off={:.3f} particle_steps_per_s_off={:.0f} "
             "particle_steps_per_s_on={:.0f} cohesion_pa={:.0f} splits={} checks_per_step={:.1f} "
             "candidates_per_check={:.1f} contacts_per_particle={:.2f}\n",
             world.particle_count(), t_off / t_on, n * steps / t_off, n * steps / t_on, cohesion, bc.splits,
             checks_per_step, candidates_per_check, static_cast<double>(on.active_contacts()) / n);
}

// --- scale_N: brick beds of N blocks ----------------------------------------------------------

// A jittered brick bed of exactly `target` blocks, collapsed and relaxed (r.settle_* record it).
// `settle_scale` shortens the settling (the checkpoint case needs a bed in contact, not a
// settled one).
std::unique_ptr<PrismWorld> brick_bed(const std::string& name, int target, const Options& opt, double settle_scale,
                                      Result& r) {
  rubble::EngineParams params;
  params.threads = opt.scale_threads;
  params.time_step = 5.0e-6;
  auto world = std::make_unique<PrismWorld>(params);  // on the heap: 16000 blocks are big

  const double gap = 0.001;
  const double jitter = 3.0 * M_PI / 180.0;
  // Lattice pitch, as place_brick_bed computes it.
  const double dy = kBlock.height + kBlock.width * std::sin(jitter) + gap;
  const double dx = kBlock.width + gap + kBlock.height * std::sin(jitter);
  // Columns for a bed about 1.5 times as wide as tall; as many full rows as fit in the target,
  // then a partial top row (kept in the brick pattern) to hit the target count exactly.
  const int columns = std::max(3, static_cast<int>(std::lround(std::sqrt(1.5 * target * dy / dx))));
  auto full_count = [&](int rows) { return rows * columns - rows / 2; };
  int rows = 1;
  while (full_count(rows + 1) <= target) ++rows;
  const int rest = target - full_count(rows);
  const double length = columns * dx;
  const double bed_height = (rows + (rest > 0 ? 1 : 0)) * dy;
  rubble::add_open_box(*world, length, 1.2 * bed_height + 0.05);
  rubble::Rng rng(opt.seed + static_cast<std::uint64_t>(target));
  int placed = rubble::place_brick_bed(*world, rng, columns, rows, kBlock, 0.0, 0.0, gap, jitter);
  if (rest > 0) {
    const double x0 = (rows % 2 == 0) ? 0.0 : 0.5 * dx;
    placed += rubble::place_brick_bed(*world, rng, rest, 1, kBlock, x0, rows * dy, gap, jitter);
  }
  fmt::print(stderr, "[{}] brick bed {} columns x {} rows (+{} on top) = {} blocks, box {:.3f} x {:.3f} m\n",
             name, columns, rows, rest, placed, length, bed_height);

  // Settling. The lattice has to collapse by its gaps (about 2.5 mm a row), so the top of a tall
  // bed falls tens of centimetres: tens of thousands of steps under 1 g, far too many for the
  // 16000-block case. So the collapse runs under 5 g with mild global damping until the kinetic
  // energy per particle is below 1e-4 J, then the bed relaxes under 1 g with strong damping
  // (100 1/s) until it is below 2e-6 J (or 8000 steps), by when the contact count per particle
  // has come within about 3 % of that of a bed settled fully under 1 g. The timed steps are
  // undamped, under 1 g. Deterministic: the step counts depend only on the state.
  const auto t0 = Clock::now();
  const rubble::Vec2 g = params.gravity;
  world->set_gravity(5.0 * g);
  world->set_global_damping(5.0);
  const rubble::SettleResult s1 =
      rubble::settle(*world, scaled(60000, opt.steps_scale * settle_scale, 100), 1.0e-4, 1000);
  world->set_gravity(g);
  world->set_global_damping(100.0);
  const rubble::SettleResult s2 =
      rubble::settle(*world, scaled(8000, opt.steps_scale * settle_scale, 100), 2.0e-6, 1000);
  world->set_global_damping(0.0);
  r.settled = s1.settled && s2.settled;
  r.particles = static_cast<std::size_t>(placed);
  r.settle_steps = world->step_count();
  r.settle_seconds = seconds_since(t0);
  fmt::print(stderr, "[{}] settled: {} steps (5 g) + {} steps (1 g) in {:.1f} s, KE/particle {:.3e} J ({})\n",
             name, s1.steps, s2.steps, r.settle_seconds, s2.kinetic_energy / placed,
             s1.settled && s2.settled ? "below thresholds" : "step limit reached");
  return world;
}

Result run_scale(const std::string& name, int target, const Options& opt) {
  Result r;
  r.name = name;
  r.threads = opt.scale_threads;
  auto world = brick_bed(name, target, opt, 1.0, r);

  // About the same number of particle-steps for every N (fewer for the largest).
  const std::uint64_t budget = target >= 16000 ? 8'000'000ULL : 12'000'000ULL;
  const std::uint64_t steps = scaled(std::max<std::uint64_t>(50, budget / static_cast<std::uint64_t>(target)),
                                     opt.steps_scale, 20);
  fmt::print(stderr, "[{}] timing {} steps...\n", name, steps);
  time_steps(*world, steps, opt.max_seconds, r);
  return r;
}

// --- threads_N: one thread against two, on the same state -------------------------------------
//
// The brick bed of N blocks (as scale_N), breakage checked every step at c = 250 kPa; two copies
// step side by side in alternating chunks (so that the host's load, which on this shared machine
// changes the second core's speed from minute to minute, hits both alike), one on 1 thread and
// one on 2. Reported: the speed-up, and whether the copies stayed bit-identical.
// Steps copies of `start` on one thread and on two in alternating chunks (`scene_energy`: and
// asks for the kinetic energy after every step, as the shear box's scene does).
void compare_threads(const std::string& name, const PrismWorld& start, std::uint64_t chunk, bool scene_energy) {
  PrismWorld serial = start;
  PrismWorld parallel = start;
  serial.set_threads(1);
  parallel.set_threads(2);
  const int chunks = 10;
  double t1 = 0.0, t2 = 0.0, e1 = 0.0, e2 = 0.0;
  auto advance = [&](PrismWorld& w, double& energy) {
    for (std::uint64_t s = 0; s < chunk; ++s) {
      w.step();
      if (scene_energy) energy += w.kinetic_energy();
    }
  };
  for (int k = 0; k < chunks; ++k) {
    auto c0 = Clock::now();
    advance(serial, e1);
    t1 += seconds_since(c0);
    c0 = Clock::now();
    advance(parallel, e2);
    t2 += seconds_since(c0);
  }
  const double ps = static_cast<double>(start.particle_count()) * static_cast<double>(chunk) * chunks;
  const bool identical = serial.state_hash() == parallel.state_hash() && e1 == e2;
  fmt::print("bench case={} particles={} speedup_2_over_1={:.3f} ns_per_particle_step_t1={:.1f} "
             "ns_per_particle_step_t2={:.1f} identical={} splits={}\n",
             name, start.particle_count(), t1 / t2, 1e9 * t1 / ps, 1e9 * t2 / ps, identical ? 1 : 0,
             serial.breakage_counters().splits - start.breakage_counters().splits);
  // Where the second thread is gained or lost: each part of the timed steps, 1 thread / 2 threads.
  const rubble::StepProfile p1 = serial.profile() - start.profile(), p2 = parallel.profile() - start.profile();
  auto part = [](double x, double y) { return y > 0.0 ? x / y : 0.0; };
  fmt::print("bench case={} part_speedup integrate={:.2f} neighbours={:.2f} contacts={:.2f} forces={:.2f} "
             "breakage_search={:.2f} splits={:.2f} serial_share_t1={:.3f}\n",
             name, part(p1.integrate, p2.integrate), part(p1.neighbours, p2.neighbours), part(p1.contacts, p2.contacts),
             part(p1.forces, p2.forces), part(p1.breakage_search, p2.breakage_search), part(p1.splits, p2.splits),
             (p1.neighbours + p1.forces + p1.splits) / p1.total());
}

void run_threads(const std::string& name, int target, const Options& opt) {
  Result r;
  r.name = name;
  Options one = opt;
  one.scale_threads = 1;
  auto world = brick_bed(name, target, one, 1.0, r);
  rubble::BreakageParams b;
  b.internal_cohesion = 250e3;
  world->set_breakage(b);
  const std::uint64_t chunk = scaled(std::max<std::uint64_t>(20, 600'000ULL / static_cast<std::uint64_t>(target)),
                                     opt.steps_scale, 10);
  compare_threads(name, *world, chunk, false);
}

// --- threads_state: one thread against two on the world of a shear run's checkpoint -----------
//
// The brick beds are built row by row, so that neighbouring blocks have neighbouring indices;
// a deposited packing is not (its blocks were placed at random), and which thread owns which
// block's data decides how much of it moves between the cores every step. This case steps the
// world of a checkpoint (`rubble-sim shear ... --checkpoint F`) with the run's engine and
// breakage parameters, the scene's kinetic energy asked after every step, and the walls moving
// on as they were (no scene: a few hundred steps).
void run_threads_state(const Options& opt) {
  if (opt.state.empty()) throw std::runtime_error("--case threads_state needs --state FILE (a shear run's checkpoint)");
  const rubble::ShearCheckpoint ck = rubble::read_checkpoint(opt.state);
  rubble::EngineParams e = ck.params.engine;
  e.time_step = ck.state.real("run.nominal_time_step");
  e.threads = 1;
  PrismWorld world(e);
  world.load_state(ck.state);
  rubble::BreakageParams b = ck.params.breakage;
  b.check_interval = ck.params.fidelity.breakage_check_interval;
  b.mesh_spacing = ck.params.fidelity.mesh_spacing;
  world.set_breakage(b);
  world.set_fragment_time_step(
      rubble::parse_fragment_time_step(ck.params.fidelity.fragment_time_step, "fidelity.fragment_time_step"));
  const std::uint64_t chunk = scaled(std::max<std::uint64_t>(20, 600'000ULL / world.particle_count()), opt.steps_scale, 10);
  compare_threads(fmt::format("threads_state({}, {})", ck.phase, std::filesystem::path(opt.state).filename().string()),
                  world, chunk, true);
}

// --- checkpoint: size and write/read time of a checkpoint at 260, 1 300 and 16 000 blocks -------
//
// The world's state of a brick bed settled as the scale cases are, as a checkpoint file
// (docs/hdf5-layout.md, "Checkpoint file"): save_state, HDF5 write with its digest, fsync and
// rename; then read back (digest check, decode) and load into a new world, which must step on
// exactly as the original (state hashes after 20 steps). A shear run's checkpoint adds its
// series and snapshots so far (small beside the state without snapshots).
void run_checkpoint_case(const Options& opt) {
  const std::string dir = std::filesystem::temp_directory_path().string();
  for (int n : {260, 1300, 16000}) {
    Result r;
    const std::string name = fmt::format("checkpoint_{}", n);
    auto world = brick_bed(name, n, opt, 1.0, r);
    world->run(10);
    const std::string path = fmt::format("{}/rubble-bench-checkpoint-{}.h5", dir, n);
    double save_s = 1e30, write_s = 1e30, read_s = 1e30;
    std::uintmax_t bytes = 0;
    rubble::ShearCheckpoint ck;
    for (int rep = 0; rep < 3; ++rep) {  // the best of three: a shared machine
      auto t0 = Clock::now();
      rubble::ShearCheckpoint c;
      world->save_state(c.state);
      save_s = std::min(save_s, seconds_since(t0));
      t0 = Clock::now();
      rubble::write_checkpoint(path, c, rubble::CheckpointMeta{});
      write_s = std::min(write_s, seconds_since(t0));
      bytes = std::filesystem::file_size(path);
      t0 = Clock::now();
      ck = rubble::read_checkpoint(path);
      read_s = std::min(read_s, seconds_since(t0));
    }
    PrismWorld copy(world->params());
    copy.load_state(ck.state);
    world->run(20);
    copy.run(20);
    const bool same = world->state_hash() == copy.state_hash();
    // What asking costs: Checkpointer::due() after every step (the default interval of 600 s is
    // never reached here), against the step itself, in the same run.
    rubble::Checkpointer::Options every_600s;
    every_600s.path = path;
    every_600s.every_seconds = 600.0;
    rubble::Checkpointer keeper(every_600s);
    const std::uint64_t calls = 20'000'000;
    std::uint64_t due = 0;
    auto t0 = Clock::now();
    for (std::uint64_t k = 1; k <= calls; ++k) due += keeper.due(k) ? 1 : 0;
    const double due_ns = 1e9 * seconds_since(t0) / static_cast<double>(calls);
    const std::uint64_t steps = std::max<std::uint64_t>(20, 2'000'000 / static_cast<std::uint64_t>(n));
    t0 = Clock::now();
    world->run(steps);
    const double step_ns = 1e9 * seconds_since(t0) / static_cast<double>(steps);
    std::filesystem::remove(path);
    std::size_t pairs = world->pairs().size();
    fmt::print("bench case={} particles={} pairs={} bytes={} bytes_per_particle={:.0f} save_ms={:.2f} "
               "write_ms={:.2f} read_ms={:.2f} resumed_state_equal={} due_ns={:.2f} step_ns={:.0f} "
               "due_over_step={:.2e} write_over_600s={:.2e}\n",
               name, world->particle_count(), pairs, bytes,
               static_cast<double>(bytes) / static_cast<double>(world->particle_count()), 1e3 * save_s, 1e3 * write_s,
               1e3 * read_s, same ? "yes" : "NO", due_ns, step_ns, due_ns / step_ns, (save_s + write_s) / 600.0);
    if (due != 0) fmt::print(stderr, "[{}] {} checkpoints were due\n", name, due);
  }
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"rubble-bench: particle-steps per second and memory of the DEM step"};
  const std::vector<std::string> all = {"bed260_t1", "bed260_t2", "bed260_poly_t1", "breakage_overhead", "scale_250",
                                        "scale_1000", "scale_4000", "scale_16000", "checkpoint", "threads_300",
                                        "threads_700", "threads_1600", "threads_4000"};
  std::vector<std::string> known = all;
  known.push_back("threads_state");  // (needs --state: not in the default set)
  std::vector<std::string> cases;
  Options opt;
  app.add_option("--case", cases, "case to run (repeatable); default: all but threads_state")
      ->check(CLI::IsMember(known));
  app.add_option("--state", opt.state, "threads_state: the checkpoint of a shear run (rubble-sim shear --checkpoint)")
      ->check(CLI::ExistingFile);
  app.add_option("--steps-scale", opt.steps_scale, "multiply every step count (e.g. 0.05 for a smoke run)")
      ->check(CLI::PositiveNumber);
  app.add_option("--threads", opt.scale_threads, "worker threads of the scale_* cases")
      ->check(CLI::Range(1, 256));
  app.add_option("--seed", opt.seed, "seed of the bed builders");
  app.add_option("--max-seconds", opt.max_seconds, "wall-clock cap of one case's timed steps, s")
      ->check(CLI::PositiveNumber);
  CLI11_PARSE(app, argc, argv);
  if (cases.empty()) cases = all;
  // Run in the canonical order, once each.
  std::vector<std::string> selected;
  for (const auto& c : known)
    if (std::find(cases.begin(), cases.end(), c) != cases.end()) selected.push_back(c);

  const long rss_start = proc_status_kib("VmRSS");
  std::vector<Result> results;
  std::optional<long> vmhwm_16000;
  try {
    for (const auto& name : selected) {
      Result r;
      if (name == "breakage_overhead") {
        run_breakage_overhead(opt);
        continue;
      }
      if (name == "checkpoint") {
        run_checkpoint_case(opt);
        continue;
      }
      if (name == "bed260_t1") {
        r = run_bed260(name, 1, opt);
      } else if (name == "threads_state") {
        run_threads_state(opt);
        continue;
      } else if (name.rfind("threads_", 0) == 0) {
        run_threads(name, std::stoi(name.substr(8)), opt);
        continue;
      } else if (name == "bed260_t2") {
        r = run_bed260(name, 2, opt);
      } else if (name == "bed260_poly_t1") {
        r = run_bed260_poly(name, opt);
      } else {
        const int n = std::stoi(name.substr(name.find('_') + 1));
        r = run_scale(name, n, opt);
        if (n == 16000) vmhwm_16000 = proc_status_kib("VmHWM");
      }
      print_case(r);
      results.push_back(r);
    }
  } catch (const std::exception& e) {
    fmt::print(stderr, "rubble-bench: {}\n", e.what());
    return 1;
  }

  auto find = [&](const std::string& name) -> const Result* {
    for (const auto& r : results)
      if (r.name == name) return &r;
    return nullptr;
  };
  const Result* s250 = find("scale_250");
  const Result* s16k = find("scale_16000");
  if (s250 && s16k) {
    fmt::print("bench case=scaling ratio_16000_over_250={:.3f} ns_250={:.1f} ns_16000={:.1f} "
               "ratio_best_chunk={:.3f}\n",
               s16k->ns_per_particle_step / s250->ns_per_particle_step, s250->ns_per_particle_step,
               s16k->ns_per_particle_step, s16k->best_chunk_ns / s250->best_chunk_ns);
  }
  if (s16k && vmhwm_16000) {
    const bool alone = selected.size() == 1;
    fmt::print("bench case=memory particles={} bytes_per_particle={:.0f} vmhwm_kib={} vmhwm_scope={} "
               "vmrss_at_start_kib={}\n",
               s16k->particles, s16k->bytes_per_particle, *vmhwm_16000, alone ? "case" : "whole_process",
               rss_start);
  }

  // Human-readable summary.
  fmt::print("\n{:<12} {:>3} {:>6} {:>14} {:>10} {:>9} {:>9} {:>8} {:>9} {:>9}\n", "case", "thr", "N",
             "p-steps/s", "ns/p-step", "best ns", "contacts", "rebuilds", "B/part", "wall s");
  for (const auto& r : results) {
    fmt::print("{:<12} {:>3} {:>6} {:>14.0f} {:>10.1f} {:>9.1f} {:>9.2f} {:>8} {:>9.0f} {:>9.2f}\n", r.name,
               r.threads, r.particles, r.particle_steps_per_s, r.ns_per_particle_step, r.best_chunk_ns,
               r.contacts_per_particle, r.rebuilds, r.bytes_per_particle, r.seconds);
  }
  if (opt.steps_scale < 1.0)
    fmt::print("note: --steps-scale {} < 1: the beds are not settled, the numbers below are not representative\n",
               opt.steps_scale);
  const Result* t1 = find("bed260_t1");
  const Result* t2 = find("bed260_t2");
  if (t1) fmt::print("target: bed260 on 1 thread >= 1.5e6 particle-steps/s: {:.3g} ({})\n",
                     t1->particle_steps_per_s, t1->particle_steps_per_s >= 1.5e6 ? "met" : "NOT met");
  if (t1 && t2)
    fmt::print("bed260: 2-thread speed-up {:.2f}x, same state after the timed steps: {}\n",
               t2->particle_steps_per_s / t1->particle_steps_per_s,
               t1->steps != t2->steps ? "n/a (different step counts)" : (t1->hash == t2->hash ? "yes" : "NO"));
  const Result* poly = find("bed260_poly_t1");
  if (poly) fmt::print("target: bed260 in polyhedron mode on 1 thread >= 3.4e5 particle-steps/s: {:.3g} ({})\n",
                       poly->particle_steps_per_s, poly->particle_steps_per_s >= 3.4e5 ? "met" : "NOT met");
  if (poly && t1)
    fmt::print("bench case=mode_cost ratio_polyhedron_over_prism={:.2f} prism_ns={:.1f} polyhedron_ns={:.1f} "
               "contacts_prism={:.3f} contacts_polyhedron={:.3f}\n",
               poly->ns_per_particle_step / t1->ns_per_particle_step, t1->ns_per_particle_step,
               poly->ns_per_particle_step, t1->contacts_per_particle, poly->contacts_per_particle);
  if (s250 && s16k) {
    const double ratio = s16k->ns_per_particle_step / s250->ns_per_particle_step;
    fmt::print("target: ns/particle-step 16000 / 250 <= 1.5: {:.2f} ({})\n", ratio, ratio <= 1.5 ? "met" : "NOT met");
  }
  if (s16k && vmhwm_16000)
    fmt::print("memory: {:.0f} B/particle (target <= 2048), VmHWM {} KiB ({})\n", s16k->bytes_per_particle,
               *vmhwm_16000, selected.size() == 1 ? "this case alone" : "whole process peak, all cases");
  return 0;
}
