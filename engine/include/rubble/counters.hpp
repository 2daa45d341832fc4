#pragma once
// What the engine did: work counters of a World and the record of its breakage checks, kept in
// every run's /summary so that tests can check the engine did no unneeded work. Plain values.
#include <cstdint>

namespace rubble {

struct BreakageCounters {
  std::uint64_t passes = 0;             // steps on which the check ran
  std::uint64_t particle_checks = 0;    // particles searched for a failure plane
  std::uint64_t candidates = 0;         // candidate planes whose stresses were computed
  std::uint64_t skipped_few_contacts = 0;   // particles with fewer than two contacts
  std::uint64_t skipped_generation = 0;     // particles at the generation limit
  std::uint64_t splits = 0;
  std::uint64_t sliver_planes = 0;      // failing lines that would cut a sliver (not admissible)
  std::uint64_t refused_planes = 0;     // admissible failing planes refused (degenerate exact
                                        // split, or the `refuse` time-step rule)
  std::uint64_t refused_time_step = 0;  // of those, for the time-step limit of a fragment
  std::uint64_t refused_failures = 0;   // particles that failed but whose every admissible
                                        // plane was refused: fragments not made
  // Fragment time step (FragmentTimeStep).
  std::uint64_t time_step_reductions = 0;   // adaptive: times Δt was lowered for a fragment
  std::uint64_t mass_scaled_fragments = 0;  // mass_scaling: fragments whose inertia was raised
  double added_mass = 0.0;                  // mass_scaling: inertia added, summed, kg
  double smallest_time_step = 0.0;          // smallest Δt used so far, s (0 before the first step)
};

// Work counters: what the engine did, so that tests can check it did no unneeded work.
struct EngineCounters {
  std::uint64_t steps = 0;
  std::uint64_t particle_steps = 0;
  std::uint64_t neighbour_rebuilds = 0;
  std::uint64_t pair_tests = 0;       // narrow-phase calls
  std::uint64_t contact_evaluations = 0;  // pairs that overlapped
  std::uint64_t lid_updates = 0;      // lid integrations (lids x steps): 0 without a lid
};

// Where the wall time of the steps went, s, per part of the step (World::profile()). Not a
// result: it differs from run to run and is kept out of run files; rubble-sim and rubble-bench
// print it (docs/performance.md, "Where the time goes").
struct StepProfile {
  double integrate = 0.0;        // kicks, drift, placing the shapes
  double neighbours = 0.0;       // the rebuild test and the neighbour-list rebuilds
  double contacts = 0.0;         // narrow phase and contact law over the candidate pairs
  double forces = 0.0;           // summing the pair forces per body
  double breakage_search = 0.0;  // incidence lists, force bound, failure-plane search
  double splits = 0.0;           // cutting the fragments, handing over contacts, re-summing
  double scene = 0.0;            // the scene's own work between steps (shear box: sampling,
                                 // snapshots, phase logic); set by the scene, not by World
  double total() const noexcept {
    return integrate + neighbours + contacts + forces + breakage_search + splits + scene;
  }
  StepProfile operator-(const StepProfile& o) const noexcept {
    return {integrate - o.integrate, neighbours - o.neighbours, contacts - o.contacts, forces - o.forces,
            breakage_search - o.breakage_search, splits - o.splits, scene - o.scene};
  }
};

// The profile of one shear run in this process, per phase (ShearRunResult::profile).
struct RunProfile {
  StepProfile before_shearing;  // release and consolidation
  StepProfile shearing;
  std::uint64_t particle_steps_before_shearing = 0;
  std::uint64_t particle_steps_shearing = 0;
};

}  // namespace rubble
