// Breakage inside the World: conservation across splits, contact hand-over, the generation
// limit, the contact-count rule, zero work without breakage, the time-step refusal, the check
// interval, events, and determinism with fragments.
#include <cmath>
#include <limits>

#include <gtest/gtest.h>

#include "shapes.hpp"

#include "rubble/bed.hpp"
#include "rubble/breakage.hpp"
#include "rubble/overlap.hpp"
#include "rubble/world.hpp"

using namespace rubble;
using rubble::testing::box;
using rubble::testing::random_convex;

namespace {

double angular_momentum(const PrismWorld& w) {
  double l = 0.0;
  for (std::size_t i = 0; i < w.particle_count(); ++i)
    l += w.inertia(static_cast<std::uint32_t>(i)) * w.angular_velocities()[i] +
         w.masses()[i] * cross(w.positions()[i], w.velocities()[i]);
  return l;
}

BreakageParams weak(double cohesion) {
  BreakageParams b;
  b.internal_cohesion = cohesion;
  return b;
}

// A block between the floor and a plate that descends at `speed` (m/s).
struct Press {
  PrismWorld world;
  std::uint32_t floor, plate;
  explicit Press(EngineParams p, double speed = 0.05) : world(p) {
    floor = world.add_fixed_wall("floor", box(-0.2, -0.05, 0.2, 0.0));
    plate = world.add_driven_wall("plate", box(-0.2, 0.0201, 0.2, 0.07), Vec2(0, -speed));
    world.add_particle(box(-0.015, 0.0, 0.015, 0.02), 0.04);
  }
};

}  // namespace

TEST(BreakageWorld, ThousandsOfSplitsConserveMassAndMomentum) {
  EngineParams p;
  p.gravity = Vec2(0, 0);
  PrismWorld w(p);
  Rng rng(77);
  for (int k = 0; k < 40; ++k) {
    const Vec2 c(0.1 * (k % 8), 0.1 * (k / 8));
    w.add_particle(transformed(ConvexPolygon::rectangle(0.06, 0.04), c, rng.uniform(0, 6.3)), 0.04,
                   Vec2(rng.uniform(-1, 1), rng.uniform(-1, 1)), rng.uniform(-20, 20));
  }
  int splits = 0, refused = 0;
  for (int trial = 0; trial < 8000; ++trial) {
    const auto i = static_cast<std::uint32_t>(rng.below(w.particle_count()));
    const ConvexPolygon parent = w.world_shapes()[i];
    const Vec2 through = centroid(parent) + Vec2(rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01));
    const double t = rng.uniform(0, M_PI);
    const Vec2 a = through, b = through + Vec2(std::cos(t), std::sin(t));
    const double m0 = w.total_mass(), l0 = angular_momentum(w);
    const Vec2 p0 = w.linear_momentum();
    const double pm = w.masses()[i], area0 = area(parent);
    if (!w.split_particle(i, a, b)) {
      ++refused;
      continue;
    }
    ++splits;
    const std::uint32_t j = static_cast<std::uint32_t>(w.particle_count() - 1);
    const ConvexPolygon& fa = w.world_shapes()[i];
    const ConvexPolygon& fb = w.world_shapes()[j];
    ASSERT_FALSE(validation_error(fa).has_value());
    ASSERT_FALSE(validation_error(fb).has_value());
    EXPECT_NEAR(area(fa) + area(fb), area0, 1e-12 * area0);
    EXPECT_DOUBLE_EQ(w.masses()[i] + w.masses()[j], pm);  // m_b = m - m_a: round-off only
    EXPECT_NEAR(w.total_mass(), m0, 1e-12 * m0);
    EXPECT_LT(polygon_overlap(fa, fb).area, 1e-12 * area0);
    EXPECT_NEAR((w.linear_momentum() - p0).norm(), 0.0, 1e-12 * (1.0 + p0.norm()));
    EXPECT_NEAR(angular_momentum(w), l0, 1e-12 * (1.0 + std::abs(l0)));
    EXPECT_EQ(w.generations()[i], w.generations()[j]);
  }
  EXPECT_GT(splits, 3000);
  // Tiny pieces are refused (the sliver threshold), never made.
  EXPECT_GT(refused, 0);
}

TEST(BreakageWorld, ContactsGoToTheFragmentThatHoldsTheirPoint) {
  // Block 0 (60 x 40 mm) rests with its right face against block 1; both on the floor.
  EngineParams p;
  p.gravity = Vec2(0, 0);
  PrismWorld w(p);
  w.add_particle(box(0.0, 0.0, 0.06, 0.04), 0.04);
  w.add_particle(box(0.0599, 0.005, 0.1, 0.035), 0.04, Vec2(0, 0.001));
  w.step();  // the contact forms and builds a tangential force (block 1 slides up)
  w.step();
  ASSERT_EQ(w.active_contacts(), 1);
  const Vec2 f1 = w.forces()[1];
  const Vec2 ft = w.pairs()[0].history.tangential_force;
  ASSERT_GT(ft.norm(), 0.0);
  // Cut block 0 vertically at x = 0.03: the contact (near x = 0.06) lies in the right piece.
  // split_polygon keeps the left of a -> b at index 0: with a -> b pointing down, left is +x.
  ASSERT_TRUE(w.split_particle(0, Vec2(0.03, 0.05), Vec2(0.03, -0.01)));
  ASSERT_EQ(w.particle_count(), 3u);
  // Fragment 0 (right piece) keeps the pair (0, 1) as it was.
  const auto& pr = w.pairs();
  int found = 0;
  for (const auto& q : pr) {
    if (!q.active) continue;
    ++found;
    EXPECT_EQ(q.i, 0u);
    EXPECT_EQ(q.j, 1u);
    EXPECT_EQ(q.history.tangential_force, ft);
  }
  EXPECT_EQ(found, 1);
  // Now the other way: cut so that the contact goes to the appended fragment (index 3):
  // the pair (0, 1) becomes (1, 3) and its vectors flip sign.
  ASSERT_TRUE(w.split_particle(0, Vec2(0.045, -0.01), Vec2(0.045, 0.05)));
  found = 0;
  for (const auto& q : w.pairs()) {
    if (!q.active) continue;
    ++found;
    EXPECT_EQ(q.i, 1u);
    EXPECT_EQ(q.j, 3u);
    EXPECT_EQ(q.history.tangential_force, -ft);
  }
  EXPECT_EQ(found, 1);
  // The neighbour's force is the same before and after (the contact is the same contact).
  // (The fragments it pushes then press on their siblings: contacts the rebuild finds.)
  w.step();
  EXPECT_NEAR((w.forces()[1] - f1).norm(), 0.0, 0.5 * f1.norm());
}

TEST(BreakageWorld, CrushedBlockBreaksUpToTheGenerationLimit) {
  EngineParams p;
  Press press(p);
  press.world.set_breakage(weak(10e3));
  press.world.run(30000);  // the plate descends 1.5 mm past first contact... and keeps going
  const auto& w = press.world;
  EXPECT_GT(w.breakage_counters().splits, 0u);
  EXPECT_LE(w.particle_count(), 8u);  // 2^3 pieces at most from one block
  for (int g : w.generations()) EXPECT_LE(g, 3);
  EXPECT_EQ(w.breakage_events().size(), w.breakage_counters().splits);
  // Mass is conserved through every generation.
  EXPECT_NEAR(w.total_mass(), 917.0 * 0.03 * 0.02 * 0.04, 1e-12);
  for (const auto& e : w.breakage_events()) {
    EXPECT_GE(e.failure, 0.0);
    EXPECT_NEAR(std::abs(e.shear_stress) - (10e3 + 0.75 * e.normal_stress), e.failure, 1e-6 * 10e3);
    EXPECT_NE(e.fragment_ids[0], e.parent_id);
    EXPECT_NE(e.fragment_ids[1], e.fragment_ids[0]);
    EXPECT_TRUE(e.contact_boundary >= 0 || e.contact_particle >= 0);
    EXPECT_NEAR(e.plane_normal.norm(), 1.0, 1e-12);
  }
  // Generations grow one at a time.
  EXPECT_GE(w.breakage_counters().skipped_generation + w.breakage_counters().skipped_few_contacts, 1u);
}

TEST(BreakageWorld, GenerationLimitOneMeansOneBreakPerBlock) {
  EngineParams p;
  Press press(p);
  BreakageParams b = weak(10e3);
  b.generation_limit = 1;
  press.world.set_breakage(b);
  press.world.run(30000);
  EXPECT_EQ(press.world.breakage_counters().splits, 1u);
  EXPECT_EQ(press.world.particle_count(), 2u);
}

TEST(BreakageWorld, AParticleWithOneContactIsNeverChecked) {
  EngineParams p;
  PrismWorld w(p);
  w.add_fixed_wall("floor", box(-1, -0.05, 1, 0));
  w.add_particle(box(-0.015, 0.0, 0.015, 0.02), 0.04);
  w.set_breakage(weak(1.0));  // 1 Pa: anything that is checked breaks
  w.run(20000);
  EXPECT_EQ(w.particle_count(), 1u);
  EXPECT_EQ(w.breakage_counters().particle_checks, 0u);
  EXPECT_GT(w.breakage_counters().skipped_few_contacts, 10000u);
}

TEST(BreakageWorld, InfiniteCohesionDoesNoBreakageWork) {
  EngineParams p;
  Press press(p);
  press.world.run(20000);  // default: breakage off
  EXPECT_EQ(press.world.breakage_counters().passes, 0u);
  EXPECT_EQ(press.world.breakage_counters().particle_checks, 0u);
  EXPECT_EQ(press.world.breakage_counters().candidates, 0u);
  Press on(p);
  on.world.set_breakage(weak(std::numeric_limits<double>::infinity()));
  on.world.run(20000);
  EXPECT_EQ(on.world.breakage_counters().passes, 0u);
  // The same scene with a finite but unreachable cohesion does check.
  Press strong(p);
  strong.world.set_breakage(weak(1e12));
  strong.world.run(20000);
  EXPECT_GT(strong.world.breakage_counters().particle_checks, 1000u);
  EXPECT_EQ(strong.world.breakage_counters().splits, 0u);
}

// At 0.99 of the allowed step for the whole block, any fragment (smaller, lighter) has a
// critical step below the limit: every failing plane would be refused by the old rule.
EngineParams just_below_the_block_limit() {
  EngineParams p;
  PrismWorld probe(p);
  probe.add_particle(box(-0.015, 0.0, 0.015, 0.02), 0.04);
  p.time_step = 0.99 * p.time_step_safety * probe.critical_time_step();
  return p;
}

TEST(FragmentTimeStep, RefusingMeansNothingBreaksAndEveryRefusalIsCounted) {
  const EngineParams p = just_below_the_block_limit();
  Press press(p, 0.02);
  press.world.set_fragment_time_step(FragmentTimeStep::refuse);
  press.world.set_breakage(weak(10e3));
  press.world.run(static_cast<std::uint64_t>(0.002 / 0.02 / p.time_step));  // 2 mm of travel
  const auto& c = press.world.breakage_counters();
  EXPECT_EQ(c.splits, 0u);
  EXPECT_GT(c.refused_time_step, 0u);
  EXPECT_GT(c.refused_failures, 0u);
  for (const Vec2& x : press.world.positions()) EXPECT_TRUE(x.allFinite());
}

// The same press under the two rules that never suppress a fragment: the block breaks, the
// fragments fit the step, and the pressed fragments stay stable for 1e5 steps afterwards.
void breaks_and_stays_stable(FragmentTimeStep rule) {
  const EngineParams p = just_below_the_block_limit();
  Press press(p, 0.02);
  PrismWorld& w = press.world;
  w.set_fragment_time_step(rule);
  w.set_breakage(weak(10e3));
  const auto travel = static_cast<std::uint64_t>(0.002 / 0.02 / p.time_step);
  for (std::uint64_t k = 0; k < travel && w.breakage_counters().splits == 0; ++k) w.step();
  const auto& c = w.breakage_counters();
  ASSERT_GT(c.splits, 0u) << fragment_time_step_name(rule);
  EXPECT_EQ(c.refused_time_step, 0u);
  EXPECT_EQ(c.refused_failures, 0u);
  // Every particle now fits the step: the run passes its own time-step check.
  EXPECT_LE(w.time_step(), w.params().time_step_safety * w.critical_time_step() * (1.0 + 1e-12));
  if (rule == FragmentTimeStep::adaptive) {
    EXPECT_LT(w.time_step(), p.time_step);
    EXPECT_GT(c.time_step_reductions, 0u);
    EXPECT_EQ(c.mass_scaled_fragments, 0u);
    EXPECT_NEAR(w.total_mass(), 917.0 * 0.03 * 0.02 * 0.04, 1e-15);
  } else {
    EXPECT_EQ(w.time_step(), p.time_step);
    EXPECT_GT(c.mass_scaled_fragments, 0u);
    EXPECT_GT(c.added_mass, 0.0);
    EXPECT_NEAR(w.total_mass(), 917.0 * 0.03 * 0.02 * 0.04 + c.added_mass, 1e-15);
  }
  // Hold the plate where it is: 1e5 steps of pressed fragments (squeezed sideways out of the
  // press, some of them), overlaps bounded and no energy blow-up: the elastic energy the press
  // stored is of order f^2 / k, far below 1 mJ.
  w.set_boundary_velocity(press.plate, Vec2(0.0, 0.0));
  double deepest = 0.0, most_energy = 0.0;
  for (int k = 0; k < 100000; ++k) {
    w.step();
    deepest = std::max(deepest, w.max_overlap_depth());
    most_energy = std::max(most_energy, w.kinetic_energy());
  }
  EXPECT_LT(deepest, 0.05 * 0.02) << fragment_time_step_name(rule);  // 5 % of the block's height
  EXPECT_LT(most_energy, 1e-3) << fragment_time_step_name(rule);
  for (const Vec2& x : w.positions()) EXPECT_TRUE(x.allFinite());
}

TEST(FragmentTimeStep, WithTheAdaptiveStepTheBlockBreaksAndTheRunStaysStable) {
  breaks_and_stays_stable(FragmentTimeStep::adaptive);
}

TEST(FragmentTimeStep, WithMassScalingTheBlockBreaksAndTheRunStaysStable) {
  breaks_and_stays_stable(FragmentTimeStep::mass_scaling);
}

// One split of a free, moving, spinning block, in isolation (no gravity, no contacts).
// Adaptive: mass and linear momentum are conserved to round-off, only Δt changes.
// Mass scaling: each fragment keeps the velocity of the parent's velocity field, so the mass
// grows by exactly the reported added mass and the momentum by the added mass times the
// fragments' velocities; the weight stays that of the true mass.
TEST(FragmentTimeStep, ConservationOfOneSplitUnderEachRule) {
  for (FragmentTimeStep rule : {FragmentTimeStep::adaptive, FragmentTimeStep::mass_scaling}) {
    EngineParams p = just_below_the_block_limit();
    p.gravity = Vec2(0.0, 0.0);
    PrismWorld w(p);
    w.set_fragment_time_step(rule);
    w.add_particle(box(-0.015, 0.0, 0.015, 0.02), 0.04, Vec2(0.3, -0.2), 5.0);
    w.initialize();
    const double m0 = w.total_mass();
    const Vec2 p0 = w.linear_momentum();
    ASSERT_TRUE(w.split_particle(0, Vec2(-0.004, -0.01), Vec2(0.006, 0.03)));
    ASSERT_EQ(w.particle_count(), 2u);
    const auto& c = w.breakage_counters();
    if (rule == FragmentTimeStep::adaptive) {
      EXPECT_EQ(c.added_mass, 0.0);
      EXPECT_NEAR(w.total_mass(), m0, 1e-16);
      EXPECT_NEAR((w.linear_momentum() - p0).norm(), 0.0, 1e-15 * p0.norm());
      EXPECT_LT(w.time_step(), p.time_step);
      for (std::uint32_t i = 0; i < 2; ++i) EXPECT_DOUBLE_EQ(w.gravity_scale(i), 1.0);
    } else {
      EXPECT_EQ(w.time_step(), p.time_step);
      EXPECT_NEAR(w.total_mass(), m0 + c.added_mass, 1e-16);
      Vec2 expected = p0;
      double true_mass = 0.0;
      for (std::uint32_t i = 0; i < 2; ++i) {
        const double added = w.masses()[i] * (1.0 - w.gravity_scale(i));
        expected += added * w.velocities()[i];
        true_mass += w.masses()[i] * w.gravity_scale(i);
      }
      EXPECT_NEAR((w.linear_momentum() - expected).norm(), 0.0, 1e-14 * p0.norm());
      EXPECT_NEAR(true_mass, m0, 1e-15);  // the weight is that of the true mass
      EXPECT_GT((w.linear_momentum() - p0).norm(), 1e-6 * p0.norm());  // momentum did grow
    }
  }
}

TEST(BreakageWorld, CheckIntervalSetsHowOftenTheCheckRuns) {
  EngineParams p;
  for (int interval : {1, 7, 50}) {
    Press press(p);
    BreakageParams b = weak(1e12);
    b.check_interval = interval;
    press.world.set_breakage(b);
    press.world.run(7000);
    EXPECT_EQ(press.world.breakage_counters().passes, 7000u / static_cast<unsigned>(interval));
  }
}

TEST(BreakageWorld, BreakingBedIsBitIdenticalOnOneAndTwoThreads) {
  auto run = [](int threads) {
    EngineParams p;
    p.threads = threads;
    p.parallel_min_items = 1;
    PrismWorld w(p);
    add_open_box(w, 0.3, 0.5);
    Rng rng(5);
    place_brick_bed(w, rng, 9, 6, BlockSpec{}, 0.0, 0.0, 0.0005, 0.05);
    const auto lid = w.add_lid("lid", box(0.001, 0.16, 0.299, 0.17), 1.0, 400.0);
    (void)lid;
    w.set_breakage(weak(20e3));
    w.run(4000);
    EXPECT_GT(w.breakage_counters().splits, 3u);
    return std::make_pair(w.state_hash(), w.particle_count());
  };
  const auto one = run(1);
  EXPECT_EQ(run(2), one);
}
