#pragma once
// Prism (2.5D) mode: a convex polygon in the x-y plane extruded over a thickness t along z;
// three degrees of freedom (x, y, rotation about z).
//
// A geometric mode is a traits struct that World<Mode> is written against (world.cpp,
// world_breakage.cpp and the broad phase, grid.hpp, use nothing else that knows the dimension).
// It says what a position, an orientation and a shape are; a shape's mass properties, size and
// critical time step; how a shape is placed in the world and how two placed shapes overlap (as
// the mode-independent ContactGeometry the contact law reads); how orientations advance and what
// rotation stores as energy; and, for breakage, the failure search, the split along a failure
// trace and which side of the trace a point is on. A polyhedron (3D) mode supplies the same
// members with Vec3, quaternions, convex polyhedra and Euler's equations; the step and the
// force law do not change.
#include <cmath>
#include <optional>
#include <span>
#include <string>
#include <utility>

#include "rubble/breakage.hpp"
#include "rubble/contact_law.hpp"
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
  using Load = rubble::Load;

  static Vec zero() noexcept { return Vec::Zero(); }
  static Orientation identity() noexcept { return 0.0; }
  static AngularVelocity no_spin() noexcept { return 0.0; }
  static Torque no_torque() noexcept { return 0.0; }
  static Vec lift(const Vec2& g) noexcept { return g; }

  // ---- shapes and their mass properties (a prism of `thickness` along z, uniform density) ----
  static void validate(const Shape& s, const std::string& what) { rubble::validate(s, what); }
  static Vec centroid(const Shape& s) noexcept { return rubble::centroid(s); }
  static Shape translated(const Shape& s, const Vec& by) { return rubble::translated(s, by); }
  // The body frame of a shape given in world coordinates: at its centroid, orientation zero.
  static Shape body_frame(const Shape& world, Vec& c, Orientation& q) {
    c = centroid(world);
    q = 0.0;
    return translated(world, -c);
  }
  // The thickness along z is the particle's own (fragments inherit it).
  static double thickness(const Shape& /*world*/, double given) noexcept { return given; }
  // The size a mass is proportional to: the cross-section's area, m^2 (a volume in 3D).
  static double measure(const Shape& s) noexcept { return area(s); }
  static double mass(const Shape& s, double thickness, double density) noexcept {
    return density * thickness * area(s);
  }
  // Of a body-frame shape (centroid at the origin) carrying `mass`: the polar moment of the
  // uniform prism scaled to that mass; the contact law's length scale sqrt(A / π); the
  // circumradius; the longest edge (w of a block, the unit of the breakage search's fractions).
  static Inertia inertia(const Shape& body, double mass) noexcept { return mass * polar_moment(body) / area(body); }
  static Inertia inverse(Inertia i) noexcept { return 1.0 / i; }
  static double length_scale(const Shape& body) noexcept { return std::sqrt(area(body) / M_PI); }
  static double radius(const Shape& body) noexcept { return circumradius(body, Vec::Zero()); }
  static double longest_edge(const Shape& body) noexcept { return rubble::longest_edge(body); }
  // docs/model.md, "Critical time step": pressed on its longest face.
  static double critical_time_step(const EngineParams& e, const Shape& s, double thickness, double mass) noexcept {
    return rubble::critical_time_step(e.youngs_modulus, e.damping_ratio, area(s), rubble::longest_edge(s) * thickness,
                                      mass);
  }
  static double rotational_energy(Inertia inertia, Orientation /*q*/, AngularVelocity w) noexcept {
    return 0.5 * inertia * w * w;
  }
  // The global damping's torque, c I ω.
  static Torque damping_torque(double c, Inertia inertia, Orientation /*q*/, AngularVelocity w) noexcept {
    return (c * inertia) * w;
  }

  // ---- breakage (docs/model.md, "Breakage"): the base plane is the box plane ------------------
  static FailureSearch find_failure(const Shape& world, double thickness, std::span<const Load> loads,
                                    const BreakageParams& params, const FragmentPredicate& admissible,
                                    double original_width) {
    return find_failure_plane(world, thickness, loads, params, admissible, original_width);
  }
  // The two parts of `s` on either side of the trace a -> b, each above `min_measure`.
  static std::optional<std::pair<Shape, Shape>> split(const Shape& s, const Vec& a, const Vec& b,
                                                      double min_measure) {
    return split_polygon(s, a, b, min_measure);
  }
  // The fragments of the search's best trace: the search cut them already.
  static std::optional<std::pair<Shape, Shape>> fragments(const Shape& /*world*/, const FailureSearch& search) {
    return search.fragments;
  }
  // The search works in the box plane: its points and directions are the world's.
  static Vec lift_point(const Shape& /*world*/, const Vec2& p) noexcept { return p; }
  static Vec lift_direction(const Shape& /*world*/, const Vec2& d) noexcept { return d; }
  // Which side of the trace a -> b the point p is on (the sign; 0 on the trace).
  static double side(const Shape& /*s*/, const Vec& a, const Vec& b, const Vec& p) noexcept {
    return cross(b - a, p - a);
  }
  static Torque moment(const Vec& r, const Vec& f) noexcept { return cross(r, f); }
  // Velocity of the material point at offset r from the centroid.
  static Vec point_velocity(const Vec& v, AngularVelocity w, const Vec& r) noexcept {
    return v + w * perp(r);
  }
  static Orientation advance(Orientation q, AngularVelocity w, double dt) noexcept { return q + w * dt; }
  // Rotation in the step: ω += h τ / I, then θ += ω Δt (about z, exact).
  static void kick_rotation(AngularVelocity& w, Torque tau, Inertia inv_inertia, Orientation /*q*/,
                            double h) noexcept {
    w += h * tau * inv_inertia;
  }
  static void drift_rotation(Orientation& q, AngularVelocity w, Inertia /*inertia*/, Inertia /*inv_inertia*/,
                             double dt) noexcept {
    q = advance(q, w, dt);
  }
  static void kick_lid_rotation(AngularVelocity& w, Torque tau, Inertia inertia, double h) noexcept {
    w += h * tau / inertia;
  }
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
    return geometry(polygon_overlap(a.begin(), a.size(), b.begin(), b.size()), thickness);
  }
  // Same, for a pair tested step after step (`separator`: rubble/overlap.hpp).
  static ContactGeometry<2> overlap(const Shape& a, const Shape& b, double thickness,
                                    std::int8_t& separator) noexcept {
    return geometry(polygon_overlap(a.begin(), a.size(), b.begin(), b.size(), separator), thickness);
  }
  static ContactGeometry<2> geometry(const OverlapGeometry& g, double thickness) noexcept {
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
