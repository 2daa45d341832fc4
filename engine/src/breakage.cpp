#include "rubble/breakage.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>

#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <fmt/format.h>

#include "rubble/error.hpp"
#include "rubble/params.hpp"

namespace rubble {
namespace {

using Kernel = CGAL::Exact_predicates_inexact_constructions_kernel;
using CgalPoint = Kernel::Point_2;

static_assert(kMaxPolygonVertices <= 32, "edge masks are 32-bit");
using EdgeMask = std::uint32_t;

constexpr long kMaxMeshPoints = 1'000'000;

// Exact sign of cross(b - a, c - a): +1 if c is left of a -> b, -1 right, 0 on the line.
int orientation_exact(const Vec2& a, const Vec2& b, const Vec2& c) {
  return static_cast<int>(
      CGAL::orientation(CgalPoint(a.x(), a.y()), CgalPoint(b.x(), b.y()), CgalPoint(c.x(), c.y())));
}

// The same sign from the differences (dx, dy) = b - a and (qx, qy) = c - a (as computed in
// double from the same a, b, c), with a floating-point filter: the computed cross product
// differs from the exact one by at most ~4 roundings of |dx qy| + |dy qx| (each difference, each
// product and the subtraction round once), so a result above 1e-15 (|dx qy| + |dy qx|) has the
// exact sign. Otherwise (nearly collinear, or magnitudes near underflow) ask the exact predicate.
inline int orientation_filtered(double dx, double dy, double qx, double qy, const Vec2& a,
                                const Vec2& b, const Vec2& c) {
  const double p1 = dx * qy, p2 = dy * qx;
  const double det = p1 - p2, mag = std::abs(p1) + std::abs(p2);
  if (std::abs(det) > 1e-15 * mag && mag > 1e-250) return det > 0.0 ? 1 : -1;
  return orientation_exact(a, b, c);
}

// Interior mesh point m of the edge from v along e split into parts of `step` = 1 / parts: the
// one formula of boundary_mesh and of the search.
inline Vec2 mesh_point(const Vec2& v, const Vec2& e, long m, double step) {
  return v + e * (static_cast<double>(m) * step);
}

// Number of equal parts of an edge of length `len` at spacing `h` (ceil, a ratio within 1e-9
// of an integer counts as that integer).
long edge_parts(double len, double h) {
  const double r = len / h;
  const double k = std::ceil(r - 1e-9 * std::max(1.0, r));
  return std::max(1L, static_cast<long>(k));
}

void build_mesh(const ConvexPolygon& omega, double spacing, std::vector<Vec2>& pts) {
  if (!(spacing > 0.0) || !std::isfinite(spacing)) {
    throw Error(ErrorCode::invalid_input,
                fmt::format("boundary mesh spacing = {} m must be positive and finite", spacing));
  }
  const int n = omega.size();
  long total = 0;
  for (int k = 0; k < n; ++k) total += edge_parts((omega[(k + 1) % n] - omega[k]).norm(), spacing);
  if (total > kMaxMeshPoints) {
    throw Error(ErrorCode::invalid_input,
                fmt::format("boundary mesh spacing = {} m gives {} mesh points (at most {})",
                            spacing, total, kMaxMeshPoints));
  }
  pts.clear();
  for (int k = 0; k < n; ++k) {
    const Vec2& v = omega[k];
    const Vec2 e = omega[(k + 1) % n] - v;
    const long parts = edge_parts(e.norm(), spacing);
    const double step = 1.0 / static_cast<double>(parts);
    pts.push_back(v);
    for (long m = 1; m < parts; ++m) pts.push_back(mesh_point(v, e, m, step));
  }
}

// F of one part from its force sum `f`, the unnormalised direction d = K - O, the normal into
// the part `nrm` (|nrm| = |d|) and inv = 1 / (|d|^2 t):  tau = f.d inv, sigma = -f.nrm inv.
struct PartResult {
  double tau, sigma, failure;
};
inline PartResult part_failure(const Vec2& f, const Vec2& d, const Vec2& nrm, double inv,
                               double c, double mu) {
  const double tau = f.dot(d) * inv;
  const double sigma = -f.dot(nrm) * inv;
  return {tau, sigma, std::abs(tau) - (c + mu * sigma)};
}

// A failing line waiting for its admissibility check.
struct Failing {
  double failure;
  int load, mesh;
  int side;
  double tau, sigma;
  Vec2 end;
};

// Whether a ring's smallest width (the least extent across any edge's normal) is below `limit`,
// m: stops at the first edge across which the ring is thinner.
bool ring_thinner_than(const Vec2* v, int n, double limit) {
  for (int k = 0; k < n; ++k) {
    const Vec2 e = v[(k + 1) % n] - v[k];
    const double len = e.norm();
    if (!(len > 0.0)) continue;
    const double bound = limit * len;
    double extent = 0.0;
    for (int q = 0; q < n; ++q) extent = std::max(extent, std::abs(cross(e, v[q] - v[k])));
    if (extent < bound) return true;
  }
  return false;
}

// Smallest width of a convex ring, m.
double ring_width(const Vec2* v, int n) {
  double width = std::numeric_limits<double>::infinity();
  for (int k = 0; k < n; ++k) {
    const Vec2 e = v[(k + 1) % n] - v[k];
    const double len = e.norm();
    if (!(len > 0.0)) continue;
    double extent = 0.0;
    for (int q = 0; q < n; ++q) extent = std::max(extent, std::abs(cross(e, v[q] - v[k])));
    width = std::min(width, extent / len);
  }
  return std::isfinite(width) ? width : 0.0;
}

double ring_area(const Vec2* v, int n) {
  double twice = 0.0;
  for (int k = 0; k < n; ++k) twice += cross(v[k], v[(k + 1) % n]);
  return 0.5 * twice;
}

// The sliver test of a failing line: whether one of the two parts of a convex polygon cut by the
// infinite line through a and b has an area below `min_area` (m^2) or is narrower than
// `min_width` (m), measured in plain floating point (no polygon is built). It is a filter only
// (the thresholds are a hair below the model's): split_polygon, with exact signs, decides on the
// lines it passes. The areas first: most failing lines are corner chips, slivers by area, and
// need no widths.
bool cuts_sliver(const ConvexPolygon& omega, const Vec2& a, const Vec2& b, double min_area,
                 double min_width) {
  const Vec2 d = b - a;
  const int n = omega.size();
  std::array<Vec2, 2 * kMaxPolygonVertices + 2> left, right;  // (Eigen: not zeroed)
  int nl = 0, nr = 0;
  for (int k = 0; k < n; ++k) {
    const Vec2 v = omega[k] - a, u = omega[(k + 1) % n] - a;
    const double sv = cross(d, v), su = cross(d, u);
    if (sv >= 0.0) left[static_cast<std::size_t>(nl++)] = v;
    if (sv <= 0.0) right[static_cast<std::size_t>(nr++)] = v;
    if ((sv > 0.0 && su < 0.0) || (sv < 0.0 && su > 0.0)) {
      const Vec2 x = v + (sv / (sv - su)) * (u - v);
      left[static_cast<std::size_t>(nl++)] = x;
      right[static_cast<std::size_t>(nr++)] = x;
    }
  }
  if (nl < 3 || nr < 3) return 0.0 < min_area || 0.0 < min_width;  // a part without area or width
  if (ring_area(left.data(), nl) < min_area || ring_area(right.data(), nr) < min_area) return true;
  return ring_thinner_than(left.data(), nl, min_width) || ring_thinner_than(right.data(), nr, min_width);
}

// The corner rule (docs/engine.md, "Breakage"). A line through O and a point
// K = V + s b of edge B, at distance s from B's vertex V, that crosses the edge A on the other
// side of V at O' = V + x a (a, b unit vectors from V along A and B, theta the angle between
// them) cuts off the triangle V O' K, whose smallest width is at most its altitude from O',
// x sin(theta), and whose area is x s sin(theta) / 2. With O at (p, delta) in the frame of A
// (delta its distance from A's line, into Omega), x(s) = s q / (s sin(theta) - delta),
// q = p sin(theta) - delta cos(theta), for s sin(theta) > delta: x is monotonic in s, and the
// area s^2 q sin(theta) / (2 (s sin(theta) - delta)) has no maximum inside [s_a, s_b]. So if
// x lies on A at both ends, every line to the points of B between s_a and s_b crosses A, and
// if x sin(theta) is below the minimum width at both ends, or the area at both ends below the minimum
// area, every one of them cuts a sliver (with margins far above the rounding of these few
// operations and of the exact split's snapping, 1e-9 of the perimeter).
// v: the corner V; a, b: unit vectors from V along A and B; a_len: |A|, m; delta: O's distance
// from A's line, into Omega, m; [s_a, s_b]: the points' distances from V along B, m, s_a > 0.
bool corner_rule(const Vec2& v, const Vec2& a, double a_len, const Vec2& b, double delta,
                 const Vec2& o, double s_a, double s_b, double min_area, double min_width) {
  const double sin_t = std::abs(cross(a, b)), cos_t = a.dot(b);
  if (!(sin_t > 1e-6) || !(s_a > 0.0) || !(s_b >= s_a)) return false;
  const double p_along = (o - v).dot(a);
  const double q = p_along * sin_t - delta * cos_t;
  const double rise = s_a * sin_t - delta;  // K's height above A's line less O's, at s_a
  if (!(q > 0.0) || !(rise > 1e-6 * s_a * sin_t)) return false;
  // x(s) is monotonic (decreasing for delta > 0, increasing for a point a hair outside A's
  // line), so its largest value is at one end.
  const double x_a = s_a * q / rise, x_b = s_b * q / (s_b * sin_t - delta);
  const double x_max = std::max(x_a, x_b);
  if (!(x_max <= (1.0 - 1e-6) * a_len)) return false;  // O' on A, short of its far end
  if (x_max * sin_t < (1.0 - 1e-5) * min_width) return true;
  const double area_a = 0.5 * x_a * s_a * sin_t, area_b = 0.5 * x_b * s_b * sin_t;
  return std::max(area_a, area_b) < (1.0 - 1e-5) * min_area;
}

// One edge of Omega as the search walks its mesh points on the fly (the same points, in the same
// order and bit for bit, as boundary_mesh).
struct MeshEdge {  // trivial: the search fills the edges it uses, nothing is zeroed per call
  Vec2 start;   // vertex k: mesh point `base`
  Vec2 along;   // vertex k+1 - vertex k
  long parts;   // equal parts; interior points base + 1 .. base + parts - 1
  double a2;    // |along|^2
  double len;   // |along|
  double scale; // parts / a2: a parameter along the edge in units of the spacing
  double step;  // 1 / parts
  long base;    // mesh index of the start vertex
};

// The loads other than the current origin, relative to it, structure-of-arrays on the stack.
constexpr std::size_t kStackLoads = 32;

}  // namespace

double polygon_width(const ConvexPolygon& p) { return ring_width(p.begin(), p.size()); }

bool corner_cut_is_sliver(const ConvexPolygon& omega, const Vec2& o, int edge, double s_a, double s_b,
                          double min_area, double min_width) {
  const int n = omega.size();
  if (n < 3 || edge < 0 || edge >= n) {
    throw Error(ErrorCode::invalid_input, fmt::format("edge {} is outside [0, {})", edge, n));
  }
  const Vec2 start = omega[edge], end = omega[(edge + 1) % n];
  const double len = (end - start).norm();
  if (!(len > 0.0) || !(s_a > 0.0) || !(s_b < len)) return false;
  const Vec2 b = (end - start) / len;
  // O on the edge's own line: its "lines" to the edge run along it (the search skips such edges).
  if (!(std::abs(cross(b, o - start)) > 1e-9 * longest_edge(omega))) return false;
  const Vec2 prev = omega[(edge + n - 1) % n], next = omega[(edge + 2) % n];
  const double prev_len = (start - prev).norm(), next_len = (next - end).norm();
  return (prev_len > 0.0 && corner_rule(start, (prev - start) / prev_len, prev_len, b,
                                        cross(start - prev, o - prev) / prev_len, o, s_a, s_b,
                                        min_area, min_width)) ||
         (next_len > 0.0 && corner_rule(end, (next - end) / next_len, next_len, Vec2(-b),
                                        cross(next - end, o - end) / next_len, o, len - s_b,
                                        len - s_a, min_area, min_width));
}

std::vector<Vec2> boundary_mesh(const ConvexPolygon& omega, double spacing) {
  std::vector<Vec2> pts;
  build_mesh(omega, spacing, pts);
  return pts;
}

CandidatePlane evaluate_candidate(std::span<const Load> loads, int origin_load, const Vec2& end,
                                  int side, double thickness, const BreakageParams& p) {
  if (origin_load < 0 || static_cast<std::size_t>(origin_load) >= loads.size()) {
    throw Error(ErrorCode::invalid_input,
                fmt::format("origin load index {} is outside [0, {})", origin_load, loads.size()));
  }
  if (side != 1 && side != -1) {
    throw Error(ErrorCode::invalid_input, fmt::format("side = {} must be +1 or -1", side));
  }
  require_positive("thickness", thickness, "m");
  const Load& o = loads[static_cast<std::size_t>(origin_load)];
  const Vec2 d = end - o.point;
  Vec2 f = o.force;
  for (std::size_t k = 0; k < loads.size(); ++k) {
    if (static_cast<int>(k) == origin_load) continue;
    const Vec2 q = loads[k].point - o.point;
    const int s = orientation_filtered(d.x(), d.y(), q.x(), q.y(), o.point, end, loads[k].point);
    if (s == side || s == 0) f += loads[k].force;
  }
  const Vec2 nrm = static_cast<double>(side) * perp(d);
  const double inv = 1.0 / (d.squaredNorm() * thickness);
  const PartResult r = part_failure(f, d, nrm, inv, p.internal_cohesion, p.internal_friction);
  CandidatePlane c;
  c.origin = o.point;
  c.end = end;
  c.contact = o.contact;
  c.load = origin_load;
  c.side = side;
  c.shear_stress = r.tau;
  c.normal_stress = r.sigma;
  c.failure = r.failure;
  return c;
}

double longest_failing_line(double sum_of_magnitudes, double resultant, double thickness,
                            const BreakageParams& p) noexcept {
  const double c = p.internal_cohesion, mu = p.internal_friction;
  const double bound = 0.5 * (sum_of_magnitudes + resultant);
  return c > 0.0 ? (1.0 + 1e-12) * std::sqrt(1.0 + mu * mu) * bound / (c * thickness)
                 : std::numeric_limits<double>::infinity();
}

FailureSearch find_failure_plane(const ConvexPolygon& omega, double thickness,
                                 std::span<const Load> loads, const BreakageParams& p,
                                 const FragmentPredicate& admissible, double original_width) {
  FailureSearch out;
  if (!p.enabled() || loads.size() < 2) return out;
  if (!(thickness > 0.0) || !std::isfinite(thickness)) require_positive("thickness", thickness, "m");

  const double c = p.internal_cohesion, mu = p.internal_friction;
  double total = 0.0;     // S = sum |f_i|, N
  Vec2 resultant(0.0, 0.0);  // R = sum f_i, N
  for (const Load& l : loads) {
    if (!l.point.allFinite() || !l.force.allFinite()) {
      throw Error(ErrorCode::numerical_blowup,
                  fmt::format("breakage check: load of contact {} is not finite (point ({}, {}) m, "
                              "force ({}, {}) N)",
                              l.contact, l.point.x(), l.point.y(), l.force.x(), l.force.y()));
    }
    total += l.force.norm();
    resultant += l.force;
  }
  const double w = longest_edge(omega);
  const double min_line = p.min_line_fraction * w;
  const double min_line2 = min_line * min_line;
  // The force bound. A part's force is f_O + (loads in it) = R - (loads only in the other part),
  // so |f_part| <= min(|f_O| + S_part, |R| + S_other) <= (S + |R|) / 2, and
  // |f_s| + mu f_n <= sqrt(1 + mu^2) |f_part|: a line longer than L_crit has F < 0.
  const double l_crit = longest_failing_line(total, resultant.norm(), thickness, p);
  if (!(l_crit >= min_line) || total == 0.0) return out;  // nothing can fail: no work
  const double l_crit2 = l_crit * l_crit;

  // The boundary mesh, walked edge by edge (no storage).
  const int ne = omega.size();
  std::array<MeshEdge, kMaxPolygonVertices> edges;  // (not zeroed: every used edge is set below)
  const double spacing = p.mesh_spacing * w;
  if (!(spacing > 0.0)) {
    throw Error(ErrorCode::invalid_input,
                fmt::format("boundary mesh spacing = {} m must be positive", spacing));
  }
  long mesh_points = 0;
  for (int k = 0; k < ne; ++k) {
    MeshEdge& e = edges[static_cast<std::size_t>(k)];
    e.start = omega[k];
    e.along = omega[k + 1 == ne ? 0 : k + 1] - omega[k];
    e.a2 = e.along.squaredNorm();
    e.len = std::sqrt(e.a2);  // (= along.norm(), bit for bit)
    e.parts = edge_parts(e.len, spacing);
    e.scale = static_cast<double>(e.parts) / e.a2;
    e.step = 1.0 / static_cast<double>(e.parts);
    e.base = mesh_points;
    mesh_points += e.parts;
  }
  if (mesh_points > kMaxMeshPoints) {
    throw Error(ErrorCode::invalid_input,
                fmt::format("mesh_spacing = {} gives {} mesh points (at most {})", p.mesh_spacing,
                            mesh_points, kMaxMeshPoints));
  }

  const std::size_t n = loads.size();
  const double band = p.boundary_band_fraction * w;
  std::array<double, kMaxPolygonVertices> h_edge;  // cross(edge, O - start) of each edge, per origin
  // Not zeroed (this runs for every loaded particle on every check): entries 0 .. others - 1
  // are written before they are read.
  std::array<double, kStackLoads> qx_s, qy_s, fx_s, fy_s;
  std::array<const Vec2*, kStackLoads> pt_s;
  std::vector<double> qx_h, qy_h, fx_h, fy_h;
  std::vector<const Vec2*> pt_h;
  double *qx = qx_s.data(), *qy = qy_s.data(), *fx = fx_s.data(), *fy = fy_s.data();
  const Vec2** pt = pt_s.data();
  if (n - 1 > kStackLoads) {  // many contacts: heap buffers, once per call
    qx_h.resize(n);
    qy_h.resize(n);
    fx_h.resize(n);
    fy_h.resize(n);
    pt_h.resize(n);
    qx = qx_h.data(), qy = qy_h.data(), fx = fx_h.data(), fy = fy_h.data(), pt = pt_h.data();
  }

  std::vector<Failing> failing;  // allocates only when something fails
  // The sliver filter's thresholds, computed at the first failing line (most searches find none).
  // The filter lets borderline values through to the exact decision on the split.
  double min_area = 0.0, min_width = 0.0, sliver_filter = -1.0, width_filter = -1.0;
  auto sliver_thresholds = [&] {
    min_area = p.min_fragment_area_fraction * area(omega);
    min_width = p.min_fragment_width_fraction * (original_width > 0.0 ? original_width : w);
    sliver_filter = min_area * (1.0 - 1e-6);
    width_filter = min_width * (1.0 - 1e-6);
  };
  // The candidate of largest G / |d|^2 (for max_failure), and the G / |d|^2 above which F may
  // reach 0 (a hair below c t: the decision itself is made on F).
  double top_g = -std::numeric_limits<double>::infinity(), top_len2 = 1.0;
  Vec2 top_f(0.0, 0.0), top_d(0.0, 0.0);
  int top_side = 0;
  const double fail_g = c * thickness * (1.0 - 1e-9);
  // The corner rule for points m_a .. m_b of edge k (interior points, 1 <= m_a <= m_b < parts),
  // tried at both of its ends (corner_cut_is_sliver, with the edges' lengths and O's distances
  // from their lines already at hand).
  auto corner_slivers = [&](int k, const Vec2& o, long m_a, long m_b) {
    if (sliver_filter < 0.0) sliver_thresholds();
    const MeshEdge& e = edges[static_cast<std::size_t>(k)];
    if (!(e.len > 0.0)) return false;
    const double s_m_a = static_cast<double>(m_a) * e.step * e.len;
    const double s_m_b = static_cast<double>(m_b) * e.step * e.len;
    const int kp = k == 0 ? ne - 1 : k - 1, kn = k + 1 == ne ? 0 : k + 1;
    const MeshEdge& prev = edges[static_cast<std::size_t>(kp)];
    const MeshEdge& next = edges[static_cast<std::size_t>(kn)];
    const Vec2 b = e.along / e.len;
    return (prev.len > 0.0 &&
            corner_rule(e.start, Vec2(-prev.along / prev.len), prev.len, b,
                        h_edge[static_cast<std::size_t>(kp)] / prev.len, o, s_m_a, s_m_b, min_area,
                        min_width)) ||
           (next.len > 0.0 &&
            corner_rule(next.start, next.along / next.len, next.len, Vec2(-b),
                        h_edge[static_cast<std::size_t>(kn)] / next.len, o, e.len - s_m_b,
                        e.len - s_m_a, min_area, min_width));
  };
  for (std::size_t i = 0; i < n; ++i) {
    if (!loads[i].origin) continue;
    const Vec2 o = loads[i].point;
    const double fox = loads[i].force.x(), foy = loads[i].force.y();
    // The other loads relative to O, gathered at the first line that is evaluated (about half
    // of the origins of a loaded particle have none within L_crit).
    std::size_t others = 0;
    bool gathered = false;
    auto gather_others = [&] {
      for (std::size_t k = 0; k < n; ++k) {
        if (k == i) continue;
        const Vec2 q = loads[k].point - o;
        qx[others] = q.x();
        qy[others] = q.y();
        fx[others] = loads[k].force.x();
        fy[others] = loads[k].force.y();
        pt[others] = &loads[k].point;
        ++others;
      }
      gathered = true;
    };
    // Edges whose supporting line passes within `band` of O, and those beyond L_crit of O.
    EdgeMask on_edges = 0, far_edges = 0;
    const double reach = l_crit + 1e-12 * (std::abs(o.x()) + std::abs(o.y()) + w);
    const double reach2 = reach * reach;
    for (int k = 0; k < ne; ++k) {
      const MeshEdge& e = edges[static_cast<std::size_t>(k)];
      const double h = cross(e.along, o - e.start);  // distance * |e|
      h_edge[static_cast<std::size_t>(k)] = h;
      if (h * h <= band * band * e.a2) on_edges |= EdgeMask{1} << k;
      // The edge's line farther from O than L_crit (plus the mesh points' rounding): none of
      // its points is within L_crit.
      if (!(h * h <= reach2 * e.a2)) far_edges |= EdgeMask{1} << k;
    }
    for (int k = 0; k < ne; ++k) {
      if (((on_edges | far_edges) >> k) & 1U) continue;  // along O's edge, or out of reach
      const bool on_prev = (on_edges >> (k == 0 ? ne - 1 : k - 1)) & 1U;  // its start vertex does too
      const MeshEdge& e = edges[static_cast<std::size_t>(k)];
      // Mesh points of this edge within L_crit of O: s in [s_lo, s_hi] along the edge, in units
      // of the spacing (widened: the exact length test below decides).
      long m_lo = 0, m_hi = e.parts - 1;
      if (std::isfinite(l_crit2)) {
        // |w0 + s e|^2 = L_crit^2 at s = (-b1 -+ sqrt(disc)) / a2, with disc = a2 L_crit^2 - h^2
        // (Lagrange's identity: a2 |w0|^2 - b1^2 = h^2); near tangency disc may round below 0.
        if (!(e.a2 > 0.0)) continue;
        const double h = h_edge[static_cast<std::size_t>(k)];
        const double b1 = e.along.dot(e.start - o);
        const double sq = std::sqrt(std::max(0.0, e.a2 * l_crit2 - h * h));
        const double parts = static_cast<double>(e.parts);
        const double s_lo = (-b1 - sq) * e.scale, s_hi = (-b1 + sq) * e.scale;
        // Widened against the rounding of s and of the mesh points: near tangency (disc ~ 0) an
        // error of ~1e-16 a2 L_crit^2 in disc moves s by ~1e-8 L_crit |e| / a2 parts; the margin
        // is 100 times that, and a hair more. (A line near L_crit long cannot fail: L_crit is
        // raised by 1e-12. The exact length test below decides which lines are evaluated.)
        const double margin = 1e-6 * (parts + (std::abs(b1) + l_crit * e.len) * e.scale) + 1e-6;
        if (s_hi < -margin || s_lo > parts + margin) continue;
        m_lo = std::max(m_lo, static_cast<long>(std::ceil(std::max(s_lo - margin, -1.0))));
        m_hi = std::min(m_hi, static_cast<long>(std::floor(std::min(s_hi + margin, parts + 1.0))));
      }
      // The corner rule: the lines to this edge's interior points that are proven to cut a
      // sliver off one of its corners are not evaluated (admissibility before F).
      if (m_hi >= std::max(m_lo, 1L) && corner_slivers(k, o, std::max(m_lo, 1L), m_hi)) {
        for (long m = std::max(m_lo, 1L); m <= m_hi; ++m) {  // (counted as the loop below would)
          const Vec2 kj = mesh_point(e.start, e.along, m, e.step);
          const double dx = kj.x() - o.x(), dy = kj.y() - o.y();
          const double len2 = dx * dx + dy * dy;
          out.corner_slivers += len2 >= min_line2 && len2 <= l_crit2;
        }
        if (m_lo > 0) continue;
        m_hi = 0;  // the start vertex only
      }
      for (long m = m_lo; m <= m_hi; ++m) {
        if (m == 0 && on_prev) continue;
        const Vec2 kj = m == 0 ? e.start : mesh_point(e.start, e.along, m, e.step);
        const double dx = kj.x() - o.x(), dy = kj.y() - o.y();
        const double len2 = dx * dx + dy * dy;
        if (len2 < min_line2 || len2 > l_crit2) continue;
        if (!gathered) gather_others();
        // Partition: closed parts, a load on the line belongs to both (like O_i itself).
        // Branch-free over the loads with the floating-point filter of orientation_filtered;
        // if any sign is uncertain, the whole partition is redone with the exact predicate.
        double lx = fox, ly = foy, rx = fox, ry = foy;
        bool uncertain = false;
        for (std::size_t q = 0; q < others; ++q) {
          const double p1 = dx * qy[q], p2 = dy * qx[q];
          const double det = p1 - p2, mag = std::abs(p1) + std::abs(p2);
          uncertain |= !(std::abs(det) > 1e-15 * mag && mag > 1e-250);
          const double in_left = det >= 0.0 ? 1.0 : 0.0, in_right = det <= 0.0 ? 1.0 : 0.0;
          lx += in_left * fx[q];
          ly += in_left * fy[q];
          rx += in_right * fx[q];
          ry += in_right * fy[q];
        }
        if (uncertain) {
          lx = rx = fox;
          ly = ry = foy;
          for (std::size_t q = 0; q < others; ++q) {
            const int side = orientation_filtered(dx, dy, qx[q], qy[q], o, kj, *pt[q]);
            if (side >= 0) lx += fx[q], ly += fy[q];
            if (side <= 0) rx += fx[q], ry += fy[q];
          }
        }
        // G = (|tau| - mu sigma) |d|^2 t = |f.d| + mu f.nrm, nrm = +-perp(d) = +-(-dy, dx): no
        // division. F = G / (|d|^2 t) - c is increasing in G / |d|^2.
        const double gl = std::abs(lx * dx + ly * dy) + mu * (ly * dx - lx * dy);
        const double gr = std::abs(rx * dx + ry * dy) - mu * (ry * dx - rx * dy);
        ++out.evaluated;
        const bool left_wins = gl >= gr;
        const double g = left_wins ? gl : gr;
        if (g * top_len2 > top_g * len2) {  // the largest G / |d|^2 so far
          top_g = g;
          top_len2 = len2;
          top_f = left_wins ? Vec2(lx, ly) : Vec2(rx, ry);
          top_d = Vec2(dx, dy);
          top_side = left_wins ? 1 : -1;
        }
        if (g >= fail_g * len2) {  // may fail: F exactly, as evaluate_candidate does
          const Vec2 d(dx, dy);
          const double inv = 1.0 / (len2 * thickness);
          const int side = left_wins ? 1 : -1;
          const PartResult r = part_failure(left_wins ? Vec2(lx, ly) : Vec2(rx, ry), d,
                                            static_cast<double>(side) * perp(d), inv, c, mu);
          if (r.failure >= 0.0) {
            out.max_failure = std::max(out.max_failure, r.failure);
            // Admissibility before F: a line that would cut a sliver (too small, or too thin to
            // stay a body of its own under contact overlaps) is no candidate at all.
            if (sliver_filter < 0.0) sliver_thresholds();
            if (cuts_sliver(omega, o, kj, sliver_filter, width_filter)) {
              ++out.slivers;
            } else {
              failing.push_back(
                  {r.failure, static_cast<int>(i), static_cast<int>(e.base + m), side, r.tau, r.sigma, kj});
            }
          }
        }
      }
    }
  }
  if (top_side != 0) {
    const double inv = 1.0 / (top_d.squaredNorm() * thickness);
    const PartResult r = part_failure(top_f, top_d, static_cast<double>(top_side) * perp(top_d),
                                      inv, c, mu);
    out.max_failure = std::max(out.max_failure, r.failure);
  }
  out.skipped = static_cast<long>(n) * mesh_points - out.evaluated;
  out.admissible_failing = static_cast<long>(failing.size());
  if (failing.empty()) return out;  // (else the thresholds above were computed)

  // Decreasing F; ties by load, then mesh index (the loop order), so the result is reproducible.
  // The sliver filter has removed the slivers, so the first candidate is almost always the
  // answer; the others are tried only when the exact split or the caller refuses it.
  std::sort(failing.begin(), failing.end(), [](const Failing& a, const Failing& b) {
    if (a.failure != b.failure) return a.failure > b.failure;
    if (a.load != b.load) return a.load < b.load;
    return a.mesh < b.mesh;
  });
  for (const Failing& cand : failing) {
    const Load& o = loads[static_cast<std::size_t>(cand.load)];
    auto parts = split_polygon(omega, o.point, cand.end, min_area);
    // The filter let a borderline line through; the exact split decides. A part too small or
    // too thin makes the line a sliver after all (no candidate, like the filter's slivers); a
    // split that is degenerate for another reason, or that the caller refuses, is a refusal.
    const bool sliver =
        parts ? polygon_width(parts->first) < min_width || polygon_width(parts->second) < min_width
              : split_polygon(omega, o.point, cand.end, 0.0).has_value();  // valid but for its area
    if (sliver) {
      ++out.slivers;
      continue;
    }
    if (!parts || (admissible && !admissible(parts->first, parts->second))) {
      ++out.rejected;
      continue;
    }
    CandidatePlane best;
    best.origin = o.point;
    best.end = cand.end;
    best.contact = o.contact;
    best.load = cand.load;
    best.mesh_point = cand.mesh;
    best.side = cand.side;
    best.shear_stress = cand.tau;
    best.normal_stress = cand.sigma;
    best.failure = cand.failure;
    out.best = best;
    out.fragments = std::move(parts);
    break;
  }
  return out;
}

std::optional<std::pair<ConvexPolygon, ConvexPolygon>> split_polygon(const ConvexPolygon& p,
                                                                     const Vec2& a, const Vec2& b,
                                                                     double min_area) {
  const int n = p.size();
  if (n < 3 || n > kMaxPolygonVertices || a == b) return std::nullopt;
  if (!a.allFinite() || !b.allFinite()) return std::nullopt;

  std::array<int, kMaxPolygonVertices> side{};
  std::array<double, kMaxPolygonVertices> dist{};  // cross(b - a, v - a): for crossing points
  const Vec2 ab = b - a;
  int left_count = 0, right_count = 0;
  for (int k = 0; k < n; ++k) {
    const auto ku = static_cast<std::size_t>(k);
    side[ku] = orientation_exact(a, b, p[k]);
    dist[ku] = cross(ab, p[k] - a);
    left_count += side[ku] > 0;
    right_count += side[ku] < 0;
  }
  if (left_count == 0 || right_count == 0) return std::nullopt;  // the line misses the interior

  // Crossings closer than this to a vertex snap to it (m).
  const double tol = 1e-9 * perimeter(p);
  constexpr int kCap = 2 * kMaxPolygonVertices + 2;
  std::array<Vec2, kCap> left{}, right{};
  int nl = 0, nr = 0;
  // A snapped crossing repeats its vertex exactly: drop exact repeats (only those, so that the
  // parts keep every parent vertex and tile the parent).
  auto push = [](std::array<Vec2, kCap>& part, int& count, const Vec2& v) {
    if (count > 0 && v == part[static_cast<std::size_t>(count - 1)]) return;
    part[static_cast<std::size_t>(count++)] = v;
  };
  for (int k = 0; k < n; ++k) {
    const int k1 = (k + 1) % n;
    const auto ku = static_cast<std::size_t>(k), k1u = static_cast<std::size_t>(k1);
    const Vec2& v = p[k];
    const Vec2& u = p[k1];
    if (side[ku] >= 0) push(left, nl, v);
    if (side[ku] <= 0) push(right, nr, v);
    if (side[ku] * side[k1u] < 0) {
      // One crossing point per edge, shared by both parts. Interpolate from the nearer end.
      // (The exact signs differ; the double distances may not, near the line: then t = 1/2
      // and the snapping below decides.)
      const double den = dist[ku] - dist[k1u];
      double t = den != 0.0 ? dist[ku] / den : 0.5;        // from v
      double t1 = den != 0.0 ? -dist[k1u] / den : 0.5;     // from u, = 1 - t
      if (!std::isfinite(t) || !std::isfinite(t1)) t = t1 = 0.5;
      t = std::clamp(t, 0.0, 1.0);
      t1 = std::clamp(t1, 0.0, 1.0);
      Vec2 x = t <= 0.5 ? Vec2(v + t * (u - v)) : Vec2(u + t1 * (v - u));
      if ((x - v).norm() <= tol) {
        x = v;
      } else if ((x - u).norm() <= tol) {
        x = u;
      }
      push(left, nl, x);
      push(right, nr, x);
    }
  }
  // Close the ring: the last point may repeat the first.
  if (nl > 1 && left[static_cast<std::size_t>(nl - 1)] == left[0]) --nl;
  if (nr > 1 && right[static_cast<std::size_t>(nr - 1)] == right[0]) --nr;
  if (nl < 3 || nr < 3 || nl > kMaxPolygonVertices || nr > kMaxPolygonVertices) return std::nullopt;

  ConvexPolygon pl(left.begin(), left.begin() + nl);
  ConvexPolygon pr(right.begin(), right.begin() + nr);
  if (validation_error(pl, min_area) || validation_error(pr, min_area)) return std::nullopt;
  return std::make_pair(std::move(pl), std::move(pr));
}

}  // namespace rubble
