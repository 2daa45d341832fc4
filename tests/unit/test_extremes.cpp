// Stability at the extremes (issue «5 · Speed against accuracy»; ctest label `extremes`).
// A run at an extreme either completes with sane numbers or stops with a clear error: never
// silently wrong.
#include <cmath>
#include <string>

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

}  // namespace
