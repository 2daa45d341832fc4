#pragma once
// The cost of a run before it runs (docs/performance.md, "Knowing the cost"): particle-steps
// from its parameters, core-seconds from rates measured on a machine (a calibration, made by
// `rubble-sim calibrate`, stored as JSON beside the build).
//
// The model, per run (one thread, the engine's own cost of a step per particle):
//   particles      N0 = (1 − φ) L H t / (w h t), φ the packed porosity of its block size
//   before shearing  N0 · T_prep / Δt particle-steps (release and consolidation, T_prep
//                  simulated seconds), at ns_before ns each
//   shearing       N̄ · δ_max / (δ̇ Δt) particle-steps, N̄ = N0 (1 + g δ_max / 2) with g the
//                  fragments per block per metre of δ, at ns_shear ns each; a breakage check
//                  every k steps costs ns_intact + (ns_breaking − ns_intact) / k
//   its packing    deposited blocks · steps of the packing procedure (growing as L^a), at
//                  ns_packing ns each; counted once per distinct packing (a campaign shares them)
// Rates come per class: block size × breakage (c finite or not), measured on the study's box
// (L = 0.6 m), scaled with L by a factor measured at L = 3.0 m (CostRates::factor_at_3m). Polyhedron-mode runs are priced at prism rates × polyhedron_factor.
// A breaking class may carry a table over the cohesion (CostRates::by_cohesion): a weak ice
// breaks most of its blocks during the release (c = 10 kPa: 76 large blocks -> 386 particles
// before shearing) and every search reaches farther (L_crit ∝ 1/c), so its runs cost several
// times one at c = 250 kPa, where the class's rates are measured.
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "rubble/scene_params.hpp"

namespace rubble {

// How a breaking class's cost changes with the cohesion c, at one measured c (L = 0.6 m, the
// `paper` preset): the factors are ratios to the class at its measured cohesion (250 kPa, where
// every factor is 1), the growth is absolute. Between two points the model interpolates linearly
// in ln c (see at_cohesion).
struct CohesionPoint {
  double cohesion = 250e3;             // c, Pa
  double particle_steps_before = 1.0;  // particle-steps before shearing / the class's N0 T_prep / Δt
  double particles_at_shearing = 1.0;  // particles when shearing starts / N0 (1 at the class's c)
  double growth_per_metre = 0.0;       // g while shearing at this c, 1/m
  double ns_before_shearing = 1.0;     // ns per particle-step / the class's, before shearing
  double ns_shearing = 1.0;            // and while shearing
};

struct CostRates {
  double porosity = 0.21;              // φ of the packings, 1
  double growth_per_metre = 0.0;       // g: new fragments per block per metre of δ, 1/m
  double before_shearing_time = 0.3;   // T_prep: release + consolidation, simulated s
  double ns_before_shearing = 250.0;   // wall ns per particle-step, release + consolidation
  double ns_shearing = 250.0;          // wall ns per particle-step while shearing
  // The cost per particle-step grows with the box (measured at L = 3.0 m against 0.6 m, small
  // blocks, seed 1, one thread): ns(L) = ns (1 + (f − 1)(L − 0.6 m) / 2.4 m), f this factor,
  // from L = 0.6 m on (1 below). Like the growth, kept by rubble-sim calibrate (which measures
  // L = 0.6 m only).
  double factor_at_3m = 1.0;
  double packing_steps = 1.0e5;        // steps of the packing procedure
  double ns_packing = 250.0;           // wall ns per particle-step of the packing
  // Breaking classes: the cost's dependence on c, ascending in c (empty: every c costs as the
  // class). Physics and ratios, not the machine's rates: kept by rubble-sim calibrate.
  std::vector<CohesionPoint> by_cohesion;
};

// The cohesion at which `rubble-sim calibrate` measures the breaking classes, Pa.
inline constexpr double kCalibrationCohesion = 250e3;

// The table's point at cohesion c (Pa, finite, > 0): interpolated in ln c between the table's
// points and, above its last, the class itself at kCalibrationCohesion; the first point below
// the table; the class itself (all factors 1, its growth) at and above kCalibrationCohesion or
// without a table.
CohesionPoint at_cohesion(const CostRates& r, double cohesion);

struct CostCalibration {
  std::string host;                    // where it was measured
  std::string created;                 // UTC, ISO 8601
  std::string engine_version;
  std::string source;                  // the file it was read from ("" when built in)
  double polyhedron_factor = 14.7;     // polyhedron / prism cost per particle-step
  // Packing steps grow with the box: steps(L) = packing_steps (L / 0.6 m)^a. Measured with
  // small blocks, seed 1: 1.03 M steps at 0.6 m, 1.91 M at 3.0 m (coming to rest takes 8.5 s
  // there), a = 0.38. Kept by rubble-sim calibrate, which measures L = 0.6 m only.
  double packing_length_exponent = 0.38;
  // "small/breaking", "small/intact", "large/breaking", "large/intact".
  std::map<std::string, CostRates> classes;
};

struct RunCost {
  std::string cost_class;              // the class whose rates priced it
  double particles = 0.0;              // N0
  double mean_particles = 0.0;         // N̄ while shearing
  double particle_steps_before = 0.0;  // release and consolidation
  double particle_steps_shearing = 0.0;
  double seconds_before = 0.0;         // wall s on one core
  double seconds_shearing = 0.0;
  double particle_steps() const noexcept { return particle_steps_before + particle_steps_shearing; }
  double core_seconds() const noexcept { return seconds_before + seconds_shearing; }
};

struct PackingCost {
  std::string cost_class;
  double blocks = 0.0;                 // deposited
  double particle_steps = 0.0;
  double core_seconds = 0.0;
};

// The class of a run: its block size ("custom" sizes take the class of the nearer block area)
// and whether it breaks.
std::string cost_class(const ShearRunParams& p, bool breaking);
RunCost estimate_run(const ShearRunParams& p, const CostCalibration& c);
PackingCost estimate_packing(const PackingParams& p, const CostCalibration& c);
// Δt the run starts with (fidelity.time_step, or the fraction of the intact block's critical
// step), s.
double nominal_time_step(const ShearRunParams& p);

// Threads for one run of `blocks` blocks on `cores` cores (rubble-worker --threads auto): one
// per kParticlesPerThread blocks, at least 1, at most `cores`. Below the crossover a second
// thread costs more in synchronisation than it saves (measured: docs/performance.md, "Threads").
inline constexpr double kParticlesPerThread = 700.0;
int auto_threads(double blocks, int cores) noexcept;
// The cores this process may run on (its CPU affinity mask: a Slurm allocation, taskset), >= 1.
int available_cores() noexcept;

// JSON (format "rubble-cost-calibration-1"). Throws rubble::Error(invalid_input) naming the file
// and the field for a malformed calibration.
std::string to_json(const CostCalibration& c);
CostCalibration calibration_from_json(const std::string& text, const std::string& source);
// A file's breaking class without a table over c takes the built-in one.
CostCalibration read_calibration(const std::string& path);
void write_calibration(const std::string& path, const CostCalibration& c);  // atomically
// The calibration measured on the development machine (engine/presets/cost-calibration.json,
// compiled in), for a build that has none of its own yet.
CostCalibration builtin_calibration();
// Where this machine's calibration lives: beside the running executable (the build directory,
// where `rubble-sim calibrate` writes it and `rubble` looks for it), or "cost-calibration.json"
// in the working directory if the executable's path cannot be read.
std::string default_calibration_path();

}  // namespace rubble
