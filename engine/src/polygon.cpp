#include "rubble/polygon.hpp"

#include <algorithm>
#include <cmath>

#include <fmt/format.h>

#include "rubble/error.hpp"

namespace rubble {

ConvexPolygon::ConvexPolygon(std::initializer_list<Vec2> vertices) {
  for (const Vec2& v : vertices) push_back(v);
}

void ConvexPolygon::push_back(const Vec2& p) {
  if (n_ >= kMaxPolygonVertices) {
    throw Error(ErrorCode::invalid_input,
                fmt::format("polygon has more than {} vertices (the engine's capacity)",
                            kMaxPolygonVertices));
  }
  v_[static_cast<std::size_t>(n_++)] = p;
}

ConvexPolygon ConvexPolygon::rectangle(double width, double height) {
  const double a = 0.5 * width, b = 0.5 * height;
  return ConvexPolygon{{-a, -b}, {a, -b}, {a, b}, {-a, b}};
}

ConvexPolygon ConvexPolygon::box(double x0, double y0, double x1, double y1) {
  return ConvexPolygon{{x0, y0}, {x1, y0}, {x1, y1}, {x0, y1}};
}

ConvexPolygon ConvexPolygon::regular(int n, double r) {
  ConvexPolygon p;
  for (int k = 0; k < n; ++k) {
    const double t = 2.0 * M_PI * k / n;
    p.push_back({r * std::cos(t), r * std::sin(t)});
  }
  return p;
}

double signed_area(const ConvexPolygon& p) noexcept {
  const int n = p.size();
  if (n < 3) return 0.0;
  const Vec2 o = p[0];
  double s = 0.0;
  for (int k = 1; k + 1 < n; ++k) s += cross(p[k] - o, p[k + 1] - o);
  return 0.5 * s;
}

double area(const ConvexPolygon& p) noexcept { return std::abs(signed_area(p)); }

Vec2 centroid(const ConvexPolygon& p) noexcept {
  const int n = p.size();
  if (n == 0) return {0.0, 0.0};
  const Vec2 o = p[0];
  double a2 = 0.0;
  Vec2 c(0.0, 0.0);
  for (int k = 1; k + 1 < n; ++k) {
    const Vec2 u = p[k] - o, w = p[k + 1] - o;
    const double t = cross(u, w);
    a2 += t;
    c += t * (u + w);
  }
  if (a2 == 0.0) {  // degenerate: mean of the vertices
    Vec2 m(0.0, 0.0);
    for (const Vec2& v : p) m += v;
    return m / n;
  }
  return o + c / (3.0 * a2);
}

double polar_moment(const ConvexPolygon& p) noexcept {
  // Sum over the triangles (c, v_k, v_k+1) fanned from the centroid; for a triangle with
  // vertices 0, u, w the polar moment about 0 is (a2/12)(u.u + u.w + w.w), a2 = cross(u, w).
  const int n = p.size();
  if (n < 3) return 0.0;
  const Vec2 c = centroid(p);
  double j = 0.0;
  for (int k = 0; k < n; ++k) {
    const Vec2 u = p[k] - c, w = p[(k + 1) % n] - c;
    j += cross(u, w) * (u.dot(u) + u.dot(w) + w.dot(w));
  }
  return std::abs(j) / 12.0;
}

Aabb2 bounding_box(const ConvexPolygon& p) noexcept {
  Aabb2 b{p[0], p[0]};
  for (const Vec2& v : p) {
    b.lo = b.lo.cwiseMin(v);
    b.hi = b.hi.cwiseMax(v);
  }
  return b;
}

double circumradius(const ConvexPolygon& p, const Vec2& origin) noexcept {
  double r2 = 0.0;
  for (const Vec2& v : p) r2 = std::max(r2, (v - origin).squaredNorm());
  return std::sqrt(r2);
}

double longest_edge(const ConvexPolygon& p) noexcept {
  // One square root: sqrt is monotone, so this equals the largest of the edges' norms bit for bit.
  const int n = p.size();
  double l2 = 0.0;
  for (int k = 0; k < n; ++k) l2 = std::max(l2, (p[k + 1 == n ? 0 : k + 1] - p[k]).squaredNorm());
  return std::sqrt(l2);
}

double perimeter(const ConvexPolygon& p) noexcept {
  double l = 0.0;
  for (int k = 0; k < p.size(); ++k) l += (p[(k + 1) % p.size()] - p[k]).norm();
  return l;
}

std::optional<std::string> validation_error(const ConvexPolygon& p, double min_area) {
  const int n = p.size();
  if (n < 3) return fmt::format("has {} vertices (at least 3 needed)", n);
  for (int k = 0; k < n; ++k) {
    if (!std::isfinite(p[k].x()) || !std::isfinite(p[k].y()))
      return fmt::format("vertex {} is not finite", k);
  }
  const double scale = std::max(perimeter(p), 1e-300);
  for (int k = 0; k < n; ++k) {
    const Vec2& a = p[(k + n - 1) % n];
    const Vec2& b = p[k];
    const Vec2& c = p[(k + 1) % n];
    const Vec2 e1 = b - a, e2 = c - b;
    if (e1.norm() <= 1e-12 * scale) return fmt::format("vertices {} and {} coincide", (k + n - 1) % n, k);
    const double turn = cross(e1, e2);
    // Defensive: a turn that is zero within round-off is a collinear vertex, not a corner.
    if (std::abs(turn) <= 1e-12 * e1.norm() * e2.norm())
      return fmt::format("vertex {} is collinear with its neighbours", k);
    if (turn < 0.0) return fmt::format("turns clockwise at vertex {} (not convex and counter-clockwise)", k);
  }
  // Convex turns everywhere but winding more than once around (a star) is caught here.
  double angle_sum = 0.0;
  for (int k = 0; k < n; ++k) {
    const Vec2 e1 = p[k] - p[(k + n - 1) % n], e2 = p[(k + 1) % n] - p[k];
    angle_sum += std::atan2(cross(e1, e2), e1.dot(e2));
  }
  if (std::abs(angle_sum - 2.0 * M_PI) > 1e-6) return "winds more than once (self-intersecting)";
  const double a = signed_area(p);
  if (!(a > min_area)) return fmt::format("has area {:.6g} m^2 (must exceed {:.6g} m^2)", a, min_area);
  return std::nullopt;
}

void validate(const ConvexPolygon& p, const std::string& what, double min_area) {
  if (auto err = validation_error(p, min_area)) {
    throw Error(ErrorCode::degenerate_geometry, fmt::format("{} {}", what, *err));
  }
}

ConvexPolygon transformed(const ConvexPolygon& p, const Vec2& translation, double angle) {
  const double c = std::cos(angle), s = std::sin(angle);
  ConvexPolygon out;
  for (const Vec2& v : p) out.push_back({c * v.x() - s * v.y() + translation.x(),
                                         s * v.x() + c * v.y() + translation.y()});
  return out;
}

ConvexPolygon translated(const ConvexPolygon& p, const Vec2& translation) {
  ConvexPolygon out;
  for (const Vec2& v : p) out.push_back(v + translation);
  return out;
}

ConvexPolygon clip_by_halfplane(const ConvexPolygon& p, const Vec2& point, const Vec2& normal,
                                double merge_tol) {
  ConvexPolygon out;
  const int n = p.size();
  auto push = [&](const Vec2& v) {
    if (out.size() > 0 && (v - out[out.size() - 1]).norm() <= merge_tol) return;
    out.push_back(v);
  };
  for (int k = 0; k < n; ++k) {
    const Vec2& s = p[k];
    const Vec2& e = p[(k + 1) % n];
    const double ds = (s - point).dot(normal);
    const double de = (e - point).dot(normal);
    if (ds <= 0.0) push(s);
    if ((ds < 0.0 && de > 0.0) || (ds > 0.0 && de < 0.0)) {
      const double t = ds / (ds - de);
      push(s + t * (e - s));
    }
  }
  if (out.size() > 1 && (out[0] - out[out.size() - 1]).norm() <= merge_tol) {
    ConvexPolygon trimmed;
    for (int k = 0; k + 1 < out.size(); ++k) trimmed.push_back(out[k]);
    out = trimmed;
  }
  if (out.size() < 3) out.clear();
  return out;
}

ConvexPolygon convex_hull(std::vector<Vec2> pts) {
  std::sort(pts.begin(), pts.end(), [](const Vec2& a, const Vec2& b) {
    return a.x() < b.x() || (a.x() == b.x() && a.y() < b.y());
  });
  pts.erase(std::unique(pts.begin(), pts.end()), pts.end());
  if (pts.size() < 3) return ConvexPolygon(pts.begin(), pts.end());
  std::vector<Vec2> h(2 * pts.size());
  std::size_t k = 0;
  for (std::size_t i = 0; i < pts.size(); ++i) {
    while (k >= 2 && cross(h[k - 1] - h[k - 2], pts[i] - h[k - 2]) <= 0.0) --k;
    h[k++] = pts[i];
  }
  for (std::size_t i = pts.size() - 1, t = k + 1; i > 0; --i) {
    while (k >= t && cross(h[k - 1] - h[k - 2], pts[i - 1] - h[k - 2]) <= 0.0) --k;
    h[k++] = pts[i - 1];
  }
  h.resize(k - 1);
  return ConvexPolygon(h.begin(), h.end());
}

}  // namespace rubble
