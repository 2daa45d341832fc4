#pragma once
// Convex polyhedron geometry for polyhedron (3D) mode (issue 15; docs/model.md, sections 1–3 in
// 3D). Pure functions, like polygon.hpp.
//
// A ConvexPolyhedron is its faces, each a planar convex polygon of vertices counter-clockwise
// seen from outside (a "polygon soup": faces do not share vertex indices, which keeps clipping
// simple and exact to round-off). Every face carries a label, the body it came from: an
// overlap (the intersection of two bodies by clipping) keeps the label of each piece of
// boundary, and that is what the contact law needs.
//
// Mass properties are per unit density: volume V, centroid, and the inertia tensor about the
// centroid, I = ∫ (|r|² 1 − r rᵀ) dV, from the tetrahedra of a fan over each face from a
// reference point: ∫_T x xᵀ dV = V_T/20 (Σ p_i p_iᵀ + s sᵀ), s = Σ p_i (four vertices).
//
// Overlap (overlap()): the intersection I = A ∩ B by clipping A's faces with every face plane of
// B; V and x_c of I; S_n = ∇_x V, the derivative of V with respect to a translation x of A,
// which is the area-weighted outward normal of the part of ∂I that belongs to A,
// S_n = ∫_{∂A ∩ B} n_A dA (the flux through A's boundary as it moves); A_c = |S_n| and
// n = S_n / A_c, pointing from A into B.
#include <array>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "rubble/polygon.hpp"

namespace rubble {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;

struct Aabb3 {
  Vec3 lo = Vec3::Zero();
  Vec3 hi = Vec3::Zero();
  bool overlaps(const Aabb3& o) const noexcept {
    return (lo.array() <= o.hi.array()).all() && (o.lo.array() <= hi.array()).all();
  }
  Aabb3 inflated(double margin) const noexcept {
    return {lo - Vec3::Constant(margin), hi + Vec3::Constant(margin)};
  }
};

// n · x = offset, n a unit vector; the inside is n · x <= offset.
struct Plane3 {
  Vec3 normal = Vec3::UnitZ();
  double offset = 0.0;
  double distance(const Vec3& x) const noexcept { return normal.dot(x) - offset; }
};

struct PolyFace {
  std::vector<Vec3> vertices;  // counter-clockwise seen from outside, planar, convex
  int label = 0;               // the body this piece of boundary belongs to
};

class ConvexPolyhedron {
 public:
  ConvexPolyhedron() = default;
  explicit ConvexPolyhedron(std::vector<PolyFace> faces) : faces_(std::move(faces)) {}
  // From shared vertices and index loops (counter-clockwise seen from outside).
  static ConvexPolyhedron from_indices(const std::vector<Vec3>& vertices, const std::vector<std::vector<int>>& faces,
                                       int label = 0);
  // The axis-aligned box [lo, hi].
  static ConvexPolyhedron box(const Vec3& lo, const Vec3& hi, int label = 0);
  static ConvexPolyhedron tetrahedron(const Vec3& a, const Vec3& b, const Vec3& c, const Vec3& d, int label = 0);
  // The convex hull of points (CGAL's convex_hull_3; coplanar hull faces merged into one face).
  static ConvexPolyhedron convex_hull(const std::vector<Vec3>& points, int label = 0);
  // The prism of a counter-clockwise polygon of the x-y plane between z0 < z1 (a block of prism
  // mode, extruded).
  static ConvexPolyhedron extruded(const ConvexPolygon& base, double z0, double z1, int label = 0);

  const std::vector<PolyFace>& faces() const noexcept { return faces_; }
  bool empty() const noexcept { return faces_.empty(); }
  // Every vertex of every face (repeated where faces meet).
  std::vector<Vec3> corner_points() const;
  Aabb3 bounds() const;
  ConvexPolyhedron transformed(const Mat3& rotation, const Vec3& translation) const;
  ConvexPolyhedron relabelled(int label) const;

 private:
  std::vector<PolyFace> faces_;
};

// Throws Error(degenerate_geometry) naming `what` unless the polyhedron is closed (every edge
// used by exactly two faces, once in each direction), every face planar and convex, every
// vertex inside or on every face plane (convex, outward faces), its volume above a floor.
void validate(const ConvexPolyhedron& p, const std::string& what);

struct MassProperties3 {
  double volume = 0.0;         // m^3
  Vec3 centroid = Vec3::Zero();
  Mat3 inertia = Mat3::Zero();  // about the centroid, per unit density, m^5
};
MassProperties3 mass_properties(const ConvexPolyhedron& p);

// Area vector of a face, 1/2 Σ p_i × p_{i+1}: its area times its outward unit normal.
Vec3 area_vector(const PolyFace& f);

// The part of `p` on the inside of `plane` (n · x <= offset); the cut face gets `label`.
ConvexPolyhedron clip(const ConvexPolyhedron& p, const Plane3& plane, int label);

// The face planes of a convex polyhedron, outward.
std::vector<Plane3> face_planes(const ConvexPolyhedron& p);

struct Overlap3 {
  double volume = 0.0;             // V, m^3
  Vec3 centroid = Vec3::Zero();    // x_c, m
  Vec3 gradient = Vec3::Zero();    // S_n = ∇_x V (x: the translation of a), m^2
  double contact_area = 0.0;       // A_c = |S_n|, m^2
  Vec3 normal = Vec3::Zero();      // from a into b (zero without overlap)
  ConvexPolyhedron region;         // I = a ∩ b, faces labelled 0 (from a) and 1 (from b)
};
Overlap3 overlap(const ConvexPolyhedron& a, const ConvexPolyhedron& b);

// ---- breakage in 3D (docs/model.md, "Breakage": base plane and projection) -----------------
// Failure planes are perpendicular to a base plane of unit normal e_b; the body's boundary and
// its loads are projected onto it and the search of prism mode (rubble/breakage.hpp) runs on the
// projected outline Ω with the mean thickness t̄ = V / area(Ω). A BasePlane carries e_b and an
// in-plane basis (u, v), u × v = e_b, in which 2D coordinates are taken; for e_b = z it is
// (x, y), so that an extruded prism-mode block projects onto its own polygon.
struct BasePlane {
  Vec3 normal = Vec3::UnitZ();
  Vec3 u = Vec3::UnitX();
  Vec3 v = Vec3::UnitY();
  static BasePlane from_normal(const Vec3& e_b);
  Vec2 coordinates(const Vec3& x) const noexcept { return {u.dot(x), v.dot(x)}; }
  // The projection f* = f − (f · e_b) e_b, in (u, v).
  Vec2 in_plane(const Vec3& f) const noexcept { return {u.dot(f), v.dot(f)}; }
  Vec3 direction(const Vec2& d) const noexcept { return d.x() * u + d.y() * v; }
};
// The default base plane of a block: the outward normal of its largest face (the first of
// equal ones; docs/model.md).
Vec3 largest_face_normal(const ConvexPolyhedron& p);
// Ω: the convex hull of the projected corners, counter-clockwise seen from +e_b.
ConvexPolygon project_outline(const ConvexPolyhedron& p, const BasePlane& base);
// t̄ = V / area(Ω), m.
double mean_thickness(const ConvexPolyhedron& p, const BasePlane& base);
// The split by the plane through the trace a -> c (2D, in the base plane's coordinates) and
// perpendicular to the base plane: (the part left of a -> c, the part right of it), each cut
// face labelled `cut_label`; nullopt when the plane misses the body (a part would be empty).
std::optional<std::pair<ConvexPolyhedron, ConvexPolyhedron>> split_perpendicular(const ConvexPolyhedron& p,
                                                                                 const BasePlane& base, const Vec2& a,
                                                                                 const Vec2& c, int cut_label = 2);

}  // namespace rubble
