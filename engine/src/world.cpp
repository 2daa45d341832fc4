#include "rubble/world.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include <fmt/format.h>

#include "rubble/error.hpp"

namespace rubble {
namespace {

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
  particle_material_ = params_.particle_material();
  wall_material_ = params_.wall_material();
}

// ---------------------------------------------------------------------------------------------
// Building the scene

template <class Mode>
std::uint32_t World<Mode>::add_particle(const Shape& world_shape, double thickness, const Vec& velocity,
                                        AngularVelocity angular_velocity) {
  const std::size_t index = position_.size();
  validate(world_shape, fmt::format("particle {}: shape", index));
  require_positive(fmt::format("particle {}: thickness", index), thickness, "m");
  const Vec c = centroid(world_shape);
  const Shape body = translated(world_shape, -c);
  const double a = area(body);
  const double m = params_.density * thickness * a;
  const double j = params_.density * thickness * polar_moment(body);

  position_.push_back(c);
  orientation_.push_back(Orientation{});
  velocity_.push_back(velocity);
  angular_velocity_.push_back(angular_velocity);
  force_.push_back(Mode::zero());
  torque_.push_back({});
  mass_.push_back(m);
  inv_mass_.push_back(1.0 / m);
  inertia_.push_back(j);
  inv_inertia_.push_back(1.0 / j);
  thickness_.push_back(thickness);
  length_scale_.push_back(std::sqrt(a / M_PI));
  radius_.push_back(circumradius(body, Vec2::Zero()));
  body_shape_.push_back(body);
  world_shape_.push_back(world_shape);
  box_.push_back(Mode::bounds(world_shape));
  ref_position_.push_back(c);
  ref_orientation_.push_back(Orientation{});
  id_.push_back(next_id_++);
  generation_.push_back(0);
  rebuild_requested_ = true;
  if (initialized_) check_time_step();
  return static_cast<std::uint32_t>(index);
}

template <class Mode>
std::uint32_t World<Mode>::add_boundary(Boundary<Mode> b, const Shape& world_shape) {
  validate(world_shape, fmt::format("boundary '{}': shape", b.name));
  const Vec c = centroid(world_shape);
  b.shape = translated(world_shape, -c);
  b.position = c;
  b.world_shape = world_shape;
  b.box = Mode::bounds(world_shape);
  boundary_ref_position_.push_back(c);
  boundary_ref_orientation_.push_back(Orientation{});
  boundary_radius_.push_back(circumradius(b.shape, Vec2::Zero()));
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
  const double a = area(world_shape);
  b.inertia = mass * polar_moment(world_shape) / a;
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
void World<Mode>::set_global_damping(double rate) {
  require_range("global_damping", rate, "1/s", 0.0, 1.0e6);
  params_.global_damping = rate;
}

template <class Mode>
void World<Mode>::set_gravity(const Vec& g) {
  for (int d = 0; d < Mode::dim; ++d) require_range(fmt::format("gravity[{}]", d), g[d], "m/s^2", -1.0e3, 1.0e3);
  params_.gravity = g;
}

template <class Mode>
void World<Mode>::set_particle_velocity(std::uint32_t i, const Vec& v, AngularVelocity w) {
  velocity_.at(i) = v;
  angular_velocity_.at(i) = w;
}

// ---------------------------------------------------------------------------------------------
// Time step

template <class Mode>
double World<Mode>::critical_time_step() const {
  double dt = std::numeric_limits<double>::infinity();
  const double zeta = params_.damping_ratio;
  const double damping_factor = std::sqrt(1.0 + zeta * zeta) - zeta;
  for (std::size_t i = 0; i < position_.size(); ++i) {
    const double face = longest_edge(body_shape_[i]) * thickness_[i];
    const double k = contact_stiffness(params_.youngs_modulus, face, length_scale_[i]);
    const double omega = std::sqrt(k / mass_[i]);
    dt = std::min(dt, 2.0 / omega * damping_factor);
  }
  return dt;
}

template <class Mode>
void World<Mode>::check_time_step() const {
  const double crit = critical_time_step();
  const double allowed = params_.time_step_safety * crit;
  if (params_.time_step > allowed) {
    throw Error(ErrorCode::invalid_input,
                fmt::format("time_step = {:.6g} s exceeds the allowed {:.6g} s (time_step_safety {} x "
                            "critical time step {:.6g} s of the stiffest possible contact)",
                            params_.time_step, allowed, params_.time_step_safety, crit));
  }
}

template <class Mode>
void World<Mode>::initialize() {
  check_time_step();
  place_all();
  rebuild_neighbours();
  compute_contacts();
  accumulate_forces();
  initialized_ = true;
}

template <class Mode>
void World<Mode>::step() {
  if (!initialized_) initialize();
  const double dt = params_.time_step;
  kick(0.5 * dt);
  drift(dt);
  time_ += dt;
  place_all();
  if (needs_rebuild()) rebuild_neighbours();
  compute_contacts();
  accumulate_forces();
  kick(0.5 * dt);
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
  const Vec g = params_.gravity;
  const int nt = params_.threads;
#pragma omp parallel for schedule(static) num_threads(nt) if (nt > 1 && n > 64)
  for (int i = 0; i < n; ++i) {
    velocity_[i] += h * (force_[i] * inv_mass_[i] + g);
    angular_velocity_[i] += h * torque_[i] * inv_inertia_[i];
  }
  for (Boundary<Mode>& b : boundaries_) {
    if (b.kind != BoundaryKind::lid) continue;
    // Free in y and rotation; the external force is the load N straight down (own weight included).
    b.velocity.y() += h * (b.contact_force.y() - b.load) / b.mass;
    b.angular_velocity += h * b.contact_torque / b.inertia;
  }
}

template <class Mode>
void World<Mode>::drift(double dt) {
  const int n = static_cast<int>(position_.size());
  const int nt = params_.threads;
  int bad = -1;
#pragma omp parallel for schedule(static) num_threads(nt) if (nt > 1 && n > 64) reduction(max : bad)
  for (int i = 0; i < n; ++i) {
    position_[i] += dt * velocity_[i];
    orientation_[i] = Mode::advance(orientation_[i], angular_velocity_[i], dt);
    if (!position_[i].allFinite() || !std::isfinite(orientation_[i])) bad = std::max(bad, i);
  }
  if (bad >= 0) {
    throw Error(ErrorCode::numerical_blowup,
                fmt::format("particle {} has a non-finite position at t = {:.9g} s (step {})", bad, time_,
                            counters_.steps));
  }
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
    if (!b.position.allFinite()) {
      throw Error(ErrorCode::numerical_blowup,
                  fmt::format("lid '{}' has a non-finite position at t = {:.9g} s", b.name, time_));
    }
  }
}

template <class Mode>
void World<Mode>::place_all() {
  const int n = static_cast<int>(position_.size());
  const int nt = params_.threads;
#pragma omp parallel for schedule(static) num_threads(nt) if (nt > 1 && n > 64)
  for (int i = 0; i < n; ++i) {
    Mode::place(body_shape_[i], position_[i], orientation_[i], world_shape_[i]);
    box_[i] = Mode::bounds(world_shape_[i]);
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
  if (rebuild_requested_) return true;
  const double limit = 0.5 * skin_;
  const int n = static_cast<int>(position_.size());
  const int nt = params_.threads;
  double worst = 0.0;
#pragma omp parallel for schedule(static) num_threads(nt) if (nt > 1 && n > 64) reduction(max : worst)
  for (int i = 0; i < n; ++i) {
    worst = std::max(worst, Mode::displacement(position_[i], orientation_[i], ref_position_[i],
                                               ref_orientation_[i], radius_[i]));
  }
  if (worst > limit) return true;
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
    // Grid cells at least as large as the largest inflated box, so that overlapping boxes have
    // their centres in the same or adjacent cells.
    Vec2 lo(std::numeric_limits<double>::infinity(), std::numeric_limits<double>::infinity());
    Vec2 hi = -lo;
    double cell = 0.0;
    for (std::size_t i = 0; i < n; ++i) {
      const Vec2 c = 0.5 * (box_[i].lo + box_[i].hi);
      lo = lo.cwiseMin(c);
      hi = hi.cwiseMax(c);
      const Vec2 ext = box_[i].hi - box_[i].lo;
      cell = std::max(cell, std::max(ext.x(), ext.y()) + 2.0 * margin);
    }
    const double max_cells = std::max<double>(16.0, 4.0 * static_cast<double>(n));
    auto cells_for = [&](double c) {
      return std::make_pair(static_cast<long>((hi.x() - lo.x()) / c) + 1, static_cast<long>((hi.y() - lo.y()) / c) + 1);
    };
    auto [nx, ny] = cells_for(cell);
    while (static_cast<double>(nx) * static_cast<double>(ny) > max_cells) {
      cell *= 1.5;
      std::tie(nx, ny) = cells_for(cell);
    }
    const std::size_t ncell = static_cast<std::size_t>(nx * ny);
    grid_cell_of_.resize(n);
    grid_cell_start_.assign(ncell + 1, 0);
    grid_order_.resize(n);
    auto cell_xy = [&](std::size_t i) {
      const Vec2 c = 0.5 * (box_[i].lo + box_[i].hi);
      long cx = std::clamp(static_cast<long>((c.x() - lo.x()) / cell), 0L, nx - 1);
      long cy = std::clamp(static_cast<long>((c.y() - lo.y()) / cell), 0L, ny - 1);
      return std::make_pair(cx, cy);
    };
    for (std::size_t i = 0; i < n; ++i) {
      auto [cx, cy] = cell_xy(i);
      grid_cell_of_[i] = static_cast<std::uint32_t>(cy * nx + cx);
      ++grid_cell_start_[grid_cell_of_[i] + 1];
    }
    for (std::size_t c = 0; c < ncell; ++c) grid_cell_start_[c + 1] += grid_cell_start_[c];
    {
      std::vector<std::uint32_t> fill(grid_cell_start_.begin(), grid_cell_start_.end() - 1);
      for (std::size_t i = 0; i < n; ++i) grid_order_[fill[grid_cell_of_[i]]++] = static_cast<std::uint32_t>(i);
    }
    std::vector<std::uint32_t> partners;
    for (std::size_t i = 0; i < n; ++i) {
      partners.clear();
      const Aabb2 bi = box_[i].inflated(margin);
      auto [cx, cy] = cell_xy(i);
      for (long y = std::max(0L, cy - 1); y <= std::min(ny - 1, cy + 1); ++y) {
        for (long x = std::max(0L, cx - 1); x <= std::min(nx - 1, cx + 1); ++x) {
          const std::size_t c = static_cast<std::size_t>(y * nx + x);
          for (std::uint32_t k = grid_cell_start_[c]; k < grid_cell_start_[c + 1]; ++k) {
            const std::uint32_t j = grid_order_[k];
            if (j <= i) continue;
            if (bi.overlaps(box_[j].inflated(margin))) partners.push_back(j);
          }
        }
      }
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
void World<Mode>::compute_contacts() {
  const int np = static_cast<int>(pairs_.size());
  const int nt = params_.threads;
  const double dt = params_.time_step;
  double depth = 0.0;
  int active = 0;
#pragma omp parallel for schedule(static) num_threads(nt) if (nt > 1 && np > 128) reduction(max : depth) reduction(+ : active)
  for (int k = 0; k < np; ++k) {
    ContactPair<Mode>& p = pairs_[k];
    const std::uint32_t i = p.i;
    ContactGeometry<Mode::dim> g;
    ContactInput<Mode::dim> in;
    Vec vj = Mode::zero();
    const ContactMaterial* mat;
    if (p.with_boundary()) {
      const Boundary<Mode>& b = boundaries_[p.boundary()];
      if (box_[i].overlaps(b.box)) g = Mode::overlap(world_shape_[i], b.world_shape, thickness_[i]);
      if (g.volume > 0.0) {
        in.length_scale = length_scale_[i];
        in.effective_mass = b.kind == BoundaryKind::lid ? mass_[i] * b.mass / (mass_[i] + b.mass) : mass_[i];
        vj = Mode::point_velocity(b.current_velocity, b.angular_velocity, g.point - b.position);
      }
      mat = &wall_material_;
    } else {
      const std::uint32_t j = p.j;
      if (box_[i].overlaps(box_[j]))
        g = Mode::overlap(world_shape_[i], world_shape_[j], std::min(thickness_[i], thickness_[j]));
      if (g.volume > 0.0) {
        in.length_scale = length_scale_[i] + length_scale_[j];
        in.effective_mass = mass_[i] * mass_[j] / (mass_[i] + mass_[j]);
        vj = Mode::point_velocity(velocity_[j], angular_velocity_[j], g.point - position_[j]);
      }
      mat = &particle_material_;
    }
    if (!(g.volume > 0.0)) {
      if (p.active) {
        p.history.reset();
        p.active = false;
        p.normal_force = 0.0;
        p.force = Mode::zero();
      }
      continue;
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
    ++active;
    depth = std::max(depth, g.depth());
  }
  counters_.pair_tests += static_cast<std::uint64_t>(np);
  counters_.contact_evaluations += static_cast<std::uint64_t>(active);
  max_depth_ = depth;
  active_contacts_ = active;
}

template <class Mode>
void World<Mode>::accumulate_forces() {
  const std::size_t n = position_.size();
  std::fill(force_.begin(), force_.end(), Mode::zero());
  std::fill(torque_.begin(), torque_.end(), typename Mode::Torque{});
  for (Boundary<Mode>& b : boundaries_) {
    b.contact_force = Mode::zero();
    b.contact_torque = {};
    b.contacts = 0;
  }
  // Fixed order: the sorted pair list.
  for (const ContactPair<Mode>& p : pairs_) {
    if (!p.active) continue;
    const Vec& f = p.force;
    force_[p.i] -= f;
    torque_[p.i] -= Mode::moment(p.point - position_[p.i], f);
    if (p.with_boundary()) {
      Boundary<Mode>& b = boundaries_[p.boundary()];
      b.contact_force += f;
      b.contact_torque += Mode::moment(p.point - b.position, f);
      ++b.contacts;
    } else {
      force_[p.j] += f;
      torque_[p.j] += Mode::moment(p.point - position_[p.j], f);
    }
  }
  if (params_.global_damping > 0.0) {
    const double c = params_.global_damping;
    for (std::size_t i = 0; i < n; ++i) {
      force_[i] -= (c * mass_[i]) * velocity_[i];
      torque_[i] -= (c * inertia_[i]) * angular_velocity_[i];
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Diagnostics

template <class Mode>
double World<Mode>::kinetic_energy() const {
  double e = 0.0;
  for (std::size_t i = 0; i < position_.size(); ++i) {
    e += 0.5 * mass_[i] * velocity_[i].squaredNorm() +
         0.5 * inertia_[i] * angular_velocity_[i] * angular_velocity_[i];
  }
  return e;
}

template <class Mode>
double World<Mode>::potential_energy() const {
  double e = 0.0;
  for (std::size_t i = 0; i < position_.size(); ++i) e -= mass_[i] * params_.gravity.dot(position_[i]);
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
         bytes_of(force_) + bytes_of(torque_) + bytes_of(mass_) + bytes_of(inv_mass_) + bytes_of(inertia_) +
         bytes_of(inv_inertia_) + bytes_of(thickness_) + bytes_of(length_scale_) + bytes_of(radius_) +
         bytes_of(body_shape_) + bytes_of(world_shape_) + bytes_of(box_) + bytes_of(ref_position_) +
         bytes_of(ref_orientation_) + bytes_of(id_) + bytes_of(generation_) + bytes_of(pairs_) +
         bytes_of(pairs_scratch_) + bytes_of(grid_cell_start_) + bytes_of(grid_order_) + bytes_of(grid_cell_of_);
}

template class World<PrismMode>;

}  // namespace rubble
