// Polyhedron mode (rubble/polyhedron_mode.hpp): the compact shape of the World, its placement,
// the fast overlap, the principal frame, and breakage by projection onto the base plane.
#include "rubble/polyhedron_mode.hpp"

#include <algorithm>
#include <cmath>

#include <Eigen/Eigenvalues>
#include <fmt/format.h>

#include "rubble/error.hpp"
#include "rubble/rigid_rotation.hpp"

namespace rubble {
namespace {

Vec3 newell_area(const Polytope& p, int f) {
  Vec3 a = Vec3::Zero();
  const int b = p.face_start[f], e = p.face_start[f + 1];
  const Vec3& o = p.vertices[p.face_vertex[b]];
  for (int k = b + 1; k + 1 < e; ++k)
    a += (p.vertices[p.face_vertex[k]] - o).cross(p.vertices[p.face_vertex[k + 1]] - o);
  return 0.5 * a;
}

void set_planes(Polytope& p) {
  const int nf = static_cast<int>(p.face_start.size()) - 1;
  p.normals.resize(nf);
  p.offsets.resize(nf);
  for (int f = 0; f < nf; ++f) {
    const Vec3 a = newell_area(p, f);
    const double n = a.norm();
    p.normals[f] = n > 0.0 ? Vec3(a / n) : Vec3::UnitZ();
    Vec3 mean = Vec3::Zero();
    const int b = p.face_start[f], e = p.face_start[f + 1];
    for (int k = b; k < e; ++k) mean += p.vertices[p.face_vertex[k]];
    p.offsets[f] = p.normals[f].dot(mean / static_cast<double>(e - b));
  }
}

// ---- the overlap on per-thread buffers --------------------------------------------------------

// A polyhedron as a face soup: vertices of face f are pts[start[f] .. start[f + 1]); label 0 for
// faces of a, 1 for cut faces.
struct Soup {
  std::vector<Vec3> pts;
  std::vector<int> start{0};
  std::vector<unsigned char> label;
  void clear() {
    pts.clear();
    start.assign(1, 0);
    label.clear();
  }
  int faces() const noexcept { return static_cast<int>(label.size()); }
  void close_face(unsigned char l) {
    start.push_back(static_cast<int>(pts.size()));
    label.push_back(l);
  }
};

// A monotonic stand-in for atan2(y, x) in [0, 4): the order of the angles without the cost.
double pseudo_angle(double y, double x) noexcept {
  const double s = std::abs(x) + std::abs(y);
  if (s == 0.0) return 0.0;
  const double r = x / s;  // in [-1, 1], decreasing with the angle in the upper half
  return y >= 0.0 ? 1.0 - r : 3.0 + r;
}

bool lex_less(const Vec3& a, const Vec3& b) noexcept {
  if (a.x() != b.x()) return a.x() < b.x();
  if (a.y() != b.y()) return a.y() < b.y();
  return a.z() < b.z();
}

// The crossing of edge a-b with the plane, computed the same way from either direction (the two
// faces that share the edge get bit-identical points).
Vec3 crossing(const Vec3& a, double da, const Vec3& b, double db) noexcept {
  if (lex_less(b, a)) return b + (db / (db - da)) * (a - b);
  return a + (da / (da - db)) * (b - a);
}

// `in` clipped to n · x <= offset into `out`; the cap gets label 1. False when nothing is left.
bool clip_soup(const Soup& in, const Vec3& n, double offset, double tol, Soup& out, std::vector<Vec3>& cut,
               std::vector<std::pair<double, int>>& order, std::vector<double>& dist) {
  out.clear();
  cut.clear();
  dist.resize(in.pts.size());
  for (std::size_t k = 0; k < in.pts.size(); ++k) dist[k] = n.dot(in.pts[k]) - offset;
  for (int f = 0; f < in.faces(); ++f) {
    const int b = in.start[f], e = in.start[f + 1];
    const int first = static_cast<int>(out.pts.size());
    for (int k = b; k < e; ++k) {
      const int kq = k + 1 < e ? k + 1 : b;
      const Vec3& p = in.pts[k];
      const Vec3& q = in.pts[kq];
      const double dp = dist[k], dq = dist[kq];
      const bool p_in = dp <= tol, q_in = dq <= tol;
      if (p_in) {
        out.pts.push_back(p);
        if (std::abs(dp) <= tol) cut.push_back(p);
      }
      if (p_in != q_in && std::abs(dp) > tol && std::abs(dq) > tol) {
        const Vec3 x = crossing(p, dp, q, dq);
        out.pts.push_back(x);
        cut.push_back(x);
      }
    }
    // Drop repeats (a vertex on the plane next to a crossing) and faces left as a line.
    int w = first;
    for (int k = first; k < static_cast<int>(out.pts.size()); ++k) {
      if (w > first && (out.pts[k] - out.pts[w - 1]).squaredNorm() <= tol * tol) continue;
      out.pts[w++] = out.pts[k];
    }
    while (w - first > 1 && (out.pts[first] - out.pts[w - 1]).squaredNorm() <= tol * tol) --w;
    out.pts.resize(w);
    if (w - first >= 3) {
      out.close_face(in.label[f]);
    } else {
      out.pts.resize(first);
    }
  }
  if (cut.size() >= 3) {
    // The cap: the cut points ordered counter-clockwise about n (seen from outside).
    Vec3 m = Vec3::Zero();
    for (const Vec3& x : cut) m += x;
    m /= static_cast<double>(cut.size());
    const Vec3 e1 = n.unitOrthogonal(), e2 = n.cross(e1);
    order.clear();
    for (int k = 0; k < static_cast<int>(cut.size()); ++k) {
      const Vec3 r = cut[k] - m;
      order.emplace_back(pseudo_angle(r.dot(e2), r.dot(e1)), k);
    }
    std::sort(order.begin(), order.end());
    const int first = static_cast<int>(out.pts.size());
    for (const auto& [angle, k] : order) {
      (void)angle;
      if (static_cast<int>(out.pts.size()) > first && (cut[k] - out.pts.back()).squaredNorm() <= tol * tol) continue;
      out.pts.push_back(cut[k]);
    }
    while (static_cast<int>(out.pts.size()) - first > 1 && (out.pts[first] - out.pts.back()).squaredNorm() <= tol * tol)
      out.pts.pop_back();
    if (static_cast<int>(out.pts.size()) - first >= 3) {
      out.close_face(1);
    } else {
      out.pts.resize(first);
    }
  }
  return out.faces() >= 4;
}

// Signed distances of p's corners to a plane: (min, max).
std::pair<double, double> extent_along(const Polytope& p, const Vec3& n, double offset) noexcept {
  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  for (const Vec3& v : p.vertices) {
    const double d = n.dot(v) - offset;
    lo = std::min(lo, d);
    hi = std::max(hi, d);
  }
  return {lo, hi};
}

}  // namespace

// ---- conversions ------------------------------------------------------------------------------

Polytope to_polytope(const ConvexPolyhedron& p, const Vec3& base) {
  Polytope out;
  const Aabb3 bb = p.bounds();
  const double tol = 1e-12 * std::max(1e-300, (bb.hi - bb.lo).maxCoeff());
  out.face_start.push_back(0);
  for (const PolyFace& f : p.faces()) {
    for (const Vec3& x : f.vertices) {
      int k = 0;
      while (k < static_cast<int>(out.vertices.size()) && (out.vertices[k] - x).norm() > tol) ++k;
      if (k == static_cast<int>(out.vertices.size())) out.vertices.push_back(x);
      out.face_vertex.push_back(static_cast<std::uint16_t>(k));
    }
    out.face_start.push_back(static_cast<std::uint16_t>(out.face_vertex.size()));
  }
  out.base = base.normalized();
  set_planes(out);
  return out;
}

ConvexPolyhedron to_polyhedron(const Polytope& p) {
  std::vector<PolyFace> faces;
  for (int f = 0; f < p.face_count(); ++f) {
    PolyFace face;
    for (int k = p.face_start[f]; k < p.face_start[f + 1]; ++k) face.vertices.push_back(p.vertices[p.face_vertex[k]]);
    faces.push_back(std::move(face));
  }
  return ConvexPolyhedron(std::move(faces));
}

Polytope extruded_polytope(const ConvexPolygon& base, double z0, double z1) {
  return to_polytope(ConvexPolyhedron::extruded(base, z0, z1), Vec3::UnitZ());
}

MassProperties3 mass_properties(const Polytope& p) { return mass_properties(to_polyhedron(p)); }

Aabb3 bounding_box(const Polytope& p) noexcept {
  Aabb3 b;
  if (p.vertices.empty()) return b;
  b.lo = b.hi = p.vertices.front();
  for (const Vec3& v : p.vertices) {
    b.lo = b.lo.cwiseMin(v);
    b.hi = b.hi.cwiseMax(v);
  }
  return b;
}

ContactGeometry<3> polytope_overlap(const Polytope& a, const Polytope& b) {
  ContactGeometry<3> g;
  const Aabb3 ba = bounding_box(a), bb = bounding_box(b);
  if (!ba.overlaps(bb)) return g;
  const double tol = 1e-12 * std::max((ba.hi - ba.lo).maxCoeff(), (bb.hi - bb.lo).maxCoeff());
  // Separating planes among the faces of b (a wholly outside one) and of a; the planes of b that
  // cut a are the only ones a must be clipped by.
  struct Scratch {
    std::vector<std::pair<double, int>> cutting;  // (how far a reaches outside, face of b)
    Soup s0, s1;
    std::vector<Vec3> cut;
    std::vector<std::pair<double, int>> order;
    std::vector<double> dist;
  };
  thread_local Scratch scratch;
  auto& cutting = scratch.cutting;
  cutting.clear();
  for (int f = 0; f < b.face_count(); ++f) {
    const auto [lo, hi] = extent_along(a, b.normals[f], b.offsets[f]);
    if (lo >= -tol) return g;
    if (hi > tol) cutting.emplace_back(hi / (hi - lo), f);
  }
  for (int f = 0; f < a.face_count(); ++f)
    if (extent_along(b, a.normals[f], a.offsets[f]).first >= -tol) return g;
  // The plane that leaves the least of a first: the later cuts work on a smaller piece. (The
  // order changes the result only by round-off; it depends on the pair alone.)
  std::sort(cutting.begin(), cutting.end(), [](const auto& x, const auto& y) {
    return x.first > y.first || (x.first == y.first && x.second < y.second);
  });

  Soup& s0 = scratch.s0;
  Soup& s1 = scratch.s1;
  s0.clear();
  for (int f = 0; f < a.face_count(); ++f) {
    for (int k = a.face_start[f]; k < a.face_start[f + 1]; ++k) s0.pts.push_back(a.vertices[a.face_vertex[k]]);
    s0.close_face(0);
  }
  Soup* cur = &s0;
  Soup* next = &s1;
  for (const auto& [outside, f] : cutting) {
    (void)outside;
    if (!clip_soup(*cur, b.normals[f], b.offsets[f], tol, *next, scratch.cut, scratch.order, scratch.dist)) return g;
    std::swap(cur, next);
  }
  // V and x_c from the tetrahedra of a fan over each face from the first corner; S_n from a's
  // faces (label 0).
  const Vec3 r0 = cur->pts.front();
  double v6 = 0.0;
  Vec3 first = Vec3::Zero(), sn = Vec3::Zero();
  for (int f = 0; f < cur->faces(); ++f) {
    const int fb = cur->start[f], fe = cur->start[f + 1];
    const Vec3 q0 = cur->pts[fb] - r0;
    Vec3 area = Vec3::Zero();
    for (int k = fb + 1; k + 1 < fe; ++k) {
      const Vec3 q1 = cur->pts[k] - r0, q2 = cur->pts[k + 1] - r0;
      const Vec3 c = (q1 - q0).cross(q2 - q0);
      area += c;
      const double t6 = q0.dot(q1.cross(q2));
      v6 += t6;
      first += t6 * (q0 + q1 + q2);
    }
    if (cur->label[f] == 0) sn += area;
  }
  const double volume = v6 / 6.0;
  if (!(volume > 0.0)) return g;
  g.volume = volume;
  g.point = r0 + first / (4.0 * v6);
  sn *= 0.5;
  g.contact_area = sn.norm();
  if (g.contact_area > 0.0) g.normal = sn / g.contact_area;
  return g;
}

Polytope principal_frame(const Polytope& world, Vec3& centroid, Eigen::Quaterniond& orientation) {
  const MassProperties3 m = mass_properties(world);
  centroid = m.centroid;
  Mat3 r = Mat3::Identity();
  const Mat3& t = m.inertia;
  const double scale = t.diagonal().cwiseAbs().maxCoeff();
  const Mat3 off = t - Mat3(t.diagonal().asDiagonal());
  if (off.cwiseAbs().maxCoeff() > 1e-14 * scale) {
    const Eigen::SelfAdjointEigenSolver<Mat3> eig(t);
    const Mat3 v = eig.eigenvectors();
    // Each world axis takes the eigenvector closest to it (positive along it), so that the
    // orientation of a block near its principal pose is near the identity.
    bool used[3] = {false, false, false};
    for (int axis = 0; axis < 3; ++axis) {
      int best = -1;
      for (int k = 0; k < 3; ++k)
        if (!used[k] && (best < 0 || std::abs(v(axis, k)) > std::abs(v(axis, best)))) best = k;
      used[best] = true;
      r.col(axis) = v(axis, best) < 0.0 ? Vec3(-v.col(best)) : Vec3(v.col(best));
    }
    if (r.determinant() < 0.0) r.col(2) = -r.col(2);
  }
  orientation = Eigen::Quaterniond(r);
  orientation.normalize();
  Polytope body = world;
  const Mat3 rt = r.transpose();
  for (Vec3& v : body.vertices) v = rt * (v - centroid);
  for (int f = 0; f < body.face_count(); ++f) {
    body.offsets[f] -= body.normals[f].dot(centroid);
    body.normals[f] = rt * body.normals[f];
  }
  body.base = rt * world.base;
  return body;
}

// ---- PolyhedronMode -----------------------------------------------------------------------------

void PolyhedronMode::validate(const Shape& s, const std::string& what) {
  if (s.vertices.size() < 4 || s.face_count() < 4)
    throw Error(ErrorCode::degenerate_geometry, fmt::format("{}: a polyhedron needs at least 4 corners and 4 faces", what));
  rubble::validate(to_polyhedron(s), what);
  if (!(std::abs(s.base.norm() - 1.0) < 1e-9))
    throw Error(ErrorCode::degenerate_geometry,
                fmt::format("{}: the base plane's normal has length {:.6g} (must be 1)", what, s.base.norm()));
}

Polytope PolyhedronMode::translated(const Shape& s, const Vec& by) {
  Polytope out = s;
  for (Vec3& v : out.vertices) v += by;
  for (int f = 0; f < out.face_count(); ++f) out.offsets[f] += out.normals[f].dot(by);
  return out;
}

double PolyhedronMode::thickness(const Shape& world, double /*given*/) {
  return mean_thickness(to_polyhedron(world), BasePlane::from_normal(world.base));
}

PolyhedronMode::Inertia PolyhedronMode::inertia(const Shape& body, double mass) {
  const MassProperties3 m = mass_properties(body);
  return m.inertia.diagonal() * (mass / m.volume);
}

double PolyhedronMode::length_scale(const Shape& body) {
  return std::sqrt(area(project_outline(to_polyhedron(body), BasePlane::from_normal(body.base))) / M_PI);
}

double PolyhedronMode::radius(const Shape& body) noexcept {
  double r = 0.0;
  for (const Vec3& v : body.vertices) r = std::max(r, v.norm());
  return r;
}

double PolyhedronMode::longest_edge(const Shape& body) {
  return rubble::longest_edge(project_outline(to_polyhedron(body), BasePlane::from_normal(body.base)));
}

double PolyhedronMode::critical_time_step(const EngineParams& e, const Shape& s, double /*thickness*/,
                                          double mass) {
  double face = 0.0;
  for (int f = 0; f < s.face_count(); ++f) face = std::max(face, newell_area(s, f).norm());
  const double omega_area = area(project_outline(to_polyhedron(s), BasePlane::from_normal(s.base)));
  return rubble::critical_time_step(e.youngs_modulus, e.damping_ratio, omega_area, face, mass);
}

void PolyhedronMode::drift_rotation(Orientation& q, AngularVelocity& w, const Inertia& inertia,
                                    const Inertia& inv_inertia, double dt) noexcept {
  if (w.isZero(0.0)) return;
  RigidRotation r{q, angular_momentum(inertia, q, w)};
  rotate_free(r, inertia, dt);
  q = r.orientation;
  w = q * inv_inertia.cwiseProduct(q.conjugate() * r.angular_momentum);
}

PolyhedronMode::Orientation PolyhedronMode::advance(const Orientation& q, const AngularVelocity& w,
                                                    double dt) noexcept {
  const double speed = w.norm();
  if (speed == 0.0) return q;
  Orientation out = Eigen::Quaterniond(Eigen::AngleAxisd(speed * dt, w / speed)) * q;
  out.normalize();
  return out;
}

void PolyhedronMode::place(const Shape& body, const Vec& x, const Orientation& q, Shape& world) noexcept {
  if (world.vertices.size() != body.vertices.size() || world.face_vertex.size() != body.face_vertex.size() ||
      world.normals.size() != body.normals.size())
    world = body;
  const Mat3 r = q.toRotationMatrix();
  for (std::size_t k = 0; k < body.vertices.size(); ++k) world.vertices[k] = r * body.vertices[k] + x;
  for (int f = 0; f < body.face_count(); ++f) {
    world.normals[f] = r * body.normals[f];
    world.offsets[f] = body.offsets[f] + world.normals[f].dot(x);
  }
  world.base = r * body.base;
}

FailureSearch PolyhedronMode::find_failure(const Shape& world, double thickness, std::span<const Load> loads,
                                           const BreakageParams& params, const FragmentPredicate& admissible,
                                           double original_width) {
  const BasePlane base = BasePlane::from_normal(world.base);
  const ConvexPolygon omega = project_outline(to_polyhedron(world), base);
  // Planes start only at the contacts that load Ω from its boundary, as every contact of prism
  // mode does: the point within 1 % of w of the outline and the force more in the base plane
  // than across it. A contact on a face parallel to the base plane (the front and back walls of
  // the pseudo-2D box, a tilted corner digging into them) projects inside Ω with a force mostly
  // along e_b: it is a load on the fragment that holds it but starts no plane, because a line
  // from an interior point is not a cut across Ω and |O_i K_j| t̄ would be only a part of the
  // cut's area (docs/model.md, "Polyhedron mode").
  const double band = 0.01 * rubble::longest_edge(omega);
  thread_local std::vector<rubble::Load> projected;
  projected.clear();
  for (const Load3& l : loads) {
    const Vec2 x = base.coordinates(l.point);
    const Vec2 f = base.in_plane(l.force);
    double inside = std::numeric_limits<double>::infinity();
    for (int k = 0; k < omega.size(); ++k) {
      const Vec2 a = omega[k], e = omega[(k + 1) % omega.size()] - a;
      inside = std::min(inside, cross(e, x - a) / e.norm());
    }
    const bool in_plane = f.norm() >= std::abs(l.force.dot(base.normal));
    projected.push_back({x, f, l.contact, inside <= band && in_plane});
  }
  return find_failure_plane(omega, thickness, projected, params, admissible, original_width);
}

std::optional<std::pair<Polytope, Polytope>> PolyhedronMode::fragments(const Shape& world,
                                                                       const FailureSearch& search) {
  if (!search.best) return std::nullopt;
  const BasePlane base = BasePlane::from_normal(world.base);
  auto parts = split_perpendicular(to_polyhedron(world), base, search.best->origin, search.best->end);
  if (!parts) return std::nullopt;
  return std::make_pair(to_polytope(parts->first, world.base), to_polytope(parts->second, world.base));
}

Vec3 PolyhedronMode::lift_point(const Shape& world, const Vec2& p) {
  const BasePlane base = BasePlane::from_normal(world.base);
  return base.direction(p) + base.normal * base.normal.dot(centroid(world));
}

std::optional<std::pair<Polytope, Polytope>> PolyhedronMode::split(const Shape& s, const Vec& a, const Vec& b,
                                                                   double min_measure) {
  const BasePlane base = BasePlane::from_normal(s.base);
  auto parts = split_perpendicular(to_polyhedron(s), base, base.coordinates(a), base.coordinates(b));
  if (!parts) return std::nullopt;
  std::pair<Polytope, Polytope> out{to_polytope(parts->first, s.base), to_polytope(parts->second, s.base)};
  if (measure(out.first) < min_measure || measure(out.second) < min_measure) return std::nullopt;
  return out;
}

}  // namespace rubble
