// The direct shear box scene (docs/model.md, "Shear box"): porosity, packing, confinement, shearing.
//
// One packing of large blocks is made once for the suite and shared; the shear runs use fast
// fidelity (δ_max of a few cm) so the whole file takes about a minute.
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include "rubble/bed.hpp"
#include "rubble/config.hpp"
#include "rubble/error.hpp"
#include "rubble/h5io.hpp"
#include "rubble/rng.hpp"
#include "rubble/shear_box.hpp"
#include "rubble/spatial_order.hpp"
#include "expect_error.hpp"

namespace {

using namespace rubble;

constexpr double kInf = std::numeric_limits<double>::infinity();

// The golden run's summary (GoldenBreakingRunSummaryFromItsRunFile).
// At c = 50 kPa (below the study's range) under P = 11.03 kPa most of the events happen before
// shearing, in the release and consolidation of the large-block bed: the golden run is chosen to
// break a lot, not to be a study configuration.
constexpr const char* kGoldenRun =
    "events 234 (before 227, during 7), particles 77 -> 311, steps 98927, mean S 0x1.42c86054c19efp+7, max S "
    "0x1.8099484484a07p+7, tau 0x1.a8602a1e2f3fdp+12, tau_max 0x1.f6749005247b6p+12, phi 0x1.db5c84732863cp-3, "
    "phi_c 0x1.89d6ac810b3bcp-3, dilation -0x1.6c7fbda0f68p-11";

PackingParams large_packing(std::uint64_t seed, double porosity = 0.0) {
  PackingParams p;
  p.size_class = "large";
  p.block.width = 0.060;
  p.block.height = 0.040;
  p.seed = seed;
  p.target_porosity = porosity;
  return p;
}

// Fast fidelity for tests: the `smoke` knobs, written out so this file does not depend on the
// preset file.
Fidelity fast_fidelity(double max_delta = 0.03) {
  Fidelity f;
  f.preset = "test";
  f.time_step = 1.5e-5;
  f.shear_rate = 0.2;
  f.breakage_check_interval = 10;
  f.mesh_spacing = 0.2;
  f.sample_interval = 0.002;
  f.max_shear_displacement = max_delta;
  return f;
}

template <class T>
bool bitwise_equal(const std::vector<T>& a, const std::vector<T>& b) {
  return a.size() == b.size() && (a.empty() || std::memcmp(a.data(), b.data(), a.size() * sizeof(T)) == 0);
}

bool same_particles(const Packing& a, const Packing& b) {
  if (a.particles.size() != b.particles.size()) return false;
  for (std::size_t i = 0; i < a.particles.size(); ++i) {
    const auto& p = a.particles[i];
    const auto& q = b.particles[i];
    if (!bitwise_equal(p.vertices, q.vertices)) return false;
    if (std::memcmp(&p.velocity, &q.velocity, sizeof p.velocity) != 0) return false;
    if (std::memcmp(&p.angular_velocity, &q.angular_velocity, sizeof(double)) != 0) return false;
  }
  return true;
}

bool same_series(const ShearSeries& a, const ShearSeries& b) {
  return bitwise_equal(a.shear_displacement, b.shear_displacement) && bitwise_equal(a.shear_force, b.shear_force) &&
         bitwise_equal(a.lid_height, b.lid_height) && bitwise_equal(a.lid_rotation, b.lid_rotation) &&
         bitwise_equal(a.floor_force, b.floor_force) && bitwise_equal(a.kinetic_energy, b.kinetic_energy) &&
         bitwise_equal(a.particle_count, b.particle_count) && bitwise_equal(a.breakage_count, b.breakage_count);
}

double packing_weight(const Packing& k) {
  double a = 0.0;
  for (const auto& p : k.particles) a += area(ConvexPolygon(p.vertices.begin(), p.vertices.end()));
  return a * k.params.block.thickness * k.params.engine.density * 9.81;
}

// ---- porosity, closed form -----------------------------------------------------------------

TEST(Porosity, KnownArrangementGivesTheClosedFormValue) {
  // Ten 60 x 40 mm blocks lying flat side by side fill a 0.6 m floor; one more stands upright
  // (40 mm wide, 60 mm tall) on top in the fifth 60 mm bin. Bins of w = 60 mm: nine at 0.04 m,
  // one at 0.10 m, so h_s = 0.046 m and φ = 1 − 11 · 0.0024 / (0.6 · 0.046) = 1 − 0.0264/0.0276.
  EngineParams e;
  PrismWorld world(e);
  for (int k = 0; k < 10; ++k) world.add_particle(ConvexPolygon::box(0.06 * k, 0.0, 0.06 * (k + 1), 0.04), 0.04);
  world.add_particle(ConvexPolygon::box(0.250, 0.04, 0.290, 0.10), 0.04);
  const PorosityMeasurement m = measure_porosity(world, 0.6, 0.04, 0.06);
  EXPECT_NEAR(m.surface_height, 0.046, 1e-12);
  EXPECT_NEAR(m.solid_volume, 11 * 0.06 * 0.04 * 0.04, 1e-15);
  EXPECT_NEAR(m.porosity, 1.0 - 0.0264 / 0.0276, 1e-12);

  // A block tilted across two bins counts in both, at its highest point inside each strip:
  // a 45° square of side a centred at x = 0.06 (the bin edge) peaks there at y0 + a/√2.
  PrismWorld tilted(e);
  const double a = 0.04;
  tilted.add_particle(transformed(ConvexPolygon::rectangle(a, a), Vec2(0.06, 0.1), M_PI / 4), 0.04);
  const PorosityMeasurement t = measure_porosity(tilted, 0.12, 0.04, 0.06);
  EXPECT_NEAR(t.surface_height, 0.1 + a / std::sqrt(2.0), 1e-12);
}

TEST(Packing, BlockCountFollowsTheSpecFormula) {
  PackingParams small;  // 30 x 20 mm in 0.6 x 0.4 m at φ = 0.35: 0.65 · 0.24 / 6e-4 = 260
  small.target_porosity = 0.35;
  EXPECT_EQ(small.block_count(), 260);
  PackingParams large = large_packing(1, 0.35);
  EXPECT_EQ(large.block_count(), 65);
  large.box_length = 3.0;
  EXPECT_EQ(large.block_count(), 325);
}

// ---- packing -------------------------------------------------------------------------------

class ShearBox : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { packing_ = new Packing(make_packing(large_packing(1))); }
  static void TearDownTestSuite() {
    delete packing_;
    packing_ = nullptr;
  }
  static const Packing& packing() { return *packing_; }

  static ShearRunParams run_params() {
    ShearRunParams r;
    r.packing = packing().params;
    r.confining_pressure = 11.03e3;
    r.fidelity = fast_fidelity();
    r.analysis_window = r.fidelity.max_shear_displacement;
    return r;
  }

  static inline Packing* packing_ = nullptr;
};

TEST_F(ShearBox, PackingFillsTheBoxToItsHeight) {
  const Packing& k = packing();
  // More blocks were deposited than the box holds; the excess was struck off the top.
  EXPECT_EQ(k.blocks_placed, static_cast<std::uint64_t>(k.params.block_count()));
  EXPECT_GT(k.blocks_removed, 0u);
  EXPECT_EQ(k.particles.size(), k.blocks_placed - k.blocks_removed);
  EXPECT_TRUE(k.reached_target);
  // The surface at rest lies at H within one block height; the porosity is what it gives.
  EXPECT_NEAR(k.surface_height, 0.4, 0.04);
  EXPECT_GT(k.porosity, 0.15);
  EXPECT_LT(k.porosity, 0.35);
  EXPECT_GT(k.vibration_time, 0.0);
  // The recorded porosity is that of the stored arrangement (docs/model.md, "Porosity").
  PrismWorld world(k.params.engine);
  for (const auto& p : k.particles)
    world.add_particle(ConvexPolygon(p.vertices.begin(), p.vertices.end()), k.params.block.thickness);
  EXPECT_DOUBLE_EQ(measure_porosity(world, 0.6, 0.04, 0.06).porosity, k.porosity);
  // Every block is inside the box, below the shear plane's double height.
  for (const auto& p : k.particles)
    for (const Vec2& v : p.vertices) {
      EXPECT_GT(v.x(), -1e-3);
      EXPECT_LT(v.x(), 0.6 + 1e-3);
      EXPECT_GT(v.y(), -1e-3);
      EXPECT_LT(v.y(), 0.6);
    }
}

// docs/model.md, "Specimen preparation", step 4: the stored packing is at rest at the run's own
// friction and material, with no preparation aid. Released without a lid (a new World at the
// study's μ_c = 0.3, no drag, no tangential history), no block moves more than 1 % of its
// height in 0.2 s. A packing deposited at a raised friction (the preparation before «7») and
// stored without the last phase fails this: checked on the same seed, so the test can fail.
double largest_displacement_when_released(const std::vector<PackedParticle>& particles, const PackingParams& p,
                                          double seconds) {
  PrismWorld world(p.engine);
  add_shear_box(world, p.box_length, p.box_height, 2.0 * p.box_height);
  for (const auto& q : particles)
    world.add_particle(ConvexPolygon(q.vertices.begin(), q.vertices.end()), p.block.thickness, q.velocity,
                       q.angular_velocity);
  const std::vector<Vec2> start = world.positions();
  std::vector<double> turned(start.size(), 0.0);
  world.run(static_cast<std::uint64_t>(std::llround(seconds / p.engine.time_step)));
  double worst = 0.0;
  for (std::size_t i = 0; i < start.size(); ++i) {
    double r = 0.0;
    for (const Vec2& v : world.body_shapes()[i]) r = std::max(r, v.norm());
    worst = std::max(worst, (world.positions()[i] - start[i]).norm() + std::abs(world.orientations()[i]) * r);
  }
  return worst;
}

TEST_F(ShearBox, AStoredPackingStaysAtRestWhenReleasedAtTheRunsFriction) {
  const Packing& k = packing();
  EXPECT_LT(k.rest_speed, k.params.rest_speed);
  const double moved = largest_displacement_when_released(k.particles, k.params, 0.2);
  fmt::print("  released packing: largest displacement {:.3g} m in 0.2 s\n", moved);
  EXPECT_LT(moved, 0.01 * k.params.block.height);

  // A bed deposited the way packings were made before «7» (μ_c = 1.0 and a drag of 10 1/s,
  // stored once its kinetic energy decayed) is not at rest at μ_c = 0.3: it slumps, and this
  // check sees it.
  EngineParams aided = k.params.engine;
  aided.friction_particle = aided.friction_wall = 1.0;
  aided.global_damping = 10.0;
  PrismWorld bed(aided);
  add_shear_box(bed, 0.6, 0.4, 1.2);
  Rng rng(1);
  ASSERT_EQ(place_random_blocks(bed, rng, static_cast<int>(k.particles.size()), k.params.block, 0.0, 0.6, 0.0, 0.9),
            static_cast<int>(k.particles.size()));
  bed.run(static_cast<std::uint64_t>(2.0 / aided.time_step));
  ASSERT_LT(bed.kinetic_energy() / static_cast<double>(bed.particle_count()), k.params.settle_kinetic_energy);
  std::vector<PackedParticle> old(bed.particle_count());
  for (std::size_t i = 0; i < old.size(); ++i) {
    old[i].vertices.assign(bed.world_shapes()[i].begin(), bed.world_shapes()[i].end());
    old[i].velocity = bed.velocities()[i];
    old[i].angular_velocity = bed.angular_velocities()[i];
  }
  const double slump = largest_displacement_when_released(old, k.params, 0.2);
  fmt::print("  a mu_c = 1.0 bed with drag, released at 0.3: largest displacement {:.3g} m\n", slump);
  EXPECT_GT(slump, 0.01 * k.params.block.height);
}

TEST(Packing, ATargetPorosityTheRestingBedCannotHoldIsAClearError) {
  PackingParams p = large_packing(3, 0.40);
  checks::expect_error([&] { make_packing(p); }, ErrorCode::invalid_input,
                        {"packing.porosity = 0.4 could not be reached", "packing.porosity_tolerance"});
}

TEST_F(ShearBox, SameSeedGivesTheSamePackingOnAnyThreadCountOtherSeedsDiffer) {
  PackingParams p = large_packing(1);
  p.engine.threads = 2;
  p.engine.parallel_min_items = 1;  // force the parallel paths even for 72 blocks
  const Packing again = make_packing(p);
  EXPECT_TRUE(same_particles(again, packing()));
  EXPECT_EQ(again.porosity, packing().porosity);

  const Packing other = make_packing(large_packing(2));
  EXPECT_FALSE(same_particles(other, packing()));
  EXPECT_NE(other.porosity, packing().porosity);
  EXPECT_NEAR(other.surface_height, 0.4, 0.04);
}

// The threads own contiguous ranges of the particle index, so a packing is stored numbered
// along a space-filling curve: each range of the index is one region of the bed, and few
// neighbours lie in two ranges. Deposition places the blocks at random, so in the order of
// placement half of all neighbour pairs would join the two halves of the index.
TEST_F(ShearBox, APackingIsNumberedInSpatialOrderSoThatIndexRangesAreRegions) {
  const std::vector<PackedParticle>& ps = packing().particles;
  std::vector<Vec2> centres;
  for (const PackedParticle& p : ps) {
    Vec2 c = Vec2::Zero();
    for (const Vec2& v : p.vertices) c += v;
    centres.push_back(c / static_cast<double>(p.vertices.size()));
  }
  const std::vector<std::size_t> order = spatial_order(centres);
  std::size_t out_of_order = 0;
  for (std::size_t k = 0; k < order.size(); ++k) out_of_order += order[k] != k;
  EXPECT_EQ(out_of_order, 0u) << "of " << order.size() << " particles";
  // Neighbours: centres closer than 1.2 block widths. Pairs split by 2 and by 4 equal index ranges.
  const double reach = 1.2 * packing().params.block.width;
  const std::size_t n = ps.size();
  int pairs = 0, split2 = 0, split4 = 0;
  for (std::size_t i = 0; i < n; ++i)
    for (std::size_t j = i + 1; j < n; ++j) {
      if ((centres[i] - centres[j]).norm() >= reach) continue;
      ++pairs;
      split2 += (2 * i / n) != (2 * j / n);
      split4 += (4 * i / n) != (4 * j / n);
    }
  ASSERT_GT(pairs, static_cast<int>(n));
  // At random the fractions would be 1/2 and 3/4 (measured with the order removed: 80 and 129
  // of 166); in spatial order 20 and 40.
  EXPECT_LT(split2, pairs / 5) << split2 << " of " << pairs << " neighbour pairs cross the halves";
  EXPECT_LT(split4, pairs / 3) << split4 << " of " << pairs << " neighbour pairs cross the quarters";
}

// ---- confinement ---------------------------------------------------------------------------

TEST_F(ShearBox, UnderConfinementTheFloorCarriesTheLidLoadAndTheWeight) {
  ShearRunParams r = run_params();
  // Practically no shearing: 0.1 mm at 1 cm/s, sampled every 0.05 mm (5 ms each, at rest).
  r.fidelity.shear_rate = 0.01;
  r.fidelity.max_shear_displacement = 1.0e-4;
  r.fidelity.sample_interval = 5.0e-5;
  r.analysis_window = 1.0e-4;
  r.consolidation_time_limit = 3.0;
  // Frictionless end walls cannot hold any of the load up: the floor must carry all of it.
  r.engine.friction_wall = 0.0;
  const ShearRunResult res = run_shear_test(packing(), r);
  const double weight = packing_weight(packing());
  const double n = r.confining_pressure * 0.6 * 0.04;
  ASSERT_EQ(res.series.size(), 2u);
  for (std::size_t k = 0; k < res.series.size(); ++k) {
    EXPECT_NEAR(res.series.floor_force[k], n + weight, 0.02 * (n + weight)) << "sample " << k;
    EXPECT_NEAR(res.series.normal_load[k], r.confining_pressure * (0.6 - res.series.shear_displacement[k]) * 0.04,
                1e-3 * n);
  }
  EXPECT_LT(res.series.kinetic_energy.back(), 1e-3);
  EXPECT_GT(res.summary.lid_height_consolidated, 0.3);
  // Under the lid and at the run's own friction the specimen can only settle further.
  EXPECT_LE(res.summary.porosity_consolidated, packing().porosity + 0.005);
  EXPECT_GT(res.summary.porosity_consolidated, 0.15);

  // With wall friction (μ = 0.3) the end walls carry part of it (the silo effect) and never add
  // to it: the floor sees less, but not much less in a box wider than it is tall.
  r.engine.friction_wall = 0.3;
  const ShearRunResult rough = run_shear_test(packing(), r);
  for (double f : rough.series.floor_force) {
    EXPECT_LT(f, (n + weight) * 1.005);
    EXPECT_GT(f, (n + weight) * 0.85);
  }
}

// docs/model.md, "Consolidation": consolidation is quasi-static. On a sound packing the lid
// at P = 5.75 kPa compacts the bed by at most 0.02 in porosity, and a ramp four times longer
// gives the same consolidated porosity and the same breakage before shearing. Tolerances: the
// porosity of the five packing seeds spreads by sd ≈ 0.006 (specimen study, README), so two
// ramps on one packing must agree to 0.005. Breakage before shearing at c = 250 kPa is at most
// a few events per run (before «7», 40 of 62 events per run of large blocks came before
// shearing), and the two ramps must agree within one block's cascade to its third piece
// (3 events): whether a single block on the edge of failure goes is chance, not the ramp.
TEST_F(ShearBox, ConsolidationIsQuasiStatic) {
  ShearRunParams r = run_params();
  r.confining_pressure = 5.75e3;
  r.fidelity.shear_rate = 0.01;
  r.fidelity.max_shear_displacement = 1.0e-4;
  r.fidelity.sample_interval = 5.0e-5;
  r.analysis_window = 1.0e-4;
  const ShearRunResult base = run_shear_test(packing(), r);
  const double drop = packing().porosity - base.summary.porosity_consolidated;
  ShearRunParams slow = r;
  slow.consolidation_ramp_time = 4.0 * r.consolidation_ramp_time;
  const ShearRunResult slower = run_shear_test(packing(), slow);
  fmt::print("  consolidation at 5.75 kPa: porosity {:.4f} -> {:.4f} (ramp {} s), {:.4f} (ramp {} s)\n",
             packing().porosity, base.summary.porosity_consolidated, r.consolidation_ramp_time,
             slower.summary.porosity_consolidated, slow.consolidation_ramp_time);
  EXPECT_LE(drop, 0.02);
  EXPECT_GE(drop, -0.005);  // a lid does not loosen a bed
  EXPECT_NEAR(slower.summary.porosity_consolidated, base.summary.porosity_consolidated, 0.005);
  EXPECT_GT(slower.summary.consolidation_time, base.summary.consolidation_time);

  // With breakage at the study's reference strength: what breaks before shearing does not
  // depend on the ramp.
  r.breakage.internal_cohesion = 250e3;
  slow.breakage.internal_cohesion = 250e3;
  const ShearRunResult b1 = run_shear_test(packing(), r);
  const ShearRunResult b4 = run_shear_test(packing(), slow);
  fmt::print("  breakage before shearing at c = 250 kPa: {} (ramp {} s), {} (ramp {} s) of {} blocks\n",
             b1.summary.breakage_events_before_shearing, r.consolidation_ramp_time,
             b4.summary.breakage_events_before_shearing, slow.consolidation_ramp_time, packing().particles.size());
  EXPECT_EQ(b1.summary.breakage_events_before_shearing + b1.summary.breakage_events_during_shearing,
            b1.summary.breakage_events);
  EXPECT_LE(b1.summary.breakage_events_before_shearing, packing().particles.size() / 20);
  EXPECT_LE(b4.summary.breakage_events_before_shearing, packing().particles.size() / 20);
  EXPECT_LE(std::abs(static_cast<long>(b1.summary.breakage_events_before_shearing) -
                     static_cast<long>(b4.summary.breakage_events_before_shearing)),
            3L);
}

TEST_F(ShearBox, NormalLoadFollowsPressureTimesShearPlaneArea) {
  ShearRunParams r = run_params();
  const ShearRunResult area_mode = run_shear_test(packing(), r);
  const auto& s = area_mode.series;
  const double P = r.confining_pressure, t = 0.04, L = 0.6, dd = r.fidelity.sample_interval;
  for (std::size_t k = 0; k < s.size(); ++k) {
    // The interval mean of P (L − δ) t with δ growing linearly is its value at the midpoint.
    const double mid = s.shear_displacement[k] - 0.5 * dd;
    EXPECT_NEAR(s.normal_load[k], P * (L - mid) * t, 1e-3 * P * L * t) << "sample " << k;
    EXPECT_NEAR(s.shear_area[k], (L - s.shear_displacement[k]) * t, 1e-15);
    EXPECT_DOUBLE_EQ(s.shear_stress[k], s.shear_force[k] / s.shear_area[k]);
  }
  EXPECT_NEAR(s.shear_displacement.back(), 0.03, 0.5 * r.fidelity.shear_rate * r.fidelity.time_step);

  r.load_mode = LoadMode::constant;
  const ShearRunResult constant = run_shear_test(packing(), r);
  for (double v : constant.series.normal_load) EXPECT_NEAR(v, P * L * t, 1e-9 * P * L * t);
}

// ---- shearing ------------------------------------------------------------------------------

TEST_F(ShearBox, ShortShearRunWithoutBreakage) {
  ShearRunParams r = run_params();
  ASSERT_EQ(r.breakage.internal_cohesion, kInf);
  const ShearRunResult res = run_shear_test(packing(), r);
  const auto& w = res.summary.window;
  const double P = r.confining_pressure;
  EXPECT_EQ(res.series.size(), 15u);
  EXPECT_GT(w.mean_shear_force, 0.0);
  EXPECT_GE(w.max_shear_force, w.mean_shear_force);
  EXPECT_GT(w.mean_shear_resistance, 0.2 * P);
  EXPECT_LT(w.mean_shear_resistance, 5.0 * P);
  EXPECT_GE(w.max_shear_strength, w.mean_shear_resistance);
  // c = ∞: no breakage pass ran at all, nothing broke, the particle count is constant.
  EXPECT_EQ(res.summary.breakage_events, 0u);
  EXPECT_EQ(res.summary.breakage.passes, 0u);
  EXPECT_EQ(res.summary.breakage.particle_checks, 0u);
  for (auto c : res.series.particle_count) EXPECT_EQ(c, packing().particles.size());
  // The numerics stayed sane.
  // (plastic contacts at σ_p = 1 MPa let overlaps grow beyond the elastic depth; a tenth of h)
  for (double ov : res.series.max_overlap) EXPECT_LT(ov, 0.1 * 0.04);
  for (double ke : res.series.kinetic_energy) EXPECT_TRUE(std::isfinite(ke));
}

TEST_F(ShearBox, DenseSpecimenDilates) {
  // A bed vibrated to φ = 0.30 is dense for rectangles: after a first settling under the moving
  // upper half (a few mm over the first 2-3 cm here) shearing lifts the lid.
  ShearRunParams r = run_params();
  r.fidelity = fast_fidelity(0.1);
  r.fidelity.sample_interval = 0.005;
  r.analysis_window = 0.1;
  const ShearRunResult res = run_shear_test(packing(), r);
  EXPECT_GT(res.summary.dilation, 0.0);
  EXPECT_GT(res.series.lid_height.back(), res.summary.lid_height_consolidated);
}

TEST_F(ShearBox, WeakParticlesBreakAndTheEventsAreRecorded) {
  ShearRunParams r = run_params();
  r.breakage.internal_cohesion = 50.0e3;
  const ShearRunResult res = run_shear_test(packing(), r);
  EXPECT_GT(res.summary.breakage_events, 0u);
  EXPECT_EQ(res.summary.breakage_events, res.events.size());
  EXPECT_EQ(res.summary.final_particles, packing().particles.size() + res.events.size());
  EXPECT_EQ(res.series.breakage_count.back(), res.events.size());
  EXPECT_GT(res.summary.breakage.passes, 0u);
  for (std::size_t k = 1; k < res.series.size(); ++k)
    EXPECT_GE(res.series.breakage_count[k], res.series.breakage_count[k - 1]);
  for (const auto& e : res.events) {
    EXPECT_GE(e.failure, 0.0);
    EXPECT_GE(e.shear_displacement, 0.0);
    EXPECT_LE(e.shear_displacement, 0.03 + 1e-9);
  }
}

// A bed that breaks under its own weight at the run's material (c = 10 kPa, the weakest ice of
// the study) and still moves when the release's time is up goes on to the lid: that crumbled bed
// is what the experiment starts from. Before, the run failed ("did not come to rest"), and with
// it every c = 10 kPa run of the reference campaign.
TEST_F(ShearBox, AReleaseStillMovingAfterBreakingGoesOnToTheLid) {
  // The packing relabelled with a rest speed no bed reaches and a short release, so that the
  // release always ends at its time limit (at c = 10 kPa this bed of large blocks would come to
  // rest after 0.85 s; the study's small blocks, seed 1, still creep at 1 mm/s after 2 s).
  Packing k = packing();
  k.params.rest_speed = 1e-7;
  k.params.settle_time_limit = 0.3;
  ShearRunParams r = run_params();
  r.packing = k.params;
  r.breakage.internal_cohesion = 10.0e3;
  r.fidelity.max_shear_displacement = 3.0 * r.fidelity.sample_interval;
  r.analysis_window = 2.0 * r.fidelity.sample_interval;
  const ShearRunResult res = run_shear_test(k, r);
  fmt::print("  c = 10 kPa: release {:.3f} s, {} events before shearing, {} -> {} particles\n", res.summary.release_time,
             res.summary.breakage_events_before_shearing, res.summary.initial_particles, res.summary.final_particles);
  EXPECT_GT(res.summary.breakage_events_before_shearing, 0u);
  EXPECT_NEAR(res.summary.release_time, 0.3, 2.0 * r.fidelity.time_step);  // not at rest: on at the limit
  EXPECT_GT(res.summary.consolidation_time, 0.0);
  EXPECT_EQ(res.series.size(), 3u);
  // The same bed without breakage, still moving at the limit: an error that says nothing broke.
  r.breakage.internal_cohesion = std::numeric_limits<double>::infinity();
  checks::expect_error([&] { run_shear_test(k, r); }, ErrorCode::numerical_blowup,
                       {"did not come to rest", "packing.settle_time_limit = 0.3 s", "(nothing broke)"});
}

// ---- the golden result ---------------------------------------------------------------------
//
// One small breaking shear run (large blocks, seed 1, c = 50 kPa, the test fidelity sheared to
// 1 cm), its summary read back from its HDF5 file, against constants. A change of the physics
// (or of anything the run's numbers depend on) fails here and must change these constants in
// the same, reviewed commit; a pure refactor must leave them alone. The values are exact (hex
// floats): the engine is deterministic for any thread count, and the build is not tuned for the
// machine (RUBBLE_NATIVE off).
TEST_F(ShearBox, GoldenBreakingRunSummaryFromItsRunFile) {
  ShearRunParams r = run_params();
  r.breakage.internal_cohesion = 50.0e3;
  r.fidelity.max_shear_displacement = 0.01;
  r.analysis_window = 0.01;
  const ShearRunResult res = run_shear_test(packing(), r);
  const std::string path = ::testing::TempDir() + "/rubble_golden_run.h5";
  RunMeta meta;
  meta.parameters_json = to_canonical_json(r);
  meta.fidelity_json = "{}";
  write_run(path, res, meta);
  const StoredRunSummary stored = read_run_summary(path);
  std::remove(path.c_str());
  const ShearRunSummary& s = stored.summary;
  const auto hex = [](double v) { return fmt::format("{:a}", v); };
  const std::string got = fmt::format(
      "events {} (before {}, during {}), particles {} -> {}, steps {}, mean S {}, max S {}, tau {}, tau_max {}, "
      "phi {}, phi_c {}, dilation {}",
      s.breakage_events, s.breakage_events_before_shearing, s.breakage_events_during_shearing, s.initial_particles,
      s.final_particles, s.steps, hex(s.window.mean_shear_force), hex(s.window.max_shear_force),
      hex(s.window.mean_shear_resistance), hex(s.window.max_shear_strength), hex(s.porosity),
      hex(s.porosity_consolidated), hex(s.dilation));
  EXPECT_EQ(got, kGoldenRun) << "the golden run changed: if the physics was changed on purpose, replace kGoldenRun "
                                "by the line above in the same commit, and say why";
  EXPECT_GT(s.breakage_events_during_shearing, 0u);  // it is a breaking run
}

TEST_F(ShearBox, BitIdenticalOnRepeatAndOnTwoThreads) {
  ShearRunParams r = run_params();
  r.breakage.internal_cohesion = 100.0e3;
  r.fidelity.max_shear_displacement = 0.01;  // two threads on every loop are slow on 2 cores
  r.analysis_window = 0.01;
  const ShearRunResult a = run_shear_test(packing(), r);
  r.engine.threads = 2;
  r.engine.parallel_min_items = 1;
  const ShearRunResult b = run_shear_test(packing(), r);
  EXPECT_TRUE(same_series(a.series, b.series));
  EXPECT_EQ(a.events.size(), b.events.size());
  EXPECT_EQ(a.summary.window.mean_shear_force, b.summary.window.mean_shear_force);
}

// docs/model.md, "Shear box": no point of the box is inside two walls (the flanges once
// overlapped the end walls' last 50 mm next to the shear plane, where a block met two walls and
// felt twice the stiffness), and the walls do not depend on δ_max.
TEST(ShearBoxWalls, NoPointIsInsideTwoWallsAndTheFlangesAreAsLongAsTheBox) {
  for (const double L : {0.6, 3.0}) {
    PrismWorld world(EngineParams{});
    const ShearBoxWalls w = add_shear_box(world, L, 0.4, 0.8);
    const std::vector<std::uint32_t> walls = {w.floor,     w.lower_left,  w.lower_right, w.lower_flange,
                                              w.upper_left, w.upper_right, w.upper_flange};
    for (std::size_t a = 0; a < walls.size(); ++a)
      for (std::size_t b = a + 1; b < walls.size(); ++b) {
        const Aabb2 p = bounding_box(world.boundary(walls[a]).world_shape);
        const Aabb2 q = bounding_box(world.boundary(walls[b]).world_shape);
        const double dx = std::min(p.hi.x(), q.hi.x()) - std::max(p.lo.x(), q.lo.x());
        const double dy = std::min(p.hi.y(), q.hi.y()) - std::max(p.lo.y(), q.lo.y());
        EXPECT_FALSE(dx > 1e-12 && dy > 1e-12) << "L = " << L << ": " << world.boundary(walls[a]).name << " and "
                                               << world.boundary(walls[b]).name << " overlap " << dx << " x " << dy;
      }
    // The flanges cover any δ_max below L: the upper one reaches x = -L beyond the left wall's
    // outer face, the lower one x = 2 L beyond the right wall's.
    EXPECT_LE(bounding_box(world.boundary(w.upper_flange).world_shape).lo.x(), -L);
    EXPECT_GE(bounding_box(world.boundary(w.lower_flange).world_shape).hi.x(), 2.0 * L);
    // Their faces in the shear plane join the end walls' without a gap.
    EXPECT_EQ(bounding_box(world.boundary(w.upper_flange).world_shape).hi.x(),
              bounding_box(world.boundary(w.upper_left).world_shape).lo.x());
    EXPECT_EQ(bounding_box(world.boundary(w.lower_flange).world_shape).lo.x(),
              bounding_box(world.boundary(w.lower_right).world_shape).hi.x());
  }
}

// A run to 6 mm and a run to 10 mm are the same run up to 6 mm, bit for bit: the preparation
// and the samples do not depend on δ_max (they did while the flanges were δ_max long).
TEST_F(ShearBox, TheShorterRunIsTheSameRunThatFar) {
  ShearRunParams r = run_params();
  r.breakage.internal_cohesion = 50.0e3;  // breaks during the preparation: a sensitive probe
  r.fidelity.max_shear_displacement = 0.006;  // three samples of 2 mm
  r.analysis_window = 0.006;
  const ShearRunResult a = run_shear_test(packing(), r);
  r.fidelity.max_shear_displacement = 0.01;
  const ShearRunResult b = run_shear_test(packing(), r);
  EXPECT_GT(a.summary.breakage_events_before_shearing, 0u);
  EXPECT_EQ(a.summary.breakage_events_before_shearing, b.summary.breakage_events_before_shearing);
  EXPECT_EQ(a.summary.consolidation_time, b.summary.consolidation_time);
  EXPECT_EQ(a.summary.porosity_consolidated, b.summary.porosity_consolidated);
  EXPECT_EQ(a.summary.lid_height_consolidated, b.summary.lid_height_consolidated);
  const std::size_t n = a.series.shear_force.size();
  ASSERT_GT(n, 1u);
  ASSERT_GT(b.series.shear_force.size(), n);
  for (std::size_t k = 0; k < n; ++k) {
    EXPECT_EQ(a.series.shear_displacement[k], b.series.shear_displacement[k]) << k;
    EXPECT_EQ(a.series.shear_force[k], b.series.shear_force[k]) << k;
    EXPECT_EQ(a.series.particle_count[k], b.series.particle_count[k]) << k;
  }
}

TEST_F(ShearBox, SnapshotsAtTheRequestedInterval) {
  ShearRunParams r = run_params();
  r.snapshot_interval = 0.01;
  const ShearRunResult res = run_shear_test(packing(), r);
  ASSERT_EQ(res.snapshots.size(), 4u);  // δ = 0, 0.01, 0.02, 0.03
  for (std::size_t k = 0; k < res.snapshots.size(); ++k) {
    const ParticleSnapshot& s = res.snapshots[k];
    EXPECT_NEAR(s.shear_displacement, 0.01 * static_cast<double>(k), 0.5 * r.fidelity.shear_rate * r.fidelity.time_step + 1e-12);
    ASSERT_EQ(s.id.size(), packing().particles.size());
    ASSERT_EQ(s.vertex_offset.size(), s.id.size() + 1);
    EXPECT_EQ(s.vertex_offset.back(), s.vertices.size());
    ASSERT_EQ(s.boundary_offset.size(), 8u + 1u);  // 7 walls and flanges, the lid
    // Confined rubble is in compression on average.
    double mean = 0.0;
    for (double p : s.mean_stress) mean += p;
    EXPECT_GT(mean / static_cast<double>(s.mean_stress.size()), 0.0);
  }
}

TEST_F(ShearBox, TimeStepAsAFractionOfTheCriticalStep) {
  ShearRunParams r = run_params();
  r.fidelity.time_step_fraction = 0.25;
  r.fidelity.max_shear_displacement = 0.004;
  r.analysis_window = 0.004;
  const ShearRunResult res = run_shear_test(packing(), r);
  EXPECT_NEAR(res.summary.time_step / res.summary.critical_time_step, 0.25, 1e-12);
}

TEST_F(ShearBox, AFreeLidRotatesAGuidedOneDoesNot) {
  ShearRunParams r = run_params();
  r.fidelity.max_shear_displacement = 0.01;
  r.analysis_window = 0.01;
  const ShearRunResult free = run_shear_test(packing(), r);
  double largest = 0.0;
  for (double q : free.series.lid_rotation) largest = std::max(largest, std::abs(q));
  EXPECT_GT(largest, 1e-4);  // the bed's surface is rough on the scale of a 60 mm block
  r.lid_rotation = LidRotation::fixed;
  const ShearRunResult fixed = run_shear_test(packing(), r);
  for (double q : fixed.series.lid_rotation) EXPECT_EQ(q, 0.0);
  EXPECT_GT(fixed.summary.window.mean_shear_force, 0.0);
}

TEST_F(ShearBox, WithoutConfinementThereIsNoLid) {
  ShearRunParams r = run_params();
  r.confining_pressure = 0.0;
  r.fidelity.max_shear_displacement = 0.004;
  r.analysis_window = 0.004;
  r.snapshot_interval = 0.004;
  const ShearRunResult res = run_shear_test(packing(), r);
  EXPECT_EQ(res.snapshots.front().boundary_offset.size(), 7u + 1u);  // 7 walls and flanges only
  for (double v : res.series.normal_load) EXPECT_EQ(v, 0.0);
}

// Model only what a scene requires: the work counters of the summary show what ran. Two
// scenes that lack opposite things: (a) c = ∞, P > 0, no snapshots; (b) finite c, P = 0,
// snapshots on. Each counter is zero exactly where its feature is absent and counts the
// expected work where it is present.
TEST_F(ShearBox, TheEngineDoesNoWorkForWhatASceneLacks) {
  ShearRunParams a = run_params();
  a.fidelity.max_shear_displacement = 0.006;
  a.analysis_window = 0.006;
  ASSERT_EQ(a.breakage.internal_cohesion, kInf);
  ASSERT_EQ(a.snapshot_interval, 0.0);
  const ShearRunSummary sa = run_shear_test(packing(), a).summary;
  EXPECT_EQ(sa.geometry_dimension, 2u);  // prism mode: pseudo-2D contacts by polygon clipping
  EXPECT_EQ(sa.breakage.passes, 0u);
  EXPECT_EQ(sa.breakage.particle_checks, 0u);
  EXPECT_EQ(sa.breakage.candidates, 0u);
  EXPECT_EQ(sa.lids, 1u);
  // One lid, integrated on every step once it is placed: after the release of the packing.
  EXPECT_GT(sa.release_time, 0.0);
  EXPECT_EQ(sa.engine.lid_updates,
            sa.steps - static_cast<std::uint64_t>(std::llround(sa.release_time / sa.time_step)));
  EXPECT_EQ(sa.snapshots, 0u);
  EXPECT_EQ(sa.snapshot_particles, 0u);
  EXPECT_EQ(sa.snapshot_contacts, 0u);

  ShearRunParams b = a;
  b.confining_pressure = 0.0;
  b.breakage.internal_cohesion = 250.0e3;
  b.snapshot_interval = 0.002;
  const ShearRunResult rb = run_shear_test(packing(), b);
  const ShearRunSummary& sb = rb.summary;
  EXPECT_EQ(sb.geometry_dimension, 2u);
  EXPECT_EQ(sb.lids, 0u);
  EXPECT_EQ(sb.engine.lid_updates, 0u);
  // One pass every check_interval steps, each looking at particles.
  EXPECT_EQ(sb.breakage.passes, sb.steps / static_cast<std::uint64_t>(b.fidelity.breakage_check_interval));
  EXPECT_GT(sb.breakage.particle_checks + sb.breakage.skipped_few_contacts, 0u);
  ASSERT_EQ(sb.snapshots, rb.snapshots.size());
  EXPECT_EQ(sb.snapshots, 4u);  // δ = 0, 2, 4, 6 mm
  std::uint64_t records = 0;
  for (const ParticleSnapshot& s : rb.snapshots) records += s.id.size();
  EXPECT_EQ(sb.snapshot_particles, records);
  EXPECT_GT(sb.snapshot_contacts, 0u);
}

TEST_F(ShearBox, CancellationStopsTheRun) {
  ShearRunParams r = run_params();
  int calls = 0;
  checks::caught([&] { run_shear_test(packing(), r, [&](const Progress& p) { return ++calls < 3 || p.phase != "shearing"; }); },
                  ErrorCode::cancelled);
}

TEST(ShearBoxLength, TheBoxLengthStudyUsesTheSameScene) {
  // L = 1.2 m (L / w = 20 for the large blocks): twice the blocks, the same code path, the box
  // filled to its height.
  PackingParams p = large_packing(3);
  p.box_length = 1.2;
  const Packing k = make_packing(p);
  EXPECT_GT(k.particles.size(), 130u);
  EXPECT_NEAR(k.surface_height, 0.4, 0.04);
  ShearRunParams r;
  r.packing = p;
  r.fidelity = fast_fidelity(0.01);
  r.analysis_window = 0.01;
  const ShearRunResult res = run_shear_test(k, r);
  const auto& s = res.series;
  ASSERT_EQ(s.size(), 5u);
  for (std::size_t i = 0; i < s.size(); ++i)
    EXPECT_NEAR(s.shear_area[i], (1.2 - s.shear_displacement[i]) * 0.04, 1e-15);
  EXPECT_NEAR(s.normal_load.back(), r.confining_pressure * (1.2 - 0.009) * 0.04, 1e-3 * r.confining_pressure * 0.048);
  EXPECT_GT(res.summary.window.mean_shear_force, 0.0);
  for (const auto& q : k.particles)
    for (const Vec2& v : q.vertices) EXPECT_LT(v.x(), 1.2 + 1e-3);
}

// ---- validation ----------------------------------------------------------------------------

void expect_invalid(const ShearRunParams& r, const Packing& k, const std::string& field, const std::string& unit) {
  checks::expect_error([&] { run_shear_test(k, r); }, ErrorCode::invalid_input, {field, unit});
}

TEST_F(ShearBox, BadParametersAreRefusedNamingFieldAndUnit) {
  ShearRunParams r = run_params();
  r.confining_pressure = -1.0;
  expect_invalid(r, packing(), "loading.pressure", "Pa");
  r = run_params();
  r.confining_pressure = std::nan("");
  expect_invalid(r, packing(), "loading.pressure", "Pa");
  r = run_params();
  r.fidelity.shear_rate = 0.0;
  expect_invalid(r, packing(), "fidelity.shear_rate", "m/s");
  r = run_params();
  r.fidelity.max_shear_displacement = 0.7;  // longer than the box
  expect_invalid(r, packing(), "fidelity.max_shear_displacement", "m");

  PackingParams p = large_packing(1);
  p.target_porosity = 1.0;
  EXPECT_THROW(make_packing(p), Error);
  p = large_packing(1);
  p.box_length = 0.1;  // shorter than two block diagonals
  checks::expect_error([&] { make_packing(p); }, ErrorCode::invalid_input, {"box.length = 0.1 m"});
}

TEST_F(ShearBox, APackingMadeWithOtherParametersIsRefused) {
  ShearRunParams r = run_params();
  r.packing.seed = 7;
  checks::expect_error([&] { run_shear_test(packing(), r); }, std::nullopt, {"packing.seed: 1 vs 7"});
}

}  // namespace
