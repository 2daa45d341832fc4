// The breakage model of docs/model.md, "Breakage" (prism mode), as pure functions: the failure-plane
// search against closed-form critical loads worked out below, the sign convention of the normal
// stress, the robustness of the polygon split (a randomized sweep and degenerate cuts), the
// no-work paths, and the mesh convergence study that chose the default mesh spacing.
//
// Notation for the closed forms. A 60 x 40 mm block (w = 60 mm, h = 40 mm), t = 40 mm, centred at
// the origin, c = 250 kPa, mu = 0.75. A fragment loaded only by a vertical force of magnitude R
// at a point of the top (or bottom) edge, cut by a line that crosses the block to the opposite
// edge with horizontal run u (tan(theta) = u / h from the vertical) and tilted so that the
// normal stress is tensile, has
//     tau = R h / (L^2 t),  sigma = -R u / (L^2 t),  L^2 = h^2 + u^2,
//     F = R (h + mu u) / ((h^2 + u^2) t) - c = R g(theta) - c,
//     g(theta) = (1 + cos 2theta + mu sin 2theta) / (2 h t),
// largest at tan 2theta = mu, i.e. tan(theta) = (sqrt(1 + mu^2) - 1) / mu = 1/3 (u = h/3):
//     g_max = (1 + sqrt(1 + mu^2)) / (2 h t) = 2.25 / (2 h t),
//     R* = c / g_max = 2 c h t / (1 + sqrt(1 + mu^2)) = 800 N / 2.25 = 355.555... N,
// and at R*: tau = 9 R* / (10 h t) = 200 kPa, sigma = -3 R* / (10 h t) = -66.667 kPa, so
// F = 200 - (250 - 0.75 * 66.667) = 0 kPa.
#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include "shapes.hpp"

#include "rubble/breakage.hpp"
#include "rubble/error.hpp"
#include "rubble/overlap.hpp"
#include "rubble/polygon.hpp"
#include "rubble/rng.hpp"

using namespace rubble;
using rubble::testing::box;
using rubble::testing::random_convex;

namespace {

constexpr double kW = 0.06, kH = 0.04, kT = 0.04;  // block width, height, thickness (m)
constexpr double kC = 250.0e3, kMu = 0.75;
constexpr double kInf = std::numeric_limits<double>::infinity();

// R* of a single-load fragment (see the file comment), N.
double shear_critical_load() { return 2.0 * kC * kH * kT / (1.0 + std::sqrt(1.0 + kMu * kMu)); }

BreakageParams params(double mesh_spacing) {
  BreakageParams p;
  p.internal_cohesion = kC;
  p.internal_friction = kMu;
  p.mesh_spacing = mesh_spacing;
  return p;
}

// The search at load scale `scale` (every force multiplied by it).
FailureSearch search(const std::vector<Load>& unit_loads, double scale, const BreakageParams& p,
                     const ConvexPolygon& omega = ConvexPolygon::rectangle(kW, kH)) {
  std::vector<Load> loads = unit_loads;
  for (Load& l : loads) l.force *= scale;
  return find_failure_plane(omega, kT, loads, p);
}

// The critical load scale P* = c / g_max: F is homogeneous of degree one in the loads at c = 0,
// so the search's F at c = 0 and unit scale is g_max (same planes, same admissibility).
double critical_scale(const std::vector<Load>& unit_loads, BreakageParams p) {
  const double c = p.internal_cohesion;
  p.internal_cohesion = 0.0;
  const FailureSearch s = search(unit_loads, 1.0, p);
  EXPECT_TRUE(s.best.has_value());
  return s.best ? c / s.best->failure : kInf;
}

// Every invariant of a split of `parent` (see split_polygon in breakage.hpp). The fragments'
// areas must sum to the parent's within `area_tol` (m^2), their overlap must be below it too.
// Returns the relative area defect |A_1 + A_2 - A| / A.
double expect_valid_split(const ConvexPolygon& parent,
                          const std::pair<ConvexPolygon, ConvexPolygon>& parts, double min_area,
                          double area_tol = -1.0) {
  const ConvexPolygon& a = parts.first;
  const ConvexPolygon& b = parts.second;
  EXPECT_FALSE(validation_error(a, min_area).has_value()) << *validation_error(a, min_area);
  EXPECT_FALSE(validation_error(b, min_area).has_value()) << *validation_error(b, min_area);
  EXPECT_LE(a.size(), kMaxPolygonVertices);
  EXPECT_LE(b.size(), kMaxPolygonVertices);
  const double ap = area(parent);
  if (area_tol < 0.0) area_tol = 1e-12 * ap;
  EXPECT_NEAR(area(a) + area(b), ap, area_tol);
  EXPECT_GT(area(a), min_area);
  EXPECT_GT(area(b), min_area);
  EXPECT_LT(polygon_overlap(a, b).area, area_tol);
  // Tolerance: a few ulps of the coordinates plus 1e-14 of the size, as a distance (m).
  double coord = 0.0;
  for (const Vec2& v : parent) coord = std::max(coord, v.cwiseAbs().maxCoeff());
  const double tol = 8.0 * std::numeric_limits<double>::epsilon() * coord + 1e-14 * perimeter(parent);
  for (const ConvexPolygon* f : {&a, &b}) {
    for (const Vec2& v : *f) {
      for (int k = 0; k < parent.size(); ++k) {
        const Vec2 e = parent[(k + 1) % parent.size()] - parent[k];
        EXPECT_GE(cross(e, v - parent[k]) / e.norm(), -tol);
      }
    }
  }
  return std::abs(area(a) + area(b) - ap) / ap;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// 1. Shear between two offset opposed loads.
//
// Load 0: (0, -P) at O_0 = (-20, +20) mm (top edge); load 1: (0, +P) at O_1 = (11, -20) mm.
// Mesh spacing w/18: the 60 mm edges have nodes every 10/3 mm (x = -30 + 10k/3), the 40 mm
// edges every 10/3 mm too (12 parts).
// A part that contains both loads carries zero net force (F = -c). From O_0 the part without
// O_1 is loaded by load 0 alone: the file comment gives g_max at the line that descends with
// run u = +h/3 = 13.333 mm, i.e. K = (-6.667, -20) mm, which is bottom node k = 7 (mesh index 7:
// vertex 0 then nodes 1..17 of the bottom edge), with O_1 (x = 11 > -6.667) on the other side.
// Going south, left is +x: the loaded fragment (x < line) is the RIGHT part, side = -1.
// From O_1 the mirrored optimum would be K = (11 - 13.333, +20) = (-2.333, 20) mm, not a node
// (nodes at -3.333 and 0): its best F is lower (by 5e-4 relative, checked by an independent
// brute force). Lines to the side edges (corner pieces) peak at g = R / (4 e t) with e the load's
// distance to the corner (10 and 19 mm), below g_max = R / (35.6 mm t).
// So P* = 2 c h t / (1 + sqrt(1 + mu^2)) = 355.555... N.
TEST(FailurePlane, ShearBetweenOffsetLoadsHasTheMohrCoulombPlane) {
  const std::vector<Load> loads = {{{-0.020, 0.020}, {0.0, -1.0}, 10},
                                   {{0.011, -0.020}, {0.0, 1.0}, 11}};
  const BreakageParams p = params(1.0 / 18.0);
  const double ps = shear_critical_load();
  EXPECT_NEAR(ps, 355.5555555555556, 1e-9);

  const FailureSearch above = search(loads, ps * (1.0 + 1e-9), p);
  ASSERT_TRUE(above.best.has_value());
  const CandidatePlane& b = *above.best;
  EXPECT_GE(b.failure, 0.0);
  EXPECT_LT(b.failure, 1e-6 * kC);  // F = P g - c = 1e-9 c above P*
  EXPECT_EQ(b.load, 0);
  EXPECT_EQ(b.contact, 10);
  EXPECT_EQ(b.mesh_point, 7);
  EXPECT_EQ(b.side, -1);
  EXPECT_NEAR(b.end.x(), -0.020 + kH / 3.0, 1e-15);
  EXPECT_NEAR(b.end.y(), -0.020, 1e-15);
  EXPECT_NEAR(b.shear_stress, 200.0e3, 1e-3);     // 9 P* / (10 h t)
  EXPECT_NEAR(b.normal_stress, -200.0e3 / 3.0, 1e-3);  // -3 P* / (10 h t): tension
  EXPECT_EQ(above.rejected, 0);
  ASSERT_TRUE(above.fragments.has_value());
  EXPECT_NEAR(area(above.fragments->first) + area(above.fragments->second), kW * kH, 1e-12 * kW * kH);

  const FailureSearch below = search(loads, ps * (1.0 - 1e-9), p);
  EXPECT_FALSE(below.best.has_value());
  EXPECT_LT(below.max_failure, 0.0);
  EXPECT_GT(below.max_failure, -1e-6 * kC);
  EXPECT_GT(below.evaluated, 0);

  EXPECT_NEAR(critical_scale(loads, p), ps, 1e-9 * ps);
}

// ---------------------------------------------------------------------------------------------
// 2. Uniaxial compression between two plates, as two opposed point loads Q: (0, -Q) at
// O_0 = (1, 20) mm and (0, +Q) at O_1 = (1, -20) mm.
// The vertical line O_0 O_1 (when a mesh point is at O_1) has both loads in both parts: zero net
// force, F = -c. A line from O_0 to a bottom point K = (1 + u, -20) mm, u != 0, leaves O_1 on the
// side K moved away from, so the other part carries the load at O_0 alone, and it is the part
// whose normal stress is COMPRESSIVE: with L^2 = h^2 + u^2,
//     tau = Q h / (L^2 t),  sigma = +Q |u| / (L^2 t),  F = Q (h - mu |u|) / (L^2 t) - c,
// largest at the smallest |u| = delta, the distance from O_1 to the nearest other bottom mesh
// point. Lines from O_1 to the top mirror these (a tie); corner pieces peak at g = Q / (4 e t),
// e = 29 mm from the corner, far below. So
//     Q*(delta) = c t (h^2 + delta^2) / (h - mu delta)  ->  c h t = 400 N as delta -> 0:
// spacing w/20 = 3 mm (nodes at 0 and 3 mm): delta = 1 mm, Q* = 407.898... N;
// spacing w/50 = 1.2 mm (nodes at 0 and 1.2 mm): delta = 0.2 mm, Q* = 401.515... N.
// The plane is the near-vertical splitting plane through both loads. (A mesh point that falls
// on O_1 only to the last bit would be a line through both loads to round-off: F = -c exactly
// on it, while lines a few ulps off see the continuum limit c h t. The loads are placed so that
// no mesh point is that close.)
TEST(FailurePlane, CompressionBetweenPlatesSplitsAlongTheLoadLine) {
  const std::vector<Load> loads = {{{0.001, 0.020}, {0.0, -1.0}, 0},
                                   {{0.001, -0.020}, {0.0, 1.0}, 1}};
  auto closed_form = [](double delta) {
    return kC * kT * (kH * kH + delta * delta) / (kH - kMu * delta);
  };
  EXPECT_NEAR(closed_form(0.0), 400.0, 1e-9);
  for (const auto& [division, delta] : {std::pair{20, 0.001}, std::pair{50, 0.0002}}) {
    const BreakageParams p = params(1.0 / division);
    const double qs = closed_form(delta);
    const FailureSearch above = search(loads, qs * (1.0 + 1e-9), p);
    ASSERT_TRUE(above.best.has_value());
    const CandidatePlane& b = *above.best;
    EXPECT_GE(b.failure, 0.0);
    EXPECT_LT(b.failure, 1e-6 * kC);
    EXPECT_NEAR(std::abs(b.end.x() - b.origin.x()), delta, 1e-15);
    EXPECT_NEAR(std::abs(b.end.y() - b.origin.y()), kH, 1e-15);
    const double l2 = kH * kH + delta * delta;
    EXPECT_NEAR(std::abs(b.shear_stress), qs * kH / (l2 * kT), 1e-3);
    EXPECT_NEAR(b.normal_stress, qs * delta / (l2 * kT), 1e-3);  // compressive
    const FailureSearch below = search(loads, qs * (1.0 - 1e-9), p);
    EXPECT_FALSE(below.best.has_value());
    EXPECT_NEAR(critical_scale(loads, p), qs, 1e-9 * qs);

    // The tie between the plane from O_0 and its mirror from O_1 (bit-identical F: every
    // product is the same up to sign) goes to the lower load index, the same every time.
    EXPECT_EQ(b.load, 0);
    const FailureSearch again = search(loads, qs * (1.0 + 1e-9), p);
    ASSERT_TRUE(again.best.has_value());
    EXPECT_EQ(again.best->load, b.load);
    EXPECT_EQ(again.best->mesh_point, b.mesh_point);
    EXPECT_EQ(again.best->side, b.side);
  }
  // On the load line itself both loads are in both parts: no net force.
  const BreakageParams p = params(1.0 / 20.0);
  for (int side : {1, -1}) {
    const CandidatePlane on = evaluate_candidate(loads, 0, loads[1].point, side, kT, p);
    EXPECT_EQ(on.shear_stress, 0.0);
    EXPECT_EQ(on.failure, -kC);
  }
}

// ---------------------------------------------------------------------------------------------
// 3. Three contacts: three-point bending in equilibrium. Load 0: (0, -P) at (0, 20) mm; supports
// at (-19, -20) mm and (20, -20) mm carry R1 = 20/39 P and R2 = 19/39 P (moments balance about
// the top load: 20/39 * 19 = 19/39 * 20).
// From O_0, a line to the bottom edge between the supports leaves on its +x side the top load
// and support 2: net (0, -P + R2) = (0, -R1), a single downward force R1 in effect. Its best
// line runs u = -h/3 (tension side: towards -x): K = (-13.333, -20) mm = bottom node k = 5
// (mesh index 5), and -13.333 > -19 keeps support 1 on the other side. Going south-west, left is
// +x: side = +1. So P* = R*(c) / (R1 / P) = 355.555... * 39/20 = 693.333... N.
// Competitors: support 1 alone (R1) has the same g_max, at K = (-19 + 13.333, 20) = (-5.667, 20),
// not a node (nodes -6.667, -3.333): lower by 6e-4 relative. The other side of O_0's lines
// (net R2), support 2 alone (R2 < R1) and the corner pieces (g = R / (4 e t), e = 11 and 10 mm
// from the corners, R1/44 and R2/40 per mm, below R1/35.6) are lower.
TEST(FailurePlane, ThreePointBendingHasTheClosedFormCriticalLoad) {
  const std::vector<Load> loads = {{{0.0, 0.02}, {0.0, -1.0}, 0},
                                   {{-0.019, -0.02}, {0.0, 20.0 / 39.0}, 1},
                                   {{0.020, -0.02}, {0.0, 19.0 / 39.0}, 2}};
  const BreakageParams p = params(1.0 / 18.0);
  const double ps = shear_critical_load() * 39.0 / 20.0;
  EXPECT_NEAR(ps, 693.3333333333333, 1e-9);

  const FailureSearch above = search(loads, ps * (1.0 + 1e-9), p);
  ASSERT_TRUE(above.best.has_value());
  const CandidatePlane& b = *above.best;
  EXPECT_GE(b.failure, 0.0);
  EXPECT_EQ(b.load, 0);
  EXPECT_EQ(b.mesh_point, 5);
  EXPECT_EQ(b.side, 1);
  EXPECT_NEAR(b.end.x(), -kH / 3.0, 1e-15);
  EXPECT_NEAR(b.shear_stress, 200.0e3, 1e-3);  // the same stresses as test 1, at R1 = R*
  EXPECT_NEAR(b.normal_stress, -200.0e3 / 3.0, 1e-3);
  const FailureSearch below = search(loads, ps * (1.0 - 1e-9), p);
  EXPECT_FALSE(below.best.has_value());
  EXPECT_LT(below.max_failure, 0.0);
}

// ---------------------------------------------------------------------------------------------
// 4. Sign convention: compression across a plane raises its strength, tension lowers it.
// The vertical plane from O = (0, 20) mm to K = (0, -20) mm; load 0 at O is (0, -P), along the
// plane: tau = P / (h t) on both parts. Loads 1 and 2 at (-30, 0) and (30, 0) mm are (+N, 0) and
// (-N, 0): N > 0 squeezes the parts together, sigma = +N / (h t) on both, and
// F = P / (h t) - c - mu N / (h t); N < 0 pulls them apart, sigma < 0, F larger.
TEST(FailurePlane, CompressionStrengthensAndTensionWeakens) {
  const double ht = kH * kT;
  const double P = 300.0, N = 100.0;
  const BreakageParams p = params(1.0 / 20.0);
  const Vec2 k(0.0, -0.02);
  auto plane = [&](double n, int side) {
    const std::vector<Load> loads = {
        {{0.0, 0.02}, {0.0, -P}, 0}, {{-0.03, 0.0}, {n, 0.0}, 1}, {{0.03, 0.0}, {-n, 0.0}, 2}};
    return evaluate_candidate(loads, 0, k, side, kT, p);
  };
  for (int side : {1, -1}) {
    const CandidatePlane free = plane(0.0, side);
    const CandidatePlane squeezed = plane(N, side);
    const CandidatePlane pulled = plane(-N, side);
    EXPECT_NEAR(free.shear_stress, P / ht, 1e-9);
    EXPECT_NEAR(free.normal_stress, 0.0, 1e-9);
    EXPECT_NEAR(free.failure, P / ht - kC, 1e-9);
    EXPECT_NEAR(squeezed.normal_stress, N / ht, 1e-9);
    EXPECT_NEAR(squeezed.failure, P / ht - kC - kMu * N / ht, 1e-9);
    EXPECT_NEAR(pulled.normal_stress, -N / ht, 1e-9);
    EXPECT_NEAR(pulled.failure, P / ht - kC + kMu * N / ht, 1e-9);
    EXPECT_LT(squeezed.failure, free.failure);
    EXPECT_GT(pulled.failure, free.failure);
    // e_n points into the part named by side: +x for the left part of a southward trace.
    EXPECT_NEAR(free.fragment_normal().x(), side, 1e-15);
  }
  // The Mohr-Coulomb plane leans to the tensile side. Loads (0, -P*) at O = (0, 20) mm and
  // (0, +P*) at (25, -20) mm, P* of the file comment. From O, the plane with run u = +h/3
  // (K = (13.333, -20) mm) leaves load 0 alone on its -x side (side -1, going south-east left is
  // +x): tau = 200 kPa, sigma = -66.667 kPa (tension), F = 0. Its mirror, run u = -h/3
  // (K = (-13.333, -20) mm), leaves load 0 alone on its -x side too (side -1: the +x side holds
  // both loads): the same |tau| but sigma = +66.667 kPa, so F = 200 - (250 + 50) = -100 kPa.
  const std::vector<Load> shear = {{{0.0, 0.020}, {0.0, -shear_critical_load()}, 0},
                                   {{0.025, -0.020}, {0.0, shear_critical_load()}, 1}};
  const CandidatePlane tensile = evaluate_candidate(shear, 0, {kH / 3.0, -0.02}, -1, kT, p);
  const CandidatePlane compressive = evaluate_candidate(shear, 0, {-kH / 3.0, -0.02}, -1, kT, p);
  EXPECT_NEAR(tensile.normal_stress, -200.0e3 / 3.0, 1e-6);
  EXPECT_NEAR(compressive.normal_stress, 200.0e3 / 3.0, 1e-6);
  EXPECT_NEAR(std::abs(compressive.shear_stress), std::abs(tensile.shear_stress), 1e-6);
  EXPECT_NEAR(tensile.failure, 0.0, 1e-6);
  EXPECT_NEAR(compressive.failure, -100.0e3, 1e-6);
}

// ---------------------------------------------------------------------------------------------
// 5. Randomized sweeps of splits: lines through a random interior point in a random direction,
// and lines through an interior point and a vertex. Every split keeps all invariants; almost
// every line gives a split.
//
// The area defect comes only from rounding the two crossing points to doubles: each lies off
// its parent edge by up to half an ulp of the coordinates, which changes the area by up to
// ~ ulp(coordinates) x edge. Engine-scale shapes (particles of 5 to 100 mm in a 0.6 x 0.4 m box)
// must meet 1e-12 relative. Arbitrary shapes (1 mm to 1 m, thin hulls of three points, up to
// 1 m from the origin) meet that rounding bound, which can exceed 1e-12 of a thin shape's area.
ConvexPolygon random_cut_and_check(Rng& rng, const ConvexPolygon& p, double scale, int cut,
                                   double area_tol, int& splits, int& refused, double& worst) {
  Vec2 a(0.0, 0.0);
  double wsum = 0.0;  // a random convex combination: an interior point
  for (const Vec2& v : p) {
    const double wk = rng.uniform();
    a += wk * v;
    wsum += wk;
  }
  a /= wsum;
  Vec2 b(0.0, 0.0);
  if (cut == 2) {  // through the interior point and a vertex
    b = p[static_cast<int>(rng.below(static_cast<std::uint64_t>(p.size())))];
  } else {
    const double ang = rng.uniform(0.0, M_PI);
    b = a + scale * Vec2(std::cos(ang), std::sin(ang));
  }
  const auto parts = split_polygon(p, a, b, 0.0);
  if (!parts) {
    ++refused;
    return {};
  }
  ++splits;
  worst = std::max(worst, expect_valid_split(p, *parts, 0.0, area_tol));
  return parts->first;
}

TEST(SplitPolygon, RandomSweepOfEngineScaleShapesKeepsAreaTo1e12) {
  Rng rng(20240611);
  int splits = 0, refused = 0;
  double worst = 0.0;
  for (int trial = 0; trial < 3000; ++trial) {
    const double scale = std::pow(10.0, rng.uniform(std::log10(0.005), -1.0));
    const Vec2 at(rng.uniform(0.0, 0.6), rng.uniform(0.0, 0.4));
    ConvexPolygon p;
    if (trial % 3 == 0) {  // a block, rotated
      p = transformed(ConvexPolygon::rectangle(scale, scale * rng.uniform(0.3, 1.0)), at,
                      rng.uniform(0.0, 2.0 * M_PI));
    } else {
      p = random_convex(rng, 3 + static_cast<int>(rng.below(14)), scale, at);
    }
    if (p.size() < 3 || validation_error(p)) continue;
    for (int cut = 0; cut < 3; ++cut) {
      // Cut again one of the fragments too: generations 1 and 2 (docs/model.md, "Generation limit").
      ConvexPolygon f = random_cut_and_check(rng, p, scale, cut, 1e-12 * area(p), splits, refused,
                                             worst);
      if (f.size() >= 3) random_cut_and_check(rng, f, scale, cut, 1e-12 * area(f), splits, refused, worst);
      if (::testing::Test::HasFailure()) return;
    }
  }
  fmt::print("  engine-scale sweep: {} splits, {} refused, worst relative area defect {:.2e}\n",
             splits, refused, worst);
  EXPECT_GT(splits, 15000);
  EXPECT_LT(refused, splits / 100);
}

TEST(SplitPolygon, RandomSweepOfArbitraryShapesKeepsAreaToRoundOff) {
  Rng rng(7);
  int splits = 0, refused = 0;
  double worst = 0.0;
  for (int trial = 0; trial < 4000; ++trial) {
    const double scale = std::pow(10.0, rng.uniform(-3.0, 0.0));
    const Vec2 at(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0));
    const ConvexPolygon p = random_convex(rng, 3 + static_cast<int>(rng.below(14)), scale, at);
    if (p.size() < 3 || validation_error(p)) continue;
    double coord = 0.0;
    for (const Vec2& v : p) coord = std::max(coord, v.cwiseAbs().maxCoeff());
    const double tol = std::max(1e-12 * area(p),
                                4.0 * std::numeric_limits<double>::epsilon() * coord * perimeter(p));
    for (int cut = 0; cut < 3; ++cut) {
      random_cut_and_check(rng, p, scale, cut, tol, splits, refused, worst);
      if (::testing::Test::HasFailure()) return;
    }
  }
  fmt::print("  arbitrary sweep: {} splits, {} refused, worst relative area defect {:.2e}\n",
             splits, refused, worst);
  EXPECT_GT(splits, 11000);
  EXPECT_LT(refused, splits / 100);
}

// ---------------------------------------------------------------------------------------------
// 6. Degenerate cuts: never an invalid fragment or a sliver below min_area; either a valid split
// or nullopt.
TEST(SplitPolygon, DegenerateCutsGiveAValidSplitOrNone) {
  const ConvexPolygon r = ConvexPolygon::rectangle(kW, kH);  // (-30,-20) (30,-20) (30,20) (-30,20)
  const double a = area(r);

  // Through one vertex and the opposite side: a triangle and a quadrilateral, exactly.
  auto v = split_polygon(r, r[0], Vec2(0.0, 0.02), 0.0);
  ASSERT_TRUE(v.has_value());
  expect_valid_split(r, *v, 0.0);
  EXPECT_EQ(v->first.size() + v->second.size(), 7);
  EXPECT_NEAR(std::min(area(v->first), area(v->second)), 0.5 * 0.03 * 0.04, 1e-18);

  // Diagonal: two triangles of half the area, sharing both vertices.
  auto d = split_polygon(r, r[0], r[2], 0.0);
  ASSERT_TRUE(d.has_value());
  expect_valid_split(r, *d, 0.0);
  EXPECT_EQ(d->first.size(), 3);
  EXPECT_EQ(d->second.size(), 3);
  EXPECT_NEAR(area(d->first), 0.5 * a, 1e-18);
  EXPECT_NE(std::find(d->first.begin(), d->first.end(), r[3]), d->first.end());  // left of r0->r2

  // Along an edge, along its extension, tangent at a vertex, outside, a == b: no split.
  EXPECT_FALSE(split_polygon(r, r[0], r[1], 0.0).has_value());
  EXPECT_FALSE(split_polygon(r, r[1], r[0], 0.0).has_value());
  EXPECT_FALSE(split_polygon(r, Vec2(-1.0, -0.02), Vec2(1.0, -0.02), 0.0).has_value());
  EXPECT_FALSE(split_polygon(r, r[0], r[0] + Vec2(1.0, -1.0), 0.0).has_value());
  EXPECT_FALSE(split_polygon(r, Vec2(0.0, 0.5), Vec2(1.0, 0.5), 0.0).has_value());
  EXPECT_FALSE(split_polygon(r, Vec2(0.01, 0.0), Vec2(0.01, 0.0), 0.0).has_value());

  // Nearly parallel to an edge, through its end vertex, through an interior point just above it
  // and through a point just outside it; at several thresholds.
  int valid = 0, none = 0;
  for (double min_frac : {0.0, 1e-6, 0.02}) {
    const double min_area = min_frac * a;
    for (double ang = 1e-9; ang <= 1.001e-3; ang *= std::sqrt(10.0)) {
      for (double sgn : {1.0, -1.0}) {
        const Vec2 dir(std::cos(ang), sgn * std::sin(ang));
        for (const Vec2& o : {Vec2(r[0]), Vec2(r[1]), Vec2(0.0, -0.02 + 1e-7), Vec2(0.0, -0.02 - 1e-12),
                              Vec2(0.0, -0.02), Vec2(-0.03 + 1e-9, 0.0)}) {
          for (const Vec2& dd : {dir, Vec2(perp(dir))}) {
            const auto s = split_polygon(r, o, o + 0.01 * dd, min_area);
            if (!s) {
              ++none;
              continue;
            }
            ++valid;
            expect_valid_split(r, *s, min_area);
          }
        }
      }
    }
  }
  EXPECT_GT(valid, 0);
  EXPECT_GT(none, 0);

  // Very close to a vertex: cutting off (or just missing) a corner at distances 1e-15 .. 1e-3 m,
  // and lines through a point at that distance from a vertex in random directions.
  Rng rng(99);
  for (double delta = 1e-15; delta <= 1.001e-3; delta *= 10.0) {
    for (double min_frac : {0.0, 0.02}) {
      const double min_area = min_frac * a;
      for (double sgn : {1.0, -1.0}) {
        // The line x + y = (-0.05 + sgn delta) passes at distance delta / sqrt(2) from r[0].
        const Vec2 o(-0.03 + sgn * delta, -0.02);
        const auto s = split_polygon(r, o, o + Vec2(-1.0, 1.0), min_area);
        if (s) expect_valid_split(r, *s, min_area);
      }
      for (int k = 0; k < 50; ++k) {
        const double ang = rng.uniform(0.0, 2.0 * M_PI);
        const Vec2 o = r[2] + delta * Vec2(std::cos(ang), std::sin(ang));
        const double dir = rng.uniform(0.0, M_PI);
        const auto s = split_polygon(r, o, o + Vec2(std::cos(dir), std::sin(dir)), min_area);
        if (s) expect_valid_split(r, *s, min_area);
      }
    }
  }

  // Capacity: a 16-gon cut near one vertex would give a 17-vertex part: refused, not thrown.
  const ConvexPolygon g = ConvexPolygon::regular(kMaxPolygonVertices, 0.05);
  const Vec2 tip = g[0];
  EXPECT_FALSE(split_polygon(g, tip - Vec2(0.001, -1.0), tip - Vec2(0.001, 1.0), 0.0).has_value());
  // Through two vertices of the 16-gon: fine.
  auto gs = split_polygon(g, g[0], g[5], 0.0);
  ASSERT_TRUE(gs.has_value());
  expect_valid_split(g, *gs, 0.0);
}

// ---------------------------------------------------------------------------------------------
// 7. No work when breakage is disabled (c = infinity), with fewer than two loads, or when the
// loads are too small for any admissible line to fail (the force bound).
TEST(FailurePlane, DisabledOrUnderloadedDoesNoWork) {
  const ConvexPolygon r = ConvexPolygon::rectangle(kW, kH);
  const std::vector<Load> loads = {{{-0.020, 0.020}, {0.0, -1.0e6}, 0},
                                   {{0.011, -0.020}, {0.0, 1.0e6}, 1}};
  BreakageParams off = params(1.0 / 20.0);
  off.internal_cohesion = kInf;
  EXPECT_FALSE(off.enabled());
  const FailureSearch s0 = find_failure_plane(r, kT, loads, off);
  EXPECT_EQ(s0.evaluated, 0);
  EXPECT_EQ(s0.skipped, 0);
  EXPECT_FALSE(s0.best.has_value());

  const BreakageParams on = params(1.0 / 20.0);
  const FailureSearch s1 = find_failure_plane(r, kT, std::span<const Load>(loads.data(), 1), on);
  EXPECT_EQ(s1.evaluated, 0);
  EXPECT_EQ(s1.skipped, 0);
  EXPECT_FALSE(s1.best.has_value());
  EXPECT_EQ(find_failure_plane(r, kT, {}, on).evaluated, 0);

  // 1 N loads: L_crit = sqrt(1 + mu^2) (S + |R|) / (2 c t) = 1.25 * 1 N / (c t) = 0.125 mm,
  // below the 3 mm shortest line.
  std::vector<Load> light = loads;
  for (Load& l : light) l.force = l.force.normalized();
  const FailureSearch s2 = find_failure_plane(r, kT, light, on);
  EXPECT_EQ(s2.evaluated, 0);
  EXPECT_EQ(s2.skipped, 0);

  // The loaded case does work (and breaks).
  const FailureSearch s3 = find_failure_plane(r, kT, loads, on);
  EXPECT_GT(s3.evaluated, 0);
  EXPECT_TRUE(s3.best.has_value());
}

// ---------------------------------------------------------------------------------------------
// The caller's predicate: failing planes are tried in decreasing F; refusals are counted.
TEST(FailurePlane, CallerPredicateRefusesPlanesInDecreasingFailureOrder) {
  const ConvexPolygon r = ConvexPolygon::rectangle(kW, kH);
  const std::vector<Load> loads = {{{-0.020, 0.020}, {0.0, -500.0}, 0},
                                   {{0.011, -0.020}, {0.0, 500.0}, 1}};
  const BreakageParams p = params(1.0 / 18.0);
  const FailureSearch free = find_failure_plane(r, kT, loads, p);
  ASSERT_TRUE(free.best.has_value());

  int calls = 0;
  const FailureSearch second = find_failure_plane(
      r, kT, loads, p, [&](const ConvexPolygon&, const ConvexPolygon&) { return calls++ > 0; });
  ASSERT_TRUE(second.best.has_value());
  EXPECT_EQ(second.rejected, 1);
  EXPECT_LE(second.best->failure, free.best->failure);
  EXPECT_GE(second.best->failure, 0.0);
  EXPECT_FALSE(second.best->load == free.best->load &&
               second.best->mesh_point == free.best->mesh_point);

  const FailureSearch none = find_failure_plane(
      r, kT, loads, p, [](const ConvexPolygon&, const ConvexPolygon&) { return false; });
  EXPECT_FALSE(none.best.has_value());
  EXPECT_FALSE(none.fragments.has_value());
  EXPECT_GT(none.rejected, 1);
  EXPECT_GE(none.max_failure, free.best->failure);
}

// The search's pruning (the force bound, the per-edge length ranges, the floating-point filter of
// the sign tests) only skips work: on random particles, loads and strengths it finds exactly what
// a brute force over boundary_mesh x loads x both parts with evaluate_candidate finds. A quarter
// of the cases put a load exactly on a mesh point, so that lines end on it (a load on the line:
// the exact predicate decides, the load goes to both parts).
struct BruteForce {
  double max_failure = -kInf;
  std::optional<CandidatePlane> best;
  long within_reach = 0;  // candidate lines no longer than the force bound's L_crit
};
BruteForce brute_force(const ConvexPolygon& omega, double t, const std::vector<Load>& loads,
                       const BreakageParams& p) {
  BruteForce out;
  const double w = longest_edge(omega);
  const std::vector<Vec2> mesh = boundary_mesh(omega, p.mesh_spacing * w);
  const int ne = omega.size();
  auto on_edge = [&](const Vec2& x, int k, double band) {
    const Vec2 e = omega[(k + 1) % ne] - omega[k];
    return std::abs(cross(e, x - omega[k])) <= band * e.norm();
  };
  double total = 0.0;
  Vec2 resultant(0.0, 0.0);
  for (const Load& l : loads) total += l.force.norm(), resultant += l.force;
  const double l_crit = total > 0.0 ? longest_failing_line(total, resultant.norm(), t, p) : 0.0;
  std::vector<CandidatePlane> failing;
  for (int i = 0; i < static_cast<int>(loads.size()); ++i) {
    for (int j = 0; j < static_cast<int>(mesh.size()); ++j) {
      const Vec2& o = loads[static_cast<std::size_t>(i)].point;
      const Vec2& k = mesh[static_cast<std::size_t>(j)];
      if ((k - o).norm() < p.min_line_fraction * w) continue;
      bool along = false;
      for (int e = 0; e < ne; ++e) {
        along |= on_edge(o, e, p.boundary_band_fraction * w) && on_edge(k, e, 1e-12 * w);
      }
      if (along) continue;
      // (The length in the search's own arithmetic, so that the count is exact.)
      const double dx = k.x() - o.x(), dy = k.y() - o.y(), min_line = p.min_line_fraction * w;
      const double len2 = dx * dx + dy * dy;
      if (l_crit >= min_line && len2 >= min_line * min_line && len2 <= l_crit * l_crit) ++out.within_reach;
      CandidatePlane a = evaluate_candidate(loads, i, k, 1, t, p);
      const CandidatePlane b = evaluate_candidate(loads, i, k, -1, t, p);
      if (b.failure > a.failure) a = b;
      a.mesh_point = j;
      out.max_failure = std::max(out.max_failure, a.failure);
      if (a.failure >= 0.0) failing.push_back(a);
    }
  }
  std::stable_sort(failing.begin(), failing.end(), [](const CandidatePlane& a, const CandidatePlane& b) {
    return a.failure > b.failure;
  });
  const double min_width = p.min_fragment_width_fraction * w;
  for (const CandidatePlane& f : failing) {
    const auto parts = split_polygon(omega, f.origin, f.end, p.min_fragment_area_fraction * area(omega));
    if (parts && polygon_width(parts->first) >= min_width && polygon_width(parts->second) >= min_width) {
      out.best = f;
      break;
    }
  }
  return out;
}

// A sliver is a sliver whether the search's floating-point filter drops the line or the exact
// split of a borderline line that passed the filter finds the thin part: either way the line is
// no candidate and nothing was refused (the World counts a particle as "failed but left whole"
// only for refusals). A 60 x 40 mm block, mesh spacing w / 3 = 20 mm; O at (10, -20) mm pushed
// up by 480 N, balanced by a load inside the block (no origin) that every other line leaves on
// the side of O's part or that makes the line compressive. Only the vertical line O -> (10, 20) mm
// fails (pure shear 480 N over 40 x 40 mm: 300 kPa > c), and it cuts a 20 mm strip. With the
// minimum width 1e-7 above 20 mm the filter (which lets values within 1e-6 through) passes it and
// the exact split decides; with 1e-5 above, the filter drops it; 1e-5 below, it is the plane.
TEST(FailurePlane, ALineThatTheExactSplitFindsToCutASliverIsASliverNotARefusal) {
  const ConvexPolygon r = ConvexPolygon::rectangle(kW, kH);
  const double strip = 0.02;
  std::vector<Load> loads = {{{kW / 2 - strip, -kH / 2}, {0.0, 480.0}, 0},
                             {{-0.005, 0.015}, {0.0, -480.0}, 1}};
  loads[1].origin = false;
  const BreakageParams p = params(1.0 / 3.0);
  const Vec2 top(kW / 2 - strip, kH / 2);
  ASSERT_GT(evaluate_candidate(loads, 0, top, -1, kT, p).failure, 0.0);  // the strip's side
  auto with_min_width = [&](double min_width) {
    return find_failure_plane(r, kT, loads, p, {}, min_width / p.min_fragment_width_fraction);
  };
  const FailureSearch admitted = with_min_width(strip * (1.0 - 1e-5));
  ASSERT_TRUE(admitted.best.has_value());
  EXPECT_NEAR((admitted.best->end - top).norm(), 0.0, 1e-12);
  EXPECT_EQ(admitted.admissible_failing, 1);  // the only failing line
  EXPECT_EQ(admitted.slivers, 0);

  const FailureSearch filtered = with_min_width(strip * (1.0 + 1e-5));
  EXPECT_FALSE(filtered.best.has_value());
  EXPECT_EQ(filtered.slivers, 1);
  EXPECT_EQ(filtered.admissible_failing, 0);
  EXPECT_EQ(filtered.rejected, 0);

  const FailureSearch exact = with_min_width(strip * (1.0 + 1e-7));
  EXPECT_FALSE(exact.best.has_value());
  EXPECT_EQ(exact.admissible_failing, 1);  // it passed the filter ...
  EXPECT_EQ(exact.slivers, 1);             // ... and the exact split found the sliver
  EXPECT_EQ(exact.rejected, 0);            // not a refused plane
  EXPECT_GE(exact.max_failure, admitted.best->failure);
}

// Slivers are not admissible, and admissibility comes before F
// (docs/model.md, "Admissibility and splitting"): a load pair near a corner chips a tiny corner at
// the highest F, and the particle breaks on its most critical admissible plane instead, however
// many slivers fail first (a brute force over every candidate, sorted by F and split exactly, finds
// the same plane).
TEST(FailurePlane, AParticleWhoseMostCriticalPlaneIsASliverBreaksOnItsMostCriticalAdmissiblePlane) {
  const ConvexPolygon r = ConvexPolygon::rectangle(kW, kH);
  const std::vector<Load> loads = {{{0.028, -0.020}, {0.0, 400.0}, 0},
                                   {{-0.010, 0.020}, {0.0, -400.0}, 1}};
  // A fine mesh: many mesh points near the loaded corner, each the end of a failing chip line.
  const BreakageParams p = params(1.0 / 400.0);
  const FailureSearch s = find_failure_plane(r, kT, loads, p);
  ASSERT_TRUE(s.best.has_value());
  ASSERT_TRUE(s.fragments.has_value());
  // Many lines cut slivers, more than the 64 failing planes that the search used to try before
  // giving up: most are proven slivers by the corner rule and not evaluated, the others fail and
  // are dropped by the sliver filter. (The brute force below finds a sliver of larger F.)
  EXPECT_GT(s.slivers + s.corner_slivers, 64);
  EXPECT_GT(s.corner_slivers, 0);
  EXPECT_GE(s.best->failure, 0.0);
  EXPECT_EQ(s.rejected, 0);  // the filter left nothing for the exact split to refuse
  const double min_area = p.min_fragment_area_fraction * area(r);
  EXPECT_GT(area(s.fragments->first), min_area);
  EXPECT_GT(area(s.fragments->second), min_area);
  // The most critical admissible plane: the brute force's.
  const BruteForce ref = brute_force(r, kT, loads, p);
  ASSERT_TRUE(ref.best.has_value());
  EXPECT_EQ(s.best->load, ref.best->load);
  EXPECT_EQ(s.best->mesh_point, ref.best->mesh_point);
  EXPECT_EQ(s.best->failure, ref.best->failure);
  // The sliver that fails most critically: F above best, a part below the threshold.
  const std::vector<Vec2> mesh = boundary_mesh(r, p.mesh_spacing * kW);
  bool found_sliver_above = false;
  for (int i = 0; i < 2; ++i) {
    for (const Vec2& k : mesh) {
      const double f = std::max(evaluate_candidate(loads, i, k, 1, kT, p).failure,
                                evaluate_candidate(loads, i, k, -1, kT, p).failure);
      if (f <= s.best->failure || (k - loads[static_cast<std::size_t>(i)].point).norm() < p.min_line_fraction * kW) continue;
      const auto parts = split_polygon(r, loads[static_cast<std::size_t>(i)].point, k, 0.0);
      if (parts && std::min(area(parts->first), area(parts->second)) < min_area) found_sliver_above = true;
    }
  }
  EXPECT_TRUE(found_sliver_above);
}

TEST(FailurePlane, PrunedSearchFindsWhatABruteForceFinds) {
  Rng rng(31337);
  int failed = 0, held = 0;
  long corner_slivers = 0;
  for (int trial = 0; trial < 400; ++trial) {
    const double size = rng.uniform(0.02, 0.08);
    const Vec2 at(rng.uniform(0.0, 0.6), rng.uniform(0.0, 0.4));
    ConvexPolygon omega = trial % 2 == 0
        ? transformed(ConvexPolygon::rectangle(size, size * rng.uniform(0.4, 1.0)), at, rng.uniform(0.0, 6.3))
        : random_convex(rng, 4 + static_cast<int>(rng.below(10)), 0.5 * size, at);
    if (omega.size() < 3 || validation_error(omega)) continue;
    BreakageParams p = params(1.0 / 20.0);
    p.internal_friction = rng.uniform(0.0, 1.0);
    p.internal_cohesion = trial % 10 == 0 ? 0.0 : kC * std::pow(10.0, rng.uniform(-1.0, 0.5));
    const double w = longest_edge(omega);
    const int n = trial % 50 == 7 ? 40 : 2 + static_cast<int>(rng.below(5));  // 40: heap buffers
    std::vector<Load> loads;
    for (int k = 0; k < n; ++k) {
      Vec2 x(0.0, 0.0);
      if (rng.uniform() < 0.6) {  // a contact point just inside an edge
        const int e = static_cast<int>(rng.below(static_cast<std::uint64_t>(omega.size())));
        const Vec2 a = omega[e], b = omega[(e + 1) % omega.size()];
        x = a + rng.uniform(0.05, 0.95) * (b - a) - 1e-4 * w * perp(b - a).normalized();
      } else {
        double ws = 0.0;
        for (const Vec2& v : omega) {
          const double wk = rng.uniform();
          x += wk * v;
          ws += wk;
        }
        x /= ws;
      }
      const double mag = rng.uniform(0.0, 0.25) * kC * kT * w;
      const double ang = rng.uniform(0.0, 2.0 * M_PI);
      loads.push_back({x, mag * Vec2(std::cos(ang), std::sin(ang)), 100 + k});
    }
    if (trial % 4 == 1) {  // a load exactly at a mesh point: on-line loads, exact predicate
      const std::vector<Vec2> mesh = boundary_mesh(omega, p.mesh_spacing * w);
      loads[0].point = mesh[rng.below(mesh.size())];
    }
    const FailureSearch s = find_failure_plane(omega, kT, loads, p);
    const BruteForce ref = brute_force(omega, kT, loads, p);
    ASSERT_EQ(s.best.has_value(), ref.best.has_value()) << "trial " << trial;
    // The per-edge ranges visit every line within L_crit: the search evaluates exactly the lines
    // whose length lies in [min_line, L_crit] (a range cut too tight would evaluate fewer).
    // The lines that the corner rule proves to be slivers are within reach but not evaluated.
    EXPECT_EQ(s.evaluated + s.corner_slivers, ref.within_reach) << "trial " << trial;
    corner_slivers += s.corner_slivers;
    if (s.evaluated + s.skipped > 0) {  // else the force bound said up front that nothing fails
      EXPECT_EQ(s.evaluated + s.skipped,
                static_cast<long>(n * boundary_mesh(omega, p.mesh_spacing * w).size()))
          << "trial " << trial;
    } else {
      EXPECT_LT(ref.max_failure, 0.0) << "trial " << trial;
    }
    if (s.corner_slivers > 0) {  // (the largest F may be on a line the rule did not evaluate)
      EXPECT_LE(s.max_failure, ref.max_failure + 1e-9 * std::max(kC, std::abs(ref.max_failure)))
          << "trial " << trial;
    } else if (ref.max_failure >= 0.0 || p.internal_cohesion == 0.0) {
      EXPECT_NEAR(s.max_failure, ref.max_failure, 1e-9 * std::max(kC, std::abs(ref.max_failure)))
          << "trial " << trial;
    } else {
      EXPECT_LT(s.max_failure, 0.0);
    }
    if (ref.best) {
      ++failed;
      EXPECT_EQ(s.best->load, ref.best->load) << "trial " << trial;
      EXPECT_EQ(s.best->mesh_point, ref.best->mesh_point) << "trial " << trial;
      EXPECT_EQ(s.best->side, ref.best->side) << "trial " << trial;
      EXPECT_EQ(s.best->failure, ref.best->failure) << "trial " << trial;
      EXPECT_EQ(s.best->contact, 100 + s.best->load);
    } else {
      ++held;
    }
    if (::testing::Test::HasFailure()) return;
  }
  fmt::print("  brute-force comparison: {} particles fail, {} hold, {} lines proven slivers by the "
             "corner rule\n", failed, held, corner_slivers);
  EXPECT_GT(failed, 50);
  EXPECT_GT(held, 50);
  EXPECT_GT(corner_slivers, 0);  // (the rule took part)
}

// The corner rule only ever proves what the exact split confirms. Closed form first: a 60 x 40 mm
// block, O on the bottom edge 2 mm from the bottom right corner, lines to the right edge up to
// 20 mm high: each cuts a right triangle with a 2 mm leg, narrower than the 6 mm minimum width.
// 30 mm from the corner, lines 10 to 20 mm high cut triangles of 150 to 300 mm^2 (the minimum
// area is 2 % of 2400 mm^2, 48 mm^2) at least 9.5 mm wide: admissible, and nothing is proven.
// Then random convex particles, origins near an edge (up to 1 % of w inside it, a few a hair
// outside), near a corner or anywhere, and random ranges of an edge: every line the rule
// proves to be a sliver is one by the exact split, and the rule proves a good share of them.
TEST(FailurePlane, TheCornerRuleProvesOnlySliversThatTheExactSplitConfirms) {
  const ConvexPolygon r = ConvexPolygon::rectangle(kW, kH);  // vertices from (-w/2, -h/2), CCW
  const double min_area = 0.02 * kW * kH, min_width = 0.1 * kW;
  const int right = 1;  // the edge from (w/2, -h/2) to (w/2, h/2)
  EXPECT_TRUE(corner_cut_is_sliver(r, {kW / 2 - 0.002, -kH / 2}, right, 0.001, 0.020, min_area, min_width));
  EXPECT_TRUE(corner_cut_is_sliver(r, {kW / 2 - 0.002, -kH / 2 + 1e-4}, right, 0.001, 0.020, min_area,
                                   min_width));  // a deep contact point
  EXPECT_FALSE(corner_cut_is_sliver(r, {kW / 2 - 0.030, -kH / 2}, right, 0.010, 0.020, min_area, min_width));
  // A point lower than O's height cannot be reached across the bottom edge: nothing is proven.
  EXPECT_FALSE(corner_cut_is_sliver(r, {kW / 2 - 0.002, -kH / 2 + 1e-3}, right, 0.0005, 0.020, min_area,
                                    min_width));
  EXPECT_THROW(corner_cut_is_sliver(r, {0.0, 0.0}, 4, 0.001, 0.002, min_area, min_width), Error);
  // An origin on the edge's own line has no lines across Omega to it: nothing is proven, however
  // the rounding of its coordinates falls (a rotated square, O on edge 0 between its ends).
  EXPECT_FALSE(corner_cut_is_sliver(r, {kW / 2, 0.0}, right, 0.001, 0.005, min_area, min_width));
  {
    Rng turn(3);
    int proven_on_line = 0;
    for (int q = 0; q < 4000; ++q) {
      const ConvexPolygon sq = transformed(ConvexPolygon::rectangle(0.06, 0.06), {0.3, 0.7}, turn.uniform(0.0, 6.3));
      const double t = turn.uniform(0.05, 0.3) * 0.06;
      const Vec2 o = sq[0] + (t / 0.06) * (sq[1] - sq[0]);
      proven_on_line += corner_cut_is_sliver(sq, o, 0, t + 0.006, t + 0.012, 0.02 * 0.06 * 0.06, 0.006);
    }
    EXPECT_EQ(proven_on_line, 0);
  }

  Rng rng(2718);
  long proven = 0, tried = 0, lines = 0;
  for (int trial = 0; trial < 20000; ++trial) {
    const double size = rng.uniform(0.02, 0.08);
    const ConvexPolygon omega = trial % 2 == 0
        ? transformed(ConvexPolygon::rectangle(size, size * rng.uniform(0.2, 1.0)), {0.1, 0.2}, rng.uniform(0.0, 6.3))
        : random_convex(rng, 3 + static_cast<int>(rng.below(12)), 0.5 * size, {0.1, 0.2});
    if (omega.size() < 3 || validation_error(omega)) continue;
    const int n = omega.size();
    const double w = longest_edge(omega), area_min = 0.02 * area(omega), width_min = 0.1 * w * rng.uniform(0.5, 1.5);
    const int ea = static_cast<int>(rng.below(static_cast<std::uint64_t>(n)));
    const Vec2 a0 = omega[ea], a1 = omega[(ea + 1) % n];
    const double along = rng.uniform() < 0.5 ? rng.uniform(0.0, 0.15) : rng.uniform(0.0, 1.0);
    const double depth = rng.uniform() < 0.1 ? -1e-6 * w : rng.uniform(0.0, 0.01) * w;
    const Vec2 o = (rng.uniform() < 0.5 ? a1 + along * (a0 - a1) : a0 + along * (a1 - a0)) +
                   depth * Vec2(-(a1 - a0).y(), (a1 - a0).x()).normalized();
    // Edge B: a neighbour of A most of the time, any edge otherwise.
    const int eb = rng.uniform() < 0.8 ? (rng.uniform() < 0.5 ? (ea + 1) % n : (ea + n - 1) % n)
                                       : static_cast<int>(rng.below(static_cast<std::uint64_t>(n)));
    const Vec2 b0 = omega[eb], b1 = omega[(eb + 1) % n];
    const double len = (b1 - b0).norm();
    double s_a = rng.uniform(0.001, 0.999) * len, s_b = rng.uniform(0.001, 0.999) * len;
    if (s_a > s_b) std::swap(s_a, s_b);
    if (rng.uniform() < 0.3) s_b = std::min(0.999 * len, s_a + 0.02 * len);
    ++tried;
    if (!corner_cut_is_sliver(omega, o, eb, s_a, s_b, area_min, width_min)) continue;
    ++proven;
    for (int q = 0; q <= 8; ++q) {
      const double sk = s_a + (s_b - s_a) * q / 8.0;
      const Vec2 k = b0 + (sk / len) * (b1 - b0);
      const auto parts = split_polygon(omega, o, k, 0.0);
      ++lines;
      const bool sliver = !parts || std::min(area(parts->first), area(parts->second)) <= area_min ||
                          std::min(polygon_width(parts->first), polygon_width(parts->second)) < width_min;
      ASSERT_TRUE(sliver) << "trial " << trial << ": the line to s = " << sk << " m of edge " << eb
                          << " cuts two admissible parts";
    }
  }
  fmt::print("  corner rule: {} of {} ranges proven slivers, {} lines checked\n", proven, tried, lines);
  EXPECT_GT(proven, tried / 10);
}

TEST(BoundaryMesh, VerticesAlwaysAndEqualPartsWithinTheSpacing) {
  const ConvexPolygon r = ConvexPolygon::rectangle(kW, kH);
  const std::vector<Vec2> m = boundary_mesh(r, kW / 18.0);
  EXPECT_EQ(m.size(), 18u + 12u + 18u + 12u);
  EXPECT_EQ(m[0], r[0]);
  EXPECT_EQ(m[18], r[1]);
  EXPECT_EQ(m[30], r[2]);
  EXPECT_EQ(m[48], r[3]);
  for (std::size_t j = 0; j < m.size(); ++j) {
    EXPECT_LE((m[(j + 1) % m.size()] - m[j]).norm(), kW / 18.0 * (1.0 + 1e-12));
  }
  const ConvexPolygon tri{{0.0, 0.0}, {0.01, 0.0}, {0.0, 0.01}};
  EXPECT_EQ(boundary_mesh(tri, 1.0).size(), 3u);  // vertices only
  EXPECT_THROW(boundary_mesh(r, 0.0), Error);
  EXPECT_THROW(boundary_mesh(r, 1e-12), Error);
}

TEST(BreakageParams, ValidatedWithFieldValueAndUnit) {
  EXPECT_NO_THROW(validate(BreakageParams{}));
  BreakageParams off;
  off.internal_cohesion = kInf;
  EXPECT_NO_THROW(validate(off));
  auto message = [](BreakageParams p) -> std::string {
    try {
      validate(p);
    } catch (const Error& e) {
      EXPECT_EQ(e.code(), ErrorCode::invalid_input);
      return e.what();
    }
    return "";
  };
  BreakageParams p;
  p.internal_cohesion = -1.0;
  EXPECT_NE(message(p).find("internal_cohesion = -1 Pa"), std::string::npos) << message(p);
  p = {};
  p.internal_friction = std::nan("");
  EXPECT_NE(message(p).find("internal_friction"), std::string::npos);
  p = {};
  p.mesh_spacing = 0.0;
  EXPECT_NE(message(p).find("mesh_spacing = 0"), std::string::npos);
  p = {};
  p.min_fragment_area_fraction = 0.6;
  EXPECT_NE(message(p).find("min_fragment_area_fraction"), std::string::npos);
  p = {};
  p.check_interval = 0;
  EXPECT_NE(message(p).find("check_interval = 0 steps"), std::string::npos) << message(p);
  p = {};
  p.generation_limit = -1;
  EXPECT_NE(message(p).find("generation_limit"), std::string::npos);
}

// ---------------------------------------------------------------------------------------------
// 8. Mesh convergence: the shear case of test 1 with loads off the mesh nodes (top load at
// x = -17.3 mm, bottom at 11.7 mm). The continuum answer is still 355.555... N (the optimal
// K = (-3.967, -20) mm is on the bottom edge with the other load on the far side); a mesh can only
// miss the optimum (P* from above). The default spacing must be within 1 % of the finest.
TEST(MeshConvergence, ShearCriticalLoadConvergesAndTheDefaultIsWithinOnePercent) {
  const std::vector<Load> loads = {{{-0.0173, 0.020}, {0.0, -1.0}, 0},
                                   {{0.0117, -0.020}, {0.0, 1.0}, 1}};
  const std::vector<int> divisions = {5, 10, 20, 40, 80, 160, 320};
  std::vector<double> ps;
  for (int n : divisions) ps.push_back(critical_scale(loads, params(1.0 / n)));
  const double finest = ps.back();
  fmt::print("  spacing    P* (N)        rel. change vs w/320\n");
  for (std::size_t k = 0; k < divisions.size(); ++k) {
    fmt::print("  w/{:<6d}  {:.6f}  {:+.3e}\n", divisions[k], ps[k], ps[k] / finest - 1.0);
    EXPECT_GE(ps[k], shear_critical_load() * (1.0 - 1e-12));  // a mesh cannot beat the optimum
  }
  EXPECT_NEAR(finest, shear_critical_load(), 1e-4 * finest);
  const double by_default = critical_scale(loads, BreakageParams{});
  EXPECT_NEAR(by_default, finest, 0.01 * finest);
  EXPECT_LE(BreakageParams{}.mesh_spacing, 1.0 / 20.0);  // docs/model.md, "Candidate planes": spacing <= w/20
}

TEST(BasePlane, ProjectionDropsTheOutOfPlanePart) {
  const Eigen::Vector3d f(3.0, -4.0, 12.0);
  const Eigen::Vector3d p = project_onto_base_plane(f, kPrismBasePlane);
  EXPECT_EQ(p, Eigen::Vector3d(3.0, -4.0, 0.0));  // prism mode: the in-plane force
  const Eigen::Vector3d e = Eigen::Vector3d(1.0, 2.0, 2.0) / 3.0;
  const Eigen::Vector3d q = project_onto_base_plane(f, e);
  EXPECT_NEAR(q.dot(e), 0.0, 1e-12);
  EXPECT_NEAR((f - q).cross(e).norm(), 0.0, 1e-12);  // only the e_b part was removed
}
