// World<Mode>::save_state / load_state: every member that decides the rest of a run, as exact
// columns of a StateArchive (docs/hdf5-layout.md, "Checkpoint file", the world.* columns).
//
// Derived arrays (inverse masses, world shapes, boxes, reference poses, radii) are saved as
// they are rather than recomputed: a fragment's world shape is the exact cut, not a placement
// of its body shape, and a recomputation that differs in the last bit would change the run.
// Scratch (the second pair list, the grid, the breakage incidence) is rebuilt from scratch by
// the step that uses it and is not saved.
#include <array>

#include <fmt/format.h>

#include "rubble/error.hpp"
#include "rubble/state_archive.hpp"
#include "rubble/world.hpp"

namespace rubble {
namespace {

template <class Counters>
auto engine_counter_fields(Counters& c) {
  return std::array{&c.steps, &c.particle_steps, &c.neighbour_rebuilds, &c.pair_tests, &c.contact_evaluations,
                    &c.lid_updates};
}
template <class Counters>
auto breakage_counter_fields(Counters& c) {
  return std::array{&c.passes,         &c.particle_checks,      &c.candidates,           &c.skipped_few_contacts,
                    &c.skipped_generation, &c.splits,           &c.sliver_planes,        &c.refused_planes,
                    &c.refused_time_step,  &c.refused_failures, &c.time_step_reductions, &c.mass_scaled_fragments};
}

// Outlines as vertex rows and offsets (`name` and `name.offset`).
template <class Shape>
void put_shapes(StateArchive& a, const std::string& name, const std::vector<Shape>& shapes) {
  std::vector<Vec2> vertices;
  std::vector<std::int64_t> offset{0};
  for (const Shape& s : shapes) {
    vertices.insert(vertices.end(), s.begin(), s.end());
    offset.push_back(static_cast<std::int64_t>(vertices.size()));
  }
  a.put_rows(name, vertices);
  a.put_ints(name + ".offset", std::move(offset));
}
template <class Shape>
std::vector<Shape> get_shapes(const StateArchive& a, const std::string& name, std::size_t n) {
  const auto vertices = a.rows<Vec2>(name);
  const auto& offset = a.ints(name + ".offset");
  a.require_rows(name + ".offset", n + 1, offset.size());
  std::vector<Shape> out;
  out.reserve(n);
  for (std::size_t k = 0; k < n; ++k) {
    const std::int64_t b = offset[k], e = offset[k + 1];
    if (b < 0 || e < b || static_cast<std::size_t>(e) > vertices.size())
      throw Error(ErrorCode::invalid_input, fmt::format("the checkpoint's outline {} of '{}' has offsets {}..{} "
                                                        "outside its {} vertices", k, name, b, e, vertices.size()));
    out.emplace_back(vertices.begin() + b, vertices.begin() + e);
  }
  return out;
}

template <class T, class Get>
std::vector<T> gather(const auto& items, Get get) {
  std::vector<T> out;
  out.reserve(items.size());
  for (const auto& x : items) out.push_back(static_cast<T>(get(x)));
  return out;
}

template <class T>
void check_rows(const StateArchive& a, const std::string& name, const std::vector<T>& v, std::size_t n) {
  a.require_rows(name, n, v.size());
}

}  // namespace

template <class Mode>
void World<Mode>::save_state(StateArchive& a) const {
  static_assert(std::is_same_v<Vec, Vec2>, "the checkpoint columns are written for the plane (prism mode)");
  // Scalars.
  a.put_real("world.time", time_);
  a.put_int("world.initialized", initialized_ ? 1 : 0);
  a.put_int("world.rebuild_requested", rebuild_requested_ ? 1 : 0);
  a.put_int("world.next_id", static_cast<std::int64_t>(next_id_));
  a.put_real("world.skin", skin_);
  a.put_real("world.max_depth", max_depth_);
  a.put_int("world.deepest_pair", deepest_pair_);
  a.put_int("world.active_contacts", active_contacts_);
  a.put_real("world.time_step", params_.time_step);
  a.put_real("world.global_damping", params_.global_damping);
  a.put_rows("world.gravity", std::vector<Vec>{params_.gravity});
  a.put_real("world.shear_displacement", shear_displacement_);
  {
    std::vector<std::int64_t> c;
    for (const auto* f : engine_counter_fields(counters_)) c.push_back(static_cast<std::int64_t>(*f));
    a.put_ints("world.engine_counters", std::move(c));
    std::vector<std::int64_t> b;
    for (const auto* f : breakage_counter_fields(breakage_counters_)) b.push_back(static_cast<std::int64_t>(*f));
    a.put_ints("world.breakage_counters", std::move(b));
    a.put("world.breakage_counters.real", {breakage_counters_.added_mass, breakage_counters_.smallest_time_step});
  }
  // Particles.
  a.put_rows("world.position", position_);
  a.put_rows("world.orientation", orientation_);
  a.put_rows("world.velocity", velocity_);
  a.put_rows("world.angular_velocity", angular_velocity_);
  a.put_rows("world.force", force_);
  a.put_rows("world.torque", torque_);
  a.put_rows("world.mass", mass_);
  a.put_rows("world.inv_mass", inv_mass_);
  a.put_rows("world.gravity_scale", gravity_scale_);
  a.put_rows("world.original_width", original_width_);
  a.put_rows("world.inertia", inertia_);
  a.put_rows("world.inv_inertia", inv_inertia_);
  a.put_rows("world.thickness", thickness_);
  a.put_rows("world.length_scale", length_scale_);
  a.put_rows("world.radius", radius_);
  a.put_rows("world.longest_edge", longest_edge_);
  put_shapes(a, "world.body_shape", body_shape_);
  put_shapes(a, "world.world_shape", world_shape_);
  a.put_rows("world.box", box_);
  a.put_rows("world.ref_position", ref_position_);
  a.put_rows("world.ref_orientation", ref_orientation_);
  a.put_int_rows("world.id", id_);
  a.put_int_rows("world.generation", generation_);
  // Boundaries.
  const auto& bs = boundaries_;
  a.put_int("world.boundary_count", static_cast<std::int64_t>(bs.size()));
  for (std::size_t k = 0; k < bs.size(); ++k) a.put_text(fmt::format("world.boundary.{}.name", k), bs[k].name);
  a.put_int_rows("world.boundary.kind", gather<int>(bs, [](const auto& b) { return static_cast<int>(b.kind); }));
  put_shapes(a, "world.boundary.shape", gather<Shape>(bs, [](const auto& b) { return b.shape; }));
  put_shapes(a, "world.boundary.world_shape", gather<Shape>(bs, [](const auto& b) { return b.world_shape; }));
  a.put_rows("world.boundary.position", gather<Vec>(bs, [](const auto& b) { return b.position; }));
  a.put_rows("world.boundary.orientation", gather<Orientation>(bs, [](const auto& b) { return b.orientation; }));
  a.put_rows("world.boundary.velocity", gather<Vec>(bs, [](const auto& b) { return b.velocity; }));
  a.put_rows("world.boundary.angular_velocity",
             gather<AngularVelocity>(bs, [](const auto& b) { return b.angular_velocity; }));
  a.put_rows("world.boundary.oscillation_amplitude",
             gather<Vec>(bs, [](const auto& b) { return b.oscillation_amplitude; }));
  a.put_rows("world.boundary.oscillation_frequency",
             gather<double>(bs, [](const auto& b) { return b.oscillation_frequency; }));
  a.put_rows("world.boundary.oscillation_start", gather<double>(bs, [](const auto& b) { return b.oscillation_start; }));
  a.put_rows("world.boundary.mass", gather<double>(bs, [](const auto& b) { return b.mass; }));
  a.put_rows("world.boundary.inertia", gather<typename Mode::Inertia>(bs, [](const auto& b) { return b.inertia; }));
  a.put_rows("world.boundary.load", gather<double>(bs, [](const auto& b) { return b.load; }));
  a.put_int_rows("world.boundary.follow", gather<int>(bs, [](const auto& b) { return b.follow; }));
  a.put_int_rows("world.boundary.rotation_free", gather<int>(bs, [](const auto& b) { return b.rotation_free ? 1 : 0; }));
  a.put_rows("world.boundary.contact_force", gather<Vec>(bs, [](const auto& b) { return b.contact_force; }));
  a.put_rows("world.boundary.contact_torque",
             gather<typename Mode::Torque>(bs, [](const auto& b) { return b.contact_torque; }));
  a.put_int_rows("world.boundary.contacts", gather<int>(bs, [](const auto& b) { return b.contacts; }));
  a.put_rows("world.boundary.box", gather<typename Mode::Box>(bs, [](const auto& b) { return b.box; }));
  a.put_rows("world.boundary.current_velocity", gather<Vec>(bs, [](const auto& b) { return b.current_velocity; }));
  a.put_rows("world.boundary.ref_position", boundary_ref_position_);
  a.put_rows("world.boundary.ref_orientation", boundary_ref_orientation_);
  a.put_rows("world.boundary.radius", boundary_radius_);
  // Contact pairs and their history.
  const auto& ps = pairs_;
  a.put_int_rows("world.pair.i", gather<std::int64_t>(ps, [](const auto& p) { return p.i; }));
  a.put_int_rows("world.pair.j", gather<std::int64_t>(ps, [](const auto& p) { return p.j; }));
  a.put_int_rows("world.pair.active", gather<int>(ps, [](const auto& p) { return p.active ? 1 : 0; }));
  a.put_rows("world.pair.tangential_force", gather<Vec>(ps, [](const auto& p) { return p.history.tangential_force; }));
  a.put_rows("world.pair.plastic_volume", gather<double>(ps, [](const auto& p) { return p.history.plastic_volume; }));
  a.put_rows("world.pair.point", gather<Vec>(ps, [](const auto& p) { return p.point; }));
  a.put_rows("world.pair.normal", gather<Vec>(ps, [](const auto& p) { return p.normal; }));
  a.put_rows("world.pair.force", gather<Vec>(ps, [](const auto& p) { return p.force; }));
  a.put_rows("world.pair.volume", gather<double>(ps, [](const auto& p) { return p.volume; }));
  a.put_rows("world.pair.contact_area", gather<double>(ps, [](const auto& p) { return p.contact_area; }));
  a.put_rows("world.pair.normal_force", gather<double>(ps, [](const auto& p) { return p.normal_force; }));
  // The breakage record.
  const auto& es = events_;
  a.put_rows("world.event.time", gather<double>(es, [](const auto& e) { return e.time; }));
  a.put_rows("world.event.shear_displacement", gather<double>(es, [](const auto& e) { return e.shear_displacement; }));
  a.put_int_rows("world.event.parent_id", gather<std::int64_t>(es, [](const auto& e) { return e.parent_id; }));
  a.put_int_rows("world.event.parent_generation", gather<int>(es, [](const auto& e) { return e.parent_generation; }));
  a.put_int_rows("world.event.fragment_id0", gather<std::int64_t>(es, [](const auto& e) { return e.fragment_ids[0]; }));
  a.put_int_rows("world.event.fragment_id1", gather<std::int64_t>(es, [](const auto& e) { return e.fragment_ids[1]; }));
  a.put_rows("world.event.plane_point", gather<Vec>(es, [](const auto& e) { return e.plane_point; }));
  a.put_rows("world.event.plane_end", gather<Vec>(es, [](const auto& e) { return e.plane_end; }));
  a.put_rows("world.event.plane_normal", gather<Vec>(es, [](const auto& e) { return e.plane_normal; }));
  a.put_rows("world.event.shear_stress", gather<double>(es, [](const auto& e) { return e.shear_stress; }));
  a.put_rows("world.event.normal_stress", gather<double>(es, [](const auto& e) { return e.normal_stress; }));
  a.put_rows("world.event.failure", gather<double>(es, [](const auto& e) { return e.failure; }));
  a.put_int_rows("world.event.contact_particle", gather<std::int64_t>(es, [](const auto& e) { return e.contact_particle; }));
  a.put_int_rows("world.event.contact_boundary", gather<int>(es, [](const auto& e) { return e.contact_boundary; }));
}

template <class Mode>
void World<Mode>::load_state(const StateArchive& a) {
  if (!position_.empty() || !boundaries_.empty())
    throw Error(ErrorCode::invalid_input, "load_state needs an empty world (no particles, no boundaries)");
  time_ = a.real("world.time");
  initialized_ = a.integer("world.initialized") != 0;
  rebuild_requested_ = a.integer("world.rebuild_requested") != 0;
  next_id_ = static_cast<std::uint64_t>(a.integer("world.next_id"));
  skin_ = a.real("world.skin");
  max_depth_ = a.real("world.max_depth");
  deepest_pair_ = static_cast<int>(a.integer("world.deepest_pair"));
  active_contacts_ = static_cast<int>(a.integer("world.active_contacts"));
  params_.time_step = a.real("world.time_step");
  params_.global_damping = a.real("world.global_damping");
  {
    const auto g = a.rows<Vec>("world.gravity");
    a.require_rows("world.gravity", 1, g.size());
    params_.gravity = g[0];
    gravity_ = g[0];
  }
  shear_displacement_ = a.real("world.shear_displacement");
  {
    const auto& c = a.ints("world.engine_counters");
    auto fields = engine_counter_fields(counters_);
    a.require_rows("world.engine_counters", fields.size(), c.size());
    for (std::size_t k = 0; k < fields.size(); ++k) *fields[k] = static_cast<std::uint64_t>(c[k]);
    const auto& b = a.ints("world.breakage_counters");
    auto bfields = breakage_counter_fields(breakage_counters_);
    a.require_rows("world.breakage_counters", bfields.size(), b.size());
    for (std::size_t k = 0; k < bfields.size(); ++k) *bfields[k] = static_cast<std::uint64_t>(b[k]);
    const auto& r = a.reals("world.breakage_counters.real").data;
    a.require_rows("world.breakage_counters.real", 2, r.size());
    breakage_counters_.added_mass = r[0];
    breakage_counters_.smallest_time_step = r[1];
  }
  // Particles: every column has one row per particle.
  position_ = a.rows<Vec>("world.position");
  const std::size_t n = position_.size();
  auto particle_rows = [&](const char* name, auto& member) {
    using T = typename std::remove_reference_t<decltype(member)>::value_type;
    member = a.rows<T>(name);
    a.require_rows(name, n, member.size());
  };
  particle_rows("world.orientation", orientation_);
  particle_rows("world.velocity", velocity_);
  particle_rows("world.angular_velocity", angular_velocity_);
  particle_rows("world.force", force_);
  particle_rows("world.torque", torque_);
  particle_rows("world.mass", mass_);
  particle_rows("world.inv_mass", inv_mass_);
  particle_rows("world.gravity_scale", gravity_scale_);
  particle_rows("world.original_width", original_width_);
  particle_rows("world.inertia", inertia_);
  particle_rows("world.inv_inertia", inv_inertia_);
  particle_rows("world.thickness", thickness_);
  particle_rows("world.length_scale", length_scale_);
  particle_rows("world.radius", radius_);
  particle_rows("world.longest_edge", longest_edge_);
  body_shape_ = get_shapes<Shape>(a, "world.body_shape", n);
  world_shape_ = get_shapes<Shape>(a, "world.world_shape", n);
  particle_rows("world.box", box_);
  particle_rows("world.ref_position", ref_position_);
  particle_rows("world.ref_orientation", ref_orientation_);
  id_ = a.int_rows<std::uint64_t>("world.id");
  a.require_rows("world.id", n, id_.size());
  generation_ = a.int_rows<int>("world.generation");
  a.require_rows("world.generation", n, generation_.size());
  // Boundaries.
  const auto nb = static_cast<std::size_t>(a.integer("world.boundary_count"));
  const auto kind = a.int_rows<int>("world.boundary.kind");
  a.require_rows("world.boundary.kind", nb, kind.size());
  const auto shape = get_shapes<Shape>(a, "world.boundary.shape", nb);
  const auto world_shape = get_shapes<Shape>(a, "world.boundary.world_shape", nb);
  auto boundary_rows = [&]<class T>(const char* name, T*) {
    auto v = a.rows<T>(name);
    a.require_rows(name, nb, v.size());
    return v;
  };
  auto boundary_ints = [&](const char* name) {
    auto v = a.int_rows<int>(name);
    a.require_rows(name, nb, v.size());
    return v;
  };
  const auto position = boundary_rows("world.boundary.position", static_cast<Vec*>(nullptr));
  const auto orientation = boundary_rows("world.boundary.orientation", static_cast<Orientation*>(nullptr));
  const auto velocity = boundary_rows("world.boundary.velocity", static_cast<Vec*>(nullptr));
  const auto angular = boundary_rows("world.boundary.angular_velocity", static_cast<AngularVelocity*>(nullptr));
  const auto amplitude = boundary_rows("world.boundary.oscillation_amplitude", static_cast<Vec*>(nullptr));
  const auto frequency = boundary_rows("world.boundary.oscillation_frequency", static_cast<double*>(nullptr));
  const auto start = boundary_rows("world.boundary.oscillation_start", static_cast<double*>(nullptr));
  const auto mass = boundary_rows("world.boundary.mass", static_cast<double*>(nullptr));
  const auto inertia = boundary_rows("world.boundary.inertia", static_cast<typename Mode::Inertia*>(nullptr));
  const auto load = boundary_rows("world.boundary.load", static_cast<double*>(nullptr));
  const auto follow = boundary_ints("world.boundary.follow");
  const auto rotation_free = boundary_ints("world.boundary.rotation_free");
  const auto contact_force = boundary_rows("world.boundary.contact_force", static_cast<Vec*>(nullptr));
  const auto contact_torque = boundary_rows("world.boundary.contact_torque", static_cast<typename Mode::Torque*>(nullptr));
  const auto contacts = boundary_ints("world.boundary.contacts");
  const auto box = boundary_rows("world.boundary.box", static_cast<typename Mode::Box*>(nullptr));
  const auto current_velocity = boundary_rows("world.boundary.current_velocity", static_cast<Vec*>(nullptr));
  boundary_ref_position_ = boundary_rows("world.boundary.ref_position", static_cast<Vec*>(nullptr));
  boundary_ref_orientation_ = boundary_rows("world.boundary.ref_orientation", static_cast<Orientation*>(nullptr));
  boundary_radius_ = boundary_rows("world.boundary.radius", static_cast<double*>(nullptr));
  boundaries_.resize(nb);
  for (std::size_t k = 0; k < nb; ++k) {
    Boundary<Mode>& b = boundaries_[k];
    b.name = a.text(fmt::format("world.boundary.{}.name", k));
    if (kind[k] < 0 || kind[k] > static_cast<int>(BoundaryKind::lid))
      throw Error(ErrorCode::invalid_input, fmt::format("the checkpoint's boundary {} has kind {}", k, kind[k]));
    b.kind = static_cast<BoundaryKind>(kind[k]);
    b.shape = shape[k];
    b.world_shape = world_shape[k];
    b.position = position[k];
    b.orientation = orientation[k];
    b.velocity = velocity[k];
    b.angular_velocity = angular[k];
    b.oscillation_amplitude = amplitude[k];
    b.oscillation_frequency = frequency[k];
    b.oscillation_start = start[k];
    b.mass = mass[k];
    b.inertia = inertia[k];
    b.load = load[k];
    b.follow = follow[k];
    b.rotation_free = rotation_free[k] != 0;
    b.contact_force = contact_force[k];
    b.contact_torque = contact_torque[k];
    b.contacts = contacts[k];
    b.box = box[k];
    b.current_velocity = current_velocity[k];
  }
  // Pairs.
  const auto pi = a.int_rows<std::uint32_t>("world.pair.i");
  const std::size_t np = pi.size();
  auto pair_ints = [&](const char* name) {
    auto v = a.int_rows<std::int64_t>(name);
    a.require_rows(name, np, v.size());
    return v;
  };
  auto pair_rows = [&]<class T>(const char* name, T*) {
    auto v = a.rows<T>(name);
    a.require_rows(name, np, v.size());
    return v;
  };
  const auto pj = pair_ints("world.pair.j");
  const auto active = pair_ints("world.pair.active");
  const auto tangential = pair_rows("world.pair.tangential_force", static_cast<Vec*>(nullptr));
  const auto plastic = pair_rows("world.pair.plastic_volume", static_cast<double*>(nullptr));
  const auto point = pair_rows("world.pair.point", static_cast<Vec*>(nullptr));
  const auto normal = pair_rows("world.pair.normal", static_cast<Vec*>(nullptr));
  const auto force = pair_rows("world.pair.force", static_cast<Vec*>(nullptr));
  const auto volume = pair_rows("world.pair.volume", static_cast<double*>(nullptr));
  const auto area = pair_rows("world.pair.contact_area", static_cast<double*>(nullptr));
  const auto normal_force = pair_rows("world.pair.normal_force", static_cast<double*>(nullptr));
  pairs_.resize(np);
  for (std::size_t k = 0; k < np; ++k) {
    ContactPair<Mode>& p = pairs_[k];
    p.i = pi[k];
    p.j = static_cast<std::uint32_t>(pj[k]);
    const bool to_boundary = (p.j & kBoundaryBit) != 0;
    if (p.i >= n || (to_boundary ? (p.j & ~kBoundaryBit) >= nb : p.j >= n))
      throw Error(ErrorCode::invalid_input,
                  fmt::format("the checkpoint's contact pair {} ({}, {}) names a body that does not exist", k, p.i, p.j));
    p.active = active[k] != 0;
    p.history.tangential_force = tangential[k];
    p.history.plastic_volume = plastic[k];
    p.point = point[k];
    p.normal = normal[k];
    p.force = force[k];
    p.volume = volume[k];
    p.contact_area = area[k];
    p.normal_force = normal_force[k];
  }
  pair_index_stale_ = true;
  // Events.
  const auto et = a.rows<double>("world.event.time");
  const std::size_t ne = et.size();
  auto event_ints = [&](const char* name) {
    auto v = a.int_rows<std::int64_t>(name);
    a.require_rows(name, ne, v.size());
    return v;
  };
  auto event_rows = [&]<class T>(const char* name, T*) {
    auto v = a.rows<T>(name);
    a.require_rows(name, ne, v.size());
    return v;
  };
  const auto delta = event_rows("world.event.shear_displacement", static_cast<double*>(nullptr));
  const auto parent = event_ints("world.event.parent_id");
  const auto generation = event_ints("world.event.parent_generation");
  const auto f0 = event_ints("world.event.fragment_id0");
  const auto f1 = event_ints("world.event.fragment_id1");
  const auto plane_point = event_rows("world.event.plane_point", static_cast<Vec*>(nullptr));
  const auto plane_end = event_rows("world.event.plane_end", static_cast<Vec*>(nullptr));
  const auto plane_normal = event_rows("world.event.plane_normal", static_cast<Vec*>(nullptr));
  const auto tau = event_rows("world.event.shear_stress", static_cast<double*>(nullptr));
  const auto sigma = event_rows("world.event.normal_stress", static_cast<double*>(nullptr));
  const auto failure = event_rows("world.event.failure", static_cast<double*>(nullptr));
  const auto contact_particle = event_ints("world.event.contact_particle");
  const auto contact_boundary = event_ints("world.event.contact_boundary");
  events_.resize(ne);
  for (std::size_t k = 0; k < ne; ++k) {
    BreakageEvent<Mode>& e = events_[k];
    e.time = et[k];
    e.shear_displacement = delta[k];
    e.parent_id = static_cast<std::uint64_t>(parent[k]);
    e.parent_generation = static_cast<int>(generation[k]);
    e.fragment_ids[0] = static_cast<std::uint64_t>(f0[k]);
    e.fragment_ids[1] = static_cast<std::uint64_t>(f1[k]);
    e.plane_point = plane_point[k];
    e.plane_end = plane_end[k];
    e.plane_normal = plane_normal[k];
    e.shear_stress = tau[k];
    e.normal_stress = sigma[k];
    e.failure = failure[k];
    e.contact_particle = contact_particle[k];
    e.contact_boundary = static_cast<int>(contact_boundary[k]);
  }
}

template void World<PrismMode>::save_state(StateArchive&) const;
template void World<PrismMode>::load_state(const StateArchive&);

}  // namespace rubble
