// Analysis of docs/model.md, "Analysis": window statistics against hand-made series, least-squares
// fits against synthetic data with known parameters (exact, then noisy with coverage of the
// reported standard errors), and the validation messages.
#include <cmath>
#include <functional>
#include <numbers>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <gtest/gtest.h>

#include "rubble/analysis.hpp"
#include "rubble/error.hpp"
#include "rubble/rng.hpp"
#include "expect_error.hpp"

using namespace rubble;

namespace {

// Standard normal deviate by Box–Muller from the engine's generator (reproducible everywhere).
double normal(Rng& rng) {
  const double u1 = 1.0 - rng.uniform();  // (0, 1]
  const double u2 = rng.uniform();
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * std::numbers::pi * u2);
}

// Expects Error(invalid_input) whose message contains `field`.
void expect_invalid(const std::function<void()>& f, const std::string& field) {
  checks::expect_error(f, ErrorCode::invalid_input, {field});
}

constexpr double box_length = 0.6;      // L, m
constexpr double thickness = 0.04;      // t, m

struct Series {
  std::vector<double> delta, force, area;
  void add(double d, double s) {
    delta.push_back(d);
    force.push_back(s);
    area.push_back((box_length - d) * thickness);
  }
};

const std::vector<double> pressures = {5.75e3, 11.03e3, 16.45e3, 22.06e3};  // P, Pa
const std::vector<double> cohesions = {10, 50, 100, 200, 250, 300, 400, 500};  // c, kPa

}  // namespace

// ---- Window statistics -------------------------------------------------------------------

TEST(WindowStatistics, LinearForceGivesClosedFormMeanAndMax) {
  const double h = 1.0 / 64.0;  // m, exact in binary: samples k h ≤ 0.3 are k = 0 … 19
  const double s0 = 150.0, s1 = 2000.0;  // S = s0 + s1 δ, N
  Series s;
  s.add(-0.01, 1.0e6);  // before the window: ignored
  for (int k = 0; k <= 30; ++k) {  // δ up to 0.47 m < L
    const double d = k * h;
    s.add(d, d > 0.3 ? 1.0e6 : s0 + s1 * d);  // beyond the window: a spike that must be ignored
  }
  const WindowStats w = window_statistics(s.delta, s.force, s.area);
  const int last = 19;
  EXPECT_EQ(w.sample_count, static_cast<std::size_t>(last + 1));
  EXPECT_DOUBLE_EQ(w.window, 0.3);
  EXPECT_NEAR(w.mean_shear_force, s0 + s1 * h * last / 2.0, 1e-12 * s0);
  EXPECT_NEAR(w.max_shear_force, s0 + s1 * h * last, 1e-12 * s0);
  // τ = S / A grows with δ (S grows, A shrinks), so its maximum is at the last sample in the window.
  const double d_last = h * last;
  EXPECT_NEAR(w.max_shear_strength, (s0 + s1 * d_last) / ((box_length - d_last) * thickness),
              1e-9);
  double sum = 0.0;
  for (int k = 0; k <= last; ++k) {
    const double d = k * h;
    sum += (s0 + s1 * d) / ((box_length - d) * thickness);
  }
  EXPECT_NEAR(w.mean_shear_resistance, sum / (last + 1), 1e-9);
  EXPECT_NEAR(shear_stress(s.force, s.area)[3], s.force[3] / s.area[3], 0.0);
}

TEST(WindowStatistics, InteriorPeakAndCustomWindow) {
  // S = s_peak − q (δ − δ*)², peak at δ* = 0.125 m on the grid; window 0.25 m.
  const double h = 1.0 / 128.0, peak = 0.125, s_peak = 900.0, q = 4000.0;
  Series s;
  for (int k = 0; k <= 64; ++k) s.add(k * h, s_peak - q * (k * h - peak) * (k * h - peak));
  const WindowStats w = window_statistics(s.delta, s.force, s.area, 0.25);
  EXPECT_EQ(w.sample_count, 33u);
  EXPECT_DOUBLE_EQ(w.max_shear_force, s_peak);
  // mean of s_peak − q h² (k − 16)² over k = 0 … 32: Σ (k−16)² = 2 · 16·17·33/6.
  EXPECT_NEAR(w.mean_shear_force, s_peak - q * h * h * (2.0 * 16 * 17 * 33 / 6.0) / 33.0, 1e-9);
  EXPECT_LT(w.max_shear_strength, s_peak / ((box_length - 0.25) * thickness));
  EXPECT_GT(w.max_shear_strength, s_peak / ((box_length - peak) * thickness) - 1e-9);
}

TEST(WindowStatistics, BadInputsNameTheField) {
  Series s;
  for (int k = 0; k < 5; ++k) s.add(0.05 * k, 100.0);
  auto stats = [](Series v, double window = 0.3) {
    return [v, window] { (void)window_statistics(v.delta, v.force, v.area, window); };
  };
  Series short_force = s;
  short_force.force.pop_back();
  expect_invalid(stats(short_force), "shear_force");
  Series nan_force = s;
  nan_force.force[2] = std::nan("");
  expect_invalid(stats(nan_force), "shear_force[2]");
  Series zero_area = s;
  zero_area.area[1] = 0.0;
  expect_invalid(stats(zero_area), "shear_area[1]");
  Series backwards = s;
  backwards.delta[3] = 0.01;
  expect_invalid(stats(backwards), "shear_displacement[3]");
  Series late;
  late.add(0.35, 1.0);
  late.add(0.4, 1.0);
  expect_invalid(stats(late), "window");
  expect_invalid(stats(s, 0.0), "window");
  expect_invalid(stats(s, -1.0), "window");
}

// ---- Mohr–Coulomb fit --------------------------------------------------------------------

TEST(MohrCoulombFit, RecoversExactLine) {
  const double c_r = 1234.5, tan_phi = 0.71;  // Pa, 1
  std::vector<double> p, tau;
  for (double pi : pressures) {
    p.push_back(pi);
    tau.push_back(c_r + pi * tan_phi);
  }
  const MohrCoulombFit f = fit_mohr_coulomb(p, tau);
  const double scale = tau.back();
  EXPECT_EQ(f.point_count, 4u);
  EXPECT_NEAR(f.cohesion, c_r, 1e-12 * scale);
  EXPECT_NEAR(f.tan_friction, tan_phi, 1e-12);
  EXPECT_NEAR(f.friction_angle, std::atan(tan_phi) * 180.0 / std::numbers::pi, 1e-10);
  EXPECT_NEAR(f.cohesion_se, 0.0, 1e-9 * scale);
  EXPECT_NEAR(f.tan_friction_se, 0.0, 1e-12);
  EXPECT_NEAR(f.r_squared, 1.0, 1e-12);
}

TEST(MohrCoulombFit, NoisyDataStandardErrorsMatchClosedFormAndCover) {
  const double c_r = 800.0, tan_phi = 0.55, sigma = 300.0;  // Pa, 1, Pa
  Rng rng(20261214);
  int covered_c = 0, covered_t = 0;
  const int sets = 200;
  for (int s = 0; s < sets; ++s) {
    std::vector<double> p, tau;
    for (int rep = 0; rep < 3; ++rep) {
      for (double pi : pressures) {
        p.push_back(pi);
        tau.push_back(c_r + pi * tan_phi + sigma * normal(rng));
      }
    }
    const MohrCoulombFit f = fit_mohr_coulomb(p, tau);
    // Closed form by the normal equations: β = (XᵀX)⁻¹ Xᵀy, cov = σ̂² (XᵀX)⁻¹, σ̂² = SSR/(n−2).
    const Eigen::Index n = static_cast<Eigen::Index>(p.size());
    Eigen::MatrixXd x(n, 2);
    Eigen::VectorXd y(n);
    for (Eigen::Index i = 0; i < n; ++i) {
      x(i, 0) = 1.0;
      x(i, 1) = p[static_cast<std::size_t>(i)];
      y(i) = tau[static_cast<std::size_t>(i)];
    }
    const Eigen::Matrix2d xtx_inv = (x.transpose() * x).inverse();
    const Eigen::Vector2d beta = xtx_inv * (x.transpose() * y);
    const double s2 = (y - x * beta).squaredNorm() / static_cast<double>(n - 2);
    EXPECT_NEAR(f.cohesion, beta(0), 1e-8 * std::abs(beta(0)) + 1e-6);
    EXPECT_NEAR(f.tan_friction, beta(1), 1e-10);
    EXPECT_NEAR(f.cohesion_se, std::sqrt(s2 * xtx_inv(0, 0)), 1e-8 * f.cohesion_se);
    EXPECT_NEAR(f.tan_friction_se, std::sqrt(s2 * xtx_inv(1, 1)), 1e-8 * f.tan_friction_se);
    EXPECT_NEAR(f.friction_angle_se,
                f.tan_friction_se / (1.0 + f.tan_friction * f.tan_friction) * 180.0 /
                    std::numbers::pi,
                1e-12);
    EXPECT_GT(f.r_squared, 0.0);
    EXPECT_LE(f.r_squared, 1.0);
    if (std::abs(f.cohesion - c_r) < 3.0 * f.cohesion_se) ++covered_c;
    if (std::abs(f.tan_friction - tan_phi) < 3.0 * f.tan_friction_se) ++covered_t;
  }
  EXPECT_GE(covered_c, 0.9 * sets);
  EXPECT_GE(covered_t, 0.9 * sets);
}

TEST(MohrCoulombFit, TooFewOrIdenticalPressuresThrow) {
  expect_invalid([] { (void)fit_mohr_coulomb(std::vector<double>{1, 2},
                                             std::vector<double>{1, 2}); },
                 "confining_pressure");
  expect_invalid([] { (void)fit_mohr_coulomb(std::vector<double>{5e3, 5e3, 5e3},
                                             std::vector<double>{1, 2, 3}); },
                 "distinct");
  expect_invalid([] { (void)fit_mohr_coulomb(std::vector<double>{1, 2, 3},
                                             std::vector<double>{1, 2}); },
                 "shear_stress");
  expect_invalid([] { (void)fit_mohr_coulomb(std::vector<double>{1, 2, 3},
                                             std::vector<double>{1, INFINITY, 2}); },
                 "shear_stress[1]");
}

TEST(LineFit, RecoversPhiOfBoxLength) {
  const std::vector<double> x = {20, 40, 60, 80, 100};
  std::vector<double> phi;
  for (double xi : x) phi.push_back(38.0 - 0.05 * xi);
  const LineFit f = fit_line(x, phi);
  EXPECT_NEAR(f.intercept, 38.0, 1e-12 * 38.0);
  EXPECT_NEAR(f.slope, -0.05, 1e-14);
  EXPECT_NEAR(f.slope_se, 0.0, 1e-12);
  EXPECT_NEAR(f.r_squared, 1.0, 1e-12);
}

// ---- Strength effect: a fixed, b and c0 fitted ---------------------------------------------

namespace {
std::vector<double> strength_curve(double a, double b, double c0) {
  std::vector<double> y;
  for (double c : cohesions) y.push_back(a - (a - b) * std::exp(-c / c0));
  return y;
}
}  // namespace

TEST(StrengthEffectFit, RecoversExactParametersFromPoorGuess) {
  const double a = 10.0, b = 3.0, c0 = 120.0;  // kPa, kPa, kPa
  const std::vector<double> y = strength_curve(a, b, c0);
  for (const StrengthEffectGuess& g :
       {StrengthEffectGuess{}, StrengthEffectGuess{20.0, 5.0}, StrengthEffectGuess{-50.0, 3000.0}}) {
    const StrengthEffectFit f = fit_strength_effect(cohesions, y, a, g);
    EXPECT_TRUE(f.converged) << f.solver_message;
    EXPECT_NEAR(f.b, b, 1e-8 * b) << f.solver_message;
    EXPECT_NEAR(f.c0, c0, 1e-8 * c0) << f.solver_message;
    EXPECT_DOUBLE_EQ(f.a, a);
    EXPECT_LT(f.b_se, 1e-8 * b);
    EXPECT_LT(f.c0_se, 1e-8 * c0);
  }
}

TEST(StrengthEffectFit, NoisyDataCoveredByThreeStandardErrors) {
  const double a = 10.0, b = 3.0, c0 = 120.0, sigma = 0.15;
  Rng rng(7);
  const int sets = 200;
  int covered_b = 0, covered_c0 = 0, converged = 0;
  for (int s = 0; s < sets; ++s) {
    std::vector<double> y = strength_curve(a, b, c0);
    for (double& v : y) v += sigma * normal(rng);
    const StrengthEffectFit f = fit_strength_effect(cohesions, y, a);
    if (f.converged) ++converged;
    if (std::abs(f.b - b) < 3.0 * f.b_se) ++covered_b;
    if (std::abs(f.c0 - c0) < 3.0 * f.c0_se) ++covered_c0;
    // The residual sd estimates the noise.
    EXPECT_LT(f.residual_sd, 3.0 * sigma);
  }
  EXPECT_EQ(converged, sets);
  EXPECT_GE(covered_b, 0.9 * sets);
  EXPECT_GE(covered_c0, 0.9 * sets);
}

TEST(StrengthEffectFit, BadInputsThrow) {
  const std::vector<double> y = strength_curve(10.0, 3.0, 120.0);
  expect_invalid([&] { (void)fit_strength_effect(std::vector<double>{10, 20}, y, 10.0); }, "y");
  std::vector<double> c_inf = cohesions;
  c_inf.back() = INFINITY;
  expect_invalid([&] { (void)fit_strength_effect(c_inf, y, 10.0); }, "internal_cohesion[7]");
  expect_invalid([&] { (void)fit_strength_effect(cohesions, y, NAN); }, "a = nan");
  expect_invalid([&] {
    (void)fit_strength_effect(std::vector<double>{50, 50, 50}, std::vector<double>{1, 2, 3}, 10.0);
  }, "distinct");
  expect_invalid([&] { (void)fit_strength_effect(cohesions, y, 10.0, {std::nullopt, -1.0}); },
                 "guess.c0");
}

// ---- Box length effect: a, b, k all fitted -------------------------------------------------

namespace {
const std::vector<double> lengths = {20, 30, 40, 50, 60, 70, 80, 90, 100};  // x = L / w
std::vector<double> length_curve(double a, double b, double k) {
  std::vector<double> y;
  for (double x : lengths) y.push_back(a - (a - b) * std::exp(-k * x));
  return y;
}
}  // namespace

TEST(BoxLengthEffectFit, RecoversExactParameters) {
  const double a = 1500.0, b = 400.0, k = 0.03;  // Pa, Pa, 1
  const std::vector<double> y = length_curve(a, b, k);
  for (const BoxLengthEffectGuess& g :
       {BoxLengthEffectGuess{}, BoxLengthEffectGuess{1000.0, 1000.0, 0.3}}) {
    const BoxLengthEffectFit f = fit_box_length_effect(lengths, y, g);
    EXPECT_TRUE(f.converged) << f.solver_message;
    EXPECT_NEAR(f.a, a, 1e-8 * a) << f.solver_message;
    EXPECT_NEAR(f.b, b, 1e-8 * b) << f.solver_message;
    EXPECT_NEAR(f.k, k, 1e-8 * k) << f.solver_message;
    EXPECT_LT(f.k_se, 1e-8 * k);
  }
  // Only five points, as in the study (L / w = 20 … 100).
  const std::vector<double> x5 = {20, 40, 60, 80, 100};
  std::vector<double> y5;
  for (double x : x5) y5.push_back(a - (a - b) * std::exp(-k * x));
  const BoxLengthEffectFit f5 = fit_box_length_effect(x5, y5);
  EXPECT_TRUE(f5.converged) << f5.solver_message;
  EXPECT_NEAR(f5.k, k, 1e-8 * k);
}

TEST(BoxLengthEffectFit, NoisyDataCoveredByThreeStandardErrors) {
  const double a = 1500.0, b = 400.0, k = 0.03, sigma = 10.0;
  Rng rng(11);
  const int sets = 200;
  int covered_a = 0, covered_b = 0, covered_k = 0, converged = 0;
  for (int s = 0; s < sets; ++s) {
    std::vector<double> y = length_curve(a, b, k);
    for (double& v : y) v += sigma * normal(rng);
    const BoxLengthEffectFit f = fit_box_length_effect(lengths, y);
    if (f.converged) ++converged;
    if (std::abs(f.a - a) < 3.0 * f.a_se) ++covered_a;
    if (std::abs(f.b - b) < 3.0 * f.b_se) ++covered_b;
    if (std::abs(f.k - k) < 3.0 * f.k_se) ++covered_k;
  }
  EXPECT_EQ(converged, sets);
  EXPECT_GE(covered_a, 0.9 * sets);
  EXPECT_GE(covered_b, 0.9 * sets);
  EXPECT_GE(covered_k, 0.9 * sets);
}

TEST(BoxLengthEffectFit, BadInputsThrow) {
  expect_invalid([] {
    (void)fit_box_length_effect(std::vector<double>{20, 40, 60}, std::vector<double>{1, 2, 3});
  }, "at least 4");
  expect_invalid([] {
    (void)fit_box_length_effect(std::vector<double>{20, 20, 40, 40},
                                std::vector<double>{1, 2, 3, 4});
  }, "distinct");
  expect_invalid([] {
    (void)fit_box_length_effect(std::vector<double>{-1, 20, 40, 60},
                                std::vector<double>{1, 2, 3, 4});
  }, "x[0]");
}

// ---- Normalisation -----------------------------------------------------------------------

TEST(Normalised, DividesByReference) {
  const std::vector<double> y = {2.0, 5.0, 8.0};
  const std::vector<double> n = normalised(y, 8.0);
  ASSERT_EQ(n.size(), 3u);
  for (std::size_t i = 0; i < y.size(); ++i) EXPECT_DOUBLE_EQ(n[i], y[i] / 8.0);
  expect_invalid([&] { (void)normalised(y, 0.0); }, "reference");
  expect_invalid([&] { (void)normalised(std::vector<double>{1.0, NAN}, 2.0); }, "y[1]");
}
