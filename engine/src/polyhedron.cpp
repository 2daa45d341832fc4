#include "rubble/polyhedron.hpp"

#include <algorithm>
#include <cmath>
#include <map>
#include <utility>

#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Polyhedron_3.h>
#include <CGAL/convex_hull_3.h>
#include <Eigen/Geometry>
#include <fmt/format.h>

#include "rubble/error.hpp"

namespace rubble {
namespace {

using CgalPoint2 = CGAL::Exact_predicates_inexact_constructions_kernel::Point_2;

// A length scale of a point set: the largest coordinate extent (1 when degenerate).
double scale_of(const std::vector<Vec3>& points) {
  if (points.empty()) return 1.0;
  Vec3 lo = points.front(), hi = points.front();
  for (const Vec3& p : points) {
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  const double s = (hi - lo).maxCoeff();
  return s > 0.0 ? s : 1.0;
}

// Sorts points lying in a plane of normal `n` counter-clockwise about `n`, dropping repeats
// closer than `tol`.
std::vector<Vec3> ordered_loop(std::vector<Vec3> points, const Vec3& n, double tol) {
  std::vector<Vec3> unique;
  for (const Vec3& p : points) {
    bool seen = false;
    for (const Vec3& q : unique)
      if ((p - q).norm() <= tol) {
        seen = true;
        break;
      }
    if (!seen) unique.push_back(p);
  }
  if (unique.size() < 3) return {};
  Vec3 c = Vec3::Zero();
  for (const Vec3& p : unique) c += p;
  c /= static_cast<double>(unique.size());
  // A basis (u, v) of the plane with u × v = n.
  const Vec3 u = (std::abs(n.x()) < 0.9 ? Vec3::UnitX() : Vec3::UnitY()).cross(n).normalized();
  const Vec3 v = n.cross(u);
  std::vector<std::pair<double, Vec3>> by_angle;
  by_angle.reserve(unique.size());
  for (const Vec3& p : unique) by_angle.emplace_back(std::atan2((p - c).dot(v), (p - c).dot(u)), p);
  std::sort(by_angle.begin(), by_angle.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  std::vector<Vec3> loop;
  loop.reserve(by_angle.size());
  for (const auto& [angle, p] : by_angle) loop.push_back(p);
  return loop;
}

}  // namespace

// ---- construction --------------------------------------------------------------------------

ConvexPolyhedron ConvexPolyhedron::from_indices(const std::vector<Vec3>& vertices,
                                                const std::vector<std::vector<int>>& faces, int label) {
  std::vector<PolyFace> out;
  out.reserve(faces.size());
  for (std::size_t f = 0; f < faces.size(); ++f) {
    PolyFace face;
    face.label = label;
    for (int i : faces[f]) {
      if (i < 0 || static_cast<std::size_t>(i) >= vertices.size())
        throw Error(ErrorCode::degenerate_geometry,
                    fmt::format("face {} names vertex {} of {}", f, i, vertices.size()));
      face.vertices.push_back(vertices[static_cast<std::size_t>(i)]);
    }
    out.push_back(std::move(face));
  }
  return ConvexPolyhedron(std::move(out));
}

ConvexPolyhedron ConvexPolyhedron::box(const Vec3& lo, const Vec3& hi, int label) {
  const std::vector<Vec3> v = {{lo.x(), lo.y(), lo.z()}, {hi.x(), lo.y(), lo.z()}, {hi.x(), hi.y(), lo.z()},
                               {lo.x(), hi.y(), lo.z()}, {lo.x(), lo.y(), hi.z()}, {hi.x(), lo.y(), hi.z()},
                               {hi.x(), hi.y(), hi.z()}, {lo.x(), hi.y(), hi.z()}};
  return from_indices(v, {{0, 3, 2, 1}, {4, 5, 6, 7}, {0, 1, 5, 4}, {2, 3, 7, 6}, {1, 2, 6, 5}, {0, 4, 7, 3}},
                      label);
}

ConvexPolyhedron ConvexPolyhedron::tetrahedron(const Vec3& a, const Vec3& b, const Vec3& c, const Vec3& d,
                                               int label) {
  std::vector<Vec3> v = {a, b, c, d};
  if ((b - a).cross(c - a).dot(d - a) > 0.0) std::swap(v[1], v[2]);  // d on the inner side of face abc
  return from_indices(v, {{0, 1, 2}, {0, 3, 1}, {1, 3, 2}, {2, 3, 0}}, label);
}

ConvexPolyhedron ConvexPolyhedron::convex_hull(const std::vector<Vec3>& points, int label) {
  using K = CGAL::Exact_predicates_inexact_constructions_kernel;
  using Hull = CGAL::Polyhedron_3<K>;
  std::vector<K::Point_3> pts;
  pts.reserve(points.size());
  for (const Vec3& p : points) pts.emplace_back(p.x(), p.y(), p.z());
  Hull hull;
  CGAL::convex_hull_3(pts.begin(), pts.end(), hull);
  if (hull.size_of_facets() < 4)
    throw Error(ErrorCode::degenerate_geometry, "the convex hull of the points is not a solid (coplanar points)");
  // Triangles first; coplanar neighbours are merged below by collecting each plane's points.
  const double tol = 1e-12 * scale_of(points);
  std::vector<std::pair<Vec3, std::vector<Vec3>>> planes;  // unit normal, points on it
  for (auto f = hull.facets_begin(); f != hull.facets_end(); ++f) {
    std::vector<Vec3> tri;
    auto h = f->facet_begin();
    do {
      const auto& p = h->vertex()->point();
      tri.emplace_back(p.x(), p.y(), p.z());
    } while (++h != f->facet_begin());
    const Vec3 n = (tri[1] - tri[0]).cross(tri[2] - tri[0]).normalized();
    bool merged = false;
    for (auto& [m, pts_on] : planes) {
      if (m.dot(n) > 1.0 - 1e-12 && std::abs(m.dot(tri[0] - pts_on.front())) <= tol) {
        pts_on.insert(pts_on.end(), tri.begin(), tri.end());
        merged = true;
        break;
      }
    }
    if (!merged) planes.emplace_back(n, tri);
  }
  std::vector<PolyFace> faces;
  for (auto& [n, pts_on] : planes) {
    PolyFace face;
    face.label = label;
    face.vertices = ordered_loop(pts_on, n, tol);
    faces.push_back(std::move(face));
  }
  return ConvexPolyhedron(std::move(faces));
}

ConvexPolyhedron ConvexPolyhedron::extruded(const ConvexPolygon& base, double z0, double z1, int label) {
  const int n = base.size();
  std::vector<Vec3> v;
  for (int k = 0; k < n; ++k) v.emplace_back(base[k].x(), base[k].y(), z0);
  for (int k = 0; k < n; ++k) v.emplace_back(base[k].x(), base[k].y(), z1);
  std::vector<std::vector<int>> faces;
  std::vector<int> bottom, top;
  for (int k = n - 1; k >= 0; --k) bottom.push_back(k);  // seen from below: clockwise from above
  for (int k = 0; k < n; ++k) top.push_back(n + k);
  faces.push_back(bottom);
  faces.push_back(top);
  for (int k = 0; k < n; ++k) faces.push_back({k, (k + 1) % n, n + (k + 1) % n, n + k});
  return from_indices(v, faces, label);
}

std::vector<Vec3> ConvexPolyhedron::corner_points() const {
  std::vector<Vec3> out;
  for (const PolyFace& f : faces_) out.insert(out.end(), f.vertices.begin(), f.vertices.end());
  return out;
}

Aabb3 ConvexPolyhedron::bounds() const {
  Aabb3 b;
  bool first = true;
  for (const PolyFace& f : faces_)
    for (const Vec3& p : f.vertices) {
      b.lo = first ? p : b.lo.cwiseMin(p);
      b.hi = first ? p : b.hi.cwiseMax(p);
      first = false;
    }
  return b;
}

ConvexPolyhedron ConvexPolyhedron::transformed(const Mat3& rotation, const Vec3& translation) const {
  std::vector<PolyFace> out = faces_;
  for (PolyFace& f : out)
    for (Vec3& p : f.vertices) p = rotation * p + translation;
  return ConvexPolyhedron(std::move(out));
}

ConvexPolyhedron ConvexPolyhedron::relabelled(int label) const {
  std::vector<PolyFace> out = faces_;
  for (PolyFace& f : out) f.label = label;
  return ConvexPolyhedron(std::move(out));
}

// ---- validity ------------------------------------------------------------------------------

void validate(const ConvexPolyhedron& p, const std::string& what) {
  const auto fail = [&](const std::string& why) {
    throw Error(ErrorCode::degenerate_geometry, fmt::format("{}: {}", what, why));
  };
  if (p.faces().size() < 4) fail(fmt::format("{} faces (a solid has at least 4)", p.faces().size()));
  const std::vector<Vec3> points = p.corner_points();
  for (const Vec3& x : points)
    if (!x.allFinite()) fail("a vertex is not finite");
  const double scale = scale_of(points);
  const double tol = 1e-9 * scale;
  // Closed: every directed edge (a, b) matched by exactly one (b, a) of another face, vertices
  // identified by their exact coordinates (the faces of a valid body share them bit for bit).
  std::map<std::pair<std::array<double, 3>, std::array<double, 3>>, int> edges;
  const auto key = [](const Vec3& x) { return std::array<double, 3>{x.x(), x.y(), x.z()}; };
  for (std::size_t f = 0; f < p.faces().size(); ++f) {
    const auto& v = p.faces()[f].vertices;
    if (v.size() < 3) fail(fmt::format("face {} has {} vertices", f, v.size()));
    const Vec3 a = area_vector(p.faces()[f]);
    if (!(a.norm() > 1e-12 * scale * scale)) fail(fmt::format("face {} has no area", f));
    const Vec3 n = a.normalized();
    for (std::size_t i = 0; i < v.size(); ++i) {
      const Vec3& x = v[i];
      const Vec3& y = v[(i + 1) % v.size()];
      const Vec3& z = v[(i + 2) % v.size()];
      if (std::abs(n.dot(x - v[0])) > tol) fail(fmt::format("face {} is not planar", f));
      if (!((y - x).cross(z - y).dot(n) > 0.0)) fail(fmt::format("face {} is not strictly convex at vertex {}", f, i + 1));
      if (++edges[{key(x), key(y)}] > 1) fail(fmt::format("the edge from vertex {} of face {} is used twice in one direction", i, f));
    }
    // Every vertex of the body inside or on this face's plane: convex, and the face outward.
    for (const Vec3& x : points)
      if (n.dot(x - v[0]) > tol) fail(fmt::format("a vertex lies outside the plane of face {} (not convex, or the face is inward)", f));
  }
  for (const auto& [edge, count] : edges)
    if (edges.find({edge.second, edge.first}) == edges.end()) fail("not closed: an edge has only one face");
  if (!(mass_properties(p).volume > 1e-12 * scale * scale * scale)) fail("no volume");
}

// ---- mass properties -----------------------------------------------------------------------

Vec3 area_vector(const PolyFace& f) {
  Vec3 a = Vec3::Zero();
  const auto& v = f.vertices;
  for (std::size_t i = 0; i < v.size(); ++i) a += v[i].cross(v[(i + 1) % v.size()]);
  return 0.5 * a;
}

MassProperties3 mass_properties(const ConvexPolyhedron& p) {
  MassProperties3 m;
  const std::vector<Vec3> points = p.corner_points();
  if (points.empty()) return m;
  // Fan tetrahedra from a reference point near the body (the mean of its corners), in
  // coordinates relative to it: round-off does not grow with the distance from the origin.
  Vec3 r = Vec3::Zero();
  for (const Vec3& x : points) r += x;
  r /= static_cast<double>(points.size());
  double volume = 0.0;
  Vec3 first = Vec3::Zero();
  Mat3 second = Mat3::Zero();  // ∫ x xᵀ dV about r
  for (const PolyFace& f : p.faces()) {
    const auto& v = f.vertices;
    const Vec3 a = v[0] - r;
    for (std::size_t i = 1; i + 1 < v.size(); ++i) {
      const Vec3 b = v[i] - r, c = v[i + 1] - r;
      const double vt = a.dot(b.cross(c)) / 6.0;  // the tetrahedron (r, a, b, c), signed
      const Vec3 s = a + b + c;                    // + the apex r - r = 0
      volume += vt;
      first += vt * s / 4.0;
      second += (vt / 20.0) * (a * a.transpose() + b * b.transpose() + c * c.transpose() + s * s.transpose());
    }
  }
  m.volume = volume;
  if (!(volume > 0.0)) return m;
  const Vec3 c = first / volume;
  m.centroid = r + c;
  const Mat3 about_centroid = second - volume * c * c.transpose();
  m.inertia = about_centroid.trace() * Mat3::Identity() - about_centroid;
  return m;
}

// ---- clipping and overlap ------------------------------------------------------------------

std::vector<Plane3> face_planes(const ConvexPolyhedron& p) {
  std::vector<Plane3> out;
  out.reserve(p.faces().size());
  for (const PolyFace& f : p.faces()) {
    const Vec3 n = area_vector(f).normalized();
    // The offset from the face's mean point: the vertices are planar to round-off.
    Vec3 c = Vec3::Zero();
    for (const Vec3& x : f.vertices) c += x;
    c /= static_cast<double>(f.vertices.size());
    out.push_back(Plane3{n, n.dot(c)});
  }
  return out;
}

namespace {
// The part of p on the inside of `plane`, where `side(x)` classifies a corner: +1 outside, -1
// inside, 0 on the plane (kept, and a vertex of the cap). Crossing points are constructed only
// on edges whose ends are strictly on opposite sides; `tol` (m) only merges what the
// construction made coincide and drops faces left as slivers.
template <class Side>
ConvexPolyhedron clip_by(const ConvexPolyhedron& p, const Plane3& plane, int label, double tol, Side side) {
  bool any_out = false, any_in = false;
  for (const Vec3& x : p.corner_points()) {
    const int k = side(x);
    any_out = any_out || k > 0;
    any_in = any_in || k < 0;
  }
  if (!any_out) return p;                      // wholly inside
  if (!any_in) return ConvexPolyhedron();      // wholly outside (or only touching)
  std::vector<PolyFace> out;
  std::vector<Vec3> cut;  // the points on the plane: the cap's vertices
  for (const PolyFace& f : p.faces()) {
    PolyFace kept;
    kept.label = f.label;
    const auto& v = f.vertices;
    for (std::size_t i = 0; i < v.size(); ++i) {
      const Vec3& a = v[i];
      const Vec3& b = v[(i + 1) % v.size()];
      const int sa = side(a), sb = side(b);
      if (sa <= 0) {
        kept.vertices.push_back(a);
        if (sa == 0) cut.push_back(a);
      }
      if (sa * sb < 0) {
        const double da = plane.distance(a), db = plane.distance(b);
        const double t = da != db ? std::clamp(da / (da - db), 0.0, 1.0) : 0.5;
        const Vec3 x = a + t * (b - a);
        kept.vertices.push_back(x);
        cut.push_back(x);
      }
    }
    // Drop repeated vertices (a crossing constructed onto a corner) and faces that are left as
    // a line.
    std::vector<Vec3> clean;
    for (const Vec3& x : kept.vertices)
      if (clean.empty() || (x - clean.back()).norm() > tol) clean.push_back(x);
    while (clean.size() > 1 && (clean.front() - clean.back()).norm() <= tol) clean.pop_back();
    kept.vertices = std::move(clean);
    if (kept.vertices.size() >= 3 && area_vector(kept).norm() > tol * tol) out.push_back(std::move(kept));
  }
  PolyFace cap;
  cap.label = label;
  cap.vertices = ordered_loop(cut, plane.normal, 1e3 * tol);
  if (cap.vertices.size() >= 3 && area_vector(cap).norm() > tol * tol) out.push_back(std::move(cap));
  if (out.size() < 4) return ConvexPolyhedron();
  return ConvexPolyhedron(std::move(out));
}
}  // namespace

// Overlap regions: a corner within 1e-12 of the body's size of a face plane of the other body
// counts as on it (the overlap's volume changes by less than that either way).
ConvexPolyhedron clip(const ConvexPolyhedron& p, const Plane3& plane, int label) {
  const double tol = 1e-12 * scale_of(p.corner_points());
  return clip_by(p, plane, label, tol, [&](const Vec3& x) {
    const double d = plane.distance(x);
    return d > tol ? 1 : (d < -tol ? -1 : 0);
  });
}

Overlap3 overlap(const ConvexPolyhedron& a, const ConvexPolyhedron& b) {
  Overlap3 o;
  if (!a.bounds().overlaps(b.bounds())) return o;
  ConvexPolyhedron region = a.relabelled(0);
  for (const Plane3& plane : face_planes(b)) {
    region = clip(region, plane, 1);
    if (region.empty()) return o;
  }
  const MassProperties3 m = mass_properties(region);
  if (!(m.volume > 0.0)) return o;
  o.volume = m.volume;
  o.centroid = m.centroid;
  for (const PolyFace& f : region.faces())
    if (f.label == 0) o.gradient += area_vector(f);
  o.contact_area = o.gradient.norm();
  if (o.contact_area > 0.0) o.normal = o.gradient / o.contact_area;
  o.region = std::move(region);
  return o;
}

// ---- breakage in 3D ------------------------------------------------------------------------

BasePlane BasePlane::from_normal(const Vec3& e_b) {
  BasePlane b;
  b.normal = e_b.normalized();
  const Vec3 seed = std::abs(b.normal.x()) < 0.9 ? Vec3::UnitX() : Vec3::UnitY();
  b.u = (seed - seed.dot(b.normal) * b.normal).normalized();
  b.v = b.normal.cross(b.u);
  return b;
}

Vec3 largest_face_normal(const ConvexPolyhedron& p) {
  Vec3 best = Vec3::UnitZ();
  double largest = -1.0;
  for (const PolyFace& f : p.faces()) {
    const Vec3 a = area_vector(f);
    if (a.norm() > largest * (1.0 + 1e-12)) {
      largest = a.norm();
      best = a / a.norm();
    }
  }
  return best;
}

ConvexPolygon project_outline(const ConvexPolyhedron& p, const BasePlane& base) {
  // Corners that project onto one point to round-off (the two ends of an edge along e_b) and
  // hull vertices that are collinear to round-off (a face seen edge-on) are not vertices of Ω:
  // they are dropped, within 1e-12 of the body's size, so that a turned prism projects onto its
  // own polygon.
  const std::vector<Vec3> corners = p.corner_points();
  const double tol = 1e-12 * scale_of(corners);
  std::vector<Vec2> points;
  for (const Vec3& x : corners) {
    const Vec2 q = base.coordinates(x);
    bool seen = false;
    for (const Vec2& r : points)
      if ((q - r).norm() <= tol) {
        seen = true;
        break;
      }
    if (!seen) points.push_back(q);
  }
  ConvexPolygon hull = convex_hull(std::move(points));
  for (bool changed = true; changed && hull.size() > 3;) {
    changed = false;
    for (int k = 0; k < hull.size(); ++k) {
      const Vec2& a = hull[(k + hull.size() - 1) % hull.size()];
      const Vec2& b = hull[k];
      const Vec2& c = hull[(k + 1) % hull.size()];
      const Vec2 e = c - a;
      if (std::abs(e.x() * (b - a).y() - e.y() * (b - a).x()) <= tol * e.norm()) {
        ConvexPolygon kept;
        for (int j = 0; j < hull.size(); ++j)
          if (j != k) kept.push_back(hull[j]);
        hull = kept;
        changed = true;
        break;
      }
    }
  }
  return hull;
}

double mean_thickness(const ConvexPolyhedron& p, const BasePlane& base) {
  return mass_properties(p).volume / area(project_outline(p, base));
}

std::optional<std::pair<ConvexPolyhedron, ConvexPolyhedron>> split_perpendicular(const ConvexPolyhedron& p,
                                                                                 const BasePlane& base, const Vec2& a,
                                                                                 const Vec2& c, int cut_label) {
  // The plane contains the trace's direction D and e_b; left of a -> c (seen from +e_b) is the
  // side of e_b × D.
  // Which fragment a corner belongs to is decided by the exact sign of the orientation of its
  // projection against a -> c (CGAL's filtered exact predicate): a corner a hair's breadth left
  // of the plane is in the left part only, one exactly on it in both. The planes serve only to
  // construct the crossing points.
  const Vec3 d = base.direction(c - a).normalized();
  const Vec3 left = base.normal.cross(d);
  const Vec3 point = base.direction(a);  // any point of the plane: a in the base plane's span
  const double tol = 1e-12 * scale_of(p.corner_points());
  const CgalPoint2 pa(a.x(), a.y()), pc(c.x(), c.y());
  auto orientation = [&](const Vec3& x) {
    const Vec2 q = base.coordinates(x);
    return static_cast<int>(CGAL::orientation(pa, pc, CgalPoint2(q.x(), q.y())));  // +1 left
  };
  const ConvexPolyhedron l =
      clip_by(p, Plane3{-left, -left.dot(point)}, cut_label, tol, [&](const Vec3& x) { return -orientation(x); });
  const ConvexPolyhedron r =
      clip_by(p, Plane3{left, left.dot(point)}, cut_label, tol, [&](const Vec3& x) { return orientation(x); });
  if (l.empty() || r.empty()) return std::nullopt;
  return std::make_pair(l, r);
}

}  // namespace rubble
