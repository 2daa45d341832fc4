#pragma once
// Prism (2.5D) mode: a convex polygon in the x-y plane extruded over a thickness t along z;
// three degrees of freedom (x, y, rotation about z).
//
// A geometric mode is a traits struct that World<Mode> is written against. It says what a
// position, an orientation and a shape are, how a shape is placed in the world, how two placed
// shapes overlap (as the mode-independent ContactGeometry the contact law reads), and how
// orientations advance. A polyhedron (3D) mode supplies the same members with Vec3,
// quaternions, convex polyhedra and Euler's equations; the step and the force law do not change.
#include <cmath>

#include "rubble/overlap.hpp"
#include "rubble/polygon.hpp"

namespace rubble {

template <int D>
struct ContactGeometry {
  using Vec = Eigen::Matrix<double, D, 1>;
  double volume = 0.0;        // V, m^3
  double contact_area = 0.0;  // A_c = |grad V|, m^2
  Vec normal = Vec::Zero();   // unit, from the first body into the second
  Vec point = Vec::Zero();    // centroid of the overlap (point of application), m
  double depth() const noexcept { return contact_area > 0.0 ? volume / contact_area : 0.0; }
};

struct PrismMode {
  static constexpr int dim = 2;
  static constexpr const char* name = "prism";
  using Vec = Vec2;
  using Orientation = double;      // angle about z, rad
  using AngularVelocity = double;  // rad/s
  using Torque = double;           // N m (z component)
  using Inertia = double;          // polar moment about the centroid, kg m^2
  using Shape = ConvexPolygon;     // in the body frame: centroid at the origin
  using Box = Aabb2;

  static Vec zero() noexcept { return Vec::Zero(); }
  static Torque moment(const Vec& r, const Vec& f) noexcept { return cross(r, f); }
  // Velocity of the material point at offset r from the centroid.
  static Vec point_velocity(const Vec& v, AngularVelocity w, const Vec& r) noexcept {
    return v + w * perp(r);
  }
  static Orientation advance(Orientation q, AngularVelocity w, double dt) noexcept { return q + w * dt; }
  // Largest distance a vertex within `radius` of the centroid moved since (x0, q0).
  static double displacement(const Vec& x, Orientation q, const Vec& x0, Orientation q0,
                             double radius) noexcept {
    return (x - x0).norm() + radius * std::abs(q - q0);
  }
  static void place(const Shape& body, const Vec& x, Orientation q, Shape& world) noexcept {
    const double c = std::cos(q), s = std::sin(q);
    world = body;
    for (int k = 0; k < body.size(); ++k) {
      const Vec2& v = body[k];
      world[k] = Vec2(c * v.x() - s * v.y() + x.x(), s * v.x() + c * v.y() + x.y());
    }
  }
  static Box bounds(const Shape& world) noexcept { return bounding_box(world); }
  // Overlap of two placed prisms; `thickness` is their common extent along z.
  static ContactGeometry<2> overlap(const Shape& a, const Shape& b, double thickness) noexcept {
    const OverlapGeometry g = polygon_overlap(a.begin(), a.size(), b.begin(), b.size());
    ContactGeometry<2> c;
    if (!g.touching()) return c;
    c.volume = g.area * thickness;
    c.contact_area = g.chord * thickness;
    c.normal = g.normal;
    c.point = g.centroid;
    return c;
  }
};

}  // namespace rubble
