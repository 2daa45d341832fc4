#include "rubble/world.hpp"

#include <algorithm>
#include <atomic>
#include <mutex>
#include <cmath>
#include <cstring>
#include <limits>

#include <fmt/format.h>

#include "rubble/error.hpp"
#include "rubble/polyhedron_mode.hpp"
#include "parallel.hpp"

namespace rubble {
namespace {

using detail::parallel_for;

inline void fnv(std::uint64_t& h, const void* data, std::size_t n) noexcept {
  const auto* p = static_cast<const unsigned char*>(data);
  for (std::size_t k = 0; k < n; ++k) {
    h ^= p[k];
    h *= 0x100000001b3ULL;
  }
}

template <class T>
std::size_t bytes_of(const std::vector<T>& v) noexcept {
  return v.capacity() * sizeof(T);
}


}  // namespace

template <class Mode>
World<Mode>::World(const EngineParams& params) : params_(params) {
  validate(params_);
  gravity_ = Mode::lift(params_.gravity);
  breakage_.internal_cohesion = std::numeric_limits<double>::infinity();
  particle_material_ = params_.particle_material();
  wall_material_ = params_.wall_material();
}

// ---------------------------------------------------------------------------------------------
// Building the scene

template <class Mode>
std::uint32_t World<Mode>::add_particle(const Shape& world_shape, double thickness, const Vec& velocity,
                                        AngularVelocity angular_velocity) {
  const std::size_t index = position_.size();
  Mode::validate(world_shape, fmt::format("particle {}: shape", index));
  require_positive(fmt::format("particle {}: thickness", index), thickness, "m");
  grow_particle_arrays(thickness);
  const auto i = static_cast<std::uint32_t>(index);
  set_particle_shape(i, world_shape, velocity, angular_velocity,
                     Mode::mass(world_shape, thickness, params_.density), 0);
  original_width_[i] = longest_edge_[i];
  rebuild_requested_ = true;
  if (initialized_) check_time_step();
  return i;
}

// One more slot in every per-particle array; set_particle_shape fills it.
template <class Mode>
void World<Mode>::grow_particle_arrays(double thickness) {
  position_.emplace_back();
  orientation_.push_back(Mode::identity());
  velocity_.push_back(Mode::zero());
  angular_velocity_.push_back(Mode::no_spin());
  force_.push_back(Mode::zero());
  torque_.push_back(Mode::no_torque());
  mass_.emplace_back();
  inv_mass_.emplace_back();
  gravity_scale_.push_back(1.0);
  original_width_.push_back(0.0);
  inertia_.push_back(zero_of<typename Mode::Inertia>());
  inv_inertia_.push_back(zero_of<typename Mode::Inertia>());
  thickness_.push_back(thickness);
  length_scale_.emplace_back();
  radius_.emplace_back();
  longest_edge_.emplace_back();
  body_shape_.emplace_back();
  world_shape_.emplace_back();
  box_.emplace_back();
  ref_position_.push_back(Mode::zero());
  ref_orientation_.push_back(Mode::identity());
  id_.emplace_back();
  generation_.emplace_back();
}

// (Re)defines particle i from a shape in world coordinates: body frame at its centroid (in 3D
// along its principal axes), a new id. The mass is given so that a split can conserve it exactly.
template <class Mode>
void World<Mode>::set_particle_shape(std::uint32_t i, const Shape& world_shape, const Vec& velocity,
                                     AngularVelocity angular_velocity, double mass, int generation) {
  Vec c = Mode::zero();
  Orientation q = Mode::identity();
  const Shape body = Mode::body_frame(world_shape, c, q);
  position_[i] = c;
  orientation_[i] = q;
  thickness_[i] = Mode::thickness(world_shape, thickness_[i]);
  velocity_[i] = velocity;
  angular_velocity_[i] = angular_velocity;
  mass_[i] = mass;
  inv_mass_[i] = 1.0 / mass;
  inertia_[i] = Mode::inertia(body, mass);
  inv_inertia_[i] = Mode::inverse(inertia_[i]);
  length_scale_[i] = Mode::length_scale(body);
  radius_[i] = Mode::radius(body);
  longest_edge_[i] = Mode::longest_edge(body);
  body_shape_[i] = body;
  world_shape_[i] = world_shape;
  box_[i] = Mode::bounds(world_shape);
  ref_position_[i] = c;
  ref_orientation_[i] = q;
  id_[i] = next_id_++;
  generation_[i] = generation;
}

template <class Mode>
std::uint32_t World<Mode>::add_boundary(Boundary<Mode> b, const Shape& world_shape) {
  Mode::validate(world_shape, fmt::format("boundary '{}': shape", b.name));
  const Vec c = Mode::centroid(world_shape);
  b.shape = Mode::translated(world_shape, -c);
  b.position = c;
  b.world_shape = world_shape;
  b.box = Mode::bounds(world_shape);
  boundary_ref_position_.push_back(c);
  boundary_ref_orientation_.push_back(Mode::identity());
  boundary_radius_.push_back(Mode::radius(b.shape));
  boundaries_.push_back(std::move(b));
  rebuild_requested_ = true;
  return static_cast<std::uint32_t>(boundaries_.size() - 1);
}

template <class Mode>
std::uint32_t World<Mode>::add_fixed_wall(const std::string& name, const Shape& world_shape) {
  Boundary<Mode> b;
  b.name = name;
  b.kind = BoundaryKind::fixed;
  return add_boundary(std::move(b), world_shape);
}

template <class Mode>
std::uint32_t World<Mode>::add_driven_wall(const std::string& name, const Shape& world_shape,
                                           const Vec& velocity) {
  Boundary<Mode> b;
  b.name = name;
  b.kind = BoundaryKind::driven;
  b.velocity = velocity;
  const std::uint32_t k = add_boundary(std::move(b), world_shape);
  set_boundary_velocity(k, velocity);
  return k;
}

template <class Mode>
std::uint32_t World<Mode>::add_lid(const std::string& name, const Shape& world_shape, double mass,
                                   double load) {
  require_positive(fmt::format("lid '{}': mass", name), mass, "kg");
  Boundary<Mode> b;
  b.name = name;
  b.kind = BoundaryKind::lid;
  b.mass = mass;
  b.inertia = Mode::inertia(world_shape, mass);
  const std::uint32_t k = add_boundary(std::move(b), world_shape);
  set_lid_load(k, load);
  return k;
}

template <class Mode>
void World<Mode>::set_boundary_velocity(std::uint32_t k, const Vec& velocity) {
  Boundary<Mode>& b = boundaries_.at(k);
  if (b.kind == BoundaryKind::fixed)
    throw Error(ErrorCode::invalid_input, fmt::format("boundary '{}' is fixed: it has no velocity", b.name));
  for (int d = 0; d < Mode::dim; ++d)
    require_range(fmt::format("boundary '{}': velocity[{}]", b.name, d), velocity[d], "m/s", -1.0e3, 1.0e3);
  b.velocity = velocity;
}

template <class Mode>
void World<Mode>::set_boundary_oscillation(std::uint32_t k, const Vec& amplitude, double frequency) {
  Boundary<Mode>& b = boundaries_.at(k);
  if (b.kind != BoundaryKind::driven)
    throw Error(ErrorCode::invalid_input, fmt::format("boundary '{}' is not a driven wall", b.name));
  for (int d = 0; d < Mode::dim; ++d)
    require_range(fmt::format("boundary '{}': oscillation amplitude[{}]", b.name, d), amplitude[d], "m", -1.0, 1.0);
  require_range(fmt::format("boundary '{}': oscillation frequency", b.name), frequency, "Hz", 0.0, 1.0e4);
  b.oscillation_amplitude = amplitude;
  b.oscillation_frequency = frequency;
  b.oscillation_start = time_;
}

template <class Mode>
void World<Mode>::set_lid_load(std::uint32_t k, double load) {
  Boundary<Mode>& b = boundaries_.at(k);
  if (b.kind != BoundaryKind::lid)
    throw Error(ErrorCode::invalid_input, fmt::format("boundary '{}' is not a lid", b.name));
  require_range(fmt::format("lid '{}': load", b.name), load, "N", -1.0e9, 1.0e9);
  b.load = load;
}

template <class Mode>
void World<Mode>::set_lid_rotation_free(std::uint32_t k, bool free) {
  Boundary<Mode>& b = boundaries_.at(k);
  if (b.kind != BoundaryKind::lid)
    throw Error(ErrorCode::invalid_input, fmt::format("boundary '{}' is not a lid", b.name));
  b.rotation_free = free;
  if (!free) b.angular_velocity = Mode::no_spin();
}

template <class Mode>
void World<Mode>::set_lid_follow(std::uint32_t k, int followed) {
  Boundary<Mode>& b = boundaries_.at(k);
  if (b.kind != BoundaryKind::lid)
    throw Error(ErrorCode::invalid_input, fmt::format("boundary '{}' is not a lid", b.name));
  if (followed >= static_cast<int>(boundaries_.size()) || followed == static_cast<int>(k) ||
      (followed >= 0 && boundaries_[static_cast<std::size_t>(followed)].kind != BoundaryKind::driven))
    throw Error(ErrorCode::invalid_input,
                fmt::format("lid '{}' can follow only a driven wall (got boundary {})", b.name, followed));
  b.follow = followed;
}

template <class Mode>
void World<Mode>::set_boundary_friction(std::uint32_t k, double friction) {
  Boundary<Mode>& b = boundaries_.at(k);
  require_range(fmt::format("boundary '{}': friction", b.name), friction, "1", 0.0, 10.0);
  b.friction = friction;
}

template <class Mode>
void World<Mode>::set_threads(int threads) {
  if (threads < 1 || threads > 256)
    throw Error(ErrorCode::invalid_input, fmt::format("threads = {} is outside [1, 256]", threads),
                ErrorSubject{"threads", fmt::format("{}", threads), "threads"});
  params_.threads = threads;
}

template <class Mode>
void World<Mode>::set_global_damping(double rate) {
  require_range("global_damping", rate, "1/s", 0.0, 1.0e6);
  params_.global_damping = rate;
}

template <class Mode>
void World<Mode>::set_gravity(const Vec& g) {
  for (int d = 0; d < Mode::dim; ++d) require_range(fmt::format("gravity[{}]", d), g[d], "m/s^2", -1.0e3, 1.0e3);
  gravity_ = g;
  params_.gravity = g.template head<2>();
}

template <class Mode>
void World<Mode>::set_particle_velocity(std::uint32_t i, const Vec& v, AngularVelocity w) {
  velocity_.at(i) = v;
  angular_velocity_.at(i) = w;
}

template <class Mode>
void World<Mode>::set_breakage(const BreakageParams& breakage) {
  validate(breakage);
  breakage_ = breakage;
}

// ---------------------------------------------------------------------------------------------
// Time step

template <class Mode>
double World<Mode>::critical_time_step_of(const Shape& shape, double thickness) const {
  return Mode::critical_time_step(params_, shape, thickness, Mode::mass(shape, thickness, params_.density));
}

template <class Mode>
double World<Mode>::critical_time_step_of_particle(std::uint32_t i) const {
  return Mode::critical_time_step(params_, body_shape_[i], thickness_[i], mass_[i]);
}

template <class Mode>
double World<Mode>::critical_time_step() const {
  double dt = std::numeric_limits<double>::infinity();
  for (std::size_t i = 0; i < position_.size(); ++i)
    dt = std::min(dt, critical_time_step_of_particle(static_cast<std::uint32_t>(i)));
  return dt;
}

template <class Mode>
void World<Mode>::check_time_step() const {
  const double crit = critical_time_step();
  const double allowed = params_.time_step_safety * crit;
  if (params_.time_step > allowed) {
    throw Error(ErrorCode::invalid_input,
                fmt::format("time_step = {:.6g} s exceeds the allowed {:.6g} s (time_step_safety {} x "
                            "critical time step {:.6g} s of the stiffest possible contacts)",
                            params_.time_step, allowed, params_.time_step_safety, crit));
  }
}

template <class Mode>
void World<Mode>::initialize() {
  check_time_step();
  place_all();
  rebuild_neighbours();
  // The initial forces: no drift has happened yet, so the tangential springs get no increment.
  compute_contacts(0.0);
  accumulate_forces();
  initialized_ = true;
}

template <class Mode>
void World<Mode>::step() {
  if (!initialized_) initialize();
  // Δt of this step; a split in this step's breakage pass may lower params_.time_step for the
  // next one (adaptive rule): the second half-kick still closes this step with its own Δt.
  const double dt = params_.time_step;
  detail::Lap lap;
  kick_and_drift(0.5 * dt, dt);
  time_ += dt;
  place_all();
  profile_.integrate += lap();
  if (needs_rebuild()) rebuild_neighbours();
  profile_.neighbours += lap();
  compute_contacts(dt);
  profile_.contacts += lap();
  accumulate_forces();
  counters_.contact_evaluations += static_cast<std::uint64_t>(active_contacts_);
  profile_.forces += lap();
  if (breakage_check_due()) {
    breakage_pass();  // times its own parts
    lap();
  }
  kick(0.5 * dt);
  profile_.integrate += lap();
  if (breakage_counters_.smallest_time_step == 0.0 || dt < breakage_counters_.smallest_time_step)
    breakage_counters_.smallest_time_step = dt;
  ++counters_.steps;
  counters_.particle_steps += position_.size();
}

template <class Mode>
void World<Mode>::run(std::uint64_t steps) {
  for (std::uint64_t s = 0; s < steps; ++s) step();
}

template <class Mode>
typename World<Mode>::Vec World<Mode>::boundary_velocity(const Boundary<Mode>& b, double t) const {
  Vec v = b.velocity;
  if (b.kind == BoundaryKind::driven && b.oscillation_frequency > 0.0) {
    const double w = 2.0 * M_PI * b.oscillation_frequency;
    v += b.oscillation_amplitude * (w * std::cos(w * (t - b.oscillation_start)));
  }
  return v;
}

template <class Mode>
void World<Mode>::kick(double h) {
  const int n = static_cast<int>(position_.size());
  const Vec g = gravity_;
  parallel_for(n, params_.threads, std::max(1, params_.parallel_min_items / 8), [&](int i) {
    velocity_[i] += h * (force_[i] * inv_mass_[i] + g * gravity_scale_[i]);
    Mode::kick_rotation(angular_velocity_[i], torque_[i], inv_inertia_[i], orientation_[i], h);
  });
  kick_lids(h);
}

template <class Mode>
void World<Mode>::kick_lids(double h) {
  for (Boundary<Mode>& b : boundaries_) {
    if (b.kind != BoundaryKind::lid) continue;
    // Free in y and rotation; the external force is the load N straight down (own weight included).
    b.velocity.y() += h * (b.contact_force.y() - b.load) / b.mass;
    if (b.rotation_free) Mode::kick_lid_rotation(b.angular_velocity, b.contact_torque, b.inertia, h);
  }
}

template <class Mode>
void World<Mode>::kick_and_drift(double h, double dt) {
  const int n = static_cast<int>(position_.size());
  const Vec g = gravity_;
  // Kick, drift and place each particle in one pass over its data, and measure how far it moved
  // since the list was built (tens of ns per particle: parallel from an eighth of the items the
  // cheap loops need). Per particle the same operations as a kick pass followed by a drift pass.
  const detail::MaxResult moved =
      detail::parallel_max(n, params_.threads, std::max(1, params_.parallel_min_items / 8), [&](int i) {
        velocity_[i] += h * (force_[i] * inv_mass_[i] + g * gravity_scale_[i]);
        Mode::kick_rotation(angular_velocity_[i], torque_[i], inv_inertia_[i], orientation_[i], h);
        position_[i] += dt * velocity_[i];
        Mode::drift_rotation(orientation_[i], angular_velocity_[i], inertia_[i], inv_inertia_[i], dt);
        Mode::place(body_shape_[i], position_[i], orientation_[i], world_shape_[i]);
        box_[i] = Mode::bounds(world_shape_[i]);
        return Mode::displacement(position_[i], orientation_[i], ref_position_[i], ref_orientation_[i], radius_[i]);
      });
  moved_max_ = moved.max;
  moved_first_non_finite_ = moved.first_non_finite;
  // The lids' half-kick (after the particles', as in kick()), then the boundaries' drift.
  kick_lids(h);
  const double t_mid = time_ + 0.5 * dt;
  for (Boundary<Mode>& b : boundaries_) {
    if (b.kind == BoundaryKind::driven) {
      b.current_velocity = boundary_velocity(b, t_mid);
      b.position += dt * b.current_velocity;
    }
  }
  for (Boundary<Mode>& b : boundaries_) {
    if (b.kind != BoundaryKind::lid) continue;
    if (b.follow >= 0) b.velocity.x() = boundaries_[static_cast<std::size_t>(b.follow)].current_velocity.x();
    b.current_velocity = b.velocity;
    b.position += dt * b.velocity;
    b.orientation = Mode::advance(b.orientation, b.angular_velocity, dt);
    ++counters_.lid_updates;
    if (!b.position.allFinite()) {
      throw Error(ErrorCode::numerical_blowup,
                  fmt::format("lid '{}' has a non-finite position at t = {:.9g} s", b.name, time_));
    }
  }
}

template <class Mode>
void World<Mode>::place_all() {
  const int n = static_cast<int>(position_.size());
  if (!initialized_) {  // afterwards kick_and_drift() places the particles as it moves them
    for (int i = 0; i < n; ++i) {
      Mode::place(body_shape_[i], position_[i], orientation_[i], world_shape_[i]);
      box_[i] = Mode::bounds(world_shape_[i]);
    }
  }
  for (Boundary<Mode>& b : boundaries_) {
    if (b.kind == BoundaryKind::fixed && initialized_) continue;
    Mode::place(b.shape, b.position, b.orientation, b.world_shape);
    b.box = Mode::bounds(b.world_shape);
  }
}

// ---------------------------------------------------------------------------------------------
// Neighbour list: uniform grid, rebuilt when something moved more than half the skin.

template <class Mode>
bool World<Mode>::needs_rebuild() const {
  const double limit = 0.5 * skin_;
  // The particles' displacements were measured by kick_and_drift as it moved them.
  if (moved_first_non_finite_ < static_cast<int>(position_.size())) {  // also the engine's check for a blown-up state
    throw Error(ErrorCode::numerical_blowup,
                fmt::format("particle {} has a non-finite position at t = {:.9g} s (step {})",
                            moved_first_non_finite_, time_, counters_.steps));
  }
  const double worst = moved_max_;
  if (rebuild_requested_ || worst > limit) return true;
  for (std::size_t k = 0; k < boundaries_.size(); ++k) {
    const Boundary<Mode>& b = boundaries_[k];
    if (Mode::displacement(b.position, b.orientation, boundary_ref_position_[k],
                           boundary_ref_orientation_[k], boundary_radius_[k]) > limit)
      return true;
  }
  return false;
}

template <class Mode>
void World<Mode>::rebuild_neighbours() {
  ++counters_.neighbour_rebuilds;
  rebuild_requested_ = false;
  const std::size_t n = position_.size();
  double rmax = 0.0;
  for (double r : radius_) rmax = std::max(rmax, r);
  skin_ = params_.neighbour_skin > 0.0 ? params_.neighbour_skin : 0.05 * rmax;
  if (!(skin_ > 0.0)) skin_ = 1e-3;
  const double margin = 0.5 * skin_;

  pairs_scratch_.clear();
  if (n > 0) {
    grid_.build(box_, margin);
    std::vector<std::uint32_t> partners;
    for (std::size_t i = 0; i < n; ++i) {
      partners.clear();
      const typename Mode::Box bi = box_[i].inflated(margin);
      grid_.for_each_candidate(box_, i, [&](std::uint32_t j) {
        if (j > i && bi.overlaps(box_[j].inflated(margin))) partners.push_back(j);
      });
      std::sort(partners.begin(), partners.end());
      for (std::uint32_t j : partners) {
        ContactPair<Mode> p;
        p.i = static_cast<std::uint32_t>(i);
        p.j = j;
        pairs_scratch_.push_back(p);
      }
      for (std::size_t b = 0; b < boundaries_.size(); ++b) {
        if (!bi.overlaps(boundaries_[b].box.inflated(margin))) continue;
        ContactPair<Mode> p;
        p.i = static_cast<std::uint32_t>(i);
        p.j = static_cast<std::uint32_t>(b) | kBoundaryBit;
        pairs_scratch_.push_back(p);
      }
    }
  }
  // Carry the history of every surviving pair (both lists are sorted by key).
  std::size_t k = 0;
  for (ContactPair<Mode>& p : pairs_scratch_) {
    const std::uint64_t key = p.key();
    while (k < pairs_.size() && pairs_[k].key() < key) ++k;
    if (k < pairs_.size() && pairs_[k].key() == key) p = pairs_[k];
  }
  pairs_.swap(pairs_scratch_);
  pair_index_stale_ = true;

  for (std::size_t i = 0; i < n; ++i) {
    ref_position_[i] = position_[i];
    ref_orientation_[i] = orientation_[i];
  }
  for (std::size_t b = 0; b < boundaries_.size(); ++b) {
    boundary_ref_position_[b] = boundaries_[b].position;
    boundary_ref_orientation_[b] = boundaries_[b].orientation;
  }
}

// ---------------------------------------------------------------------------------------------
// Narrow phase and contact law

template <class Mode>
void World<Mode>::compute_contacts(double dt) {
  const int np = static_cast<int>(pairs_.size());
  const double inv_density = 1.0 / params_.density;
  // About 100 ns per pair: parallel from an eighth of parallel_min_items, like the breakage search.
  parallel_for(np, params_.threads, std::max(1, params_.parallel_min_items / 8), [&](int k) {
    ContactPair<Mode>& p = pairs_[k];
    const std::uint32_t i = p.i;
    ContactGeometry<Mode::dim> g;
    ContactInput<Mode::dim> in;
    Vec vj = Mode::zero();
    const ContactMaterial* mat;
    ContactMaterial own;  // a boundary with its own friction
    if (p.with_boundary()) {
      const Boundary<Mode>& b = boundaries_[p.boundary()];
      if (box_[i].overlaps(b.box)) g = Mode::overlap(world_shape_[i], b.world_shape, thickness_[i], p.separator);
      if (g.volume > 0.0) {
        in.length_scale = length_scale_[i];
        in.effective_mass = b.kind == BoundaryKind::lid ? mass_[i] * b.mass / (mass_[i] + b.mass) : mass_[i];
        vj = Mode::point_velocity(b.current_velocity, b.angular_velocity, g.point - b.position);
      }
      mat = &wall_material_;
      if (b.friction >= 0.0) {
        own = wall_material_;
        own.friction = b.friction;
        mat = &own;
      }
    } else {
      const std::uint32_t j = p.j;
      if (box_[i].overlaps(box_[j]))
        g = Mode::overlap(world_shape_[i], world_shape_[j], std::min(thickness_[i], thickness_[j]),
                          p.separator);
      if (g.volume > 0.0) {
        in.length_scale = length_scale_[i] + length_scale_[j];
        in.effective_mass = mass_[i] * mass_[j] / (mass_[i] + mass_[j]);
        vj = Mode::point_velocity(velocity_[j], angular_velocity_[j], g.point - position_[j]);
      }
      mat = &particle_material_;
    }
    // Overlaps below 1e-12 of the particle's volume are round-off, not contact: two fragments
    // of one split share their cut edge exactly and start without overlap.
    if (!(g.volume > 1e-12 * mass_[i] * inv_density)) {
      if (p.active) {
        p.history.reset();
        p.active = false;
        p.normal_force = 0.0;
        p.force = Mode::zero();
      }
      return;
    }
    const Vec vi = Mode::point_velocity(velocity_[i], angular_velocity_[i], g.point - position_[i]);
    in.volume = g.volume;
    in.contact_area = g.contact_area;
    in.normal = g.normal;
    in.relative_velocity = vj - vi;
    const ContactForce<Mode::dim> f = contact_force(*mat, in, p.history, dt);
    p.point = g.point;
    p.normal = g.normal;
    p.force = f.force;
    p.volume = g.volume;
    p.contact_area = g.contact_area;
    p.normal_force = f.normal;
    p.active = true;
  });
  counters_.pair_tests += static_cast<std::uint64_t>(np);
}

template <class Mode>
void World<Mode>::index_pairs() {
  const std::size_t n = position_.size();
  pair_start_.assign(n + 1, 0);
  for (const ContactPair<Mode>& p : pairs_) {
    ++pair_start_[p.i + 1];
    if (!p.with_boundary()) ++pair_start_[p.j + 1];
  }
  for (std::size_t i = 0; i < n; ++i) pair_start_[i + 1] += pair_start_[i];
  pair_list_.resize(pair_start_[n]);
  pair_fill_.assign(pair_start_.begin(), pair_start_.end() - 1);
  boundary_pairs_.clear();
  for (std::uint32_t k = 0; k < pairs_.size(); ++k) {
    const ContactPair<Mode>& p = pairs_[k];
    pair_list_[pair_fill_[p.i]++] = k;
    if (p.with_boundary()) {
      boundary_pairs_.push_back(k);
    } else {
      pair_list_[pair_fill_[p.j]++] = k;
    }
  }
  pair_summary_.resize(n);
  check_skip_.resize(n);
  pair_index_stale_ = false;
}

template <class Mode>
void World<Mode>::accumulate_forces() {
  const int n = static_cast<int>(position_.size());
  const double c = params_.global_damping;
  if (params_.threads <= 1 || n < std::max(1, params_.parallel_min_items / 8)) {
    accumulate_forces_serial();
    return;
  }
  ensure_pair_index();
  const bool loads = breakage_check_due();
  if (loads) load_sum_.resize(static_cast<std::size_t>(n));
  // Each particle sums its own pairs in pair order: the same additions, in the same order, as
  // one pass over the pair list (force_[p.i] -= f, force_[p.j] += f), on any number of threads.
  parallel_for(n, params_.threads, std::max(1, params_.parallel_min_items / 8), [&](int ii) {
    const auto i = static_cast<std::uint32_t>(ii);
    Vec f_sum = Mode::zero();
    typename Mode::Torque t_sum = Mode::no_torque();
    PairSummary s{0.0, -1, 0};
    double magnitude = 0.0;
    int contacts = 0;
    for (std::uint32_t q = pair_start_[i]; q < pair_start_[i + 1]; ++q) {
      const std::uint32_t k = pair_list_[q];
      const ContactPair<Mode>& p = pairs_[k];
      if (!p.active) continue;
      const Vec& f = p.force;
      if (loads) {
        magnitude += f.norm();
        ++contacts;
      }
      if (p.i == i) {
        f_sum -= f;
        t_sum -= Mode::moment(p.point - position_[i], f);
        ++s.active;
        // The deepest contact (the first in pair order of the largest depth), as body i.
        if (const double d = p.volume / p.contact_area; !(d <= s.depth)) {
          s.depth = d;
          s.deepest = static_cast<int>(k);
        }
      } else {
        f_sum += f;
        t_sum += Mode::moment(p.point - position_[i], f);
      }
    }
    if (loads) load_sum_[i] = {f_sum, magnitude, contacts};
    if (c > 0.0) {
      f_sum -= (c * mass_[i]) * velocity_[i];
      t_sum -= Mode::damping_torque(c, inertia_[i], orientation_[i], angular_velocity_[i]);
    }
    force_[i] = f_sum;
    torque_[i] = t_sum;
    pair_summary_[i] = s;
  });
  for (Boundary<Mode>& b : boundaries_) {
    b.contact_force = Mode::zero();
    b.contact_torque = Mode::no_torque();
    b.contacts = 0;
  }
  for (const std::uint32_t k : boundary_pairs_) {  // in pair order
    const ContactPair<Mode>& p = pairs_[k];
    if (!p.active) continue;
    Boundary<Mode>& b = boundaries_[p.boundary()];
    b.contact_force += p.force;
    b.contact_torque += Mode::moment(p.point - b.position, p.force);
    ++b.contacts;
  }
  // Particles in index order are the pairs in pair order (sorted by i, then j).
  double depth = 0.0;
  int active = 0;
  deepest_pair_ = -1;
  for (int i = 0; i < n; ++i) {
    const PairSummary& s = pair_summary_[static_cast<std::size_t>(i)];
    active += s.active;
    if (s.deepest >= 0 && !(s.depth <= depth)) {
      depth = s.depth;
      deepest_pair_ = s.deepest;
    }
  }
  max_depth_ = depth;
  active_contacts_ = active;
}

// One pass over the pair list in pair order: on one thread the same sums as the per-particle
// gather above (bit for bit: each particle sees the same additions in the same order), and
// faster there, since it reads the pairs once and in order.
template <class Mode>
void World<Mode>::accumulate_forces_serial() {
  const std::size_t n = position_.size();
  std::fill(force_.begin(), force_.end(), Mode::zero());
  std::fill(torque_.begin(), torque_.end(), Mode::no_torque());
  for (Boundary<Mode>& b : boundaries_) {
    b.contact_force = Mode::zero();
    b.contact_torque = Mode::no_torque();
    b.contacts = 0;
  }
  double depth = 0.0;
  int active = 0;
  deepest_pair_ = -1;
  const bool loads = breakage_check_due();
  if (loads) load_sum_.assign(n, LoadSum{Mode::zero(), 0.0, 0});
  for (std::size_t k = 0; k < pairs_.size(); ++k) {
    const ContactPair<Mode>& p = pairs_[k];
    if (!p.active) continue;
    ++active;
    if (const double d = p.volume / p.contact_area; !(d <= depth)) {
      depth = d;
      deepest_pair_ = static_cast<int>(k);
    }
    const Vec& f = p.force;
    force_[p.i] -= f;
    torque_[p.i] -= Mode::moment(p.point - position_[p.i], f);
    const double magnitude = loads ? f.norm() : 0.0;
    if (loads) {
      load_sum_[p.i].magnitude += magnitude;
      ++load_sum_[p.i].contacts;
    }
    if (p.with_boundary()) {
      Boundary<Mode>& b = boundaries_[p.boundary()];
      b.contact_force += f;
      b.contact_torque += Mode::moment(p.point - b.position, f);
      ++b.contacts;
    } else {
      force_[p.j] += f;
      torque_[p.j] += Mode::moment(p.point - position_[p.j], f);
      if (loads) {
        load_sum_[p.j].magnitude += magnitude;
        ++load_sum_[p.j].contacts;
      }
    }
  }
  max_depth_ = depth;
  active_contacts_ = active;
  if (loads) {
    for (std::size_t i = 0; i < n; ++i) load_sum_[i].resultant = force_[i];  // (before damping)
  }
  if (params_.global_damping > 0.0) {
    const double c = params_.global_damping;
    for (std::size_t i = 0; i < n; ++i) {
      force_[i] -= (c * mass_[i]) * velocity_[i];
      torque_[i] -= Mode::damping_torque(c, inertia_[i], orientation_[i], angular_velocity_[i]);
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Diagnostics

template <class Mode>
std::string World<Mode>::describe_deepest_contact() const {
  if (deepest_pair_ < 0 || static_cast<std::size_t>(deepest_pair_) >= pairs_.size()) return "no contact";
  const ContactPair<Mode>& p = pairs_[static_cast<std::size_t>(deepest_pair_)];
  auto particle = [&](std::uint32_t i) {
    return fmt::format("particle {} (generation {}, mass {:.4g} g, inertia/true mass {:.3g})", id_[i],
                       generation_[i], 1e3 * mass_[i] * gravity_scale_[i], 1.0 / gravity_scale_[i]);
  };
  return fmt::format("between {} and {}: overlap {:.4g} mm^3 over a contact area of {:.4g} mm^2", particle(p.i),
                     p.with_boundary() ? fmt::format("'{}'", boundaries_[p.boundary()].name) : particle(p.j),
                     1e9 * p.volume, 1e6 * p.contact_area);
}

template <class Mode>
double World<Mode>::kinetic_energy() const {
  // Each particle's energy on the thread that owns its data (a scene asks for this after every
  // step; one thread reading every velocity would pull them all to its core), then the sum in
  // index order: the same terms added in the same order on any number of threads.
  const int n = static_cast<int>(position_.size());
  energy_scratch_.resize(position_.size());
  parallel_for(n, params_.threads, std::max(1, params_.parallel_min_items / 8), [&](int i) {
    energy_scratch_[i] = 0.5 * mass_[i] * velocity_[i].squaredNorm() +
                         Mode::rotational_energy(inertia_[i], orientation_[i], angular_velocity_[i]);
  });
  double e = 0.0;
  for (const double x : energy_scratch_) e += x;
  return e;
}

template <class Mode>
double World<Mode>::potential_energy() const {
  double e = 0.0;
  for (std::size_t i = 0; i < position_.size(); ++i)
    e -= mass_[i] * gravity_scale_[i] * gravity_.dot(position_[i]);
  return e;
}

template <class Mode>
typename World<Mode>::Vec World<Mode>::linear_momentum() const {
  Vec p = Mode::zero();
  for (std::size_t i = 0; i < position_.size(); ++i) p += mass_[i] * velocity_[i];
  return p;
}

template <class Mode>
double World<Mode>::total_mass() const {
  double m = 0.0;
  for (double x : mass_) m += x;
  return m;
}

template <class Mode>
std::uint64_t World<Mode>::state_hash() const {
  std::uint64_t h = 0xcbf29ce484222325ULL;
  for (std::size_t i = 0; i < position_.size(); ++i) {
    fnv(h, position_[i].data(), sizeof(double) * Mode::dim);
    fnv(h, &orientation_[i], sizeof(Orientation));
    fnv(h, velocity_[i].data(), sizeof(double) * Mode::dim);
    fnv(h, &angular_velocity_[i], sizeof(AngularVelocity));
  }
  for (const Boundary<Mode>& b : boundaries_) {
    fnv(h, b.position.data(), sizeof(double) * Mode::dim);
    fnv(h, &b.orientation, sizeof(Orientation));
  }
  return h;
}

template <class Mode>
std::size_t World<Mode>::memory_bytes() const {
  return bytes_of(position_) + bytes_of(orientation_) + bytes_of(velocity_) + bytes_of(angular_velocity_) +
         bytes_of(force_) + bytes_of(torque_) + bytes_of(mass_) + bytes_of(inv_mass_) + bytes_of(gravity_scale_) + bytes_of(original_width_) + bytes_of(inertia_) +
         bytes_of(inv_inertia_) + bytes_of(thickness_) + bytes_of(length_scale_) + bytes_of(radius_) + bytes_of(longest_edge_) +
         bytes_of(body_shape_) + bytes_of(world_shape_) + bytes_of(box_) + bytes_of(ref_position_) +
         bytes_of(ref_orientation_) + bytes_of(id_) + bytes_of(generation_) + bytes_of(pairs_) +
         bytes_of(pairs_scratch_) + bytes_of(pair_start_) + bytes_of(pair_list_) + bytes_of(pair_fill_) +
         bytes_of(boundary_pairs_) + bytes_of(pair_summary_) + bytes_of(load_sum_) + bytes_of(check_skip_) + bytes_of(energy_scratch_) +
         grid_.memory_bytes();
}

template class World<PrismMode>;
template class World<PolyhedronMode>;

}  // namespace rubble
