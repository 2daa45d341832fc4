#pragma once
// What a shear test produces: a packing (the arrangement of blocks and how it was reached), the
// δ-sampled series, the breakage events, particle snapshots and the run's summary, and the progress
// reports of long phases. Plain values: rubble/h5io.hpp writes and reads them, rubble/shear_box.hpp
// computes them.
#include <array>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "rubble/analysis.hpp"
#include "rubble/breakage.hpp"
#include "rubble/counters.hpp"
#include "rubble/polyhedron.hpp"  // Vec3
#include "rubble/prism.hpp"
#include "rubble/scene_params.hpp"
#include "rubble/state_archive.hpp"

namespace rubble {

struct PackedParticle {
  std::vector<Vec2> vertices;  // world frame, counter-clockwise, m
  Vec2 velocity{0.0, 0.0};     // m/s
  double angular_velocity = 0.0;  // rad/s
  // A packing deposited in 3D (box.layers > 1, polyhedron mode): the body's corners (world
  // frame), its velocity, world ω and the normal of its base plane; `vertices`, `velocity` and
  // `angular_velocity` then hold its outline on the box plane and the in-plane parts.
  struct Solid {
    std::vector<Vec3> corners;         // m
    Vec3 velocity = Vec3::Zero();      // m/s
    Vec3 angular_velocity = Vec3::Zero();  // rad/s
    Vec3 base = Vec3::UnitZ();         // unit
  } solid;
  bool in_3d() const noexcept { return !solid.corners.empty(); }
};

struct Packing {
  PackingParams params;
  std::vector<PackedParticle> particles;
  // Measured.
  double porosity = 0.0;             // φ achieved (docs/model.md, "Porosity"), 1
  double surface_height = 0.0;       // h_s, m
  double porosity_after_deposition = 0.0;  // 1
  double deposition_time = 0.0;      // s simulated
  double vibration_time = 0.0;       // s simulated
  double settle_time = 0.0;          // s simulated
  double rest_time = 0.0;            // s simulated coming to rest at the material's friction
  double rest_speed = 0.0;           // largest particle speed at the end, m/s
  // Releases from the stored form (no tangential springs) until one moved no block: how many,
  // and the largest displacement in the last one, m.
  std::uint64_t rest_releases = 0;
  double rest_drift = 0.0;
  std::uint64_t blocks_placed = 0;   // blocks deposited
  std::uint64_t blocks_removed = 0;  // fill mode: struck off the top
  bool reached_target = false;       // at rest, and (target mode) |φ − target| <= tolerance
  std::uint64_t steps = 0;
  std::uint64_t particle_steps = 0;
};

// Called during long phases; returns false to cancel (the phase throws Error(cancelled)).
struct Progress {
  std::string phase;           // "deposition", "vibration", "settling", "consolidation", "shearing"
  double time = 0.0;           // simulated time, s
  double shear_displacement = 0.0;  // δ, m (shearing)
  double max_shear_displacement = 0.0;  // δ_max, m (shearing)
  double porosity = 0.0;       // latest measurement (packing)
  std::uint64_t steps = 0;
  std::uint64_t particles = 0;
  std::uint64_t breakage_events = 0;
};
using ProgressCallback = std::function<bool(const Progress&)>;

// δ-sampled series, one entry per sample; each value the mean over its δ interval unless said.
struct ShearSeries {
  std::vector<double> shear_displacement;  // δ at the interval's end, m
  std::vector<double> time;                // s at the interval's end
  std::vector<double> shear_force;         // S, N (x force of the particles on the upper
                                           // half: end walls, flange and lid; resisting +)
  std::vector<double> shear_area;          // A(δ) = (L − δ) t at the interval's end, m^2
  std::vector<double> shear_stress;        // τ_R = S / A, Pa
  std::vector<double> normal_load;         // N applied on the lid, N
  std::vector<double> lid_height;          // y of the lid's bottom face centre, m
  std::vector<double> lid_rotation;        // rad, counter-clockwise
  std::vector<double> floor_force;         // downward force of the particles on the floor, N
  std::vector<double> kinetic_energy;      // J
  std::vector<double> max_overlap;         // largest V/A_c in the interval (maximum), m
  std::vector<std::uint64_t> particle_count;   // at the interval's end
  std::vector<std::uint64_t> breakage_count;   // cumulative events at the interval's end
  std::size_t size() const noexcept { return shear_displacement.size(); }
};

// A particle state for ParaView: outlines, velocity, generation, stress measure.
struct ParticleSnapshot {
  double shear_displacement = 0.0;  // m
  double time = 0.0;                // s
  std::vector<std::uint64_t> id;
  std::vector<int> generation;
  std::vector<Vec2> position;       // centroid, m
  std::vector<Vec2> velocity;       // m/s
  std::vector<double> angular_velocity;  // rad/s
  // Mean stress of each particle, p = −trace(σ̄)/2 with σ̄ = (1/A) Σ_c x_c ⊗ f_c (Love–Weber
  // over its contacts, compression positive), Pa.
  std::vector<double> mean_stress;
  std::vector<std::uint32_t> vertex_offset;  // particle k's vertices are [offset[k], offset[k+1])
  std::vector<Vec2> vertices;       // world frame, m
  std::vector<Vec2> boundary_vertices;        // walls, flanges, lid outlines, m
  std::vector<std::uint32_t> boundary_offset;
  // Polyhedron mode: the bodies in 3D (empty in prism mode; the fields above then hold their
  // state and outlines on the box plane).
  struct Solid {
    std::vector<Vec3> position;          // centroid, m
    std::vector<Vec3> velocity;          // m/s
    std::vector<Vec3> angular_velocity;  // world frame, rad/s
    // Unit quaternion (w, x, y, z) turning the body's principal frame into the world frame.
    std::vector<std::array<double, 4>> orientation;
    std::vector<std::uint32_t> vertex_offset;  // particle k's corners are [offset[k], offset[k+1])
    std::vector<Vec3> vertices;                // corners, world frame, m
    std::vector<std::uint32_t> face_offset;    // particle k's faces are [face_offset[k], face_offset[k+1])
    std::vector<std::uint32_t> loop_offset;    // face f's corners are loop[loop_offset[f] .. loop_offset[f+1])
    std::vector<std::uint32_t> loop;           // rows of `vertices`, counter-clockwise seen from outside

    bool empty() const noexcept { return position.empty(); }
  } solid;
};

struct ShearRunSummary {
  WindowStats window;                // S̄, Sᵐ, τ̄_R, τ_Rᵐ over [0, δ_w]
  std::uint64_t breakage_events = 0;
  // Of those, the events before shearing starts (release of the packing at the run's material
  // and consolidation under the lid) and during shearing: the experiment, not the preparation,
  // should decide what breaks.
  std::uint64_t breakage_events_before_shearing = 0;
  std::uint64_t breakage_events_during_shearing = 0;
  std::uint64_t initial_particles = 0;
  std::uint64_t final_particles = 0;
  double porosity = 0.0;             // of the packing
  // φ of the specimen after consolidation (same measure, the particles only): the packing is
  // prepared at the deposition friction and settles further at the run's own friction.
  double porosity_consolidated = 0.0;
  double lid_height_consolidated = 0.0;  // m, at δ = 0
  double dilation = 0.0;             // lid height at δ_max minus at δ = 0, m
  double time_step = 0.0;            // Δt used, s
  double critical_time_step = 0.0;   // at the start of shearing, s
  double release_time = 0.0;         // s simulated coming to rest at the run's material
  double consolidation_time = 0.0;   // s simulated
  double shear_start_time = 0.0;     // simulated time at which shearing starts, s
  std::uint64_t steps = 0;           // consolidation + shearing
  std::uint64_t particle_steps = 0;
  EngineCounters engine;             // work counters of the run
  BreakageCounters breakage;         // also the fragment time-step rule's record
  std::string fragment_time_step;    // the rule used (Fidelity::fragment_time_step)
  // What the scene required, so that tests can check the engine did nothing more: the
  // geometric mode's dimension (2: prisms, whose contacts are polygon clippings), the lids
  // (0 without confinement), and the snapshot work (0 when snapshots are off).
  std::uint64_t geometry_dimension = 0;
  std::uint64_t lids = 0;
  std::uint64_t snapshots = 0;
  std::uint64_t snapshot_particles = 0;  // particle records written, summed over snapshots
  std::uint64_t snapshot_contacts = 0;   // contacts visited for the mean stresses
};

struct ShearRunResult {
  ShearRunParams params;
  ShearSeries series;
  std::vector<BreakageEvent<PrismMode>> events;
  std::vector<ParticleSnapshot> snapshots;
  ShearRunSummary summary;
  RunProfile profile;  // wall time per phase and part, of this process only (not in run files)
};

// A checkpoint (docs/hdf5-layout.md, "Checkpoint file"; rubble/shear_box.hpp makes and
// resumes them, rubble/h5io.hpp stores them).
// Everything that decides the rest of a run after some step: the world (rubble/world.hpp,
// save_state), the phase and its loop variables, the series, snapshots and summary so far.
struct ShearCheckpoint {
  ShearRunParams params;            // the run's parameters, resolved
  std::string phase;                // "release", "consolidation" or "shearing"
  std::uint64_t steps = 0;          // engine steps done
  double time = 0.0;                // simulated, s
  double shear_displacement = 0.0;  // δ, m (0 before shearing)
  std::uint64_t particles = 0;
  std::uint64_t breakage_events = 0;
  StateArchive state;               // world.*, run.*, result.* columns
};

}  // namespace rubble
