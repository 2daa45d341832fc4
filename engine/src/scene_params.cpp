// The parameters of a packing, a fidelity preset and a shear run: derived values and validation
// (rubble/scene_params.hpp). No engine code: the server validates a submission with these.
#include "rubble/scene_params.hpp"

#include <cmath>
#include <cstring>

#include <fmt/format.h>

#include "rubble/error.hpp"

namespace rubble {

namespace {
// Fill mode deposits enough blocks for a surface at H + 2 h at this porosity: denser than any
// random packing of these rectangles (φ ≈ 0.2-0.3 measured), so the box always overfills.
constexpr double kFillPorosity = 0.15;
}  // namespace

int PackingParams::block_count() const {
  const double v_block = block.width * block.height * block.thickness;
  if (fills_to_height())
    return static_cast<int>(std::ceil((1.0 - kFillPorosity) * box_length * (box_height + 2.0 * block.height) *
                                      block.thickness / v_block));
  return static_cast<int>(std::lround((1.0 - target_porosity) * box_length * box_height * block.thickness / v_block));
}

void validate(const PackingParams& p) {
  require_range("particles.width", p.block.width, "m", 1.0e-3, 1.0);
  require_range("particles.height", p.block.height, "m", 1.0e-3, 1.0);
  require_range("box.thickness", p.block.thickness, "m", 1.0e-3, 1.0);
  require_range("box.length", p.box_length, "m", 0.05, 50.0);
  require_range("box.height", p.box_height, "m", 0.02, 10.0);
  if (p.layers < 1 || p.layers > 16)
    throw Error(ErrorCode::invalid_input, fmt::format("box.layers = {} is outside [1, 16]", p.layers),
                ErrorSubject{"box.layers", fmt::format("{}", p.layers), "1"});
  const double diag = std::hypot(p.block.width, p.block.height);
  if (p.box_length < 2.0 * diag)
    throw Error(ErrorCode::invalid_input,
                fmt::format("box.length = {} m is smaller than two block diagonals ({:.4g} m for a {} x {} m block)",
                            p.box_length, 2.0 * diag, p.block.width, p.block.height),
                ErrorSubject{"box.length", fmt::format("{}", p.box_length), "m"});
  if (p.box_height < 2.0 * diag)
    throw Error(ErrorCode::invalid_input,
                fmt::format("box.height = {} m is smaller than two block diagonals ({:.4g} m for a {} x {} m block)",
                            p.box_height, 2.0 * diag, p.block.width, p.block.height),
                ErrorSubject{"box.height", fmt::format("{}", p.box_height), "m"});
  if (!p.fills_to_height()) require_range("packing.porosity", p.target_porosity, "1 (0 or absent: fill the box to its height)", 0.05, 0.8);
  require_range("packing.porosity_tolerance", p.porosity_tolerance, "1", 1.0e-4, 0.2);
  require_range("packing.deposition_friction", p.deposition_friction, "1", 0.0, 10.0);
  require_range("packing.deposition_damping", p.deposition_damping, "1/s", 0.0, 1000.0);
  require_range("packing.vibration_amplitude", p.vibration_amplitude, "m", 0.0, 0.5 * p.block.height);
  require_range("packing.vibration_frequency", p.vibration_frequency, "Hz", 0.1, 1000.0);
  require_range("packing.vibration_time", p.vibration_time, "s", 0.0, 1000.0);
  require_range("packing.vibration_burst", p.vibration_burst, "s", 1.0e-3, 100.0);
  require_range("packing.vibration_time_limit", p.vibration_time_limit, "s", 0.0, 1000.0);
  require_range("packing.deposition_time_limit", p.deposition_time_limit, "s", 0.01, 1000.0);
  require_range("packing.settle_time_limit", p.settle_time_limit, "s", 0.01, 1000.0);
  require_range("packing.settle_kinetic_energy", p.settle_kinetic_energy, "J", 1.0e-15, 1.0);
  require_range("packing.rest_speed", p.rest_speed, "m/s", 1.0e-7, 1.0);
  const int n = p.block_count();
  if (n < 2 || n > 2'000'000)
    throw Error(ErrorCode::invalid_input,
                p.fills_to_height()
                    ? fmt::format("filling the box to its height takes up to {} blocks; allowed 2 to 2000000", n)
                    : fmt::format("the box holds n = round((1 - porosity) L H / (w h)) = {} blocks; allowed 2 to 2000000", n));
  validate(p.engine);
}

void validate(const Fidelity& f) {
  if (f.mode != "prism" && f.mode != "polyhedron")
    throw Error(ErrorCode::invalid_input,
                fmt::format("fidelity.mode = '{}' is not a geometric mode; allowed: prism, polyhedron", f.mode),
                ErrorSubject{"fidelity.mode", f.mode, ""});
  require_range("fidelity.time_step", f.time_step, "s", 1.0e-9, 1.0e-2);
  require_range("fidelity.time_step_fraction", f.time_step_fraction, "1", 0.0, 0.7);
  if (f.time_step_fraction != 0.0) require_range("fidelity.time_step_fraction", f.time_step_fraction, "1", 0.01, 0.7);
  require_range("fidelity.shear_rate", f.shear_rate, "m/s", 1.0e-4, 10.0);
  require_range("fidelity.breakage_check_interval", f.breakage_check_interval, "steps", 1, 100000);
  require_range("fidelity.mesh_spacing", f.mesh_spacing, "1 (fraction of w)", 1.0e-3, 1.0);
  require_range("fidelity.sample_interval", f.sample_interval, "m", 1.0e-6, 0.1);
  require_range("fidelity.max_shear_displacement", f.max_shear_displacement, "m", 1.0e-4, 10.0);
  parse_fragment_time_step(f.fragment_time_step, "fidelity.fragment_time_step");
  if (f.sample_interval > f.max_shear_displacement)
    throw Error(ErrorCode::invalid_input,
                fmt::format("fidelity.sample_interval = {} m is larger than fidelity.max_shear_displacement = {} m",
                            f.sample_interval, f.max_shear_displacement),
                ErrorSubject{"fidelity.sample_interval", fmt::format("{}", f.sample_interval), "m"});
}

void validate(const ShearRunParams& p) {
  validate(p.packing);
  validate(p.engine);
  validate(p.fidelity);
  validate(p.breakage);
  require_range("loading.pressure", p.confining_pressure, "Pa", 0.0, 1.0e8);
  require_range("loading.lid_mass", p.lid_mass, "kg", 1.0e-3, 1.0e4);
  require_range("loading.lid_thickness", p.lid_thickness, "m", 1.0e-3, 1.0);
  require_range("loading.consolidation_time_limit", p.consolidation_time_limit, "s", 0.0, 1000.0);
  require_range("loading.consolidation_min_time", p.consolidation_min_time, "s", 0.0, 1000.0);
  require_range("loading.load_ramp_time", p.consolidation_ramp_time, "s", 0.0, 100.0);
  require_range("loading.lid_rest_velocity", p.lid_rest_velocity, "m/s", 1.0e-9, 10.0);
  require_range("analysis.window", p.analysis_window, "m", 1.0e-4, 10.0);
  if (p.packing.layers > 1 && p.fidelity.mode != "polyhedron")
    throw Error(ErrorCode::invalid_input,
                fmt::format("box.layers = {} needs fidelity.mode = \"polyhedron\" (prism mode is one block thick; "
                            "fidelity.mode = \"{}\")",
                            p.packing.layers, p.fidelity.mode),
                ErrorSubject{"box.layers", fmt::format("{}", p.packing.layers), "1"});
  require_range("output.snapshot_interval", p.snapshot_interval, "m", 0.0, 10.0);
  if (p.fidelity.max_shear_displacement >= p.packing.box_length)
    throw Error(ErrorCode::invalid_input,
                fmt::format("fidelity.max_shear_displacement = {} m must be below box.length = {} m",
                            p.fidelity.max_shear_displacement, p.packing.box_length),
                ErrorSubject{"fidelity.max_shear_displacement", fmt::format("{}", p.fidelity.max_shear_displacement), "m"});
  if (p.analysis_window > p.fidelity.max_shear_displacement + 1e-12)
    throw Error(ErrorCode::invalid_input,
                fmt::format("analysis.window = {} m is beyond fidelity.max_shear_displacement = {} m",
                            p.analysis_window, p.fidelity.max_shear_displacement),
                ErrorSubject{"analysis.window", fmt::format("{}", p.analysis_window), "m"});
  if (p.snapshot_interval > 0.0 && p.snapshot_interval < p.fidelity.sample_interval)
    throw Error(ErrorCode::invalid_input,
                fmt::format("output.snapshot_interval = {} m is below fidelity.sample_interval = {} m",
                            p.snapshot_interval, p.fidelity.sample_interval),
                ErrorSubject{"output.snapshot_interval", fmt::format("{}", p.snapshot_interval), "m"});
}

std::string packing_difference(const PackingParams& a, const PackingParams& b) {
  auto d = [](const char* field, double x, double y) -> std::string {
    return std::memcmp(&x, &y, sizeof x) == 0 ? std::string{} : fmt::format("{}: {} vs {}", field, x, y);
  };
  std::string r;
  auto first = [&](std::string s) { if (r.empty()) r = std::move(s); };
  if (a.size_class != b.size_class) first(fmt::format("particles.size: {} vs {}", a.size_class, b.size_class));
  first(d("particles.width", a.block.width, b.block.width));
  first(d("particles.height", a.block.height, b.block.height));
  first(d("box.thickness", a.block.thickness, b.block.thickness));
  first(d("box.length", a.box_length, b.box_length));
  first(d("box.height", a.box_height, b.box_height));
  if (a.layers != b.layers) first(fmt::format("box.layers: {} vs {}", a.layers, b.layers));
  if (a.seed != b.seed) first(fmt::format("packing.seed: {} vs {}", a.seed, b.seed));
  first(d("packing.porosity", a.target_porosity, b.target_porosity));
  first(d("packing.porosity_tolerance", a.porosity_tolerance, b.porosity_tolerance));
  first(d("packing.deposition_friction", a.deposition_friction, b.deposition_friction));
  first(d("packing.deposition_damping", a.deposition_damping, b.deposition_damping));
  first(d("packing.vibration_amplitude", a.vibration_amplitude, b.vibration_amplitude));
  first(d("packing.vibration_frequency", a.vibration_frequency, b.vibration_frequency));
  first(d("packing.vibration_time", a.vibration_time, b.vibration_time));
  first(d("packing.vibration_burst", a.vibration_burst, b.vibration_burst));
  first(d("packing.vibration_time_limit", a.vibration_time_limit, b.vibration_time_limit));
  first(d("packing.deposition_time_limit", a.deposition_time_limit, b.deposition_time_limit));
  first(d("packing.settle_time_limit", a.settle_time_limit, b.settle_time_limit));
  first(d("packing.settle_kinetic_energy", a.settle_kinetic_energy, b.settle_kinetic_energy));
  first(d("packing.rest_speed", a.rest_speed, b.rest_speed));
  // Every engine parameter that shapes the packing (threads and parallel_min_items do not).
  const EngineParams& x = a.engine;
  const EngineParams& y = b.engine;
  first(d("packing material density", x.density, y.density));
  first(d("packing material youngs_modulus", x.youngs_modulus, y.youngs_modulus));
  first(d("packing material plastic_limit", x.plastic_limit, y.plastic_limit));
  first(d("packing material damping_ratio", x.damping_ratio, y.damping_ratio));
  first(d("packing material tangential_stiffness_ratio", x.tangential_stiffness_ratio, y.tangential_stiffness_ratio));
  first(d("packing material friction_particle", x.friction_particle, y.friction_particle));
  first(d("packing material friction_wall", x.friction_wall, y.friction_wall));
  first(d("packing time_step", x.time_step, y.time_step));
  first(d("packing time_step_safety", x.time_step_safety, y.time_step_safety));
  first(d("packing gravity x", x.gravity.x(), y.gravity.x()));
  first(d("packing gravity y", x.gravity.y(), y.gravity.y()));
  first(d("packing global_damping", x.global_damping, y.global_damping));
  first(d("packing neighbour_skin", x.neighbour_skin, y.neighbour_skin));
  return r;
}

}  // namespace rubble
