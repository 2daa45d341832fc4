// The shear test (docs/model.md, "Shear test"): release, lid, consolidation, shearing, the
// δ-sampled series and the summary, as a computation that can stop after any step and go on from
// a checkpoint (docs/engine.md, "Checkpoints"). The box and the packing: shear_box.cpp.
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>

#include <fmt/format.h>

#include "rubble/config.hpp"
#include "rubble/error.hpp"
#include "rubble/scene_fields.hpp"
#include "rubble/shear_box.hpp"
#include "rubble/state_archive.hpp"
#include "parallel.hpp"
#include "shear_box_detail.hpp"

namespace rubble {

using namespace detail;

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

template <class W>
void check_overlap(const W& world, double depth, const ShearRunParams& p, const char* phase, double delta) {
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
template <class Mode>
std::vector<double> mean_stresses(const World<Mode>& world, std::uint64_t& contacts_visited) {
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
    if constexpr (Mode::dim == 2) {
      const double a = area(world.world_shapes()[i]);
      p[i] = -0.5 * trace[i] / (a * world.thicknesses()[i]);
    } else {
      p[i] = -trace[i] / (3.0 * Mode::measure(world.world_shapes()[i]));  // tr σ / 3 in 3D
    }
  }
  return p;
}

// Polyhedron mode: a shape's outline on the box plane (what prism mode stores; the bodies
// themselves go into ParticleSnapshot::solid).
ConvexPolygon box_plane_outline(const Polytope& s) {
  return project_outline(to_polyhedron(s), BasePlane::from_normal(Vec3::UnitZ()));
}
double angle_about_z(const Eigen::Quaterniond& q) { return 2.0 * std::atan2(q.z(), q.w()); }
double angle_about_z(double angle) { return angle; }

// The bodies in 3D: state, orientation and each polytope's corners and face loops as placed.
void take_solids(const World<PolyhedronMode>& world, ParticleSnapshot::Solid& out) {
  const std::size_t n = world.particle_count();
  out.position = world.positions();
  out.velocity = world.velocities();
  out.angular_velocity = world.angular_velocities();
  out.orientation.reserve(n);
  for (const Eigen::Quaterniond& q : world.orientations()) out.orientation.push_back({q.w(), q.x(), q.y(), q.z()});
  out.vertex_offset.assign(1, 0);
  out.face_offset.assign(1, 0);
  out.loop_offset.assign(1, 0);
  for (const Polytope& p : world.world_shapes()) {
    const auto first = static_cast<std::uint32_t>(out.vertices.size());
    out.vertices.insert(out.vertices.end(), p.vertices.begin(), p.vertices.end());
    for (int f = 0; f < p.face_count(); ++f) {
      for (std::uint16_t k = p.face_start[f]; k < p.face_start[f + 1]; ++k) out.loop.push_back(first + p.face_vertex[k]);
      out.loop_offset.push_back(static_cast<std::uint32_t>(out.loop.size()));
    }
    out.vertex_offset.push_back(static_cast<std::uint32_t>(out.vertices.size()));
    out.face_offset.push_back(static_cast<std::uint32_t>(out.loop_offset.size() - 1));
  }
}

// Snapshot work is counted in the summary: none of it happens when snapshots are off.
// Polyhedron mode: positions, velocities and outlines on the box plane, ω about z, and the
// bodies in 3D (`solid`); the front and back walls (which lie outside the specimen's thickness)
// are left out.
template <class Mode>
ParticleSnapshot take_snapshot(const World<Mode>& world, double delta, ShearRunSummary& work, double box_thickness) {
  ParticleSnapshot s;
  s.shear_displacement = delta;
  s.time = world.time();
  const std::size_t n = world.particle_count();
  s.id = world.ids();
  s.generation = world.generations();
  if constexpr (Mode::dim == 2) {
    s.position = world.positions();
    s.velocity = world.velocities();
    s.angular_velocity = world.angular_velocities();
  } else {
    for (std::size_t i = 0; i < n; ++i) {
      s.position.push_back(world.positions()[i].template head<2>());
      s.velocity.push_back(world.velocities()[i].template head<2>());
      s.angular_velocity.push_back(world.angular_velocities()[i].z());
    }
    take_solids(world, s.solid);
  }
  s.mean_stress = mean_stresses(world, work.snapshot_contacts);
  ++work.snapshots;
  work.snapshot_particles += n;
  s.vertex_offset.reserve(n + 1);
  s.vertex_offset.push_back(0);
  for (const auto& shape : world.world_shapes()) {
    if constexpr (Mode::dim == 2) {
      s.vertices.insert(s.vertices.end(), shape.begin(), shape.end());
    } else {
      const ConvexPolygon outline = box_plane_outline(shape);
      s.vertices.insert(s.vertices.end(), outline.begin(), outline.end());
    }
    s.vertex_offset.push_back(static_cast<std::uint32_t>(s.vertices.size()));
  }
  s.boundary_offset.push_back(0);
  for (const auto& b : world.boundaries()) {
    if constexpr (Mode::dim == 2) {
      s.boundary_vertices.insert(s.boundary_vertices.end(), b.world_shape.begin(), b.world_shape.end());
    } else {
      const Aabb3 box = bounding_box(b.world_shape);
      if (box.hi.z() <= 0.0 || box.lo.z() >= box_thickness) continue;  // front, back
      const ConvexPolygon outline = box_plane_outline(b.world_shape);
      s.boundary_vertices.insert(s.boundary_vertices.end(), outline.begin(), outline.end());
    }
    s.boundary_offset.push_back(static_cast<std::uint32_t>(s.boundary_vertices.size()));
  }
  return s;
}

// The events of polyhedron mode in the pseudo-2D box, as the run file stores them: points and
// normals on the box plane.
std::vector<BreakageEvent<PrismMode>> box_plane_events(const std::vector<BreakageEvent<PolyhedronMode>>& events) {
  std::vector<BreakageEvent<PrismMode>> out;
  out.reserve(events.size());
  for (const auto& e : events) {
    BreakageEvent<PrismMode> f;
    f.time = e.time;
    f.shear_displacement = e.shear_displacement;
    f.parent_id = e.parent_id;
    f.parent_generation = e.parent_generation;
    f.fragment_ids[0] = e.fragment_ids[0];
    f.fragment_ids[1] = e.fragment_ids[1];
    f.plane_point = e.plane_point.head<2>();
    f.plane_end = e.plane_end.head<2>();
    f.plane_normal = e.plane_normal.head<2>();
    f.shear_stress = e.shear_stress;
    f.normal_stress = e.normal_stress;
    f.failure = e.failure;
    f.contact_particle = e.contact_particle;
    f.contact_boundary = e.contact_boundary;
    out.push_back(f);
  }
  return out;
}

// ---- the shear test, phase by phase (run_shear_test) --------------------------------------

// The engine parameters of the run: its material, and Δt from the fidelity (a fraction of the
// critical step is measured on the packing itself: it depends on the particles only).
template <class Mode>
EngineParams run_engine_params(const Packing& packing, const ShearRunParams& params) {
  const Fidelity& fid = params.fidelity;
  EngineParams e = params.engine;
  e.time_step = fid.time_step;
  if (fid.time_step_fraction > 0.0) {
    World<Mode> probe(e);
    add_particles(probe, packing.particles, params.packing.block.thickness);
    e.time_step = fid.time_step_fraction * probe.critical_time_step();
  }
  return e;
}

enum class Phase : int { release = 0, consolidation = 1, shearing = 2, done = 3 };

const char* phase_name(Phase p) {
  switch (p) {
    case Phase::release: return "release";
    case Phase::consolidation: return "consolidation";
    case Phase::shearing: return "shearing";
    case Phase::done: return "done";
  }
  return "?";
}

// What the phases keep between two steps: the loop variables of release, consolidation and
// shearing, made explicit so that a checkpoint holds them (the run.* columns).
struct RunState {
  Phase phase = Phase::release;
  double t0 = 0.0;                  // simulated time at the start of the phase, s
  bool in_chunk = false;            // release, consolidation: inside a chunk of steps
  std::uint64_t chunk_left = 0;     // release: steps left in the chunk
  double chunk_end = 0.0;           // consolidation: end of the chunk, s after t0
  double speed = 0.0;               // release: largest point speed at the last chunk's end, m/s
  double consolidation_particles = 0.0;  // particles when consolidation began (its KE measure)
  // Shearing.
  double x0 = 0.0;                  // x of the upper left wall at δ = 0, m
  double shear_t0 = 0.0;            // s
  double next_snapshot = 0.0;       // m
  std::uint64_t sample = 0;         // the sample being accumulated
  bool in_sample = false;
  double sum_s = 0.0, sum_n = 0.0, sum_h = 0.0, sum_r = 0.0, sum_f = 0.0, sum_ke = 0.0, max_ov = 0.0, span = 0.0;
};

// Every member of RunState as (column, member), reals and integers apart.
template <class State, class Real, class Int>
void for_each_run_value(State& s, Real real, Int integer) {
  real("t0", s.t0);
  real("chunk_end", s.chunk_end);
  real("speed", s.speed);
  real("consolidation_particles", s.consolidation_particles);
  real("x0", s.x0);
  real("shear_t0", s.shear_t0);
  real("next_snapshot", s.next_snapshot);
  real("sum_s", s.sum_s);
  real("sum_n", s.sum_n);
  real("sum_h", s.sum_h);
  real("sum_r", s.sum_r);
  real("sum_f", s.sum_f);
  real("sum_ke", s.sum_ke);
  real("max_ov", s.max_ov);
  real("span", s.span);
  integer("chunk_left", s.chunk_left);
  integer("sample", s.sample);
  integer("in_chunk", s.in_chunk);
  integer("in_sample", s.in_sample);
}

// Snapshots as result.snapshot.K.* columns.
void put_snapshots(StateArchive& a, const std::vector<ParticleSnapshot>& snapshots) {
  a.put_int("result.snapshot_count", static_cast<std::int64_t>(snapshots.size()));
  for (std::size_t k = 0; k < snapshots.size(); ++k) {
    const ParticleSnapshot& s = snapshots[k];
    const std::string p = fmt::format("result.snapshot.{}.", k);
    a.put_real(p + "shear_displacement", s.shear_displacement);
    a.put_real(p + "time", s.time);
    a.put_int_rows(p + "id", s.id);
    a.put_int_rows(p + "generation", s.generation);
    a.put_rows(p + "position", s.position);
    a.put_rows(p + "velocity", s.velocity);
    a.put_rows(p + "angular_velocity", s.angular_velocity);
    a.put_rows(p + "mean_stress", s.mean_stress);
    a.put_int_rows(p + "vertex_offset", s.vertex_offset);
    a.put_rows(p + "vertices", s.vertices);
    a.put_rows(p + "boundary_vertices", s.boundary_vertices);
    a.put_int_rows(p + "boundary_offset", s.boundary_offset);
  }
}

std::vector<ParticleSnapshot> get_snapshots(const StateArchive& a) {
  std::vector<ParticleSnapshot> out(static_cast<std::size_t>(a.integer("result.snapshot_count")));
  for (std::size_t k = 0; k < out.size(); ++k) {
    ParticleSnapshot& s = out[k];
    const std::string p = fmt::format("result.snapshot.{}.", k);
    s.shear_displacement = a.real(p + "shear_displacement");
    s.time = a.real(p + "time");
    s.id = a.int_rows<std::uint64_t>(p + "id");
    s.generation = a.int_rows<int>(p + "generation");
    s.position = a.rows<Vec2>(p + "position");
    s.velocity = a.rows<Vec2>(p + "velocity");
    s.angular_velocity = a.rows<double>(p + "angular_velocity");
    s.mean_stress = a.rows<double>(p + "mean_stress");
    s.vertex_offset = a.int_rows<std::uint32_t>(p + "vertex_offset");
    s.vertices = a.rows<Vec2>(p + "vertices");
    s.boundary_vertices = a.rows<Vec2>(p + "boundary_vertices");
    s.boundary_offset = a.int_rows<std::uint32_t>(p + "boundary_offset");
  }
  return out;
}

void put_series(StateArchive& a, const ShearSeries& series) {
  for_each_series(series, [&](const char* name, const char*, const char*, const auto& values) {
    using T = typename std::remove_cvref_t<decltype(values)>::value_type;
    if constexpr (std::is_floating_point_v<T>)
      a.put_rows(std::string("result.series.") + name, values);
    else
      a.put_int_rows(std::string("result.series.") + name, values);
  });
}

ShearSeries get_series(const StateArchive& a) {
  ShearSeries series;
  for_each_series(series, [&](const char* name, const char*, const char*, auto& values) {
    using T = typename std::remove_cvref_t<decltype(values)>::value_type;
    const std::string column = std::string("result.series.") + name;
    if constexpr (std::is_floating_point_v<T>)
      values = a.rows<T>(column);
    else
      values = a.int_rows<T>(column);
  });
  const std::size_t n = series.shear_displacement.size();
  for_each_series(series, [&](const char* name, const char*, const char*, const auto& values) {
    a.require_rows(std::string("result.series.") + name, n, values.size());
  });
  return series;
}

void put_summary(StateArchive& a, const ShearRunSummary& summary) {
  for_each_summary_value(summary, [&](const char* name, const char*, const auto& value) {
    using T = std::remove_cvref_t<decltype(value)>;
    if constexpr (std::is_floating_point_v<T>)
      a.put_real(std::string("result.summary.") + name, value);
    else
      a.put_int(std::string("result.summary.") + name, static_cast<std::int64_t>(value));
  });
  a.put_text("result.summary.fragment_time_step", summary.fragment_time_step);
}

ShearRunSummary get_summary(const StateArchive& a) {
  ShearRunSummary summary;
  for_each_summary_value(summary, [&](const char* name, const char*, auto& value) {
    using T = std::remove_cvref_t<decltype(value)>;
    if constexpr (std::is_floating_point_v<T>)
      value = a.real(std::string("result.summary.") + name);
    else
      value = static_cast<T>(a.integer(std::string("result.summary.") + name));
  });
  summary.fragment_time_step = a.text("result.summary.fragment_time_step");
  return summary;
}

// The shear test as a computation that can stop between any two steps and go on from a
// checkpoint: release (the packing comes to rest at the run's material), the lid, consolidation,
// shearing, the summary. Each phase's loop lives in prepare_*() (what happens before a step,
// including the phase's end) and after_step() (what happens after it); their variables are
// RunState's. Written for both modes; polyhedron mode (the pseudo-2D box with front and back
// walls) has no checkpoints yet.
template <class Mode>
class ShearTest {
 public:
  // A new run from its packing.
  static ShearTest start(const Packing& packing, const ShearRunParams& params, const ProgressCallback* progress) {
    ShearTest t(params, run_engine_params<Mode>(packing, params), progress);
    const double L = params.packing.box_length;
    const PackingRegion region = packing_region(params.packing);
    if constexpr (Mode::dim == 2) {
      t.walls_ = add_shear_box(t.world_, L, params.packing.box_height, region.wall_top);
    } else {
      t.walls_ = add_shear_box(t.world_, L, params.packing.box_height, region.wall_top, params.packing.box_thickness());
    }
    add_particles(t.world_, packing.particles, params.packing.block.thickness);
    t.configure_breakage();
    t.porosity_ = packing.porosity;
    t.result_.summary.fragment_time_step = params.fidelity.fragment_time_step;
    t.result_.summary.initial_particles = t.world_.particle_count();
    t.st_.phase = Phase::release;
    t.st_.t0 = t.world_.time();
    return t;
  }

  // The run a checkpoint was taken from, as it was after that step.
  static ShearTest restore(const ShearCheckpoint& ck, const ShearRunParams& params, const ProgressCallback* progress) {
    const StateArchive& a = ck.state;
    EngineParams e = params.engine;
    e.time_step = a.real("run.nominal_time_step");
    ShearTest t(params, e, progress);
    t.world_.load_state(a);
    t.configure_breakage();
    const auto w = a.ints("run.walls");
    a.require_rows("run.walls", 8, w.size());
    t.walls_ = ShearBoxWalls{.floor = static_cast<std::uint32_t>(w[0]), .lower_left = static_cast<std::uint32_t>(w[1]),
                             .lower_right = static_cast<std::uint32_t>(w[2]), .lower_flange = static_cast<std::uint32_t>(w[3]),
                             .upper_left = static_cast<std::uint32_t>(w[4]), .upper_right = static_cast<std::uint32_t>(w[5]),
                             .upper_flange = static_cast<std::uint32_t>(w[6]), .top = a.real("run.walls_top")};
    t.lid_ = static_cast<int>(w[7]);
    const auto nb = t.world_.boundaries().size();
    for (std::size_t k = 0; k < w.size(); ++k)
      if (w[k] >= static_cast<std::int64_t>(nb) || w[k] < (k == 7 ? -1 : 0))  // [7], the lid, may be -1: none
        throw Error(ErrorCode::invalid_input, fmt::format("the checkpoint names boundary {} of {}", w[k], nb));
    t.porosity_ = a.real("run.packing_porosity");
    const auto phase = a.integer("run.phase");
    if (phase < 0 || phase > static_cast<int>(Phase::shearing))
      throw Error(ErrorCode::invalid_input, fmt::format("the checkpoint's phase {} is not a phase of a run", phase));
    t.st_.phase = static_cast<Phase>(phase);
    for_each_run_value(
        t.st_, [&](const char* name, double& v) { v = a.real(std::string("run.") + name); },
        [&](const char* name, auto& v) { v = static_cast<std::remove_cvref_t<decltype(v)>>(a.integer(std::string("run.") + name)); });
    t.result_.series = get_series(a);
    t.result_.snapshots = get_snapshots(a);
    t.result_.summary = get_summary(a);
    return t;
  }

  ShearRunResult run(const ShearRunControl& control) {
    detail::Lap lap;
    StepProfile scene, start = world_.profile();
    const std::uint64_t start_steps = world_.counters().particle_steps;
    bool shearing = st_.phase == Phase::shearing || st_.phase == Phase::done;
    StepProfile at_shear_start = start;
    std::uint64_t steps_at_shear_start = start_steps;
    for (;;) {
      while (st_.phase != Phase::done && !prepare_step()) {
      }
      if (!shearing && (st_.phase == Phase::shearing || st_.phase == Phase::done)) {
        shearing = true;
        at_shear_start = world_.profile();
        at_shear_start.scene = scene.scene;
        steps_at_shear_start = world_.counters().particle_steps;
      }
      scene.scene += lap();
      if (st_.phase == Phase::done) break;
      world_.step();
      lap();
      after_step();
      if constexpr (Mode::dim == 2) {
        if (control.checkpoint_due && control.checkpoint && control.checkpoint_due(world_.step_count()))
          control.checkpoint(checkpoint());
      }
      scene.scene += lap();
    }
    summarise();
    StepProfile end = world_.profile();
    end.scene = scene.scene;
    result_.profile.before_shearing = at_shear_start - start;
    result_.profile.shearing = end - at_shear_start;
    result_.profile.particle_steps_before_shearing = steps_at_shear_start - start_steps;
    result_.profile.particle_steps_shearing = world_.counters().particle_steps - steps_at_shear_start;
    return std::move(result_);
  }

  ShearCheckpoint checkpoint() const {
    ShearCheckpoint ck;
    ck.params = params_;
    ck.phase = phase_name(st_.phase);
    ck.steps = world_.step_count();
    ck.time = world_.time();
    ck.shear_displacement = st_.phase == Phase::shearing ? delta_now() : 0.0;
    ck.particles = world_.particle_count();
    ck.breakage_events = world_.breakage_events().size();
    StateArchive& a = ck.state;
    world_.save_state(a);
    a.put_real("run.nominal_time_step", nominal_time_step_);
    a.put_ints("run.walls", {walls_.floor, walls_.lower_left, walls_.lower_right, walls_.lower_flange, walls_.upper_left,
                             walls_.upper_right, walls_.upper_flange, lid_});
    a.put_real("run.walls_top", walls_.top);
    a.put_real("run.packing_porosity", porosity_);
    a.put_int("run.phase", static_cast<int>(st_.phase));
    for_each_run_value(
        st_, [&](const char* name, const double& v) { a.put_real(std::string("run.") + name, v); },
        [&](const char* name, const auto& v) { a.put_int(std::string("run.") + name, static_cast<std::int64_t>(v)); });
    put_series(a, result_.series);
    put_snapshots(a, result_.snapshots);
    put_summary(a, result_.summary);
    return ck;
  }

 private:
  ShearTest(const ShearRunParams& params, const EngineParams& e, const ProgressCallback* progress)
      : params_(params), world_(e), nominal_time_step_(e.time_step), progress_(progress) {
    result_.params = params;
    const double L = params.packing.box_length;
    const double t = params.packing.box_thickness();
    overlap_limit_ = kOverlapLimitFraction * std::min(params.packing.block.width, params.packing.block.height);
    full_load_ = params.confining_pressure * L * t;
    start_load_ = std::min(full_load_, params.lid_mass * -e.gravity.y());
  }

  void configure_breakage() {
    BreakageParams breakage = params_.breakage;
    breakage.check_interval = params_.fidelity.breakage_check_interval;
    breakage.mesh_spacing = params_.fidelity.mesh_spacing;
    world_.set_breakage(breakage);
    world_.set_fragment_time_step(
        parse_fragment_time_step(params_.fidelity.fragment_time_step, "fidelity.fragment_time_step"));
  }

  void report(const char* phase, double delta = 0.0, double max_delta = 0.0) const {
    if (progress_ == nullptr) return;
    require_continue(*progress_, Progress{.phase = phase, .time = world_.time(), .shear_displacement = delta,
                                          .max_shear_displacement = max_delta, .porosity = porosity_,
                                          .steps = world_.step_count(), .particles = world_.particle_count(),
                                          .breakage_events = world_.breakage_events().size()});
  }

  double lid_height() const {
    return lid_ < 0 ? 0.0
                    : world_.boundary(static_cast<std::uint32_t>(lid_)).position.y() - 0.5 * params_.lid_thickness;
  }
  double delta_now() const { return world_.boundary(walls_.upper_left).position.x() - st_.x0; }

  // Before a step: true to take it now; false when the phase ended (st_.phase moved on).
  bool prepare_step() {
    switch (st_.phase) {
      case Phase::release: return prepare_release();
      case Phase::consolidation: return prepare_consolidation();
      case Phase::shearing: return prepare_shearing();
      case Phase::done: return false;
    }
    return false;
  }

  void after_step() {
    if (st_.phase == Phase::consolidation) {
      if (world_.max_overlap_depth() > overlap_limit_)
        check_overlap(world_, world_.max_overlap_depth(), params_, "consolidation", 0.0);
    } else if (st_.phase == Phase::shearing) {
      after_shear_step();
    }
  }

  // Release: the packing comes to rest at the run's own material (breakage active) before the
  // lid is placed, in chunks of 0.01 s until no particle point moves faster than
  // packing.rest_speed (after at least 0.02 s). A packing made with the same material is at
  // rest already and this takes 0.02 s; another material (the E = 10 GPa case) rebalances its
  // overlaps here. Time-based, so a Δt lowered by the adaptive fragment rule changes nothing.
  bool prepare_release() {
    const double limit = params_.packing.settle_time_limit;
    for (;;) {
      const double dt = world_.time_step();
      const double elapsed = world_.time() - st_.t0;
      if (!st_.in_chunk) {
        if (!(elapsed < limit - 0.5 * dt)) {
          // Still moving at the limit. A bed that broke under its own weight at the run's
          // material (a weak one: at c = 10 kPa the 315 small blocks of seed 1 break 1 178 times
          // in the first 0.57 s, and the fragments still creep at 1 mm/s 1.4 s later) is what
          // the experiment starts from: it goes on to the lid as it is, its release_time the
          // limit. A bed that keeps moving without having broken is an error.
          const auto& events = world_.breakage_events();
          if (!events.empty()) {
            begin_consolidation(elapsed);
            return false;
          }
          throw Error(ErrorCode::numerical_blowup,
                      fmt::format("the packing did not come to rest at the run's material within "
                                  "packing.settle_time_limit = {} s: a particle still moves at {:.3g} m/s, above "
                                  "packing.rest_speed = {} m/s{}",
                                  limit, st_.speed, params_.packing.rest_speed,
                                  events.empty() ? std::string(" (nothing broke)")
                                                 : fmt::format(" (the last of {} breakage events at t = {:.3f} s)",
                                                               events.size(), events.back().time)));
        }
        st_.chunk_left = std::max<std::uint64_t>(1, steps_for(std::min(0.01, limit - elapsed), dt));
        st_.in_chunk = true;
      }
      if (st_.chunk_left > 0) {
        --st_.chunk_left;
        return true;
      }
      st_.in_chunk = false;
      report("release");
      st_.speed = largest_point_speed(world_);
      if (elapsed >= 0.02 - 0.5 * dt && st_.speed < params_.packing.rest_speed) {
        begin_consolidation(elapsed);
        return false;
      }
    }
  }

  void begin_consolidation(double release_time) {
    result_.summary.release_time = release_time;
    place_lid();
    st_.phase = Phase::consolidation;
    st_.t0 = world_.time();
    st_.in_chunk = false;
    st_.consolidation_particles = static_cast<double>(world_.particle_count());
  }

  // The lid, resting on the highest particle point, when there is a confining pressure: with
  // P = 0 there is nothing for it to do (the engine models only what the scene requires).
  void place_lid() {
    const double L = params_.packing.box_length;
    if (!(params_.confining_pressure > 0.0)) return;
    double top = 0.0;
    for (const auto& s : world_.world_shapes()) top = std::max(top, bounding_box(s).hi.y());
    const ConvexPolygon plate = ConvexPolygon::box(kLidClearance, top, L - kLidClearance, top + params_.lid_thickness);
    if constexpr (Mode::dim == 2) {
      lid_ = static_cast<int>(world_.add_lid("lid", plate, params_.lid_mass, start_load_));
    } else {
      const double t = params_.packing.box_thickness();
      lid_ = static_cast<int>(world_.add_lid("lid", extruded_polytope(plate, 0.0, t), params_.lid_mass, start_load_));
    }
    world_.set_lid_follow(static_cast<std::uint32_t>(lid_), static_cast<int>(walls_.upper_left));
    world_.set_lid_rotation_free(static_cast<std::uint32_t>(lid_), params_.lid_rotation == LidRotation::free);
  }

  // Consolidation: the load grows linearly from the lid's own weight to P L t over the ramp time
  // (applied at once, N would drop the lid onto the rubble like a hammer: a 1 kg lid under 138 N
  // starts at 14 g), then holds until the lid (or, without one, the bed) is at rest; checked in
  // chunks of 0.005 s. Time-based throughout: the adaptive fragment rule may lower Δt on the way.
  bool prepare_consolidation() {
    const double ramp = params_.consolidation_ramp_time;
    const double end = ramp + params_.consolidation_time_limit;
    const double min_end = ramp + params_.consolidation_min_time;
    for (;;) {
      const double dt = world_.time_step();
      if (!st_.in_chunk) {
        if (!(world_.time() - st_.t0 < end - 0.5 * dt)) {
          end_consolidation();
          return false;
        }
        st_.chunk_end = std::min(world_.time() - st_.t0 + 0.005, end);
        st_.in_chunk = true;
      }
      if (world_.time() - st_.t0 < st_.chunk_end - 0.5 * dt) {
        if (lid_ >= 0 && world_.time() - st_.t0 < ramp + dt) {
          // N at the end of this step.
          const double f = ramp <= 0.0 ? 1.0 : std::min(1.0, (world_.time() - st_.t0 + dt) / ramp);
          world_.set_lid_load(static_cast<std::uint32_t>(lid_), start_load_ + (full_load_ - start_load_) * f);
        }
        return true;
      }
      st_.in_chunk = false;
      check_overlap(world_, world_.max_overlap_depth(), params_, "consolidation", 0.0);
      report("consolidation", 0.0, params_.fidelity.max_shear_displacement);
      if (world_.time() - st_.t0 < min_end - 0.5 * dt) continue;
      const bool lid_still = lid_ < 0 || world_.boundary(static_cast<std::uint32_t>(lid_)).current_velocity.norm() <
                                             params_.lid_rest_velocity;
      if (lid_still && world_.kinetic_energy() / st_.consolidation_particles < params_.packing.settle_kinetic_energy) {
        end_consolidation();
        return false;
      }
    }
  }

  // The specimen as consolidated, then shearing starts: the upper half moves at δ̇.
  void end_consolidation() {
    const double L = params_.packing.box_length;
    const double t = params_.packing.box_thickness();
    ShearRunSummary& sum = result_.summary;
    sum.consolidation_time = world_.time() - st_.t0;
    sum.lid_height_consolidated = lid_height();
    sum.porosity_consolidated =
        measure_porosity(world_, L, t, std::max(params_.packing.block.width, params_.packing.block.height)).porosity;
    sum.time_step = nominal_time_step_;  // the nominal Δt; breakage.smallest_time_step the smallest used
    sum.critical_time_step = world_.critical_time_step();
    sum.shear_start_time = world_.time();
    sum.breakage_events_before_shearing = world_.breakage_events().size();

    for (std::uint32_t b : upper()) world_.set_boundary_velocity(b, Mode::lift(Vec2(params_.fidelity.shear_rate, 0.0)));
    st_.x0 = world_.boundary(walls_.upper_left).position.x();
    st_.shear_t0 = world_.time();
    st_.sample = 0;
    st_.in_sample = false;
    st_.next_snapshot = 0.0;
    if (params_.snapshot_interval > 0.0) {
      result_.snapshots.push_back(take_snapshot(world_, 0.0, result_.summary, params_.packing.box_thickness()));
      st_.next_snapshot = params_.snapshot_interval;
    }
    st_.phase = Phase::shearing;
  }

  std::array<std::uint32_t, 3> upper() const { return {walls_.upper_left, walls_.upper_right, walls_.upper_flange}; }

  std::uint64_t sample_count() const {
    const Fidelity& fid = params_.fidelity;
    return static_cast<std::uint64_t>(std::ceil(fid.max_shear_displacement / fid.sample_interval - 1e-9));
  }
  // Sample k ends with the step that brings the shearing time closest to (k + 1) Δδ / δ̇ (at
  // least one step per sample): δ stays on the sampling grid to within half a step, also when
  // the adaptive fragment rule changes Δt.
  double sample_end_time(std::uint64_t k) const {
    const Fidelity& fid = params_.fidelity;
    return std::min(fid.max_shear_displacement, static_cast<double>(k + 1) * fid.sample_interval) / fid.shear_rate;
  }
  double normal_load(double delta) const {
    const double L = params_.packing.box_length;
    const double t = params_.packing.box_thickness();
    return params_.load_mode == LoadMode::area ? params_.confining_pressure * (L - delta) * t : full_load_;
  }

  // Shearing: samples are time-weighted interval means over Δδ, into result_.series (and
  // result_.snapshots).
  bool prepare_shearing() {
    for (;;) {
      if (st_.in_sample) {
        if (world_.time() - st_.shear_t0 < sample_end_time(st_.sample) - 0.5 * world_.time_step()) {
          before_shear_step();
          return true;
        }
        finish_sample();
      }
      if (st_.sample >= sample_count()) {
        st_.phase = Phase::done;
        return false;
      }
      st_.sum_s = st_.sum_n = st_.sum_h = st_.sum_r = st_.sum_f = st_.sum_ke = st_.max_ov = st_.span = 0.0;
      st_.in_sample = true;
      before_shear_step();  // every sample has at least one step
      return true;
    }
  }

  void before_shear_step() {
    const double delta = delta_now();
    step_load_ = normal_load(delta);
    if (lid_ >= 0) world_.set_lid_load(static_cast<std::uint32_t>(lid_), step_load_);
    world_.set_shear_displacement(delta);
    step_dt_ = world_.time_step();
  }

  void after_shear_step() {
    const double dt = step_dt_;
    double fx = 0.0;
    for (std::uint32_t b : upper()) fx += world_.boundary(b).contact_force.x();
    if (lid_ >= 0) fx += world_.boundary(static_cast<std::uint32_t>(lid_)).contact_force.x();
    st_.span += dt;
    st_.sum_s += -fx * dt;
    st_.sum_n += (lid_ >= 0 ? step_load_ : 0.0) * dt;
    st_.sum_h += lid_height() * dt;
    st_.sum_r += (lid_ >= 0 ? angle_about_z(world_.boundary(static_cast<std::uint32_t>(lid_)).orientation) : 0.0) * dt;
    st_.sum_f += -world_.boundary(walls_.floor).contact_force.y() * dt;
    st_.sum_ke += world_.kinetic_energy() * dt;
    st_.max_ov = std::max(st_.max_ov, world_.max_overlap_depth());
    // At once, so that the message names the contact as it is crushed.
    if (st_.max_ov > overlap_limit_) check_overlap(world_, st_.max_ov, params_, "shearing", delta_now());
  }

  void finish_sample() {
    const Fidelity& fid = params_.fidelity;
    const double L = params_.packing.box_length;
    const double t = params_.packing.box_thickness();
    check_overlap(world_, st_.max_ov, params_, "shearing", delta_now());
    const double m = st_.span;
    const double delta = delta_now();
    ShearSeries& s = result_.series;
    s.shear_displacement.push_back(delta);
    s.time.push_back(world_.time());
    s.shear_force.push_back(st_.sum_s / m);
    s.shear_area.push_back((L - delta) * t);
    s.shear_stress.push_back(s.shear_force.back() / s.shear_area.back());
    s.normal_load.push_back(st_.sum_n / m);
    s.lid_height.push_back(st_.sum_h / m);
    s.lid_rotation.push_back(st_.sum_r / m);
    s.floor_force.push_back(st_.sum_f / m);
    s.kinetic_energy.push_back(st_.sum_ke / m);
    s.max_overlap.push_back(st_.max_ov);
    s.particle_count.push_back(world_.particle_count());
    s.breakage_count.push_back(world_.breakage_events().size());
    // On the nominal sample grid, so that rounding of δ to whole steps cannot skip a snapshot.
    const double nominal =
        std::min(fid.max_shear_displacement, static_cast<double>(st_.sample + 1) * fid.sample_interval);
    if (params_.snapshot_interval > 0.0 && nominal >= st_.next_snapshot - 0.5 * fid.sample_interval) {
      result_.snapshots.push_back(take_snapshot(world_, delta, result_.summary, params_.packing.box_thickness()));
      st_.next_snapshot += params_.snapshot_interval;
    }
    report("shearing", delta, fid.max_shear_displacement);
    ++st_.sample;
    st_.in_sample = false;
  }

  // The run's summary from its series, events and counters (the consolidation values are set
  // already).
  void summarise() {
    const ShearSeries& s = result_.series;
    if constexpr (Mode::dim == 2) {
      result_.events = world_.breakage_events();
    } else {
      result_.events = box_plane_events(world_.breakage_events());
    }
    ShearRunSummary& sum = result_.summary;
    const double window = std::min(params_.analysis_window, s.shear_displacement.back());
    sum.window = window_statistics(s.shear_displacement, s.shear_force, s.shear_area, window);
    sum.window.window = params_.analysis_window;
    sum.breakage_events = result_.events.size();
    sum.breakage_events_during_shearing = sum.breakage_events - sum.breakage_events_before_shearing;
    sum.final_particles = world_.particle_count();
    sum.porosity = porosity_;
    sum.dilation = lid_ < 0 ? 0.0 : s.lid_height.back() - sum.lid_height_consolidated;
    sum.steps = world_.step_count();
    sum.particle_steps = world_.counters().particle_steps;
    sum.engine = world_.counters();
    sum.breakage = world_.breakage_counters();
    sum.geometry_dimension = Mode::dim;
    sum.lids = lid_ < 0 ? 0 : 1;
  }

  ShearRunParams params_;
  World<Mode> world_;
  double nominal_time_step_ = 0.0;
  const ProgressCallback* progress_ = nullptr;
  ShearBoxWalls walls_;
  int lid_ = -1;
  double full_load_ = 0.0;   // P L t, N at δ = 0 in both load modes
  double start_load_ = 0.0;  // the lid's weight, or P L t when that is less, N
  double overlap_limit_ = 0.0;
  double porosity_ = 0.0;    // of the packing
  RunState st_;
  ShearRunResult result_;
  double step_dt_ = 0.0;     // Δt of the shearing step in progress, s
  double step_load_ = 0.0;   // N of the shearing step in progress, N
};

void check_packing(const Packing& packing, const ShearRunParams& params) {
  if (const std::string d = packing_difference(packing.params, params.packing); !d.empty())
    throw Error(ErrorCode::invalid_input, fmt::format("the packing was made with other parameters ({})", d));
  if (packing.particles.empty()) throw Error(ErrorCode::invalid_input, "the packing has no particles");
}

}  // namespace

ShearRunResult run_shear_test(const Packing& packing, const ShearRunParams& params,
                              const ProgressCallback& progress) {
  ShearRunControl control;
  control.progress = progress;
  return run_shear_test(packing, params, control);
}

ShearRunResult run_shear_test(const Packing& packing, const ShearRunParams& params, const ShearRunControl& control) {
  validate(params);
  check_packing(packing, params);
  const ProgressCallback* progress = control.progress ? &control.progress : nullptr;
  if (params.fidelity.mode == PolyhedronMode::name)
    return ShearTest<PolyhedronMode>::start(packing, params, progress).run(control);
  return ShearTest<PrismMode>::start(packing, params, progress).run(control);
}

namespace {
template <class Mode>
double time_per_particle_step(const Packing& packing, const ShearRunParams& params, int steps) {
  EngineParams e = run_engine_params<Mode>(packing, params);
  e.threads = 1;
  World<Mode> world(e);
  const PackingRegion region = packing_region(params.packing);
  if constexpr (Mode::dim == 2) {
    add_shear_box(world, params.packing.box_length, params.packing.box_height, region.wall_top);
  } else {
    add_shear_box(world, params.packing.box_length, params.packing.box_height, region.wall_top,
                  params.packing.box_thickness());
  }
  add_particles(world, packing.particles, params.packing.block.thickness);
  world.run(static_cast<std::uint64_t>(std::max(1, steps / 10)));  // the first contacts, the first list
  const auto t0 = std::chrono::steady_clock::now();
  world.run(static_cast<std::uint64_t>(steps));
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return 1e9 * s / (static_cast<double>(steps) * static_cast<double>(std::max<std::size_t>(1, world.particle_count())));
}
}  // namespace

ModeCost measure_mode_cost(const Packing& packing, const ShearRunParams& params, int steps) {
  validate(params);
  check_packing(packing, params);
  if (params.packing.layers != 1)
    throw Error(ErrorCode::invalid_input,
                fmt::format("box.layers = {}: prism mode cannot represent this box, there is no cost to compare",
                            params.packing.layers),
                ErrorSubject{"box.layers", fmt::format("{}", params.packing.layers), "1"});
  ModeCost c;
  c.prism_ns = time_per_particle_step<PrismMode>(packing, params, steps);
  c.polyhedron_ns = time_per_particle_step<PolyhedronMode>(packing, params, steps);
  return c;
}

ShearRunResult resume_shear_test(const ShearCheckpoint& checkpoint, const ShearRunParams& params,
                                 const ShearRunControl& control) {
  validate(params);
  if (const std::string d = run_difference(checkpoint.params, params); !d.empty())
    throw Error(ErrorCode::invalid_input,
                fmt::format("the checkpoint belongs to a run with other parameters ({}): it is not resumed", d));
  if (params.fidelity.mode != PrismMode::name)
    throw Error(ErrorCode::invalid_input,
                fmt::format("fidelity.mode = '{}': checkpoints are written in prism mode only", params.fidelity.mode),
                ErrorSubject{"fidelity.mode", params.fidelity.mode, ""});
  const ProgressCallback* progress = control.progress ? &control.progress : nullptr;
  return ShearTest<PrismMode>::restore(checkpoint, params, progress).run(control);
}

}  // namespace rubble
