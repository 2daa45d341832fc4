#pragma once
// Rotation of a rigid body in 3D for polyhedron mode (issue 15): orientation as a unit
// quaternion (body to world), the angular momentum L in the world frame, the principal moments
// of inertia (I1, I2, I3) and the principal axes fixed in the body frame.
//
// The scheme: velocity Verlet's kick-drift-kick for L (kick: L += h τ, τ the torque in the world
// frame), and for the drift the free rotation over Δt by the splitting of Dullweber, Leimkuhler
// and McLachlan (J. Chem. Phys. 107, 1997): the kinetic energy T = Σ π_i² / 2 I_i (π = Rᵀ L, the
// body angular momentum) is split into its three terms, whose flows are exact rotations about one
// body axis each, composed symmetrically (1/2, 2/2, 3, 2/2, 1/2 of Δt over the axes 1, 2, 3, 2, 1).
//
// Why this one: each sub-flow rotates π by −θ about e_i and the body by +θ about the same axis,
// so L = R π does not change at all (the angular momentum of a free body is conserved to
// round-off, step after step), the quaternion stays a unit quaternion (renormalised against
// round-off only), the composition is symplectic and time-reversible, hence second order with an
// energy error that oscillates instead of drifting; and it needs no iteration (the implicit
// midpoint rule would), so it is as deterministic as the rest of the step. An explicit
// Euler-type update of ω would let |L| and T drift on a tumbling block.
#include <Eigen/Core>
#include <Eigen/Geometry>

namespace rubble {

struct RigidRotation {
  Eigen::Quaterniond orientation = Eigen::Quaterniond::Identity();  // body -> world (principal axes)
  Eigen::Vector3d angular_momentum = Eigen::Vector3d::Zero();       // L, world frame, kg m^2/s
};

// ω in the world frame, rad/s: R I⁻¹ Rᵀ L.
inline Eigen::Vector3d angular_velocity(const RigidRotation& r, const Eigen::Vector3d& principal_inertia) {
  const Eigen::Vector3d pi = r.orientation.conjugate() * r.angular_momentum;
  return r.orientation * pi.cwiseQuotient(principal_inertia);
}

// T = Σ π_i² / 2 I_i, J.
inline double rotational_energy(const RigidRotation& r, const Eigen::Vector3d& principal_inertia) {
  const Eigen::Vector3d pi = r.orientation.conjugate() * r.angular_momentum;
  return 0.5 * pi.cwiseProduct(pi).cwiseQuotient(principal_inertia).sum();
}

// The free rotation over dt (no torque): the symmetric splitting above.
inline void rotate_free(RigidRotation& r, const Eigen::Vector3d& principal_inertia, double dt) {
  Eigen::Vector3d pi = r.orientation.conjugate() * r.angular_momentum;
  Eigen::Quaterniond q = r.orientation;
  const auto flow = [&](int axis, double t) {
    const double theta = t * pi[axis] / principal_inertia[axis];
    const Eigen::Vector3d e = Eigen::Vector3d::Unit(axis);
    // π by −θ about e_axis (Euler's equations for the single term), the body by +θ about it.
    pi = Eigen::AngleAxisd(-theta, e) * pi;
    q = q * Eigen::Quaterniond(Eigen::AngleAxisd(theta, e));
  };
  flow(0, 0.5 * dt);
  flow(1, 0.5 * dt);
  flow(2, dt);
  flow(1, 0.5 * dt);
  flow(0, 0.5 * dt);
  q.normalize();
  r.orientation = q;
  // L is the same by construction; writing it back from π would only add round-off.
}

// One kick-drift-kick step under a constant world-frame torque τ (N m).
inline void rotate_step(RigidRotation& r, const Eigen::Vector3d& principal_inertia, const Eigen::Vector3d& torque,
                        double dt) {
  r.angular_momentum += 0.5 * dt * torque;
  rotate_free(r, principal_inertia, dt);
  r.angular_momentum += 0.5 * dt * torque;
}

}  // namespace rubble
