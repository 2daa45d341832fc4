#pragma once
// Shapes shared by the tests.
#include <cmath>
#include <vector>

#include "rubble/polygon.hpp"
#include "rubble/rng.hpp"

namespace rubble::testing {

inline ConvexPolygon box(double x0, double y0, double x1, double y1) {
  return ConvexPolygon::box(x0, y0, x1, y1);
}

// The convex hull of `points` points uniform in the disc of radius `scale` around `at`
// (fewer vertices than points; may have fewer than three if the draw is degenerate).
inline ConvexPolygon random_convex(Rng& rng, int points, double scale, const Vec2& at) {
  std::vector<Vec2> pts;
  for (int k = 0; k < points; ++k) {
    const double r = scale * std::sqrt(rng.uniform());
    const double t = rng.uniform(0.0, 2.0 * M_PI);
    pts.push_back(at + Vec2(r * std::cos(t), r * std::sin(t)));
  }
  return convex_hull(pts);
}

}  // namespace rubble::testing
