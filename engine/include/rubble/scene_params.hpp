#pragma once
// What a shear test is asked to do: the packing (how it is made), the fidelity preset (the knobs a
// user trades for speed) and the run (material, strength, loading), each validated by validate()
// with an error that names the field, its value, its unit and the allowed range. Plain values,
// part of rubble_params: the runner, the worker, the server and the client share them without the
// engine. Run files and JSON: rubble/config.hpp.
#include <cstdint>
#include <limits>
#include <string>

#include "rubble/analysis.hpp"
#include "rubble/params.hpp"

namespace rubble {

// ---- Packing (docs/model.md, "Specimen preparation") --------------------------------------------
struct PackingParams {
  std::string size_class = "small";   // label of the block size ("small", "large", "custom")
  BlockSpec block;                    // w x h x t of one block, m (t = box thickness)
  double box_length = 0.6;            // L, m
  double box_height = 0.4;            // H, m
  // The box's thickness in blocks: B = layers x t. 1 is the study's pseudo-2D box; more needs
  // polyhedron mode (blocks free in 3D), and the packing is `layers` packings of prism mode side
  // by side across the thickness (docs/model.md, "Polyhedron mode").
  int layers = 1;
  std::uint64_t seed = 1;             // packing seed
  // How full the box is (docs/model.md, "Specimen preparation", step 3). 0 (the default): the box is
  // filled as in the experiments, with as many blocks as put the surface of the packing at rest
  // at the box height H (within one block height), whatever porosity that gives: more blocks
  // than needed are deposited and vibrated, the excess is struck off the top, and the rest
  // comes to rest. Otherwise the target porosity φ: n = round((1 − φ) L H t / V_block), vibrated
  // until φ <= target + tolerance; a target the preparation cannot reach is an error.
  double target_porosity = 0.0;       // φ, 1 (0: fill to H)
  double porosity_tolerance = 0.01;   // target mode: |φ − target| allowed at rest, 1
  // Preparation aids. Blocks are deposited under a drag (terminal speed g / drag) at the
  // deposition friction. Whatever the aids, the packing then comes to rest at the material's
  // own friction without drag (the last phase), so no structure stands only because of an aid:
  // a bed built at a raised friction collapses during preparation, not under the lid.
  double deposition_friction = 0.3;   // μ_c while depositing and vibrating, 1
  double deposition_damping = 10.0;   // drag rate on particle velocities while depositing, 1/s
  double vibration_amplitude = 0.001; // horizontal wall oscillation amplitude, m
  double vibration_frequency = 10.0;  // Hz
  double vibration_time = 0.5;        // fill mode: s of vibration (0: none)
  double vibration_burst = 0.1;       // target mode: s of vibration between porosity measurements
  double vibration_time_limit = 6.0;  // target mode: s of vibration at most
  double deposition_time_limit = 3.0; // s
  double settle_time_limit = 2.0;     // s for each settling phase, and for coming to rest
  double settle_kinetic_energy = 1.0e-6;  // settled when KE per particle below this, J
  // At rest: the largest speed of any particle point (|v| + |ω| r, r the circumradius) below
  // this. 1e-4 m/s moves a block 0.02 mm in 0.2 s, 0.1 % of the small blocks' height.
  double rest_speed = 1.0e-4;         // m/s
  // Material and time step of the packing simulation (docs/model.md, "Parameters of the study");
  // the run's own material may differ (material study) and starts from this arrangement.
  EngineParams engine;

  bool fills_to_height() const noexcept { return target_porosity == 0.0; }
  double box_thickness() const noexcept { return layers * block.thickness; }  // B, m
  // Blocks placed: target mode n = round((1 − φ) L H t / V_block); fill mode enough for a
  // surface at H + 2 h at φ = 0.15 (denser than any random packing of these blocks), of which
  // the excess is struck off.
  int block_count() const;
};

// Throws Error(invalid_input) naming the field, value, unit and allowed range.
void validate(const PackingParams& p);

// ---- Fidelity (docs/model.md, "Fidelity presets"): the knobs a user trades for speed ------------
struct Fidelity {
  std::string preset = "paper";         // name of the preset the values came from
  std::string mode = "prism";           // geometric mode: prism (pseudo-2D) or polyhedron (3D)
  double time_step = 5.0e-6;            // Δt, s; used when time_step_fraction is 0
  double time_step_fraction = 0.0;      // Δt as a fraction of the critical step (0: off), 1
  double shear_rate = 0.02;             // δ̇, m/s
  int breakage_check_interval = 1;      // steps between breakage checks
  double mesh_spacing = 1.0 / 20.0;     // boundary mesh spacing of the check, fraction of w
  double sample_interval = 1.0e-3;      // δ interval of one sample, m
  double max_shear_displacement = 0.4;  // δ_max, m
  // What a fragment too small for Δt gets: "adaptive", "mass_scaling" or "refuse"
  // (FragmentTimeStep, rubble/world.hpp).
  std::string fragment_time_step = "mass_scaling";
};
void validate(const Fidelity& f);

// ---- One shear test ------------------------------------------------------------------------
enum class LoadMode : std::uint8_t { area, constant };  // N = P A(δ)  or  N = P L t
// docs/model.md, "Consolidation": the lid rotates about z (free). A guided lid (fixed) keeps its
// orientation: on beds of large blocks (L / w = 10) a free lid can settle tilted by 5-15° on a
// rough surface.
enum class LidRotation : std::uint8_t { free, fixed };

struct ShearRunParams {
  PackingParams packing;                // which packing (and how it is made)
  // Run material: density, E, σ_p, ζ, κ, μ_c of the shear test; the time step comes from
  // `fidelity`, threads from here.
  EngineParams engine;
  BreakageParams breakage{.internal_cohesion = std::numeric_limits<double>::infinity()};  // c = ∞: off
  double confining_pressure = 5.75e3;   // P, Pa
  LoadMode load_mode = LoadMode::area;
  LidRotation lid_rotation = LidRotation::free;
  double lid_mass = 1.0;                // kg
  double lid_thickness = 0.02;          // m (y extent of the plate)
  double analysis_window = default_analysis_window;  // δ_w, m
  double consolidation_ramp_time = 0.4;   // s over which N grows from the lid's weight to P L t (quasi-static: README)
  double consolidation_time_limit = 2.0;  // s after the ramp
  double consolidation_min_time = 0.05;   // s
  double lid_rest_velocity = 1.0e-4;      // consolidated once |v_lid| below this, m/s
  double snapshot_interval = 0.0;         // δ between particle snapshots, m (0: none)
  Fidelity fidelity;
};
void validate(const ShearRunParams& p);

// First differing packing parameter as "field: a vs b", or empty when they match.
std::string packing_difference(const PackingParams& a, const PackingParams& b);

}  // namespace rubble
