// Geometry of prism mode: mass properties against independent formulas, validity checks,
// clipping, and the exact overlap of two polygons (area, centroid, chord, normal) against hand
// values, finite differences and rigid-motion invariance.
#include <algorithm>
#include <array>
#include <cmath>
#include <vector>

#include <gtest/gtest.h>

#include "shapes.hpp"

#include <Eigen/Geometry>

#include "rubble/error.hpp"
#include "rubble/overlap.hpp"
#include "rubble/polygon.hpp"
#include "rubble/rng.hpp"
#include "rubble/spatial_order.hpp"

using namespace rubble;
using rubble::testing::box;
using rubble::testing::random_convex;

namespace {

// Triangle mass properties from side lengths (Heron; J_c = A (a^2 + b^2 + c^2) / 36).
struct Tri {
  double area;
  Vec2 centroid;
  double polar_about_centroid;
};
Tri triangle(const Vec2& p, const Vec2& q, const Vec2& r) {
  const double a = (q - r).norm(), b = (p - r).norm(), c = (p - q).norm();
  const double s = 0.5 * (a + b + c);
  const double A = std::sqrt(std::max(0.0, s * (s - a) * (s - b) * (s - c)));
  return {A, (p + q + r) / 3.0, A * (a * a + b * b + c * c) / 36.0};
}

}  // namespace

TEST(Polygon, RectangleMassProperties) {
  const ConvexPolygon r = ConvexPolygon::rectangle(0.03, 0.02);
  EXPECT_NEAR(area(r), 0.03 * 0.02, 1e-18);
  EXPECT_NEAR(centroid(r).norm(), 0.0, 1e-16);
  EXPECT_NEAR(polar_moment(r), 0.03 * 0.02 * (0.03 * 0.03 + 0.02 * 0.02) / 12.0, 1e-20);
  const Aabb2 b = bounding_box(translated(r, {1.0, 2.0}));
  EXPECT_DOUBLE_EQ(b.lo.x(), 0.985);
  EXPECT_DOUBLE_EQ(b.hi.y(), 2.01);
}

TEST(Polygon, RandomPolygonsAgainstTriangleDecomposition) {
  Rng rng(7);
  for (int trial = 0; trial < 500; ++trial) {
    const ConvexPolygon p = random_convex(rng, 3 + static_cast<int>(rng.below(12)), 0.05,
                                          Vec2(rng.uniform(-1, 1), rng.uniform(-1, 1)));
    if (p.size() < 3) continue;
    ASSERT_FALSE(validation_error(p).has_value()) << *validation_error(p);
    // Fan from the vertex mean (an interior point), with Heron's formula and the parallel axis
    // theorem: independent of the shoelace sums the library uses.
    Vec2 mean(0, 0);
    for (const Vec2& v : p) mean += v;
    mean /= p.size();
    double A = 0;
    Vec2 c(0, 0);
    std::vector<Tri> tris;
    for (int k = 0; k < p.size(); ++k) {
      tris.push_back(triangle(mean, p[k], p[(k + 1) % p.size()]));
      A += tris.back().area;
      c += tris.back().area * tris.back().centroid;
    }
    c /= A;
    double J = 0;
    for (const Tri& t : tris) J += t.polar_about_centroid + t.area * (t.centroid - c).squaredNorm();
    EXPECT_NEAR(area(p), A, 1e-10 * A);  // Heron is ill-conditioned for thin triangles
    EXPECT_NEAR((centroid(p) - c).norm(), 0.0, 1e-12);
    EXPECT_NEAR(polar_moment(p), J, 1e-9 * J);
  }
}

TEST(Polygon, ValidityChecks) {
  EXPECT_FALSE(validation_error(box(0, 0, 1, 1)).has_value());
  // Clockwise.
  EXPECT_TRUE(validation_error(ConvexPolygon{{0, 0}, {0, 1}, {1, 1}, {1, 0}}).has_value());
  // Not convex.
  EXPECT_TRUE(validation_error(ConvexPolygon{{0, 0}, {2, 0}, {1, 0.2}, {2, 2}, {0, 2}}).has_value());
  // Collinear vertex.
  EXPECT_TRUE(validation_error(ConvexPolygon{{0, 0}, {1, 0}, {2, 0}, {2, 1}}).has_value());
  // Repeated vertex.
  EXPECT_TRUE(validation_error(ConvexPolygon{{0, 0}, {1, 0}, {1, 0}, {1, 1}}).has_value());
  // Too few vertices, non-finite vertex.
  EXPECT_TRUE(validation_error(ConvexPolygon{{0, 0}, {1, 0}}).has_value());
  EXPECT_TRUE(validation_error(ConvexPolygon{{0, 0}, {NAN, 0}, {1, 1}}).has_value());
  // A pentagram's vertex order turns left at every vertex but winds twice.
  ConvexPolygon star;
  for (int k = 0; k < 5; ++k) star.push_back({std::cos(4 * M_PI * k / 5), std::sin(4 * M_PI * k / 5)});
  EXPECT_TRUE(validation_error(star).has_value());
  // Area floor.
  EXPECT_TRUE(validation_error(box(0, 0, 1e-3, 1e-3), 1e-5).has_value());
  EXPECT_THROW(validate(ConvexPolygon{{0, 0}, {0, 1}, {1, 1}}, "test"), Error);
}

TEST(Polygon, ClipByLineSplitsAreaExactly) {
  Rng rng(3);
  for (int trial = 0; trial < 200; ++trial) {
    const ConvexPolygon p = random_convex(rng, 10, 0.04, Vec2(0.1, 0.2));
    if (p.size() < 3) continue;
    const Vec2 point = centroid(p) + Vec2(rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01));
    const double t = rng.uniform(0, 2 * M_PI);
    const Vec2 n(std::cos(t), std::sin(t));
    const ConvexPolygon a = clip_by_halfplane(p, point, n);
    const ConvexPolygon b = clip_by_halfplane(p, point, -n);
    EXPECT_NEAR(area(a) + area(b), area(p), 1e-14);
    for (const Vec2& v : a) EXPECT_LE((v - point).dot(n), 1e-15);
    for (const Vec2& v : b) EXPECT_GE((v - point).dot(n), -1e-15);
  }
  // A line missing the polygon leaves it whole or empty.
  const ConvexPolygon sq = box(0, 0, 1, 1);
  EXPECT_NEAR(area(clip_by_halfplane(sq, {2, 0}, {1, 0})), 1.0, 1e-15);
  EXPECT_TRUE(clip_by_halfplane(sq, {-1, 0}, {1, 0}).empty());
}

TEST(Overlap, AlignedRectanglesAtKnownOffsets) {
  // A = [0, 30] x [0, 20] mm; B = [30 - d, 70 - d] x [5, 25] mm. The overlap is
  // [30 - d, 30] x [5, 20]: area 15 d, centroid (30 - d/2, 12.5). A's boundary inside B runs
  // from the crossing (30, 5) up its right edge and left along its top edge to the crossing
  // (30 - d, 20), so the chord is (-d, 15) and the normal rot_cw(chord) / |chord| = (15, d) / |.|.
  for (double d_mm : {0.01, 0.1, 1.0, 4.0}) {
    const double d = d_mm * 1e-3;
    const ConvexPolygon a = box(0, 0, 0.030, 0.020);
    const ConvexPolygon b = box(0.030 - d, 0.005, 0.070 - d, 0.025);
    const OverlapGeometry g = polygon_overlap(a, b);
    const double chord = std::hypot(0.015, d);
    EXPECT_NEAR(g.area, 0.015 * d, 1e-15 * 0.015);
    EXPECT_NEAR(g.centroid.x(), 0.030 - 0.5 * d, 1e-14);
    EXPECT_NEAR(g.centroid.y(), 0.0125, 1e-14);
    EXPECT_NEAR(g.chord, chord, 1e-14);
    EXPECT_NEAR(g.normal.x(), 0.015 / chord, 1e-12);
    EXPECT_NEAR(g.normal.y(), d / chord, 1e-12);
  }
  // Corner overlap of unit squares by (a, b): area a b, chord (-a, b), normal (b, a) / |.|.
  const double a = 0.1, b = 0.3;
  const OverlapGeometry g = polygon_overlap(box(0, 0, 1, 1), box(1 - a, 1 - b, 2 - a, 2 - b));
  EXPECT_NEAR(g.area, a * b, 1e-15);
  EXPECT_NEAR(g.chord, std::hypot(a, b), 1e-15);
  EXPECT_NEAR(g.normal.x(), b / std::hypot(a, b), 1e-14);
  EXPECT_NEAR(g.normal.y(), a / std::hypot(a, b), 1e-14);
  // Separated boxes: no contact.
  EXPECT_FALSE(polygon_overlap(box(0, 0, 1, 1), box(1.01, 0, 2, 1)).touching());
}

TEST(Overlap, GradientMatchesFiniteDifferences) {
  // Moving B by +h along a direction u changes the overlap area by -(chord n . u) h.
  Rng rng(11);
  int checked = 0;
  for (int trial = 0; trial < 300; ++trial) {
    const ConvexPolygon a = random_convex(rng, 8, 0.02, Vec2(0, 0));
    const ConvexPolygon b0 = random_convex(rng, 8, 0.02, Vec2(0.025, 0.005));
    if (a.size() < 3 || b0.size() < 3) continue;
    const OverlapGeometry g = polygon_overlap(a, b0);
    if (g.area < 1e-7) continue;
    const double h = 1e-8;
    for (const Vec2& u : {Vec2(1, 0), Vec2(0, 1)}) {
      const double up = polygon_overlap(a, translated(b0, h * u)).area;
      const double dn = polygon_overlap(a, translated(b0, -h * u)).area;
      const double fd = (up - dn) / (2 * h);
      EXPECT_NEAR(fd, -g.chord * g.normal.dot(u), 1e-6 * g.chord + 1e-9);
    }
    ++checked;
  }
  EXPECT_GT(checked, 50);
}

TEST(Overlap, InvariantUnderRigidMotionAndSwap) {
  Rng rng(5);
  int checked = 0;
  for (int trial = 0; trial < 300; ++trial) {
    const ConvexPolygon a = random_convex(rng, 7, 0.02, Vec2(0, 0));
    const ConvexPolygon b = random_convex(rng, 7, 0.02, Vec2(0.02, 0.01));
    if (a.size() < 3 || b.size() < 3) continue;
    const OverlapGeometry g = polygon_overlap(a, b);
    if (!g.touching()) continue;
    ++checked;
    const double phi = rng.uniform(0, 2 * M_PI);
    const Vec2 shift(rng.uniform(-1, 1), rng.uniform(-1, 1));
    const OverlapGeometry h = polygon_overlap(transformed(a, shift, phi), transformed(b, shift, phi));
    const Eigen::Rotation2Dd rot(phi);
    EXPECT_NEAR(h.area, g.area, 1e-12 * g.area + 1e-18);
    EXPECT_NEAR(h.chord, g.chord, 1e-10 * g.chord);
    EXPECT_NEAR((h.centroid - (rot * g.centroid + shift)).norm(), 0.0, 1e-12);
    EXPECT_NEAR((h.normal - rot * g.normal).norm(), 0.0, 1e-9);
    // Swapping the bodies flips the normal and keeps everything else.
    const OverlapGeometry s = polygon_overlap(b, a);
    EXPECT_NEAR(s.area, g.area, 1e-12 * g.area + 1e-18);
    EXPECT_NEAR((s.normal + g.normal).norm(), 0.0, 1e-9);
    EXPECT_NEAR((s.centroid - g.centroid).norm(), 0.0, 1e-12);
    // Against the reference clipper.
    EXPECT_NEAR(area(overlap_polygon(a, b)), g.area, 1e-12 * g.area + 1e-18);
  }
  EXPECT_GT(checked, 50);
}

// The remembered separating edge (polygon_overlap with `separator`): along paths that bring two
// polygons into contact and out again (away from near-collinear contact, where the two may
// differ by a round-off sliver), the hinted call returns bit for bit what the plain one does,
// remembers after a miss an edge that truly separates the pair, and keeps it while it
// separates; touching polygons have no strict separator; a stale or out-of-range value costs
// nothing but a test.
TEST(Overlap, ARememberedSeparatingEdgeGivesTheSameResultAndSkipsTheClipping) {
  Rng rng(17);
  long misses = 0, remembered = 0, short_cut = 0, hits = 0;
  // Signed distance * |edge| of p from edge k of q (negative: outside).
  auto outside = [](const ConvexPolygon& q, int k, const ConvexPolygon& p) {
    const Vec2 e = q[(k + 1) % q.size()] - q[k];
    for (int m = 0; m < p.size(); ++m)
      if (!(cross(e, p[m] - q[k]) < 0.0)) return false;
    return true;
  };
  for (int path = 0; path < 200; ++path) {
    const ConvexPolygon a = random_convex(rng, 3 + static_cast<int>(rng.below(8)), 0.02, Vec2(0, 0));
    const ConvexPolygon b0 = random_convex(rng, 3 + static_cast<int>(rng.below(8)), 0.02, Vec2(0, 0));
    if (a.size() < 3 || b0.size() < 3) continue;
    // B passes through A along a line, turning as it goes, in 400 steps.
    const double heading = rng.uniform(0, 2 * M_PI), offset = rng.uniform(-0.02, 0.02);
    const Vec2 u(std::cos(heading), std::sin(heading)), side(-u.y(), u.x());
    const double spin = rng.uniform(-2.0, 2.0);
    std::int8_t separator = 0;
    for (int step = 0; step <= 400; ++step) {
      const double s = -0.06 + 0.12 * step / 400.0;
      const ConvexPolygon b = transformed(b0, s * u + offset * side, spin * s);
      const std::int8_t before = separator;
      const OverlapGeometry plain = polygon_overlap(a, b);
      const OverlapGeometry hinted = polygon_overlap(a.begin(), a.size(), b.begin(), b.size(), separator);
      ASSERT_EQ(hinted.area, plain.area) << "path " << path << " step " << step;
      ASSERT_EQ(hinted.chord, plain.chord);
      ASSERT_EQ(hinted.centroid, plain.centroid);
      ASSERT_EQ(hinted.normal, plain.normal);
      if (plain.touching()) {
        ++hits;
        EXPECT_EQ(separator, 0);
        continue;
      }
      ++misses;
      if (before != 0 && separator == before) ++short_cut;
      if (separator == 0) continue;
      ++remembered;
      // The remembered edge separates the two on its own.
      EXPECT_TRUE(separator > 0 ? outside(b, separator - 1, a) : outside(a, -separator - 1, b))
          << "path " << path << " step " << step << " separator " << int{separator};
    }
  }
  EXPECT_GT(hits, 5000);
  EXPECT_GT(misses, 20000);
  // Disjoint convex polygons always have a separating edge; only touching ones may lack one.
  EXPECT_GT(remembered, 0.99 * static_cast<double>(misses));
  // Most misses follow a miss along a path, and their remembered edge still separates.
  EXPECT_GT(short_cut, 0.9 * static_cast<double>(misses));

  // Stale and out-of-range values: the same answer, then a true separator or none.
  const ConvexPolygon a = box(0, 0, 1, 1), far = box(2, 0, 3, 1), over = box(0.5, 0.5, 1.5, 1.5);
  for (int v : {-127, -5, -4, -1, 1, 4, 5, 127}) {
    auto sep = static_cast<std::int8_t>(v);
    EXPECT_TRUE(polygon_overlap(a.begin(), 4, over.begin(), 4, sep).touching()) << v;
    EXPECT_EQ(sep, 0);
    sep = static_cast<std::int8_t>(v);
    EXPECT_FALSE(polygon_overlap(a.begin(), 4, far.begin(), 4, sep).touching()) << v;
    ASSERT_NE(sep, 0) << v;
    EXPECT_TRUE(sep > 0 ? outside(far, sep - 1, a) : outside(a, -sep - 1, far)) << v;
  }
  // A remembered edge that still separates is kept, not found again: A's right edge (-2) for
  // `far`, where a search from scratch names B's left edge (4).
  std::int8_t kept = -2;
  EXPECT_FALSE(polygon_overlap(a.begin(), 4, far.begin(), 4, kept).touching());
  EXPECT_EQ(kept, -2);
  std::int8_t fresh = 0;
  EXPECT_FALSE(polygon_overlap(a.begin(), 4, far.begin(), 4, fresh).touching());
  EXPECT_EQ(fresh, 4);
  // Sharing an edge is touching, not separated: no edge has the other strictly outside.
  const ConvexPolygon beside = box(1, 0, 2, 1);
  std::int8_t none = 0;
  EXPECT_FALSE(polygon_overlap(a.begin(), 4, beside.begin(), 4, none).touching());
  EXPECT_EQ(none, 0);
  none = -2;  // A's right edge, the shared one
  EXPECT_FALSE(polygon_overlap(a.begin(), 4, beside.begin(), 4, none).touching());
  EXPECT_EQ(none, 0);
}


// ---- spatial order (rubble/spatial_order.hpp) ----------------------------------------------

TEST(SpatialOrder, HilbertIndexIsABijectionWhoseStepsJoinCellsThatShareASide) {
  for (int bits : {1, 2, 3, 5}) {
    const std::uint32_t n = 1u << bits;
    std::vector<std::array<std::uint32_t, 2>> cell_at(std::size_t{n} * n, {n, n});
    for (std::uint32_t x = 0; x < n; ++x)
      for (std::uint32_t y = 0; y < n; ++y) {
        const std::uint64_t d = hilbert_index(x, y, bits);
        ASSERT_LT(d, std::uint64_t{n} * n) << "bits " << bits;
        ASSERT_EQ(cell_at[d][0], n) << "two cells at distance " << d << ", bits " << bits;
        cell_at[d] = {x, y};
      }
    for (std::size_t d = 1; d < cell_at.size(); ++d) {
      const int dx = std::abs(static_cast<int>(cell_at[d][0]) - static_cast<int>(cell_at[d - 1][0]));
      const int dy = std::abs(static_cast<int>(cell_at[d][1]) - static_cast<int>(cell_at[d - 1][1]));
      EXPECT_EQ(dx + dy, 1) << "step " << d << " of the curve of order " << bits;  // a Z-order would jump
    }
    EXPECT_EQ(hilbert_index(0, 0, bits), 0u);
  }
}

TEST(SpatialOrder, ShuffledGridComesBackAsAPathOfNeighbours) {
  // A 16 x 16 lattice of spacing 0.1 m, shuffled: in spatial order every point is a lattice
  // neighbour of the one before, and the first and second halves of the order are each one
  // compact region (no point of one half is surrounded by the other).
  std::vector<Vec2> pts;
  for (int i = 0; i < 16; ++i)
    for (int j = 0; j < 16; ++j) pts.emplace_back(0.1 * i + 0.3, 0.1 * j - 0.7);
  Rng rng(4);
  for (std::size_t k = pts.size() - 1; k > 0; --k)
    std::swap(pts[k], pts[static_cast<std::size_t>(rng.uniform(0.0, static_cast<double>(k + 1))) % (k + 1)]);
  const std::vector<std::size_t> order = spatial_order(pts);
  ASSERT_EQ(order.size(), pts.size());
  std::vector<std::size_t> sorted = order;
  std::sort(sorted.begin(), sorted.end());
  for (std::size_t k = 0; k < sorted.size(); ++k) ASSERT_EQ(sorted[k], k);  // a permutation
  for (std::size_t k = 1; k < order.size(); ++k)
    EXPECT_NEAR((pts[order[k]] - pts[order[k - 1]]).norm(), 0.1, 1e-9) << "step " << k;
  // Lattice edges between the halves: a straight cut of 16 x 16 has 16; a random split ~240.
  int crossing = 0;
  std::vector<int> half(pts.size());
  for (std::size_t k = 0; k < order.size(); ++k) half[order[k]] = k < order.size() / 2 ? 0 : 1;
  for (std::size_t a = 0; a < pts.size(); ++a)
    for (std::size_t b = a + 1; b < pts.size(); ++b)
      if ((pts[a] - pts[b]).norm() < 0.11 && half[a] != half[b]) ++crossing;
  EXPECT_EQ(crossing, 16);
  // Points in one cell (here: all the same) keep their order.
  const std::vector<Vec2> same(5, Vec2(1.0, 2.0));
  const std::vector<std::size_t> kept = spatial_order(same);
  for (std::size_t k = 0; k < kept.size(); ++k) EXPECT_EQ(kept[k], k);
}
