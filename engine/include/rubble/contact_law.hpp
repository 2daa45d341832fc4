#pragma once
// The soft contact law of docs/model.md, "Contact law", written once for any dimension D (2 for prism
// mode, 3 for polyhedron mode): the geometry of a contact arrives as numbers (overlap volume,
// contact area, unit normal, relative velocity at the point of application), so the law does
// not know what shapes produced them.
//
//   elastic     f_e = (E / l) max(0, V - V_p)              l = l_i + l_j (walls contribute 0)
//   viscous     f_v = 2 zeta sqrt(m_eff k_eff) v_n          k_eff = E A_c / l
//   plastic     f_n = min(f_e + f_v, sigma_p A_c) >= 0;      when capped, V_p grows so that
//               (E / l)(V - V_p) = sigma_p A_c (crushing is not recovered)
//   tangential  f_t <- rotate(f_t) - kappa k_eff v_t dt,     |f_t| <= mu_c f_n (Coulomb slip)
//
// Sign conventions: n points from body i to body j; v_rel is the velocity of j minus that of i
// at the contact point; the returned force acts on j (and its opposite on i). The history
// (tangential force, plastic volume) belongs to the contact and is reset when it ends.
#include <algorithm>
#include <cmath>

#include <Eigen/Core>

namespace rubble {

// The material constants a contact needs (one pair kind: particle-particle or particle-wall).
struct ContactMaterial {
  double youngs_modulus = 1.0e9;            // E, Pa
  double plastic_limit = 1.0e6;             // sigma_p, Pa
  double damping_ratio = 0.2;               // zeta, 1
  double tangential_stiffness_ratio = 0.5;  // kappa = k_t / k_eff, 1
  double friction = 0.3;                    // mu_c, 1
};

template <int D>
struct ContactHistory {
  Eigen::Matrix<double, D, 1> tangential_force = Eigen::Matrix<double, D, 1>::Zero();  // N
  double plastic_volume = 0.0;                                                         // m^3
  void reset() noexcept {
    tangential_force.setZero();
    plastic_volume = 0.0;
  }
};

template <int D>
struct ContactInput {
  using Vec = Eigen::Matrix<double, D, 1>;
  double volume = 0.0;        // V, overlap volume, m^3
  double contact_area = 0.0;  // A_c = |grad V|, m^2
  Vec normal = Vec::Zero();   // n, unit, from i to j
  Vec relative_velocity = Vec::Zero();  // v_j - v_i at the contact point, m/s
  double length_scale = 0.0;    // l, m
  double effective_mass = 0.0;  // m_eff, kg
};

template <int D>
struct ContactForce {
  using Vec = Eigen::Matrix<double, D, 1>;
  Vec force = Vec::Zero();    // total force on j, N
  double normal = 0.0;        // f_n, N (>= 0)
  double elastic = 0.0;       // f_e, N
  bool capped = false;        // f_n was limited by sigma_p A_c
  bool sliding = false;       // |f_t| was limited by mu_c f_n
};

// Normal stiffness k_eff = E A_c / l, N/m.
inline double contact_stiffness(double youngs_modulus, double contact_area, double length_scale) noexcept {
  return youngs_modulus * contact_area / length_scale;
}

// docs/model.md, "Critical time step": the central-difference step limit of a body of `mass`
// pressed on two opposite faces of area `face_area` (a bed under a lid, a column of blocks: it
// oscillates at ω² = 2k/m, not k/m), k = E face / sqrt(area / π) for a prism of cross-section
// `area`, shortened by the damping factor sqrt(1 + ζ²) − ζ. A pure function of the material and
// the block, so that the server can bound a run's cost without the engine.
inline double critical_time_step(double youngs_modulus, double damping_ratio, double area, double face_area,
                                 double mass) noexcept {
  const double damping_factor = std::sqrt(1.0 + damping_ratio * damping_ratio) - damping_ratio;
  const double k = contact_stiffness(youngs_modulus, face_area, std::sqrt(area / M_PI));
  return 2.0 * std::sqrt(mass / (2.0 * k)) * damping_factor;
}

template <int D>
inline ContactForce<D> contact_force(const ContactMaterial& mat, const ContactInput<D>& in,
                                     ContactHistory<D>& history, double dt) noexcept {
  using Vec = Eigen::Matrix<double, D, 1>;
  ContactForce<D> out;
  const double e_over_l = mat.youngs_modulus / in.length_scale;
  const double k_eff = e_over_l * in.contact_area;

  // Normal part.
  const double f_e = e_over_l * std::max(0.0, in.volume - history.plastic_volume);
  const double v_n = -in.relative_velocity.dot(in.normal);  // approach speed
  const double f_v = 2.0 * mat.damping_ratio * std::sqrt(in.effective_mass * k_eff) * v_n;
  const double cap = mat.plastic_limit * in.contact_area;
  double f_n = f_e + f_v;
  if (f_n > cap) {
    f_n = cap;
    out.capped = true;
    history.plastic_volume = std::max(history.plastic_volume, in.volume - cap / e_over_l);
  }
  f_n = std::max(f_n, 0.0);

  // Tangential part: rotate the stored force into the current tangent plane, keeping its size.
  Vec& f_t = history.tangential_force;
  const double old_size = f_t.norm();
  if (old_size > 0.0) {
    f_t -= f_t.dot(in.normal) * in.normal;
    const double new_size = f_t.norm();
    if (new_size > 0.0) f_t *= old_size / new_size;
  }
  const Vec v_t = in.relative_velocity - in.relative_velocity.dot(in.normal) * in.normal;
  f_t -= (mat.tangential_stiffness_ratio * k_eff * dt) * v_t;
  const double limit = mat.friction * f_n;
  const double size = f_t.norm();
  if (size > limit) {
    f_t *= (size > 0.0) ? limit / size : 0.0;
    out.sliding = true;
  }

  out.normal = f_n;
  out.elastic = f_e;
  out.force = f_n * in.normal + f_t;
  return out;
}

}  // namespace rubble
