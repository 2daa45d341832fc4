// Stability at the extremes (issue «5 · Speed against accuracy»; ctest label `extremes`).
// A run at an extreme either completes with sane numbers or stops with a clear error: never
// silently wrong.
#include <cmath>
#include <string>
#include <vector>
#include <algorithm>

#include <gtest/gtest.h>

#include "rubble/error.hpp"
#include "rubble/shear_box.hpp"

namespace {

using namespace rubble;

class Extremes : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    PackingParams p;
    p.size_class = "large";
    p.block.width = 0.060;
    p.block.height = 0.040;
    packing_ = new Packing(make_packing(p));
  }
  static void TearDownTestSuite() {
    delete packing_;
    packing_ = nullptr;
  }
  static ShearRunParams params() {
    ShearRunParams r;
    r.packing = packing_->params;
    r.fidelity.time_step = 1.5e-5;
    r.fidelity.shear_rate = 0.2;
    r.fidelity.breakage_check_interval = 10;
    r.fidelity.mesh_spacing = 0.2;
    r.fidelity.sample_interval = 0.002;
    r.fidelity.max_shear_displacement = 0.01;
    r.analysis_window = 0.01;
    return r;
  }
  static inline Packing* packing_ = nullptr;
};

TEST_F(Extremes, ACrushingPressureStopsWithAClearErrorInsteadOfNonsense) {
  // P = 1 MPa equals σ_p: every contact yields and the overlaps grow without bound (before the
  // guard the run "completed" with a porosity of −0.2 and overlaps of metres).
  ShearRunParams r = params();
  r.confining_pressure = 1.0e6;
  try {
    run_shear_test(*packing_, r);
    FAIL() << "a run at P = sigma_p completed";
  } catch (const Error& e) {
    EXPECT_EQ(e.code(), ErrorCode::numerical_blowup);
    const std::string m = e.what();
    EXPECT_NE(m.find("overlap"), std::string::npos) << m;
    EXPECT_NE(m.find("loading.pressure = 1000000 Pa"), std::string::npos) << m;
    EXPECT_NE(m.find("material.plastic_limit"), std::string::npos) << m;
  }
}

TEST_F(Extremes, TheStudysHighestPressureStaysWellInsideTheGuard) {
  ShearRunParams r = params();
  r.confining_pressure = 22.06e3;
  const ShearRunResult res = run_shear_test(*packing_, r);
  for (double ov : res.series.max_overlap) {
    EXPECT_TRUE(std::isfinite(ov));
    EXPECT_LT(ov, 0.1 * 0.040);  // well below the guard's quarter of h
  }
  EXPECT_GT(res.summary.porosity_consolidated, 0.1);
}

// Every vertex of every particle inside the box (the upper half may have moved by δ_max),
// finite state, and the solid area conserved by breakage (splits are exact).
void expect_sane(const ShearRunResult& res, const Packing& k) {
  ASSERT_FALSE(res.snapshots.empty());
  const ParticleSnapshot& s = res.snapshots.back();
  const double L = k.params.box_length, d = res.params.fidelity.max_shear_displacement;
  double solid = 0.0;
  for (std::size_t i = 0; i + 1 < s.vertex_offset.size(); ++i) {
    std::vector<Vec2> v(s.vertices.begin() + s.vertex_offset[i], s.vertices.begin() + s.vertex_offset[i + 1]);
    solid += area(ConvexPolygon(v.begin(), v.end()));
    for (const Vec2& p : v) {
      ASSERT_TRUE(std::isfinite(p.x()) && std::isfinite(p.y()));
      EXPECT_GT(p.x(), -0.01);
      EXPECT_LT(p.x(), L + d + 0.01);
      EXPECT_GT(p.y(), -0.01);
      EXPECT_LT(p.y(), 1.0);
    }
  }
  double before = 0.0;
  for (const auto& q : k.particles) before += area(ConvexPolygon(q.vertices.begin(), q.vertices.end()));
  EXPECT_NEAR(solid, before, 1e-9 * before);
  for (double ke : res.series.kinetic_energy) EXPECT_TRUE(std::isfinite(ke));
  for (double f : res.series.shear_force) EXPECT_TRUE(std::isfinite(f));
}

TEST_F(Extremes, TimeStepJustBelowTheLimitRunsJustAboveIsRefused) {
  ShearRunParams r = params();
  PrismWorld probe(EngineParams{});
  for (const auto& q : packing_->particles)
    probe.add_particle(ConvexPolygon(q.vertices.begin(), q.vertices.end()), 0.04);
  const double crit = probe.critical_time_step();
  r.fidelity.time_step = 0.69 * crit;
  r.snapshot_interval = r.fidelity.max_shear_displacement;
  const ShearRunResult ok = run_shear_test(*packing_, r);
  expect_sane(ok, *packing_);
  r.fidelity.time_step = 0.71 * crit;
  try {
    run_shear_test(*packing_, r);
    FAIL() << "a time step above the safety limit was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("exceeds the allowed"), std::string::npos) << e.what();
  }
}

TEST_F(Extremes, YoungsModulusFromATenthToAHundredGigapascal) {
  for (double E : {1.0e8, 1.0e11}) {
    ShearRunParams r = params();
    r.engine.youngs_modulus = E;
    // Below 0.7 of each modulus's critical step (it scales as 1/√E): 15 µs and 2 µs.
    r.fidelity.time_step = E < 1e9 ? 1.5e-5 : 2.0e-6;
    r.fidelity.max_shear_displacement = 0.006;
    r.analysis_window = 0.006;
    r.breakage.internal_cohesion = 100e3;
    r.snapshot_interval = r.fidelity.max_shear_displacement;
    const ShearRunResult res = run_shear_test(*packing_, r);
    SCOPED_TRACE(E);
    expect_sane(res, *packing_);
    for (double ov : res.series.max_overlap) EXPECT_LT(ov, 0.25 * 0.04);
  }
}

TEST_F(Extremes, ShearingAtOneMetrePerSecond) {
  ShearRunParams r = params();
  r.fidelity.shear_rate = 1.0;
  r.fidelity.max_shear_displacement = 0.05;
  r.analysis_window = 0.05;
  r.snapshot_interval = 0.05;
  const ShearRunResult res = run_shear_test(*packing_, r);
  expect_sane(res, *packing_);
  EXPECT_GT(res.summary.window.mean_shear_force, 0.0);
}

TEST_F(Extremes, WeakIceCascadesToTheGenerationLimit) {
  ShearRunParams r = params();
  r.breakage.internal_cohesion = 1.0e3;
  r.snapshot_interval = r.fidelity.max_shear_displacement;
  const ShearRunResult res = run_shear_test(*packing_, r);
  expect_sane(res, *packing_);
  EXPECT_GT(res.events.size(), packing_->particles.size());  // more than one split per block
  int deepest = 0;
  for (int g : res.snapshots.back().generation) {
    EXPECT_LE(g, r.breakage.generation_limit);
    deepest = std::max(deepest, g);
  }
  EXPECT_EQ(deepest, r.breakage.generation_limit);
}

}  // namespace
