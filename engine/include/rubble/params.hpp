#pragma once
// Engine parameters: plain values with the defaults of docs/model.md, "Parameters of the study":
// the material and time step of a World, one block, the breakage model's strength and knobs, and
// the fragment time-step rule. Part of rubble_params (no engine code), like rubble/scene_params.hpp.
// Validated once, by validate(), with an error that names the field, its value, its unit and
// the allowed range.
#include <cmath>
#include <cstdint>
#include <string>

#include "rubble/contact_law.hpp"
#include "rubble/error.hpp"
#include "rubble/polygon.hpp"

namespace rubble {

struct EngineParams {
  // Material (docs/model.md, "Parameters of the study").
  double density = 917.0;                   // rho, kg/m^3
  double youngs_modulus = 1.0e9;            // E, Pa
  double plastic_limit = 1.0e6;             // sigma_p, Pa
  double damping_ratio = 0.2;               // zeta, 1
  double tangential_stiffness_ratio = 0.5;  // kappa, 1
  double friction_particle = 0.3;           // mu_c particle-particle, 1
  double friction_wall = 0.3;               // mu_c particle-wall and particle-lid, 1

  // Time integration (docs/model.md, "Time stepping", "Critical time step").
  double time_step = 5.0e-6;                // dt, s
  double time_step_safety = 0.7;            // largest allowed dt / dt_crit, 1
  Vec2 gravity{0.0, -9.81};                 // g, m/s^2
  double global_damping = 0.0;              // non-physical damping rate, 1/s (packing only)

  // Neighbour search: margin added to every box; the candidate list is rebuilt when something
  // has moved more than half of it. 0 selects 5 % of the largest particle circumradius.
  double neighbour_skin = 0.0;              // m

  int threads = 1;                          // worker threads of one step
  // A loop over fewer items (particles or pairs) than this runs on one thread even when
  // threads > 1: below it, starting the threads costs more than they save (measured here:
  // a 260-block bed is faster on one thread). Results do not depend on it.
  int parallel_min_items = 4096;

  ContactMaterial particle_material() const noexcept;
  ContactMaterial wall_material() const noexcept;
};

// Throws Error(invalid_input) naming the first bad field.
void validate(const EngineParams& p);

// One block of the study: w x h x t.
struct BlockSpec {
  double width = 0.030;      // w, m
  double height = 0.020;     // h, m
  double thickness = 0.040;  // t, m
};

struct BreakageParams {
  // Mohr-Coulomb strength of the particle material (docs/model.md, "Mohr-Coulomb criterion",
  // "Parameters of the study").
  double internal_cohesion = 250.0e3;        // c, Pa; +infinity disables breakage entirely
  double internal_friction = 0.75;           // mu, 1
  // Candidate planes (docs/model.md, "Candidate planes"). Fractions of w, the particle's longest edge.
  double mesh_spacing = 1.0 / 20.0;          // boundary mesh spacing / w, 1. Default from the
                                             // convergence study in test_breakage.cpp
                                             // (MeshConvergence): P* within 1 % of w/320.
  double min_line_fraction = 0.05;           // lines shorter than this * w are skipped, 1
  double boundary_band_fraction = 1.0e-3;    // a load point within this * w of an edge's line
                                             // is on that edge (contact points are overlap
                                             // centroids, just inside the boundary), 1
  // A fragment below this fraction of the parent's area is a sliver: the plane that would
  // produce it is not admissible. 2 % of a 60 x 40 mm block is 48 mm^2 (e.g. 60 x 0.8 mm):
  // far below the eighth of a block that the generation limit allows, far above round-off.
  double min_fragment_area_fraction = 0.02;  // 1
  // A fragment narrower than this fraction of its ORIGINAL block's w (its smallest width
  // across, the least extent over its edges' normals) is a sliver too. The contact law keeps
  // overlaps of up to 1-2 mm under the study's loads (σ_p caps the force, the plastic volume
  // grows): a piece not much wider than that is engulfed by its neighbour and the run blows up
  // (measured: a 1.4 mm^2 third-generation chip cut off 2 % at a time). Relative to the original
  // block, not the parent, so that a cascade of corner chips cannot shrink the threshold with
  // the pieces. 10 %: 6 mm for a large block, 3 mm for a small one; the generation limit's
  // halvings (15 x 10 mm pieces of a small block) are far above it.
  double min_fragment_width_fraction = 0.1; // 1
  int generation_limit = 3;                  // a particle breaks while generation < limit
  int check_interval = 1;                    // steps between checks

  bool enabled() const noexcept { return std::isfinite(internal_cohesion); }
};

// Throws Error(invalid_input) naming the first bad field, its value, unit and allowed range.
void validate(const BreakageParams& p);

// What a fragment whose own critical step is below the current Δt gets
// (docs/model.md, "Fragment time steps": the time step is a numerical matter and never decides
// whether a particle breaks).
//   adaptive      Δt becomes time_step_safety x the fragment's critical step (exact; every later
//                 step is that small)
//   mass_scaling  the fragment's inertia (mass and moment of inertia) is raised by the factor
//                 that makes its critical step Δt / time_step_safety; its weight stays that of
//                 its true mass, and it keeps its velocity, so the momentum of the split grows by
//                 (added mass) x (fragment velocity): the quasi-static approximation, the added
//                 mass recorded
//   refuse        the plane is not admissible (the rule before «7»); the search moves on to the
//                 next admissible plane and the refusals are counted: an explicit choice only
enum class FragmentTimeStep : std::uint8_t { adaptive, mass_scaling, refuse };
const char* fragment_time_step_name(FragmentTimeStep f) noexcept;
// Throws Error(invalid_input) naming `field`, the value and the allowed names.
FragmentTimeStep parse_fragment_time_step(const std::string& name, const std::string& field);

}  // namespace rubble
