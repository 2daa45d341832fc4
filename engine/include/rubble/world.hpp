#pragma once
// World<Mode>: the DEM of convex rigid blocks, one explicit step at a time.
//
// The step is a pipeline over compact per-particle arrays (hot data; ids and generations kept
// apart):
//
//   kick v += dt/2 a  ->  drift x += dt v  ->  place shapes, boxes  ->  neighbour list
//   (rebuilt only when something moved more than half the skin)  ->  narrow phase + contact
//   law per candidate pair (parallel)  ->  forces summed per body in pair order (serial)
//   ->  kick v += dt/2 a
//
// This is velocity Verlet (kick-drift-kick), second order and symplectic for the elastic part;
// velocity-dependent forces (damping, the tangential spring) see the half-step velocity, which
// is exactly the displacement of the last drift divided by dt.
//
// Determinism: every pair writes only its own record; bodies sum their forces in the fixed
// order of the sorted pair list; reductions are maxima. Results are bit-identical for any
// thread count.
//
// Boundaries are rigid convex shapes that interact with particles only: fixed walls, driven
// walls (prescribed velocity, optionally plus an oscillation), and a lid, which is driven in x
// (it copies the x velocity of the boundary it follows) and free in y and in rotation under a
// prescribed total downward force N that includes its own weight.
//
// Contact pairs carry their history (tangential force, plastic volume) from step to step; a
// pair that stops overlapping has its history reset; a rebuild of the candidate list carries
// the history of every pair that survives into the new list.
#include <cstdint>
#include <limits>
#include <string>
#include <type_traits>
#include <vector>

#include "rubble/breakage.hpp"
#include "rubble/contact_law.hpp"
#include "rubble/counters.hpp"
#include "rubble/grid.hpp"
#include "rubble/params.hpp"
#include "rubble/prism.hpp"

namespace rubble {

class StateArchive;  // rubble/state_archive.hpp

inline constexpr std::uint32_t kBoundaryBit = 0x80000000u;

// Zero of a scalar or of an Eigen vector (whose default constructor leaves it uninitialised).
template <class T>
T zero_of() noexcept {
  if constexpr (std::is_arithmetic_v<T>) {
    return T{0};
  } else {
    return T::Zero();
  }
}

enum class BoundaryKind : std::uint8_t { fixed, driven, lid };

template <class Mode>
struct Boundary {
  using Vec = typename Mode::Vec;
  std::string name;
  BoundaryKind kind = BoundaryKind::fixed;
  typename Mode::Shape shape;             // body frame, centroid at the origin
  Vec position = Mode::zero();            // centroid, m
  typename Mode::Orientation orientation = Mode::identity();  // rad (prism) or unit quaternion
  Vec velocity = Mode::zero();            // m/s (driven: the prescribed part)
  typename Mode::AngularVelocity angular_velocity = Mode::no_spin();  // rad/s
  // Driven walls: an oscillation added to the prescribed velocity,
  // v(t) = velocity + amplitude * 2 pi f cos(2 pi f (t - t0)).
  Vec oscillation_amplitude = Mode::zero();  // m
  double oscillation_frequency = 0.0;        // Hz
  double oscillation_start = 0.0;            // t0, s
  // Lid only.
  double mass = 0.0;                 // kg
  typename Mode::Inertia inertia = zero_of<typename Mode::Inertia>();  // kg m^2
  double load = 0.0;                 // N, total downward force on the rubble, own weight included
  int follow = -1;                   // boundary whose x velocity the lid copies (-1: none)
  bool rotation_free = true;         // false: the lid keeps its orientation (a guided lid)
  // Particle-boundary friction μ of this boundary; negative: the material's friction_wall.
  // (Polyhedron mode's pseudo-2D box: 0 on the front and back walls, which stand for the plane
  // of prism mode.)
  double friction = -1.0;

  // Outputs of the last step: the force and torque (about the centroid) the particles exert.
  Vec contact_force = Mode::zero();          // N
  typename Mode::Torque contact_torque = Mode::no_torque();  // N m
  int contacts = 0;

  // Placement of the last step.
  typename Mode::Shape world_shape;
  typename Mode::Box box;
  Vec current_velocity = Mode::zero();       // velocity used during the last step, m/s
};

template <class Mode>
struct ContactPair {
  using Vec = typename Mode::Vec;
  std::uint32_t i = 0;  // particle index
  std::uint32_t j = 0;  // particle index, or boundary index | kBoundaryBit
  ContactHistory<Mode::dim> history;
  // Results of the last step (valid when active).
  Vec point = Mode::zero();   // m
  Vec normal = Mode::zero();  // from i to j
  Vec force = Mode::zero();   // on j, N (the opposite acts on i)
  double volume = 0.0;        // m^3
  double contact_area = 0.0;  // m^2
  double normal_force = 0.0;  // N
  bool active = false;
  std::int8_t separator = 0;  // the narrow phase's separating edge (rubble/overlap.hpp); a hint, not saved
  bool with_boundary() const noexcept { return (j & kBoundaryBit) != 0; }
  std::uint32_t boundary() const noexcept { return j & ~kBoundaryBit; }
  std::uint64_t key() const noexcept { return (std::uint64_t{i} << 32) | j; }
};

// FragmentTimeStep, what a fragment too small for Δt gets: rubble/params.hpp.

// BreakageCounters, EngineCounters: rubble/counters.hpp.

template <class Mode>
class World {
 public:
  using Vec = typename Mode::Vec;
  using Shape = typename Mode::Shape;
  using Orientation = typename Mode::Orientation;
  using AngularVelocity = typename Mode::AngularVelocity;

  explicit World(const EngineParams& params);

  // --- building the scene -------------------------------------------------------------------
  // A particle from its shape in world coordinates (validated: convex, counter-clockwise);
  // thickness along z in m. Returns its index. Ids are unique and never reused (fragments get
  // new ones), so an id equals the index only until the first split.
  std::uint32_t add_particle(const Shape& world_shape, double thickness,
                             const Vec& velocity = Mode::zero(), AngularVelocity angular_velocity = Mode::no_spin());
  // Boundaries from their shape in world coordinates. Returns the boundary index.
  std::uint32_t add_fixed_wall(const std::string& name, const Shape& world_shape);
  std::uint32_t add_driven_wall(const std::string& name, const Shape& world_shape, const Vec& velocity);
  std::uint32_t add_lid(const std::string& name, const Shape& world_shape, double mass, double load);

  void set_boundary_velocity(std::uint32_t b, const Vec& velocity);
  void set_boundary_oscillation(std::uint32_t b, const Vec& amplitude, double frequency);
  void set_lid_load(std::uint32_t b, double load);  // N, total downward force (own weight included)
  void set_lid_follow(std::uint32_t b, int followed);
  // A free lid rotates under the torque of its contacts (the default); a guided one does not.
  void set_lid_rotation_free(std::uint32_t b, bool free);
  void set_global_damping(double rate);             // 1/s
  // Threads of the following steps (>= 1). Results do not depend on it.
  void set_threads(int threads);
  // This boundary's own particle-boundary friction (validated, [0, 10]).
  void set_boundary_friction(std::uint32_t b, double friction);
  void set_gravity(const Vec& g);

  // Breakage (docs/model.md, "Breakage"). Off (c = infinity) unless set: a World models only what its
  // scene asks for. Validated.
  void set_breakage(const BreakageParams& breakage);
  const BreakageParams& breakage() const noexcept { return breakage_; }
  // Recorded into breakage events; the shear-box scene sets it as it shears.
  void set_shear_displacement(double delta) noexcept { shear_displacement_ = delta; }
  // Splits particle i along the line through a and b (world frame, m) into two convex
  // fragments; [0] keeps index i, [1] is appended. Mass is conserved exactly, each fragment
  // moves with the parent's velocity field, contacts go to the fragment holding their point.
  // Returns false (nothing changed) when the cut would make a degenerate fragment.
  bool split_particle(std::uint32_t i, const Vec& a, const Vec& b);
  const std::vector<BreakageEvent<Mode>>& breakage_events() const noexcept { return events_; }
  const BreakageCounters& breakage_counters() const noexcept { return breakage_counters_; }
  // Critical time step of a fragment of this shape and thickness at the material's density
  // (the formula of critical_time_step()).
  double critical_time_step_of(const Shape& shape, double thickness) const;
  // What a fragment too small for the current Δt gets (default adaptive).
  void set_fragment_time_step(FragmentTimeStep policy) noexcept { fragment_time_step_ = policy; }
  FragmentTimeStep fragment_time_step() const noexcept { return fragment_time_step_; }

  // --- stepping -------------------------------------------------------------------------------
  // Checks the time step against the critical one and computes the initial forces; called by
  // the first step() if not called before.
  void initialize();
  void step();
  void run(std::uint64_t steps);

  // Critical time step of the stiffest possible mode (a particle pressed by full-face contacts
  // with rigid walls on two opposite faces, smallest mass): dt_crit = 2 / omega
  // (sqrt(1 + zeta^2) - zeta), omega^2 = 2 k_max / m, k_max = E * (longest edge * t) / l, m the
  // particle's inertial mass (raised for mass-scaled fragments). Infinity without particles.
  double critical_time_step() const;
  // The current Δt, s: params().time_step, lowered by the adaptive fragment rule.
  double time_step() const noexcept { return params_.time_step; }

  // --- state ----------------------------------------------------------------------------------
  const EngineParams& params() const noexcept { return params_; }
  std::size_t particle_count() const noexcept { return position_.size(); }
  double time() const noexcept { return time_; }
  std::uint64_t step_count() const noexcept { return counters_.steps; }
  const EngineCounters& counters() const noexcept { return counters_; }
  // Wall time per part of the step so far (rubble/counters.hpp); not part of the state.
  const StepProfile& profile() const noexcept { return profile_; }

  const std::vector<Vec>& positions() const noexcept { return position_; }
  const std::vector<Orientation>& orientations() const noexcept { return orientation_; }
  const std::vector<Vec>& velocities() const noexcept { return velocity_; }
  const std::vector<AngularVelocity>& angular_velocities() const noexcept { return angular_velocity_; }
  const std::vector<Vec>& forces() const noexcept { return force_; }
  const std::vector<double>& masses() const noexcept { return mass_; }
  const std::vector<double>& thicknesses() const noexcept { return thickness_; }
  const std::vector<Shape>& body_shapes() const noexcept { return body_shape_; }
  const std::vector<Shape>& world_shapes() const noexcept { return world_shape_; }
  const std::vector<std::uint64_t>& ids() const noexcept { return id_; }
  const std::vector<int>& generations() const noexcept { return generation_; }
  double length_scale(std::uint32_t i) const { return length_scale_.at(i); }
  typename Mode::Inertia inertia(std::uint32_t i) const { return inertia_.at(i); }
  const Vec& gravity() const noexcept { return gravity_; }

  const std::vector<Boundary<Mode>>& boundaries() const noexcept { return boundaries_; }
  const Boundary<Mode>& boundary(std::uint32_t b) const { return boundaries_.at(b); }
  const std::vector<ContactPair<Mode>>& pairs() const noexcept { return pairs_; }

  void set_particle_velocity(std::uint32_t i, const Vec& v, AngularVelocity w = Mode::no_spin());

  // --- checkpoints (engine/src/world_state.cpp) ---------------------------------------------
  // Every member that decides the rest of a run, exactly, as world.* columns: time, counters,
  // particles (shapes, poses, velocities, forces of the last step, masses, ids, generations,
  // neighbour-list reference poses), boundaries and the lid, the contact pairs with their
  // history, the breakage record. Breakage parameters and the fragment rule are the caller's
  // (they come from the run's parameters). load_state needs an empty world built with the
  // run's engine parameters; the thread count is the new world's own.
  void save_state(StateArchive& archive) const;
  void load_state(const StateArchive& archive);

  // --- diagnostics ----------------------------------------------------------------------------
  double kinetic_energy() const;           // J, particles (translation and rotation)
  double potential_energy() const;         // J, particles in gravity, relative to y = 0
  Vec linear_momentum() const;             // kg m/s
  double total_mass() const;               // kg, inertial (includes mass-scaling's added mass)
  // Weight of particle i over its inertial mass' weight: 1, below 1 for a mass-scaled fragment.
  double gravity_scale(std::uint32_t i) const { return gravity_scale_.at(i); }
  double max_overlap_depth() const noexcept { return max_depth_; }  // V / A_c of the last step, m
  // The contact of the largest V / A_c of the last step, in words (for error messages).
  std::string describe_deepest_contact() const;
  int active_contacts() const noexcept { return active_contacts_; }
  // FNV-1a of the bit patterns of every particle's pose and velocity and the lid states.
  std::uint64_t state_hash() const;
  // Bytes held by the per-particle arrays and the pair list (capacity, not size).
  std::size_t memory_bytes() const;

 private:
  void check_time_step() const;
  double critical_time_step_of_particle(std::uint32_t i) const;
  // The fragment time-step rule for a fragment just made at index i (adaptive or mass_scaling).
  void fit_fragment_to_time_step(std::uint32_t i);
  void breakage_pass();
  bool apply_split(std::uint32_t i, const Shape& keep, const Shape& append, const Vec& a, const Vec& b);
  void grow_particle_arrays(double thickness);
  void set_particle_shape(std::uint32_t i, const Shape& world_shape, const Vec& velocity,
                          AngularVelocity angular_velocity, double mass, int generation);
  void place_all();
  // Whether the neighbour list must be rebuilt: a particle moved (kick_and_drift measured it) or
  // a boundary moved more than half the skin since it was built, or a rebuild was asked for.
  bool needs_rebuild() const;
  void rebuild_neighbours();
  // dt: the step over which the tangential springs are incremented (0: forces only).
  void compute_contacts(double dt);
  void accumulate_forces();
  void accumulate_forces_serial();  // (one thread: the same sums, in one pass over the pairs)
  // Whether this step (the one counters_.steps is about to count) ends with a breakage check:
  // only then does the force sum also fill load_sum_ for it.
  bool breakage_check_due() const noexcept {
    return breakage_.enabled() &&
           (counters_.steps + 1) % static_cast<std::uint64_t>(breakage_.check_interval) == 0;
  }
  // The pair index below, rebuilt when the pair list changed (neighbour rebuild, split, restore).
  void index_pairs();
  void ensure_pair_index() {
    if (pair_index_stale_ || pair_start_.size() != position_.size() + 1) index_pairs();
  }
  void kick(double half_dt);
  void kick_lids(double half_dt);
  // The first half-kick and the drift of a step in one pass over each particle (then the
  // boundaries'), measuring as it goes how far each particle moved since the last rebuild.
  void kick_and_drift(double half_dt, double dt);
  std::uint32_t add_boundary(Boundary<Mode> b, const Shape& world_shape);
  Vec boundary_velocity(const Boundary<Mode>& b, double t) const;

  EngineParams params_;
  Vec gravity_ = Mode::zero();  // params_.gravity in the mode's space (in 3D: z = 0 unless set)
  ContactMaterial particle_material_;
  ContactMaterial wall_material_;
  double time_ = 0.0;
  bool initialized_ = false;
  bool rebuild_requested_ = true;
  EngineCounters counters_;
  StepProfile profile_;

  // Hot per-particle arrays.
  std::vector<Vec> position_;
  std::vector<Orientation> orientation_;
  std::vector<Vec> velocity_;
  std::vector<AngularVelocity> angular_velocity_;
  std::vector<Vec> force_;
  std::vector<typename Mode::Torque> torque_;
  std::vector<double> mass_, inv_mass_;
  std::vector<double> gravity_scale_;  // true mass / inertial mass (1 unless mass-scaled)
  std::vector<double> original_width_;  // w of the original block a particle comes from, m
  std::vector<typename Mode::Inertia> inertia_, inv_inertia_;
  std::vector<double> thickness_, length_scale_, radius_;
  std::vector<Shape> body_shape_, world_shape_;
  std::vector<typename Mode::Box> box_;
  // Reference poses of the last neighbour-list build.
  std::vector<Vec> ref_position_;
  std::vector<Orientation> ref_orientation_;
  // Cold per-particle data.
  std::vector<std::uint64_t> id_;
  std::vector<int> generation_;
  std::uint64_t next_id_ = 0;

  std::vector<Boundary<Mode>> boundaries_;
  std::vector<Vec> boundary_ref_position_;
  std::vector<Orientation> boundary_ref_orientation_;
  std::vector<double> boundary_radius_;

  std::vector<ContactPair<Mode>> pairs_;
  std::vector<ContactPair<Mode>> pairs_scratch_;
  UniformGrid<Mode::dim> grid_;  // the broad phase (rubble/grid.hpp)
  double skin_ = 0.0;
  // kick_and_drift's measure for needs_rebuild: the largest displacement since the last rebuild
  // (m) and the first particle whose displacement is not finite (particle_count() if none).
  double moved_max_ = 0.0;
  int moved_first_non_finite_ = std::numeric_limits<int>::max();

  double max_depth_ = 0.0;
  int deepest_pair_ = -1;
  int active_contacts_ = 0;

  BreakageParams breakage_;
  BreakageCounters breakage_counters_;
  FragmentTimeStep fragment_time_step_ = FragmentTimeStep::adaptive;
  std::vector<BreakageEvent<Mode>> events_;
  double shear_displacement_ = 0.0;
  // Per-particle index of the pair list: the pairs of particle i (as i or as j, active or not) are
  // pair_list_[pair_start_[i] .. pair_start_[i + 1]), in pair order, so that each particle sums
  // its own forces in the order of the serial sum over the pairs (bit for bit, on any number of
  // threads) and the breakage check finds its contacts; the pairs with a boundary, in pair order.
  std::vector<std::uint32_t> pair_start_, pair_list_, pair_fill_, boundary_pairs_;
  bool pair_index_stale_ = true;
  // Per particle, from the force sum: its deepest pair as body i (depth, pair) and its active
  // pairs as body i; merged in particle order (= pair order) into the world's.
  struct PairSummary {
    double depth;
    int deepest;
    int active;
  };
  std::vector<PairSummary> pair_summary_;
  // Per particle, from the force sum of a step that ends with a breakage check: its active
  // contacts, the sum of their force magnitudes and their resultant, each added in pair order
  // (the breakage check's force bound, which clears most particles without reading their pairs).
  struct LoadSum {
    Vec resultant;
    double magnitude;
    int contacts;
  };
  std::vector<LoadSum> load_sum_;
  mutable std::vector<double> energy_scratch_;  // kinetic_energy(): one term per particle
  // Per particle, from the breakage check: 0 checked, 1 too few contacts, 2 generation limit.
  std::vector<unsigned char> check_skip_;
  std::vector<double> longest_edge_;  // w of each particle, m (cold: breakage only)
};

using PrismWorld = World<PrismMode>;
extern template class World<PrismMode>;

}  // namespace rubble
