#pragma once
// Convex polygon geometry for prism (2.5D) mode.
//
// A ConvexPolygon holds at most kMaxPolygonVertices vertices inline (no heap), counter-clockwise.
// Every function here is pure: it takes shapes by value or reference and returns new values.
// Mass properties are per unit thickness and unit density; a prism of thickness t and density
// rho has mass rho*t*area and polar moment rho*t*polar_moment.
//
// Validity (validate()): at least three vertices, all finite, strictly convex turn at every
// vertex (no collinear or repeated vertices), counter-clockwise, area above a floor.
#include <array>
#include <cstddef>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

namespace rubble {

using Vec2 = Eigen::Vector2d;

inline constexpr int kMaxPolygonVertices = 16;

struct Aabb2 {
  Vec2 lo{0.0, 0.0};
  Vec2 hi{0.0, 0.0};
  bool overlaps(const Aabb2& o) const noexcept {
    return lo.x() <= o.hi.x() && o.lo.x() <= hi.x() && lo.y() <= o.hi.y() && o.lo.y() <= hi.y();
  }
  Aabb2 inflated(double margin) const noexcept {
    return {lo - Vec2(margin, margin), hi + Vec2(margin, margin)};
  }
};

class ConvexPolygon {
 public:
  ConvexPolygon() = default;
  // Vertices in counter-clockwise order. Throws Error(invalid_input) above the capacity.
  // Does not validate convexity: call validate() for shapes that come from a user.
  explicit ConvexPolygon(std::initializer_list<Vec2> vertices);
  template <class It>
  ConvexPolygon(It first, It last) {
    for (; first != last; ++first) push_back(*first);
  }

  static ConvexPolygon rectangle(double width, double height);  // centred at the origin
  // The axis-aligned rectangle [x0, x1] x [y0, y1] (x0 < x1, y0 < y1), m.
  static ConvexPolygon box(double x0, double y0, double x1, double y1);
  static ConvexPolygon regular(int n, double circumradius);     // centred at the origin

  int size() const noexcept { return n_; }
  bool empty() const noexcept { return n_ == 0; }
  const Vec2& operator[](int k) const noexcept { return v_[static_cast<std::size_t>(k)]; }
  Vec2& operator[](int k) noexcept { return v_[static_cast<std::size_t>(k)]; }
  const Vec2* begin() const noexcept { return v_.data(); }
  const Vec2* end() const noexcept { return v_.data() + n_; }
  void push_back(const Vec2& p);  // throws above capacity
  void clear() noexcept { n_ = 0; }

 private:
  std::array<Vec2, kMaxPolygonVertices> v_{};
  int n_ = 0;
};

// Signed area (positive for counter-clockwise).
double signed_area(const ConvexPolygon& p) noexcept;
double area(const ConvexPolygon& p) noexcept;
Vec2 centroid(const ConvexPolygon& p) noexcept;
// Second moment of area about the centroid, about the axis normal to the plane (J = Ix + Iy).
double polar_moment(const ConvexPolygon& p) noexcept;
Aabb2 bounding_box(const ConvexPolygon& p) noexcept;
// Largest distance from `origin` to a vertex.
double circumradius(const ConvexPolygon& p, const Vec2& origin) noexcept;
double longest_edge(const ConvexPolygon& p) noexcept;
double perimeter(const ConvexPolygon& p) noexcept;

// Empty if valid, else a sentence saying what is wrong. `min_area` in m^2.
std::optional<std::string> validation_error(const ConvexPolygon& p, double min_area = 0.0);
// Throws Error(degenerate_geometry) naming `what` when the polygon is not valid.
void validate(const ConvexPolygon& p, const std::string& what, double min_area = 0.0);

// Rigid transform: rotate by `angle` (rad, counter-clockwise) about the origin, then translate.
ConvexPolygon transformed(const ConvexPolygon& p, const Vec2& translation, double angle);
ConvexPolygon translated(const ConvexPolygon& p, const Vec2& translation);

// The part of `p` on the side of the line through `point` with normal `normal` where
// (x - point) . normal <= 0. May be empty. Repeated vertices closer than `merge_tol` (m) are merged.
ConvexPolygon clip_by_halfplane(const ConvexPolygon& p, const Vec2& point, const Vec2& normal,
                                double merge_tol = 0.0);

// Convex hull (Andrew's monotone chain) of a point set, counter-clockwise, collinear points dropped.
ConvexPolygon convex_hull(std::vector<Vec2> points);

// 2D cross product (z component).
inline double cross(const Vec2& a, const Vec2& b) noexcept { return a.x() * b.y() - a.y() * b.x(); }
// Rotate a vector by +90 degrees.
inline Vec2 perp(const Vec2& a) noexcept { return {-a.y(), a.x()}; }

}  // namespace rubble
