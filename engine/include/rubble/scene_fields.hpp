#pragma once
// The members of ShearSeries and ShearRunSummary, each with its stored name and unit, listed once:
// the run file's writer and readers (h5io.cpp), the checkpoint (shear_box.cpp) and the layout
// documentation all go through these lists. A member added to the series, the summary or the
// counters must be added here to be stored.
#include "rubble/scene_data.hpp"

namespace rubble {

// One place lists the series and their units, for the writer, the validation and the docs.
template <class Series, class F>
void for_each_series(Series& s, F&& f) {
  f("shear_displacement", "m", "shear displacement δ at the end of the sample interval",
    s.shear_displacement);
  f("time", "s", "simulated time at the end of the sample interval", s.time);
  f("shear_force", "N", "S: x force of the particles on the upper half, resisting positive; interval mean",
    s.shear_force);
  f("shear_area", "m^2", "A(δ) = (L − δ) t at the end of the interval", s.shear_area);
  f("shear_stress", "Pa", "τ_R = S / A; interval mean", s.shear_stress);
  f("normal_load", "N", "N applied on the lid; interval mean", s.normal_load);
  f("lid_height", "m", "y of the lid's bottom face centre; interval mean", s.lid_height);
  f("lid_rotation", "rad", "lid rotation, counter-clockwise; interval mean", s.lid_rotation);
  f("floor_force", "N", "downward force of the particles on the floor; interval mean", s.floor_force);
  f("kinetic_energy", "J", "kinetic energy of the particles; interval mean", s.kinetic_energy);
  f("max_overlap", "m", "largest overlap depth V/A_c in the interval (maximum)", s.max_overlap);
  f("particle_count", "1", "particles at the end of the interval", s.particle_count);
  f("breakage_count", "1", "cumulative breakage events at the end of the interval", s.breakage_count);
}

// Every number of ShearRunSummary as (attribute name, unit, member).
template <class Summary, class F>
void for_each_summary_value(Summary& s, F&& f) {
  f("window", "m", s.window.window);
  f("sample_count", "1", s.window.sample_count);
  f("mean_shear_force", "N", s.window.mean_shear_force);
  f("max_shear_force", "N", s.window.max_shear_force);
  f("mean_shear_resistance", "Pa", s.window.mean_shear_resistance);
  f("max_shear_strength", "Pa", s.window.max_shear_strength);
  f("breakage_events", "1", s.breakage_events);
  f("breakage_events_before_shearing", "1", s.breakage_events_before_shearing);
  f("breakage_events_during_shearing", "1", s.breakage_events_during_shearing);
  f("initial_particles", "1", s.initial_particles);
  f("final_particles", "1", s.final_particles);
  f("porosity", "1", s.porosity);
  f("porosity_consolidated", "1", s.porosity_consolidated);
  f("lid_height_consolidated", "m", s.lid_height_consolidated);
  f("dilation", "m", s.dilation);
  f("time_step", "s", s.time_step);
  f("critical_time_step", "s", s.critical_time_step);
  f("release_time", "s", s.release_time);
  f("consolidation_time", "s", s.consolidation_time);
  f("shear_start_time", "s", s.shear_start_time);
  f("steps", "1", s.steps);
  f("particle_steps", "1", s.particle_steps);
  f("engine_steps", "1", s.engine.steps);
  f("engine_particle_steps", "1", s.engine.particle_steps);
  f("engine_neighbour_rebuilds", "1", s.engine.neighbour_rebuilds);
  f("engine_pair_tests", "1", s.engine.pair_tests);
  f("engine_contact_evaluations", "1", s.engine.contact_evaluations);
  f("engine_lid_updates", "1", s.engine.lid_updates);
  f("breakage_passes", "1", s.breakage.passes);
  f("breakage_particle_checks", "1", s.breakage.particle_checks);
  f("breakage_candidates", "1", s.breakage.candidates);
  f("breakage_skipped_few_contacts", "1", s.breakage.skipped_few_contacts);
  f("breakage_skipped_generation", "1", s.breakage.skipped_generation);
  f("breakage_splits", "1", s.breakage.splits);
  f("breakage_sliver_planes", "1", s.breakage.sliver_planes);
  f("breakage_refused_planes", "1", s.breakage.refused_planes);
  f("breakage_refused_time_step", "1", s.breakage.refused_time_step);
  f("breakage_refused_failures", "1", s.breakage.refused_failures);
  f("time_step_reductions", "1", s.breakage.time_step_reductions);
  f("smallest_time_step", "s", s.breakage.smallest_time_step);
  f("mass_scaled_fragments", "1", s.breakage.mass_scaled_fragments);
  f("fragment_added_mass", "kg", s.breakage.added_mass);
  f("geometry_dimension", "1", s.geometry_dimension);
  f("lids", "1", s.lids);
  f("snapshots", "1", s.snapshots);
  f("snapshot_particles", "1", s.snapshot_particles);
  f("snapshot_contacts", "1", s.snapshot_contacts);
}

}  // namespace rubble
