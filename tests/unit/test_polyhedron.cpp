// Polyhedron mode's geometry and rotation (issue 15): mass properties of convex polyhedra against
// closed forms and CGAL, validity, the exact overlap of two polyhedra against hand values, CGAL's
// exact intersection (Nef polyhedra over an exact kernel) and finite differences; the rigid-body
// rotation scheme (rubble/rigid_rotation.hpp) against closed forms and on a tumbling block.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <random>
#include <vector>

#include <CGAL/Exact_predicates_exact_constructions_kernel.h>
#include <CGAL/Nef_polyhedron_3.h>
#include <CGAL/Polyhedron_3.h>
#include <CGAL/convex_hull_3.h>
#include <Eigen/Geometry>

#include "expect_error.hpp"
#include "rubble/breakage.hpp"
#include "rubble/polyhedron.hpp"
#include "rubble/rigid_rotation.hpp"

using namespace rubble;

namespace {

using EK = CGAL::Exact_predicates_exact_constructions_kernel;
using ExactPolyhedron = CGAL::Polyhedron_3<EK>;
using Nef = CGAL::Nef_polyhedron_3<EK>;

struct ExactMass {
  double volume = 0.0;
  Vec3 centroid = Vec3::Zero();
};

// Volume and centroid of a closed CGAL polyhedron in exact arithmetic (a fan of tetrahedra from
// one vertex over its triangulated facets), rounded once at the end.
ExactMass exact_mass(const ExactPolyhedron& p) {
  const EK::Point_3 o = p.vertices_begin()->point();
  EK::FT volume = 0, cx = 0, cy = 0, cz = 0;
  for (auto f = p.facets_begin(); f != p.facets_end(); ++f) {
    auto h = f->facet_begin();
    const EK::Point_3 a = h->vertex()->point();
    ++h;
    for (; std::next(h) != f->facet_begin(); ++h) {
      const EK::Point_3 b = h->vertex()->point(), c = std::next(h)->vertex()->point();
      const EK::FT v = CGAL::determinant(a - o, b - o, c - o) / 6;
      volume += v;
      cx += v * (o.x() + a.x() + b.x() + c.x()) / 4;
      cy += v * (o.y() + a.y() + b.y() + c.y()) / 4;
      cz += v * (o.z() + a.z() + b.z() + c.z()) / 4;
    }
  }
  ExactMass m;
  m.volume = CGAL::to_double(volume);
  if (volume > 0) m.centroid = Vec3(CGAL::to_double(cx / volume), CGAL::to_double(cy / volume), CGAL::to_double(cz / volume));
  return m;
}

ExactPolyhedron exact_hull(const std::vector<Vec3>& points) {
  std::vector<EK::Point_3> pts;
  for (const Vec3& p : points) pts.emplace_back(p.x(), p.y(), p.z());
  ExactPolyhedron hull;
  CGAL::convex_hull_3(pts.begin(), pts.end(), hull);
  return hull;
}

std::vector<Vec3> random_points(std::mt19937_64& rng, int n, const Vec3& centre, double size) {
  std::uniform_real_distribution<double> u(-0.5, 0.5);
  std::vector<Vec3> pts;
  for (int k = 0; k < n; ++k) pts.push_back(centre + size * Vec3(u(rng), u(rng), u(rng)));
  return pts;
}

Mat3 random_rotation(std::mt19937_64& rng) {
  std::normal_distribution<double> g;
  return Eigen::Quaterniond(g(rng), g(rng), g(rng), g(rng)).normalized().toRotationMatrix();
}

}  // namespace

// ---- mass properties -----------------------------------------------------------------------

TEST(PolyhedronMass, BoxAgainstClosedForm) {
  const double a = 0.06, b = 0.04, c = 0.04;
  const Vec3 lo(1.0, -2.0, 3.0);
  const ConvexPolyhedron box = ConvexPolyhedron::box(lo, lo + Vec3(a, b, c));
  EXPECT_NO_THROW(validate(box, "box"));
  const MassProperties3 m = mass_properties(box);
  const double v = a * b * c;
  EXPECT_NEAR(m.volume, v, 1e-13 * v);
  EXPECT_LT((m.centroid - (lo + 0.5 * Vec3(a, b, c))).norm(), 1e-12);
  Mat3 expected = Mat3::Zero();
  expected(0, 0) = v * (b * b + c * c) / 12.0;
  expected(1, 1) = v * (a * a + c * c) / 12.0;
  expected(2, 2) = v * (a * a + b * b) / 12.0;
  EXPECT_LT((m.inertia - expected).norm(), 1e-12 * expected.norm());
}

TEST(PolyhedronMass, UnitTetrahedronAgainstClosedForm) {
  // (0,0,0), (1,0,0), (0,1,0), (0,0,1): V = 1/6, centroid (1/4, 1/4, 1/4); about the centroid
  // ∫x² dV = 1/60 − V/16 = 1/160 and ∫xy dV = 1/120 − V/16 = −1/480, so I_xx = 2/160 = 1/80 and
  // I_xy = +1/480.
  const ConvexPolyhedron t =
      ConvexPolyhedron::tetrahedron(Vec3::Zero(), Vec3::UnitX(), Vec3::UnitY(), Vec3::UnitZ());
  EXPECT_NO_THROW(validate(t, "tetrahedron"));
  const MassProperties3 m = mass_properties(t);
  EXPECT_NEAR(m.volume, 1.0 / 6.0, 1e-15);
  EXPECT_LT((m.centroid - Vec3::Constant(0.25)).norm(), 1e-15);
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(m.inertia(i, i), 1.0 / 80.0, 1e-15);
    for (int j = 0; j < 3; ++j) {
      if (i == j) continue;
      EXPECT_NEAR(m.inertia(i, j), 1.0 / 480.0, 1e-15);
    }
  }
}

TEST(PolyhedronMass, RandomHullsAgainstCgalAndUnderRigidMotion) {
  std::mt19937_64 rng(11);
  for (int k = 0; k < 30; ++k) {
    const auto pts = random_points(rng, 12 + k, Vec3(0.3, -0.1, 0.2), 0.05);
    const ConvexPolyhedron p = ConvexPolyhedron::convex_hull(pts);
    ASSERT_NO_THROW(validate(p, "hull")) << k;
    const MassProperties3 m = mass_properties(p);
    const ExactMass e = exact_mass(exact_hull(pts));
    EXPECT_NEAR(m.volume, e.volume, 1e-12 * e.volume) << k;
    EXPECT_LT((m.centroid - e.centroid).norm(), 1e-12 * 0.05) << k;
    // A rotated and moved copy: the same volume, the centroid carried along, I' = R I Rᵀ.
    const Mat3 r = random_rotation(rng);
    const Vec3 t(1.5, -0.7, 2.25);
    const MassProperties3 q = mass_properties(p.transformed(r, t));
    EXPECT_NEAR(q.volume, m.volume, 1e-12 * m.volume);
    EXPECT_LT((q.centroid - (r * m.centroid + t)).norm(), 1e-12);
    EXPECT_LT((q.inertia - r * m.inertia * r.transpose()).norm(), 1e-10 * m.inertia.norm()) << k;
  }
}

// ---- validity ------------------------------------------------------------------------------

TEST(PolyhedronValidity, RefusesOpenInwardAndNonConvexBodies) {
  using rubble::checks::expect_error;
  const std::vector<Vec3> v = {{0, 0, 0}, {1, 0, 0}, {1, 1, 0}, {0, 1, 0}, {0, 0, 1}, {1, 0, 1}, {1, 1, 1}, {0, 1, 1}};
  std::vector<std::vector<int>> faces = {{0, 3, 2, 1}, {4, 5, 6, 7}, {0, 1, 5, 4}, {2, 3, 7, 6}, {1, 2, 6, 5}, {0, 4, 7, 3}};
  EXPECT_NO_THROW(validate(ConvexPolyhedron::from_indices(v, faces), "cube"));
  auto open = faces;
  open.pop_back();
  expect_error([&] { validate(ConvexPolyhedron::from_indices(v, open), "open cube"); }, ErrorCode::degenerate_geometry,
               {"open cube", "closed"});
  auto inward = faces;
  std::reverse(inward[1].begin(), inward[1].end());
  expect_error([&] { validate(ConvexPolyhedron::from_indices(v, inward), "inward"); }, ErrorCode::degenerate_geometry,
               {"inward"});
  // A dent: the top face's vertex 6 pulled down below the plane of the other top vertices.
  auto dented = v;
  dented[6] = Vec3(1, 1, 0.5);
  expect_error([&] { validate(ConvexPolyhedron::from_indices(dented, faces), "dented"); },
               ErrorCode::degenerate_geometry, {"dented"});
  // Flat: every vertex in one plane.
  auto flat = v;
  for (int i = 4; i < 8; ++i) flat[static_cast<std::size_t>(i)].z() = 0.0;
  expect_error([&] { validate(ConvexPolyhedron::from_indices(flat, faces), "flat"); }, ErrorCode::degenerate_geometry,
               {"flat"});
}

// ---- overlap -------------------------------------------------------------------------------

TEST(PolyhedronOverlap, TwoBoxesAtKnownOffsets) {
  // A = [0,1]³, B = [0.5,1.5] x [0.25,1.25] x [-1,2]: I = [0.5,1] x [0.25,1] x [0,1]. Moving A
  // by +x grows I's x extent one for one over its 0.75 x 1 cross-section (dV/dx = 0.75), by +y
  // over 0.5 x 1 (0.5); along z A stays inside B (0).
  const ConvexPolyhedron a = ConvexPolyhedron::box(Vec3::Zero(), Vec3::Ones());
  const ConvexPolyhedron b = ConvexPolyhedron::box(Vec3(0.5, 0.25, -1.0), Vec3(1.5, 1.25, 2.0));
  const Overlap3 o = overlap(a, b);
  EXPECT_NEAR(o.volume, 0.375, 1e-15);
  EXPECT_LT((o.centroid - Vec3(0.75, 0.625, 0.5)).norm(), 1e-15);
  EXPECT_LT((o.gradient - Vec3(0.75, 0.5, 0.0)).norm(), 1e-15);
  EXPECT_NEAR(o.contact_area, std::hypot(0.75, 0.5), 1e-15);
  // Apart, and touching face to face: no overlap.
  EXPECT_EQ(overlap(a, ConvexPolyhedron::box(Vec3(2, 0, 0), Vec3(3, 1, 1))).volume, 0.0);
  EXPECT_EQ(overlap(a, ConvexPolyhedron::box(Vec3(1, 0, 0), Vec3(2, 1, 1))).volume, 0.0);
  // B inside A: I = B, and no part of ∂I belongs to A (S_n = 0: moving A changes nothing).
  const ConvexPolyhedron inner = ConvexPolyhedron::box(Vec3::Constant(0.2), Vec3::Constant(0.6));
  const Overlap3 in = overlap(a, inner);
  EXPECT_NEAR(in.volume, 0.064, 1e-15);
  EXPECT_LT(in.gradient.norm(), 1e-15);
}

TEST(PolyhedronOverlap, RandomPairsAgainstCgalAndFiniteDifferences) {
  std::mt19937_64 rng(5);
  int compared = 0;
  for (int k = 0; k < 40; ++k) {
    const auto pa = random_points(rng, 10 + k % 7, Vec3::Zero(), 0.06);
    const auto pb = random_points(rng, 10 + k % 5, Vec3(0.02, 0.01, -0.015), 0.06);
    const ConvexPolyhedron a = ConvexPolyhedron::convex_hull(pa);
    const ConvexPolyhedron b = ConvexPolyhedron::convex_hull(pb);
    const Overlap3 o = overlap(a, b);
    Nef na(exact_hull(pa)), nb(exact_hull(pb));
    const Nef ni = na * nb;
    if (ni.is_empty()) {
      EXPECT_EQ(o.volume, 0.0) << k;
      continue;
    }
    ExactPolyhedron pi;
    ni.convert_to_polyhedron(pi);
    const ExactMass e = exact_mass(pi);
    ++compared;
    EXPECT_NEAR(o.volume, e.volume, 1e-12 * e.volume) << k;
    EXPECT_LT((o.centroid - e.centroid).norm(), 1e-12 * 0.06) << k;
    // S_n = ∇V with respect to a translation of a: central differences, h = 1e-6 of the size
    // (V is piecewise polynomial in the offset: the error is h² times its third derivatives).
    const double h = 0.06e-6;
    for (int d = 0; d < 3; ++d) {
      const Vec3 dx = h * Vec3::Unit(d);
      const double vp = overlap(a.transformed(Mat3::Identity(), dx), b).volume;
      const double vm = overlap(a.transformed(Mat3::Identity(), -dx), b).volume;
      EXPECT_NEAR(o.gradient[d], (vp - vm) / (2.0 * h), 1e-6 * o.contact_area + 1e-12) << k << " axis " << d;
    }
    // A rigid motion of both bodies carries V, x_c and S_n along.
    const Mat3 r = random_rotation(rng);
    const Vec3 t(0.4, -0.3, 0.8);
    const Overlap3 q = overlap(a.transformed(r, t), b.transformed(r, t));
    EXPECT_NEAR(q.volume, o.volume, 1e-11 * o.volume) << k;
    EXPECT_LT((q.centroid - (r * o.centroid + t)).norm(), 1e-12) << k;
    EXPECT_LT((q.gradient - r * o.gradient).norm(), 1e-10 * o.contact_area) << k;
  }
  EXPECT_GE(compared, 30);  // most pairs overlap: the comparison is not vacuous
}

// ---- rigid rotation (rubble/rigid_rotation.hpp) ---------------------------------------------

namespace {

// Principal moments of a 60 x 40 x 20 mm ice block (ρ = 917 kg/m³), kg m²: distinct, so that the
// free body tumbles about its intermediate axis.
Vec3 block_inertia() {
  const MassProperties3 m = mass_properties(ConvexPolyhedron::box(Vec3::Zero(), Vec3(0.06, 0.04, 0.02)));
  return 917.0 * m.inertia.diagonal();
}

}  // namespace

TEST(RigidRotation, SpinAboutAPrincipalAxisIsExact) {
  const Vec3 inertia = block_inertia();
  RigidRotation r;
  const double omega = 3.0;  // rad/s about the body's third axis
  r.angular_momentum = Vec3(0.0, 0.0, inertia.z() * omega);
  const double dt = 1e-3;
  const int steps = 10000;
  for (int k = 0; k < steps; ++k) rotate_free(r, inertia, dt);
  const Eigen::Quaterniond expected(Eigen::AngleAxisd(omega * dt * steps, Vec3::UnitZ()));
  EXPECT_LT(r.orientation.angularDistance(expected), 1e-10);
  EXPECT_LT((angular_velocity(r, inertia) - Vec3(0, 0, omega)).norm(), 1e-12);
}

TEST(RigidRotation, ConstantTorqueFromRestGivesTheClosedFormAngle) {
  // Kick-drift-kick under a constant torque about a principal axis is exact for the angle:
  // θ(t) = τ t² / 2 I, L(t) = τ t.
  const Vec3 inertia = block_inertia();
  RigidRotation r;
  const Vec3 torque(0.0, 2e-4, 0.0);
  const double dt = 1e-3;
  const int steps = 2000;
  for (int k = 0; k < steps; ++k) rotate_step(r, inertia, torque, dt);
  const double t = dt * steps;
  EXPECT_LT((r.angular_momentum - torque * t).norm(), 1e-15);
  const Eigen::Quaterniond expected(Eigen::AngleAxisd(torque.y() * t * t / (2.0 * inertia.y()), Vec3::UnitY()));
  EXPECT_LT(r.orientation.angularDistance(expected), 1e-9);
}

TEST(RigidRotation, TumblingFreeBlockConservesAngularMomentumAndEnergy) {
  // Spun about its intermediate axis with a small perturbation, the block flips over and over
  // (the tennis-racket effect). Over 2e5 steps of 1 ms: the world-frame angular momentum stays
  // put to round-off (it is not even touched: the bound is 1e-14 relative), and the energy error
  // stays bounded, below 1e-5 relative, without drift (the last tenth of the run is no worse than
  // the first), shrinking as dt² (halving dt divides the worst error by about four).
  const Vec3 inertia = block_inertia();
  const auto run = [&](double dt, int steps, int* flips) {
    RigidRotation r;
    r.angular_momentum = Vec3(inertia.x() * 0.02, inertia.y() * 2.0, inertia.z() * 0.02);
    const Vec3 l0 = r.angular_momentum;
    const double e0 = rotational_energy(r, inertia);
    double worst = 0.0, worst_first = 0.0, worst_last = 0.0, previous = 0.0;
    int sign_changes = 0;
    for (int k = 0; k < steps; ++k) {
      rotate_free(r, inertia, dt);
      const double err = std::abs(rotational_energy(r, inertia) - e0) / e0;
      worst = std::max(worst, err);
      if (k < steps / 10) worst_first = std::max(worst_first, err);
      if (k >= steps - steps / 10) worst_last = std::max(worst_last, err);
      const double pi2 = (r.orientation.conjugate() * r.angular_momentum).y();
      if (k > 0 && (pi2 > 0.0) != (previous > 0.0)) ++sign_changes;
      previous = pi2;
    }
    EXPECT_EQ(r.angular_momentum, l0);
    EXPECT_LT(worst_last, 2.0 * worst_first + 1e-15) << "the energy error drifts";
    if (flips) *flips = sign_changes;
    return worst;
  };
  int flips = 0;
  const double coarse = run(1e-3, 200000, &flips);
  EXPECT_GE(flips, 4) << "the block did not tumble: the test would not exercise the coupling";
  EXPECT_LT(coarse, 1e-5);
  const double fine = run(5e-4, 400000, nullptr);
  EXPECT_GT(coarse / fine, 3.0);
  EXPECT_LT(coarse / fine, 5.0);
  std::printf("tumbling block: %d flips of the intermediate axis in 200 s; worst energy error %.2e (dt = 1 ms), "
              "%.2e (0.5 ms)\n",
              flips / 2, coarse, fine);
}

// ---- breakage in 3D: base plane, projection, split -------------------------------------------

namespace {

constexpr double kW = 0.06, kH = 0.04, kT = 0.04;  // the study's large block, m
constexpr double kC = 250.0e3, kMu = 0.75;

BreakageParams hand_case_params(double mesh_spacing) {
  BreakageParams p;
  p.internal_cohesion = kC;
  p.internal_friction = kMu;
  p.mesh_spacing = mesh_spacing;
  return p;
}

// The loads of a hand case of prism mode (tests/unit/test_breakage.cpp), on the extruded block
// moved by (r, t): 3D points at depth z inside the block and 3D forces with an out-of-plane part,
// projected back onto the base plane e_b = r z. Returns the critical scale of the loads from the
// projected search: at c = 0, F is homogeneous of degree one in the loads, so the search's F at
// unit scale is g_max and s* = c / g_max (as test_breakage.cpp's critical_scale).
double projected_critical_scale(const std::vector<std::pair<Vec2, Vec2>>& loads, double mesh_spacing, const Mat3& r,
                                const Vec3& t) {
  const ConvexPolyhedron block =
      ConvexPolyhedron::extruded(ConvexPolygon::rectangle(kW, kH), -0.5 * kT, 0.5 * kT).transformed(r, t);
  const BasePlane base = BasePlane::from_normal(r * Vec3::UnitZ());
  const ConvexPolygon omega = project_outline(block, base);
  const double thickness = mean_thickness(block, base);
  EXPECT_NEAR(thickness, kT, 1e-12 * kT);
  EXPECT_NEAR(area(omega), kW * kH, 1e-12 * kW * kH);
  std::vector<Load> projected;
  int id = 0;
  for (const auto& [point, force] : loads) {
    const Vec3 x = r * Vec3(point.x(), point.y(), 0.3 * kT * (id % 2 == 0 ? 1.0 : -1.0)) + t;
    const Vec3 f = r * Vec3(force.x(), force.y(), 5.0);  // bending: ignored by the projection
    projected.push_back(Load{base.coordinates(x), base.in_plane(f), id++});
  }
  BreakageParams p = hand_case_params(mesh_spacing);
  p.internal_cohesion = 0.0;
  const FailureSearch s = find_failure_plane(omega, thickness, projected, p);
  EXPECT_TRUE(s.best.has_value()) << "evaluated " << s.evaluated << " skipped " << s.skipped << " max F "
                                  << s.max_failure << " rejected " << s.rejected << " slivers " << s.slivers
                                  << " thickness " << thickness << " omega " << omega.size();
  return s.best ? kC / s.best->failure : 0.0;
}

}  // namespace

TEST(PolyhedronBreakage, HandCasesOfPrismModeExtrudedGiveTheSameCriticalLoads) {
  // The three closed forms of test_breakage.cpp: shear between offset loads, P* = 2 c h t /
  // (1 + sqrt(1 + μ²)); compression between plates on a w/20 mesh, Q* = c t (h² + δ²) / (h − μ δ)
  // with δ = 1 mm; three-point bending, P* = 39/20 of the shear case. The block is extruded,
  // turned and moved to an arbitrary pose, its loads given in 3D with an out-of-plane part.
  std::mt19937_64 rng(3);
  const double shear = 2.0 * kC * kH * kT / (1.0 + std::sqrt(1.0 + kMu * kMu));
  const double compression = kC * kT * (kH * kH + 1e-6) / (kH - kMu * 0.001);
  const std::vector<std::pair<Vec2, Vec2>> shear_loads = {{{-0.020, 0.020}, {0.0, -1.0}}, {{0.011, -0.020}, {0.0, 1.0}}};
  const std::vector<std::pair<Vec2, Vec2>> plates = {{{0.001, 0.020}, {0.0, -1.0}}, {{0.001, -0.020}, {0.0, 1.0}}};
  const std::vector<std::pair<Vec2, Vec2>> bending = {{{0.0, 0.02}, {0.0, -1.0}},
                                                      {{-0.019, -0.02}, {0.0, 20.0 / 39.0}},
                                                      {{0.020, -0.02}, {0.0, 19.0 / 39.0}}};
  for (int k = 0; k < 5; ++k) {
    const Mat3 r = k == 0 ? Mat3::Identity() : random_rotation(rng);
    const Vec3 t = k == 0 ? Vec3::Zero() : Vec3(0.7, -1.2, 0.4);
    EXPECT_NEAR(projected_critical_scale(shear_loads, 1.0 / 18.0, r, t), shear, 1e-9 * shear) << k;
    EXPECT_NEAR(projected_critical_scale(plates, 1.0 / 20.0, r, t), compression, 1e-9 * compression) << k;
    EXPECT_NEAR(projected_critical_scale(bending, 1.0 / 18.0, r, t), shear * 39.0 / 20.0, 1e-9 * shear) << k;
  }
}

TEST(PolyhedronBreakage, SplitsConserveVolumeAndMomentAndCutPerpendicularToTheBasePlane) {
  // Thousands of random splits of random hulls by random planes perpendicular to random base
  // planes: the volumes and first moments of the two parts add up to the parent's (1e-12
  // relative), each part lies on its side, and the cut faces are perpendicular to the base plane.
  std::mt19937_64 rng(17);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  int splits = 0;
  for (int k = 0; k < 2000; ++k) {
    const auto pts = random_points(rng, 8 + k % 9, Vec3(0.1, 0.2, -0.3), 0.06);
    const ConvexPolyhedron p = ConvexPolyhedron::convex_hull(pts);
    const MassProperties3 m = mass_properties(p);
    const BasePlane base = BasePlane::from_normal(k % 3 == 0 ? largest_face_normal(p) : Vec3(u(rng), u(rng), u(rng)));
    const Vec2 a = base.coordinates(m.centroid) + 0.01 * Vec2(u(rng), u(rng));
    const Vec2 c = a + Vec2(u(rng), u(rng));
    const auto parts = split_perpendicular(p, base, a, c);
    if (!parts) continue;
    ++splits;
    const MassProperties3 l = mass_properties(parts->first), r = mass_properties(parts->second);
    EXPECT_NEAR(l.volume + r.volume, m.volume, 1e-12 * m.volume) << k;
    EXPECT_LT((l.volume * l.centroid + r.volume * r.centroid - m.volume * m.centroid).norm(), 1e-12 * m.volume) << k;
    const Vec2 d = (c - a).normalized();
    for (const auto& [part, sign] : {std::pair{&parts->first, 1.0}, std::pair{&parts->second, -1.0}}) {
      for (const PolyFace& f : part->faces()) {
        for (const Vec3& x : f.vertices) {
          const Vec2 q = base.coordinates(x) - a;
          EXPECT_GE(sign * (d.x() * q.y() - d.y() * q.x()), -1e-12) << k;  // left / right of a -> c
        }
        if (f.label != 2) continue;
        EXPECT_LT(std::abs(area_vector(f).normalized().dot(base.normal)), 1e-12) << k;
      }
    }
  }
  EXPECT_GT(splits, 1900);
}

TEST(PolyhedronBreakage, WhichPartACornerGoesToIsDecidedByTheExactPredicate) {
  // A block cut along a trace through one corner of its base and passing 1e-14 m beside the
  // opposite corner (a tenth of the 1e-12-of-its-size a tolerance would call "on the plane").
  // CGAL's exact orientation puts that corner into the right part only, bit for bit, and the
  // corner on the trace into both; volume is conserved. With a tolerance the near corner was a
  // corner of both parts.
  constexpr double w = 0.1, h = 0.05;
  const ConvexPolyhedron block = ConvexPolyhedron::extruded(ConvexPolygon::rectangle(w, h), 0.0, 0.04);
  const BasePlane base = BasePlane::from_normal(Vec3::UnitZ());
  const Vec2 lo = block.bounds().lo.head<2>(), hi = block.bounds().hi.head<2>();
  const Vec2 a = lo, c(hi.x(), hi.y() + 2.2e-13 * (hi.y() - lo.y()));
  const auto parts = split_perpendicular(block, base, a, c);
  ASSERT_TRUE(parts.has_value());
  auto has_corner = [](const ConvexPolyhedron& p, const Vec2& q) {
    for (const Vec3& x : p.corner_points())
      if (x.x() == q.x() && x.y() == q.y()) return true;
    return false;
  };
  const Vec2 near = hi;  // right of a -> c by about 1e-14 m
  EXPECT_FALSE(has_corner(parts->first, near));
  EXPECT_TRUE(has_corner(parts->second, near));
  EXPECT_TRUE(has_corner(parts->first, a));  // on the trace: in both
  EXPECT_TRUE(has_corner(parts->second, a));
  const double v = mass_properties(block).volume;
  EXPECT_NEAR(mass_properties(parts->first).volume + mass_properties(parts->second).volume, v, 1e-12 * v);
  EXPECT_NEAR(mass_properties(parts->first).volume, 0.5 * v, 1e-9 * v);
}

TEST(PolyhedronBreakage, AThickBlockBreaksAlongAPlanePerpendicularToItsBasePlane) {
  // A block three times as thick as the box plane's slice (0.12 m along z), loaded as in the
  // shear hand case: its failure trace from the projected search, the split through it: both
  // cut faces are perpendicular to e_b = z and span the whole thickness.
  const ConvexPolyhedron block = ConvexPolyhedron::extruded(ConvexPolygon::rectangle(kW, kH), -0.06, 0.06);
  const BasePlane base = BasePlane::from_normal(Vec3::UnitZ());
  const double thickness = mean_thickness(block, base);
  EXPECT_NEAR(thickness, 0.12, 1e-15);
  const double scale = 1.001 * 3.0 * 2.0 * kC * kH * kT / (1.0 + std::sqrt(1.0 + kMu * kMu));  // 3x thicker
  const std::vector<Load> loads = {{{-0.020, 0.020}, {0.0, -scale}, 0}, {{0.011, -0.020}, {0.0, scale}, 1}};
  const FailureSearch s = find_failure_plane(project_outline(block, base), thickness, loads, hand_case_params(1.0 / 18.0));
  ASSERT_TRUE(s.best.has_value());
  const auto parts = split_perpendicular(block, base, s.best->origin, s.best->end);
  ASSERT_TRUE(parts.has_value());
  for (const ConvexPolyhedron* part : {&parts->first, &parts->second}) {
    int cuts = 0;
    for (const PolyFace& f : part->faces()) {
      if (f.label != 2) continue;
      ++cuts;
      EXPECT_LT(std::abs(area_vector(f).normalized().z()), 1e-15);
      const Aabb3 b = ConvexPolyhedron({f}).bounds();
      EXPECT_NEAR(b.hi.z() - b.lo.z(), 0.12, 1e-15);
    }
    EXPECT_EQ(cuts, 1);
  }
  const double v = mass_properties(block).volume;
  EXPECT_NEAR(mass_properties(parts->first).volume + mass_properties(parts->second).volume, v, 1e-12 * v);
}
