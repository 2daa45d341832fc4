// The World's machinery: determinism across thread counts, the time-step guard, the stability
// sweep over Young's modulus, the neighbour list against brute force, contact history,
// driven walls and the force-driven lid.
#include <cmath>
#include <set>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include "shapes.hpp"

#include "rubble/bed.hpp"
#include "rubble/error.hpp"
#include "rubble/overlap.hpp"
#include "rubble/world.hpp"
#include "expect_error.hpp"

using namespace rubble;
using rubble::testing::box;
using rubble::testing::random_convex;

namespace {

// 200 blocks placed at random (without overlap, 44 % of a 0.5 x 0.55 m region) with random
// velocities up to 0.5 m/s, colliding and settling in a 0.5 m box. Returns the state hash
// after `steps` and after one more step.
std::pair<std::uint64_t, std::uint64_t> settling_hash(int threads, std::uint64_t steps) {
  EngineParams p;
  p.threads = threads;
  p.parallel_min_items = 1;  // every loop parallel when threads > 1, however small
  PrismWorld w(p);
  add_open_box(w, 0.5, 0.8);
  Rng rng(2024);
  EXPECT_EQ(place_random_blocks(w, rng, 200, BlockSpec{}, 0.0, 0.5, 0.0, 0.55, 20000), 200);
  for (std::uint32_t i = 0; i < w.particle_count(); ++i)
    w.set_particle_velocity(i, Vec2(rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)), rng.uniform(-5, 5));
  w.run(steps);
  EXPECT_GT(w.counters().contact_evaluations, 100000u);  // contact-steps: a busy run
  EXPECT_GT(w.active_contacts(), 10);
  const std::uint64_t h = w.state_hash();
  w.step();
  return {h, w.state_hash()};
}

}  // namespace

TEST(World, BitIdenticalForAnyThreadCountAndRepeatedRuns) {
  const std::uint64_t steps = 12000;  // 0.06 s: thousands of collisions, a pile forming
  const auto one = settling_hash(1, steps);
  EXPECT_EQ(settling_hash(2, steps), one);
  EXPECT_EQ(settling_hash(3, steps), one);
  EXPECT_EQ(settling_hash(1, steps), one);
  // The hash is sensitive: one more step changes it.
  EXPECT_NE(one.first, one.second);
}

// The force sum runs per particle (each particle gathers its own pairs, in parallel): it must
// give, bit for bit, what one pass over the pair list in pair order gives, on one thread and on
// several, with the deepest contact and the boundaries' sums alike.
TEST(World, PerParticleForceSumsEqualTheSumOverThePairListInPairOrder) {
  for (int threads : {1, 2, 3}) {
    EngineParams p;
    p.threads = threads;
    p.parallel_min_items = 1;
    PrismWorld w(p);
    add_open_box(w, 0.5, 0.8);
    // A pressed stack: 15 x 10 blocks of 30 x 20 mm at a pitch 0.4 mm short of their size, so
    // that every inner block touches up to eight others (sums of many terms, whose order shows
    // in the last bits), at random velocities.
    Rng rng(77);
    for (int r = 0; r < 10; ++r)
      for (int c = 0; c < 15; ++c) {
        const double x = 0.01 + 0.0296 * c, y = 0.0002 + 0.0196 * r;
        w.add_particle(box(x, y, x + 0.03, y + 0.02), 0.04);
      }
    for (std::uint32_t i = 0; i < w.particle_count(); ++i)
      w.set_particle_velocity(i, Vec2(rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1)), rng.uniform(-2, 2));
    w.run(200);
    ASSERT_GT(w.active_contacts(), 300);
    std::vector<Vec2> f(w.particle_count(), Vec2::Zero());
    std::vector<Vec2> fb(w.boundaries().size(), Vec2::Zero());
    double depth = 0.0;
    int active = 0;
    for (const ContactPair<PrismMode>& c : w.pairs()) {
      if (!c.active) continue;
      ++active;
      depth = std::max(depth, c.volume / c.contact_area);
      f[c.i] -= c.force;
      if (c.with_boundary()) {
        fb[c.boundary()] += c.force;
      } else {
        f[c.j] += c.force;
      }
    }
    for (std::uint32_t i = 0; i < w.particle_count(); ++i) {
      ASSERT_EQ(w.forces()[i].x(), f[i].x()) << "particle " << i << ", " << threads << " threads";
      ASSERT_EQ(w.forces()[i].y(), f[i].y()) << "particle " << i << ", " << threads << " threads";
    }
    for (std::size_t b = 0; b < fb.size(); ++b) {
      EXPECT_EQ(w.boundaries()[b].contact_force.x(), fb[b].x()) << "boundary " << b;
      EXPECT_EQ(w.boundaries()[b].contact_force.y(), fb[b].y()) << "boundary " << b;
    }
    EXPECT_EQ(w.active_contacts(), active);
    EXPECT_EQ(w.max_overlap_depth(), depth);
    EXPECT_GT(depth, 0.0);
  }
}

TEST(World, RefusesATimeStepAboveTheSafetyFraction) {
  EngineParams p;
  PrismWorld probe(p);
  probe.add_particle(box(0, 0, 0.03, 0.02), 0.04);
  const double crit = probe.critical_time_step();
  // Closed form, the block pressed on two opposite faces: k = E (w t) / l, l = sqrt(A / pi);
  // dt = 2 sqrt(m / 2k) (sqrt(1 + z^2) - z).
  const double A = 0.03 * 0.02, l = std::sqrt(A / M_PI), m = 917.0 * A * 0.04;
  const double k = 1e9 * 0.03 * 0.04 / l;
  EXPECT_NEAR(crit, 2 * std::sqrt(m / (2 * k)) * (std::sqrt(1.04) - 0.2), 1e-12 * crit);

  p.time_step = 1.01 * p.time_step_safety * crit;
  PrismWorld w(p);
  w.add_particle(box(0, 0, 0.03, 0.02), 0.04);
  checks::expect_error([&] { w.step(); }, ErrorCode::invalid_input,
                        {fmt::format("{:.6g}", p.time_step), fmt::format("{:.6g}", crit)});
  // Just below the limit it runs.
  p.time_step = 0.99 * p.time_step_safety * crit;
  PrismWorld ok(p);
  ok.add_particle(box(0, 0, 0.03, 0.02), 0.04);
  EXPECT_NO_THROW(ok.run(10));
}

TEST(World, ParametersAreValidatedWithFieldValueAndUnit) {
  EngineParams p;
  p.youngs_modulus = -1.0;
  checks::expect_error([&] { PrismWorld w(p); }, ErrorCode::invalid_input, {"youngs_modulus", "-1", "Pa"});
  p = EngineParams{};
  p.damping_ratio = NAN;
  EXPECT_THROW(PrismWorld{p}, Error);
  PrismWorld w{EngineParams{}};
  EXPECT_THROW(w.add_particle(ConvexPolygon{{0, 0}, {0, 1}, {1, 1}}, 0.04), Error);  // clockwise
  EXPECT_THROW(w.add_particle(box(0, 0, 1, 1), -0.04), Error);
}

TEST(World, StableAcrossYoungsModulus) {
  for (double E : {0.1e9, 1e9, 10e9, 100e9}) {
    EngineParams p;
    p.youngs_modulus = E;
    {
      PrismWorld probe(p);
      probe.add_particle(box(0, 0, 0.03, 0.02), 0.04);
      p.time_step = 0.5 * probe.critical_time_step();
    }
    PrismWorld w(p);
    add_open_box(w, 0.3, 0.5);
    Rng rng(9);
    ASSERT_EQ(place_random_blocks(w, rng, 50, BlockSpec{}, 0.0, 0.3, 0.0, 0.3), 50);
    const auto steps = static_cast<std::uint64_t>(0.15 / p.time_step);
    double worst = 0.0;
    for (std::uint64_t s = 0; s < steps; ++s) {
      w.step();
      worst = std::max(worst, w.max_overlap_depth());
    }
    for (const Vec2& x : w.positions()) ASSERT_TRUE(x.allFinite()) << "E = " << E;
    EXPECT_LT(worst, 0.05 * 0.030) << "E = " << E << " Pa";
    for (const Vec2& x : w.positions()) {
      EXPECT_GT(x.y(), 0.0);
      EXPECT_GT(x.x(), 0.0);
      EXPECT_LT(x.x(), 0.3);
    }
  }
}

TEST(World, NeighbourListFindsEveryOverlapLikeBruteForce) {
  EngineParams p;
  PrismWorld w(p);
  add_open_box(w, 0.3, 1.0);
  Rng rng(31);
  ASSERT_EQ(place_random_blocks(w, rng, 120, BlockSpec{}, 0.0, 0.3, 0.0, 0.9), 120);
  for (int round = 0; round < 5; ++round) {
    w.run(10000);
    std::set<std::pair<std::uint32_t, std::uint32_t>> brute, found;
    const auto& shapes = w.world_shapes();
    for (std::uint32_t i = 0; i < shapes.size(); ++i) {
      for (std::uint32_t j = i + 1; j < shapes.size(); ++j)
        if (polygon_overlap(shapes[i], shapes[j]).touching()) brute.insert({i, j});
      for (std::uint32_t b = 0; b < w.boundaries().size(); ++b)
        if (polygon_overlap(shapes[i], w.boundary(b).world_shape).touching()) brute.insert({i, b | kBoundaryBit});
    }
    for (const auto& pr : w.pairs())
      if (pr.active) found.insert({pr.i, pr.j});
    EXPECT_EQ(found, brute) << "round " << round;
    if (round >= 3) {
      EXPECT_GT(found.size(), 20u);
    }
  }
  // The list is rebuilt only now and then, not every step.
  EXPECT_LT(w.counters().neighbour_rebuilds, w.counters().steps / 4);
}

TEST(World, ContactHistoryPersistsAcrossRebuildsAndEndsWithTheContact) {
  EngineParams p;
  PrismWorld w(p);
  w.add_fixed_wall("floor", box(-1, -0.05, 1, 0));
  w.add_particle(box(-0.015, 0, 0.015, 0.02), 0.04);
  w.run(20000);
  // Push it sideways slowly: the floor contact builds a tangential force.
  w.set_particle_velocity(0, Vec2(1e-4, 0));
  w.step();
  ASSERT_EQ(w.pairs().size(), 1u);
  const Vec2 ft = w.pairs()[0].history.tangential_force;
  // The stored force acts on the floor, dragged along +x; the block feels the opposite.
  // One step of k_t v dt:
  const double kt = 0.5 * p.youngs_modulus * 0.03 * 0.04 / w.length_scale(0);
  EXPECT_NEAR(ft.x(), kt * 1e-4 * p.time_step, 0.05 * kt * 1e-4 * p.time_step);
  // A far-away particle forces a rebuild of the neighbour list: the history survives it.
  const auto rebuilds = w.counters().neighbour_rebuilds;
  w.add_particle(box(0.5, 0.5, 0.53, 0.52), 0.04);
  w.step();
  EXPECT_GT(w.counters().neighbour_rebuilds, rebuilds);
  const Vec2 after = w.pairs()[0].history.tangential_force;
  EXPECT_TRUE(w.pairs()[0].active);
  // Two increments now: the spring kept its first one through the rebuild.
  EXPECT_NEAR(after.x(), 2.0 * ft.x(), 0.1 * ft.x());
  // Lift the block off: the contact ends and its history is forgotten.
  w.set_gravity(Vec2(0, 0));
  w.set_particle_velocity(0, Vec2(0, 0.05));
  w.run(400);
  EXPECT_FALSE(w.pairs()[0].active);
  EXPECT_EQ(w.pairs()[0].history.tangential_force.norm(), 0.0);
  EXPECT_EQ(w.pairs()[0].history.plastic_volume, 0.0);
}

TEST(World, DrivenWallsFollowTheirPrescribedMotion) {
  EngineParams p;
  PrismWorld w(p);
  const auto a = w.add_driven_wall("pusher", box(0, 0, 0.1, 0.01), Vec2(0.02, -0.01));
  const auto b = w.add_driven_wall("shaker", box(1, 0, 1.1, 0.01), Vec2(0, 0));
  w.set_boundary_oscillation(b, Vec2(0.002, 0.0), 25.0);
  const Vec2 a0 = w.boundary(a).position, b0 = w.boundary(b).position;
  w.run(20000);
  const double t = w.time();
  EXPECT_NEAR((w.boundary(a).position - a0 - t * Vec2(0.02, -0.01)).norm(), 0.0, 1e-12);
  const double expected = 0.002 * std::sin(2 * M_PI * 25.0 * t);
  EXPECT_NEAR(w.boundary(b).position.x() - b0.x(), expected, 1e-7);
  EXPECT_THROW(w.set_boundary_velocity(w.add_fixed_wall("f", box(3, 0, 4, 1)), Vec2(1, 0)), Error);
}

TEST(World, LidUnderLoadLevelsAndTransmitsItsForce) {
  // A lid, tilted, lowered onto two blocks resting on the floor. At rest it is level, the
  // particles push it up with the load N, and the floor carries N plus the blocks' weight.
  EngineParams p;
  PrismWorld w(p);
  const auto floor = w.add_fixed_wall("floor", box(-1, -0.05, 1, 0));
  w.add_particle(box(-0.11, 0, -0.07, 0.04), 0.04);
  w.add_particle(box(0.07, 0, 0.11, 0.04), 0.04);
  const double N = 200.0;
  const auto lid = w.add_lid("lid", transformed(ConvexPolygon::rectangle(0.3, 0.01), Vec2(0, 0.047), 0.01),
                             1.0, N);
  const double weight = w.total_mass() * 9.81;
  w.run(60000);
  // Level: its bottom corners at the same height (it started tilted by 0.01 rad).
  const auto& ls = w.boundary(lid).world_shape;
  EXPECT_LT(std::abs(ls[1].y() - ls[0].y()) / 0.3, 1e-4);
  EXPECT_NEAR(w.boundary(lid).orientation, -0.01, 1e-4);
  EXPECT_NEAR(w.boundary(lid).contact_force.y(), N, 1e-3 * N);
  EXPECT_NEAR(-w.boundary(floor).contact_force.y(), N + weight, 1e-3 * (N + weight));
  // Doubling the load doubles the lid's force.
  w.set_lid_load(lid, 2 * N);
  w.run(40000);
  EXPECT_NEAR(w.boundary(lid).contact_force.y(), 2 * N, 2e-3 * N);
  // The lid follows a driven wall in x.
  const auto upper = w.add_driven_wall("upper", box(0.5, 0.5, 0.6, 0.6), Vec2(0.02, 0));
  w.set_lid_follow(lid, static_cast<int>(upper));
  const double x0 = w.boundary(lid).position.x();
  w.run(1000);
  EXPECT_NEAR(w.boundary(lid).position.x() - x0, 0.02 * 1000 * p.time_step, 1e-12);
  EXPECT_THROW(w.set_lid_follow(lid, static_cast<int>(floor)), Error);
}

// Two blocks crossing like a "+" (found in the 3 m box of the study, seed 1: blocks 1283 and
// 1845 of the deposition): the contact geometry has no direction for them (the overlap's chord
// sums to zero), so polygon_overlap reports no contact in one order and a degenerate one in the
// other; the placement must therefore test the intersection itself. Without that, the pair was
// placed 400 mm^2 deep, never pushed apart, and blew up the shear test under the lid.
TEST(Placement, RejectsBlocksCrossingLikeAPlus) {
  const ConvexPolygon a({{2.1688369128048199, 1.0379317621834947}, {2.1634820820094873, 1.0084135341344849},
                                          {2.1831609007088275, 1.0048436469375963}, {2.1885157315041601, 1.0343618749866061}});
  const ConvexPolygon b({{2.1897638212544099, 1.0264675008141699}, {2.1601752980234141, 1.0314191967871487},
                                          {2.1568741673747618, 1.0116935146331514}, {2.1864626906057576, 1.0067418186601726}});
  EXPECT_NEAR(area(overlap_polygon(a, b)), 400.037e-6, 1e-9);
  EXPECT_EQ(polygon_overlap(b, a).area, 0.0);             // the contact geometry's blind spot
  EXPECT_LT(polygon_overlap(a, b).chord, 1e-12);          // ... and no direction the other way

  // The deposition of that box (L = 3 m, 1 870 small blocks, seed 1, the region of
  // packing_region): no two placed blocks intersect.
  EngineParams p;
  p.time_step = 5e-6;
  PrismWorld world(p);
  Rng rng(1);
  const BlockSpec block;  // 30 x 20 x 40 mm
  const int n = 1870;
  const double fill_height = std::max(0.4, n * block.width * block.height / (0.25 * 3.0)) + std::hypot(0.03, 0.02);
  ASSERT_EQ(place_random_blocks(world, rng, n, block, 0.0, 3.0, 0.0, fill_height), n);
  int crossing = 0;
  const auto& s = world.world_shapes();
  for (std::size_t i = 0; i < s.size(); ++i)
    for (std::size_t j = i + 1; j < s.size(); ++j)
      if ((s[i][0] - s[j][0]).norm() < 0.08 && area(overlap_polygon(s[i], s[j])) > 0.0) ++crossing;
  EXPECT_EQ(crossing, 0);
}
