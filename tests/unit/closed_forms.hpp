#pragma once
// Closed-form answers shared by the verification tests of both modes.
#include <cmath>

namespace rubble::testing {

// Restitution of a linear spring-dashpot whose force may not pull (f = k d + c d' >= 0): the
// contact ends when the force, not the overlap, returns to zero. With omega = 1,
// d(t) = e^{-zeta t} sin(w t) / w, w = sqrt(1 - zeta^2), and d'(t) = e^{-zeta t}(cos w t -
// (zeta / w) sin w t); the end t* solves d + 2 zeta d' = 0 in (pi / 2w, pi / w), e = -d'(t*).
inline double restitution_without_tension(double zeta) {
  const double w = std::sqrt(1 - zeta * zeta);
  auto d = [&](double t) { return std::exp(-zeta * t) * std::sin(w * t) / w; };
  auto dd = [&](double t) { return std::exp(-zeta * t) * (std::cos(w * t) - zeta / w * std::sin(w * t)); };
  double lo = 0.5 * M_PI / w, hi = M_PI / w;
  for (int k = 0; k < 200; ++k) {
    const double mid = 0.5 * (lo + hi);
    (d(mid) + 2 * zeta * dd(mid) > 0 ? lo : hi) = mid;
  }
  return -dd(0.5 * (lo + hi));
}

}  // namespace rubble::testing
