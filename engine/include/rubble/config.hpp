#pragma once
// Parameter files and canonical parameter records.
//
// A run file is TOML (SI units throughout; documented in docs/parameters.md):
//
//   [box]        length, height, thickness                          m
//   [particles]  size = "small" | "large" | "custom", width, height  m (custom only)
//   [packing]    seed, porosity, porosity_tolerance, deposition_friction, deposition_damping
//                (1/s), vibration_amplitude (m),
//                vibration_frequency (Hz), vibration_burst, vibration_time_limit,
//                deposition_time_limit, settle_time_limit (s), settle_kinetic_energy (J)
//   [material]   density (kg/m^3), youngs_modulus, plastic_limit (Pa), damping_ratio,
//                tangential_stiffness_ratio, friction_particle, friction_wall (1)
//   [breakage]   cohesion (Pa, `inf` = no breakage), friction (1), generation_limit,
//                min_fragment_area_fraction (1)
//   [loading]    pressure (Pa), mode = "area" | "constant", lid_mass (kg), lid_thickness (m),
//                consolidation_time_limit (s)
//   [analysis]   window (m)
//   [fidelity]   preset = "paper" | ..., then any knob of rubble::Fidelity to override it
//   [output]     snapshot_interval (m of δ, 0 = none)
//   [run]        threads
//
// Every key is checked: unknown keys and tables are errors, every value is range-checked, and
// each message names the file, the key, the value with its unit and the allowed range.
// Presets are data (engine/presets/presets.toml, compiled in).
#include <string>
#include <string_view>
#include <vector>

#include "rubble/scene_params.hpp"

namespace rubble {

// Parses a run file's text; `source` names it in error messages. Throws Error(invalid_input).
// A non-empty `preset_override` replaces the file's [fidelity] choice (preset and knobs) by
// that preset, resolved exactly as if the file had named it.
ShearRunParams parse_run_toml(std::string_view text, std::string_view source = "<input>",
                              std::string_view preset_override = {});
// Reads and parses a file (Error(io) when it cannot be read).
ShearRunParams load_run_file(const std::string& path, std::string_view preset_override = {});

// Presets (docs/model.md, "Fidelity presets"): names in file order, and one by name
// (Error(invalid_input) listing the known names when unknown).
std::vector<std::string> preset_names();
// Every key a run file may set, as "table.key", in the order the reader asks for them: the list
// the reader itself declares (docs/parameters.md documents each one; test_config checks).
std::vector<std::string> run_file_keys();
Fidelity preset(std::string_view name);
// The preset file's text, as compiled in.
std::string_view presets_toml();

// Canonical JSON: every field, fixed key order (sorted), doubles printed round-trip exact,
// infinity as the string "inf". Equal parameters give equal strings; the run identity of the
// service hashes this text. Thread counts are left out (results do not depend on them), and
// from_json gives threads = 1.
std::string to_canonical_json(const PackingParams& p);
std::string to_canonical_json(const ShearRunParams& p);
std::string to_canonical_json(const Fidelity& f);
// Inverses (Error(invalid_input) on a missing or malformed field); x == from_json(to_json(x)).
PackingParams packing_params_from_json(std::string_view json);
ShearRunParams shear_run_params_from_json(std::string_view json);
// "" when the two have the same canonical identity (to_canonical_json), otherwise the first
// field that differs with both values ("fidelity.time_step: 2e-06 against 1e-06").
std::string run_difference(const ShearRunParams& a, const ShearRunParams& b);

}  // namespace rubble
