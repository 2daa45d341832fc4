#pragma once
// Polyhedron (3D) mode (issue 15): the mode traits of World<PolyhedronMode>, next to PrismMode
// (rubble/prism.hpp, which lists what a mode supplies).
//
// A particle is a convex polyhedron with six degrees of freedom. Its shape in the World is a
// Polytope: the unique corners, the faces as index loops, the face planes, and the normal of
// its base plane (docs/model.md, "Breakage" in 3D), all in one compact record that placing
// rewrites in place (no allocation in the step). The body frame is the principal frame of the
// inertia tensor (the axes chosen closest to the world axes, so that an axis-aligned block keeps
// the identity orientation); the orientation is a unit quaternion; the state of rotation is the
// world angular velocity ω, and the drift is the symmetric splitting of
// Dullweber–Leimkuhler–McLachlan on L = R I Rᵀ ω (rubble/rigid_rotation.hpp), which conserves
// the angular momentum of a free body.
//
// The length scale of the contact law is the equivalent radius in the base plane,
// ℓ = √(area(Ω) / π), Ω the projection of the body onto its base plane: an extruded block of
// prism mode has exactly the ℓ of prism mode, so the two modes run the same contact law on the
// same scene (docs/model.md, "Polyhedron mode", says why not (3V / 4π)^(1/3)). The mean thickness
// t̄ = V / area(Ω) takes the place of prism mode's thickness in the breakage search.
//
// The lid of a 3D scene moves as in prism mode: driven in x, free in y and in rotation about z;
// the other degrees of freedom of particles are free (a pseudo-2D box holds them with its front
// and back walls).
#include <cmath>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "rubble/breakage.hpp"
#include "rubble/contact_law.hpp"
#include "rubble/params.hpp"
#include "rubble/polyhedron.hpp"
#include "rubble/prism.hpp"  // ContactGeometry

namespace rubble {

struct Polytope {
  std::vector<Vec3> vertices;              // the unique corners, m
  std::vector<std::uint16_t> face_start;   // face f's loop is face_vertex[face_start[f] .. face_start[f + 1])
  std::vector<std::uint16_t> face_vertex;  // corner indices, counter-clockwise seen from outside
  std::vector<Vec3> normals;               // outward unit normal of each face
  std::vector<double> offsets;             // n · x on each face's plane, m
  Vec3 base = Vec3::UnitZ();               // the base plane's normal (inherited by fragments)

  int face_count() const noexcept { return static_cast<int>(normals.size()); }
  bool empty() const noexcept { return vertices.empty(); }
};

// From a validated convex polyhedron (corners closer than 1e-12 of its size are one corner).
Polytope to_polytope(const ConvexPolyhedron& p, const Vec3& base = Vec3::UnitZ());
ConvexPolyhedron to_polyhedron(const Polytope& p);
// The block of prism mode, extruded over [z0, z1], base plane z.
Polytope extruded_polytope(const ConvexPolygon& base, double z0, double z1);

// Volume and centroid (per unit density), and the inertia tensor about the centroid.
MassProperties3 mass_properties(const Polytope& p);
Aabb3 bounding_box(const Polytope& p) noexcept;
// The exact overlap of two convex polytopes: V, x_c, A_c = |S_n|, n = S_n / A_c (from a into b),
// S_n = ∇V the flux through a's boundary. The same quantities as overlap() of polyhedron.hpp,
// computed on reused per-thread buffers after a separating-plane test on the face planes.
ContactGeometry<3> polytope_overlap(const Polytope& a, const Polytope& b);

// The body frame of a shape given in world coordinates: its centroid, the rotation from the
// principal frame to the world, and the shape in the principal frame.
Polytope principal_frame(const Polytope& world, Vec3& centroid, Eigen::Quaterniond& orientation);

struct Load3 {
  Vec3 point = Vec3::Zero();  // m
  Vec3 force = Vec3::Zero();  // N, on the particle
  int contact = -1;           // the pair it comes from
};

struct PolyhedronMode {
  static constexpr int dim = 3;
  static constexpr const char* name = "polyhedron";
  using Vec = Vec3;
  using Orientation = Eigen::Quaterniond;  // body (principal frame) -> world
  using AngularVelocity = Vec3;            // ω, world frame, rad/s
  using Torque = Vec3;                     // N m, world frame
  using Inertia = Vec3;                    // moments about the body axes, kg m^2
  using Shape = Polytope;
  using Box = Aabb3;
  using Load = Load3;

  static Vec zero() noexcept { return Vec::Zero(); }
  static Orientation identity() noexcept { return Orientation::Identity(); }
  static AngularVelocity no_spin() noexcept { return Vec3::Zero(); }
  static Torque no_torque() noexcept { return Vec3::Zero(); }
  static Vec lift(const Vec2& g) noexcept { return {g.x(), g.y(), 0.0}; }

  // ---- shapes --------------------------------------------------------------------------------
  static void validate(const Shape& s, const std::string& what);
  static Vec centroid(const Shape& s) { return mass_properties(s).centroid; }
  static Shape translated(const Shape& s, const Vec& by);
  static Shape body_frame(const Shape& world, Vec& centroid, Orientation& q) {
    return principal_frame(world, centroid, q);
  }
  static double measure(const Shape& s) { return mass_properties(s).volume; }
  // The mass comes from the volume; `thickness` (the mean thickness) is not needed.
  static double mass(const Shape& s, double /*thickness*/, double density) { return density * measure(s); }
  // The mean thickness t̄ = V / area(Ω), m (the given value is prism mode's and is not used).
  static double thickness(const Shape& world, double given);
  // The moments about the axes of the frame the shape is given in (the principal moments for a
  // body-frame shape), scaled to `mass`.
  static Inertia inertia(const Shape& body, double mass);
  static Inertia inverse(const Inertia& i) noexcept { return i.cwiseInverse(); }
  static double length_scale(const Shape& body);
  static double radius(const Shape& body) noexcept;
  // The longest edge of Ω (w of a block: its longest edge in the base plane).
  static double longest_edge(const Shape& body);
  // Pressed on its largest face: k = E A_face / ℓ.
  static double critical_time_step(const EngineParams& e, const Shape& s, double thickness, double mass);
  static double rotational_energy(const Inertia& inertia, const Orientation& q, const AngularVelocity& w) noexcept {
    const Vec3 wb = q.conjugate() * w;
    return 0.5 * wb.cwiseProduct(wb).dot(inertia);
  }
  // L = R I Rᵀ ω, kg m^2/s; the global damping's torque is c L.
  static Vec3 angular_momentum(const Inertia& inertia, const Orientation& q, const AngularVelocity& w) noexcept {
    return q * inertia.cwiseProduct(q.conjugate() * w);
  }
  static Torque damping_torque(double c, const Inertia& inertia, const Orientation& q,
                               const AngularVelocity& w) noexcept {
    return c * angular_momentum(inertia, q, w);
  }

  // ---- motion --------------------------------------------------------------------------------
  static Torque moment(const Vec& r, const Vec& f) noexcept { return r.cross(f); }
  static Vec point_velocity(const Vec& v, const AngularVelocity& w, const Vec& r) noexcept { return v + w.cross(r); }
  // The half-kick of rotation at a fixed orientation: ω += h R I⁻¹ Rᵀ τ.
  static void kick_rotation(AngularVelocity& w, const Torque& tau, const Inertia& inv_inertia, const Orientation& q,
                            double h) noexcept {
    w += h * (q * inv_inertia.cwiseProduct(q.conjugate() * tau));
  }
  // The drift of rotation: the free rotation over dt (orientation and ω; L unchanged).
  static void drift_rotation(Orientation& q, AngularVelocity& w, const Inertia& inertia, const Inertia& inv_inertia,
                             double dt) noexcept;
  // A boundary's rotation (about a fixed axis: exact).
  static Orientation advance(const Orientation& q, const AngularVelocity& w, double dt) noexcept;
  // The lid rotates about z only (as in prism mode).
  static void kick_lid_rotation(AngularVelocity& w, const Torque& tau, const Inertia& inertia, double h) noexcept {
    w.z() += h * tau.z() / inertia.z();
  }
  static double displacement(const Vec& x, const Orientation& q, const Vec& x0, const Orientation& q0,
                             double radius) noexcept {
    return (x - x0).norm() + radius * q.angularDistance(q0);
  }
  static void place(const Shape& body, const Vec& x, const Orientation& q, Shape& world) noexcept;
  static Box bounds(const Shape& world) noexcept { return bounding_box(world); }
  static ContactGeometry<3> overlap(const Shape& a, const Shape& b, double /*thickness*/) {
    return polytope_overlap(a, b);
  }
  static ContactGeometry<3> overlap(const Shape& a, const Shape& b, double thickness,
                                    std::int8_t& /*separator: prism mode's hint*/) {
    return overlap(a, b, thickness);
  }

  // ---- breakage: the search of prism mode on the projection onto the base plane --------------
  static FailureSearch find_failure(const Shape& world, double thickness, std::span<const Load> loads,
                                    const BreakageParams& params, const FragmentPredicate& admissible,
                                    double original_width);
  // The two parts of the body on either side of the plane through the search's best trace,
  // perpendicular to the base plane: (left, right) as in FailureSearch::fragments.
  static std::optional<std::pair<Shape, Shape>> fragments(const Shape& world, const FailureSearch& search);
  // A point / direction of the base plane's coordinates in the world (at the centroid's height).
  static Vec lift_point(const Shape& world, const Vec2& p);
  static Vec lift_direction(const Shape& world, const Vec2& d) {
    return BasePlane::from_normal(world.base).direction(d);
  }
  // The split of the body by the plane through a and b perpendicular to its base plane.
  static std::optional<std::pair<Shape, Shape>> split(const Shape& s, const Vec& a, const Vec& b, double min_measure);
  // Which side of that plane p is on (positive: left of a -> b seen from the base normal).
  static double side(const Shape& s, const Vec& a, const Vec& b, const Vec& p) noexcept {
    return (p - a).dot(s.base.cross(b - a));
  }
};

}  // namespace rubble
