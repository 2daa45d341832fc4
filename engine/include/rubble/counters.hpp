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

}  // namespace rubble
