#include "rubble/params.hpp"

#include <cmath>
#include <limits>

#include <fmt/format.h>

#include "rubble/error.hpp"

namespace rubble {

ContactMaterial EngineParams::particle_material() const noexcept {
  return {youngs_modulus, plastic_limit, damping_ratio, tangential_stiffness_ratio, friction_particle};
}

ContactMaterial EngineParams::wall_material() const noexcept {
  return {youngs_modulus, plastic_limit, damping_ratio, tangential_stiffness_ratio, friction_wall};
}

void validate(const EngineParams& p) {
  constexpr double inf = std::numeric_limits<double>::infinity();
  require_range("density", p.density, "kg/m^3", 1.0, 1.0e5);
  require_range("youngs_modulus", p.youngs_modulus, "Pa", 1.0e3, 1.0e13);
  require_range("plastic_limit", p.plastic_limit, "Pa", 1.0, inf);
  require_range("damping_ratio", p.damping_ratio, "1", 0.0, 0.99);
  require_range("tangential_stiffness_ratio", p.tangential_stiffness_ratio, "1", 0.0, 10.0);
  require_range("friction_particle", p.friction_particle, "1", 0.0, 10.0);
  require_range("friction_wall", p.friction_wall, "1", 0.0, 10.0);
  require_range("time_step", p.time_step, "s", 1.0e-12, 1.0);
  if (p.time_step <= 0.0) require_positive("time_step", p.time_step, "s");
  require_range("time_step_safety", p.time_step_safety, "1", 1.0e-3, 1.0);
  require_range("gravity.x", p.gravity.x(), "m/s^2", -1.0e3, 1.0e3);
  require_range("gravity.y", p.gravity.y(), "m/s^2", -1.0e3, 1.0e3);
  require_range("global_damping", p.global_damping, "1/s", 0.0, 1.0e6);
  require_range("neighbour_skin", p.neighbour_skin, "m", 0.0, 10.0);
  if (p.parallel_min_items < 1) {
    throw Error(ErrorCode::invalid_input,
                fmt::format("parallel_min_items = {} must be at least 1", p.parallel_min_items));
  }
  if (p.threads < 1 || p.threads > 1024) {
    throw Error(ErrorCode::invalid_input,
                fmt::format("threads = {} is outside the allowed range [1, 1024]", p.threads));
  }
}

void validate(const BreakageParams& p) {
  constexpr double inf = std::numeric_limits<double>::infinity();
  require_range("internal_cohesion", p.internal_cohesion, "Pa", 0.0, inf);
  require_range("internal_friction", p.internal_friction, "1", 0.0, 10.0);
  require_range("mesh_spacing", p.mesh_spacing, "1 (fraction of the largest side)", 1.0e-4, 1.0);
  require_range("min_line_fraction", p.min_line_fraction, "1 (fraction of the largest side)", 0.0,
                0.5);
  require_range("boundary_band_fraction", p.boundary_band_fraction,
                "1 (fraction of the largest side)", 0.0, 0.05);
  require_range("min_fragment_area_fraction", p.min_fragment_area_fraction,
                "1 (fraction of the parent's area)", 0.0, 0.49);
  require_range("min_fragment_width_fraction", p.min_fragment_width_fraction,
                "1 (fraction of the parent's largest side)", 0.0, 0.45);
  require_range("generation_limit", p.generation_limit, "generations", 0, 64);
  require_range("check_interval", p.check_interval, "steps", 1, 1.0e9);
}

const char* fragment_time_step_name(FragmentTimeStep f) noexcept {
  switch (f) {
    case FragmentTimeStep::adaptive: return "adaptive";
    case FragmentTimeStep::mass_scaling: return "mass_scaling";
    case FragmentTimeStep::refuse: return "refuse";
  }
  return "?";
}

FragmentTimeStep parse_fragment_time_step(const std::string& name, const std::string& field) {
  for (FragmentTimeStep f : {FragmentTimeStep::adaptive, FragmentTimeStep::mass_scaling, FragmentTimeStep::refuse})
    if (name == fragment_time_step_name(f)) return f;
  throw Error(ErrorCode::invalid_input,
              fmt::format("{} = '{}' is not a fragment time-step rule; allowed: adaptive (the step "
                          "adapts to the smallest fragment), mass_scaling (a fragment's inertia is "
                          "raised to fit the step), refuse (the split is refused)",
                          field, name),
              ErrorSubject{field, name, ""});
}

}  // namespace rubble
