#pragma once
// The direct shear box experiment (docs/model.md, "Shear box", "Shear test"): packing, confinement,
// shearing and the δ-sampled measurements. Pure computation: no files, no clock, no environment.
// The local runner and the worker write what this produces (rubble/h5io.hpp).
//
//   PackingParams --make_packing--> Packing            (deposition, vibration, settling)
//   Packing + ShearRunParams --run_shear_test--> ShearRunResult
//                                   (lid placed, consolidation, shearing to δ_max, sampling)
//
// Geometry (x along the box, y up, z through the thickness; pseudo-2D, particles as thick as
// the box, the front and back faces implicit):
//
//        upper-left wall                                   upper-right wall
//          |#|  lid ======================================   |#|
//          |#|                                               |#|      upper half, moves +x
//   ...===+|#|  <- upper flange (under the upper half, covers 0 <= x <= δ of the lower half)
//   -------+ +----------------------- y = H/2 ---------------+ ++===... <- lower flange
//          |#|                                               |#|      (beyond x = L, carries
//          |#|                                               |#|       the upper overhang)
//          |#|###############  floor  y = 0  ################|#|      lower half, fixed
//        x = 0                                             x = L
#include <cstdint>
#include <functional>
#include <limits>
#include <string>
#include <vector>

#include "rubble/analysis.hpp"
#include "rubble/bed.hpp"
#include "rubble/polyhedron_mode.hpp"
#include "rubble/scene_data.hpp"
#include "rubble/scene_params.hpp"
#include "rubble/world.hpp"

namespace rubble {

// Porosity φ = 1 − V_solid / (L h_s t), h_s the mean over bins of width `bin_width` along
// [0, L] of the highest particle point in each bin (an empty bin counts as 0). Only particles
// whose centroid lies below `y_limit` count (the lid is not a particle; nothing is excluded by
// default).
struct PorosityMeasurement {
  double porosity = 0.0;
  double surface_height = 0.0;   // h_s, m
  double solid_volume = 0.0;     // m^3
};
PorosityMeasurement measure_porosity(const PrismWorld& world, double box_length, double thickness,
                                     double bin_width);
// The same of a set of prisms of one thickness.
PorosityMeasurement measure_porosity(const std::vector<ConvexPolygon>& shapes, double box_length,
                                     double thickness, double bin_width);
// Polyhedron mode: of the particles' outlines on the box plane (z), each carrying its body's
// volume; `thickness` is the box's (B = layers t).
PorosityMeasurement measure_porosity(const World<PolyhedronMode>& world, double box_length, double thickness,
                                     double bin_width);

// Deterministic in (params, seed): same inputs give the same packing bit for bit, for any
// thread count.
Packing make_packing(const PackingParams& params, const ProgressCallback& progress = {});
// The packing of polyhedron mode, deposited, vibrated and brought to rest in 3D: what
// make_packing does for box.layers > 1 (blocks placed at random orientations). For one layer
// (blocks placed turned about z only, as in prism mode), the check of the 3D packing against
// prism mode's.
Packing make_packing_in_3d(const PackingParams& params, const ProgressCallback& progress = {});

// Runs one shear test from a packing made with params.packing (checked: a packing made with
// other parameters is refused with a message naming the first differing field).
ShearRunResult run_shear_test(const Packing& packing, const ShearRunParams& params,
                              const ProgressCallback& progress = {});

// ---- checkpoints (docs/hdf5-layout.md, "Checkpoint file") -----------------------------------
// ShearCheckpoint, everything that decides the rest of a run: rubble/scene_data.hpp.
struct ShearRunControl {
  ProgressCallback progress;
  // Asked after every step with the engine's step count (so keep it cheap); when it returns
  // true, the run hands a checkpoint of its state after that step to `checkpoint`, which may
  // throw to stop the run (a signal's last checkpoint). Either empty: no checkpoints.
  std::function<bool(std::uint64_t steps)> checkpoint_due;
  std::function<void(const ShearCheckpoint&)> checkpoint;
};
ShearRunResult run_shear_test(const Packing& packing, const ShearRunParams& params, const ShearRunControl& control);

// Continues the run a checkpoint was taken from. `params` must be that run's (the same
// canonical identity, rubble/config.hpp run_difference; the thread count may differ): a
// checkpoint of other parameters is refused (Error(invalid input) naming the first differing
// field). The result equals the one of the uninterrupted run bit for bit, for any thread count.
ShearRunResult resume_shear_test(const ShearCheckpoint& checkpoint, const ShearRunParams& params,
                                 const ShearRunControl& control = {});

// The box as boundaries of a World: shared by packing and shearing so both see the same box.
struct ShearBoxWalls {
  std::uint32_t floor = 0, lower_left = 0, lower_right = 0, lower_flange = 0;
  std::uint32_t upper_left = 0, upper_right = 0, upper_flange = 0;
  double top = 0.0;  // y of the walls' top, m
};
// All walls driven (zero velocity) so that packing can vibrate them. The flanges are as long as
// the box (any δ_max < L) and start beyond the end walls: no point of the box plane is inside
// two walls.
ShearBoxWalls add_shear_box(PrismWorld& world, double length, double height, double top);
// The same box in polyhedron mode: every wall extruded beyond both faces of the specimen, and a
// front and a back wall at z = 0 and z = `thickness` (the pseudo-2D box of the study).
ShearBoxWalls add_shear_box(World<PolyhedronMode>& world, double length, double height, double top,
                            double thickness);

// The cost of polyhedron mode against prism mode on this packing, measured: both modes run the
// packing in its box for `steps` steps on one thread; the ratio of their times per
// particle-step (the runner reports it when a run asks for polyhedra in a box that prism mode
// represents exactly).
struct ModeCost {
  double prism_ns = 0.0;       // per particle-step
  double polyhedron_ns = 0.0;  // per particle-step
  double ratio() const noexcept { return prism_ns > 0.0 ? polyhedron_ns / prism_ns : 0.0; }
};
ModeCost measure_mode_cost(const Packing& packing, const ShearRunParams& params, int steps = 300);

}  // namespace rubble
