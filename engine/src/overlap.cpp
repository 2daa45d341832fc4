#include "rubble/overlap.hpp"

#include <cmath>

namespace rubble {
namespace {

// Work buffer of the clipper: a point and the label of the edge that starts at it
// (0: the edge lies on A's boundary, 1: on B's boundary).
constexpr int kClipCapacity = 2 * kMaxPolygonVertices + 4;
struct ClipBuffer {
  Vec2 p[kClipCapacity];
  unsigned char label[kClipCapacity];
  int n = 0;
};

// Clip `in` by the half-plane left of the directed line a -> b (cross(b - a, x - a) >= 0).
// Coordinates are relative to a common local origin. Returns 0 when the half-plane holds all
// of `in` (nothing written: the caller keeps `in`), 1 when `out` holds the clipped polygon
// (possibly with fewer than three vertices: no overlap).
inline int clip(const ClipBuffer& in, const Vec2& a, const Vec2& b, ClipBuffer& out) noexcept {
  const Vec2 e = b - a;
  const int n = in.n;
  double d[kClipCapacity];
  bool all_inside = true;
  for (int k = 0; k < n; ++k) {
    d[k] = cross(e, in.p[k] - a);
    all_inside = all_inside && d[k] >= 0.0;
  }
  if (all_inside) return 0;
  out.n = 0;
  double ds = d[n - 1];
  for (int k = 0; k < n; ++k) {
    // The edge from s = in.p[k-1] to in.p[k], labelled in.label[k-1].
    const int ks = (k == 0) ? n - 1 : k - 1;
    const Vec2& s = in.p[ks];
    const Vec2& t = in.p[k];
    const double dt = d[k];
    const unsigned char ls = in.label[ks];
    if (ds >= 0.0) {
      out.p[out.n] = s;
      out.label[out.n++] = ls;
      if (dt < 0.0) {  // leaving: the boundary continues along the clip line (B)
        const double u = ds / (ds - dt);
        out.p[out.n] = s + u * (t - s);
        out.label[out.n++] = 1;
      }
    } else if (dt >= 0.0) {  // entering: from the crossing on, the boundary is s -> t again
      const double u = ds / (ds - dt);
      out.p[out.n] = s + u * (t - s);
      out.label[out.n++] = ls;
    }
    ds = dt;
  }
  return 1;
}

// True when every vertex of p lies strictly outside (right of) edge k of q, in coordinates
// relative to o (as the clipper computes them).
inline bool edge_separates(const Vec2* q, int nq, int k, const Vec2* p, int np, const Vec2& o) noexcept {
  const Vec2 q0 = q[k] - o;
  const Vec2 e = q[k + 1 == nq ? 0 : k + 1] - o - q0;
  bool outside = true;
  for (int m = 0; m < np; ++m) outside = outside && cross(e, (p[m] - o) - q0) < 0.0;
  return outside;
}

}  // namespace

OverlapGeometry polygon_overlap(const Vec2* a, int na, const Vec2* b, int nb,
                                std::int8_t& separator) noexcept {
  if (na >= 3 && nb >= 3 && separator != 0) {
    const int k = separator > 0 ? separator - 1 : -separator - 1;
    if (separator > 0 ? k < nb && edge_separates(b, nb, k, a, na, a[0])
                      : k < na && edge_separates(a, na, k, b, nb, a[0]))
      return OverlapGeometry{};
  }
  const OverlapGeometry g = polygon_overlap(a, na, b, nb);
  separator = 0;
  if (g.touching() || na < 3 || nb < 3) return g;
  // No overlap: find an edge that separates them on its own (one exists unless they touch).
  for (int k = 0; k < nb; ++k) {
    if (edge_separates(b, nb, k, a, na, a[0])) {
      separator = static_cast<std::int8_t>(k + 1);
      return g;
    }
  }
  for (int k = 0; k < na; ++k) {
    if (edge_separates(a, na, k, b, nb, a[0])) {
      separator = static_cast<std::int8_t>(-(k + 1));
      return g;
    }
  }
  return g;
}

OverlapGeometry polygon_overlap(const Vec2* a, int na, const Vec2* b, int nb) noexcept {
  OverlapGeometry g;
  if (na < 3 || nb < 3) return g;
  // Local origin: the first vertex of A, to keep the shoelace sums well conditioned.
  const Vec2 o = a[0];
  ClipBuffer buf[2];
  ClipBuffer* cur = &buf[0];
  ClipBuffer* nxt = &buf[1];
  for (int k = 0; k < na; ++k) {
    cur->p[k] = a[k] - o;
    cur->label[k] = 0;
  }
  cur->n = na;
  for (int k = 0; k < nb; ++k) {
    const Vec2 p0 = b[k] - o;
    const Vec2 p1 = b[(k + 1 == nb) ? 0 : k + 1] - o;
    if (clip(*cur, p0, p1, *nxt) == 0) continue;  // this edge of B does not cut
    std::swap(cur, nxt);
    if (cur->n < 3) return g;
  }
  const int n = cur->n;
  double a2 = 0.0;
  Vec2 c(0.0, 0.0);
  Vec2 s(0.0, 0.0);
  const Vec2 q = cur->p[0];
  for (int k = 0; k < n; ++k) {
    const Vec2& u = cur->p[k];
    const Vec2& w = cur->p[(k + 1 == n) ? 0 : k + 1];
    const double t = cross(u - q, w - q);
    a2 += t;
    c += t * (u + w - 2.0 * q);
    if (cur->label[k] == 0) s += Vec2(w.y() - u.y(), u.x() - w.x());  // rot_cw(w - u)
  }
  if (!(a2 > 0.0)) return g;
  const double chord = s.norm();
  if (!(chord > 0.0)) return g;
  g.area = 0.5 * a2;
  g.centroid = o + q + c / (3.0 * a2);
  g.normal = s / chord;
  g.chord = chord;
  g.vertices = n;
  return g;
}

OverlapGeometry polygon_overlap(const ConvexPolygon& a, const ConvexPolygon& b) noexcept {
  return polygon_overlap(a.begin(), a.size(), b.begin(), b.size());
}

ConvexPolygon overlap_polygon(const ConvexPolygon& a, const ConvexPolygon& b) {
  ConvexPolygon out = a;
  for (int k = 0; k < b.size(); ++k) {
    const Vec2 e = b[(k + 1) % b.size()] - b[k];
    // Keep the left side of B's edge: normal pointing out of B is rot_cw(e).
    out = clip_by_halfplane(out, b[k], Vec2(e.y(), -e.x()));
    if (out.empty()) break;
  }
  return out;
}

}  // namespace rubble
