#pragma once
// The breakage model of docs/model.md, "Breakage", prism (2.5D) mode: pure functions only.
//
// In prism mode the base plane is the box plane (e_b = z), so the projected boundary Omega is the
// particle's polygon itself (world frame) and the projected contact forces are the in-plane
// forces. Failure planes are perpendicular to the box plane; each is represented by its trace,
// a line in the x-y plane.
//
//   boundary mesh   K_j: Omega's vertices, plus points that split every edge into
//                   ceil(length / spacing) equal parts (spacing = mesh_spacing * w, w the longest
//                   edge of Omega: "the particle's largest side").
//   candidate       the line through a load point O_i and a mesh point K_j. Skipped when
//                   |O_i K_j| < min_line_fraction * w, or when O_i and K_j are on the same edge
//                   (O_i within boundary_band_fraction * w of the edge's line): such a line lies
//                   along Omega's boundary.
//   two parts       the line (extended across Omega: the cut is the full chord) divides Omega into
//                   the part LEFT of O_i -> K_j (side = +1) and the part RIGHT of it (side = -1).
//   fragment force  for each part, the sum of the loads whose points lie in that part, taken
//                   as a closed half-plane: the load at O_i belongs to both parts, and so does
//                   any other load exactly on the line (e.g. one at K_j), just as split_polygon
//                   gives a vertex on the line to both parts. (Dropping on-line loads from both
//                   parts instead would unbalance both by that load: a spurious failure whenever
//                   a mesh point hits a load.) Classification is exact (CGAL orientation
//                   predicate), so it does not depend on the compiler or the machine.
//   stresses        e_s = (K_j - O_i) / |K_j - O_i|, e_n the unit normal of the line pointing INTO
//                   the part, A* = |O_i K_j| * t (t the prism thickness);
//                       tau   =  (sum f) . e_s / A*      (signed, Pa)
//                       sigma = -(sum f) . e_n / A*      (Pa, COMPRESSION POSITIVE: forces that
//                                                         push into the part across the line)
//                       F     = |tau| - (c + mu sigma)   (Pa; admissible while F < 0)
//                   A line's F is the larger of its two parts' F; `side` says which part.
//   failure         the largest F >= 0 over the admissible candidates (admissibility is
//                   decided before F: docs/model.md, "Admissibility and splitting"): a
//                   candidate is admissible when both
//                   fragments are valid (polygon.hpp validation_error), each above
//                   min_fragment_area_fraction of the parent's area and at least
//                   min_fragment_width_fraction * (the original block's w) wide, and the
//                   caller's predicate
//                   accepts them (the World's `refuse` time-step rule, when chosen). A failing
//                   line that would cut a sliver is dropped at once by an area filter (counted in
//                   `slivers`); the others are tried in decreasing F (ties: lower load index, then
//                   lower mesh index) until the exact split and the predicate accept one, so the
//                   search returns the most critical admissible plane however many slivers fail
//                   first.
//
// Cost. For n loads and M mesh points the search is O(n * M * n) sign tests (a floating-point
// filter, the exact predicate only when a sign is uncertain); the mesh is walked on the fly; no
// heap allocation unless there are more than 33 loads or a line fails; no polygon is built
// unless F >= 0. A force bound skips what cannot fail: a part's force is both f_O + (the loads in
// it) and R - (the loads only in the other part), R the resultant, so its magnitude is at most
// (S + |R|) / 2 with S = sum |f_i|; since |f_s| + mu f_n <= sqrt(1 + mu^2) |f|, a line longer than
//     L_crit = sqrt(1 + mu^2) (S + |R|) / (2 c t)
// has F < 0. Only the mesh points within L_crit of O_i are visited (a range per edge); if L_crit
// is below the shortest admissible line nothing is evaluated at all.
//
// Splitting. split_polygon cuts a convex polygon by an infinite line. Vertices are classified
// with CGAL's exact orientation predicate (Epick); vertices exactly on the line belong to both
// parts; each crossing point is computed once and shared by both parts (so the siblings share
// their cut edge bit for bit and tile the parent: areas sum to the parent's up to round-off); a
// crossing within 1e-9 perimeters of a vertex snaps to that vertex (a slightly rotated cut
// rather than a near-duplicate vertex). The area defect of the split is only the rounding of
// the two crossing points to doubles (~ ulp(coordinates) x edge length). Either part invalid, above kMaxPolygonVertices, or not
// above min_area: no split (nullopt), never a degenerate fragment.
#include <cmath>
#include <cstdint>
#include <functional>
#include <limits>
#include <optional>
#include <span>
#include <utility>
#include <vector>

#include <Eigen/Geometry>

#include "rubble/params.hpp"
#include "rubble/polygon.hpp"

namespace rubble {

// Base planes (docs/model.md, "Base plane"). Failure planes are perpendicular to a base plane of
// unit normal e_b fixed in the particle's body frame; forces and their points of application
// are projected onto it, f* = f - (f . e_b) e_b, and the out-of-plane part (bending) is ignored.
// In prism mode the base plane is the box plane, e_b = z, for every particle and fragment
// (fragments inherit it), so the projected boundary is the polygon itself and the projected
// forces are the in-plane forces: the functions below then take 2D values directly. A
// polyhedron mode projects with this function before calling them.
inline Eigen::Vector3d project_onto_base_plane(const Eigen::Vector3d& f, const Eigen::Vector3d& e_b) noexcept {
  return f - f.dot(e_b) * e_b;
}
inline const Eigen::Vector3d kPrismBasePlane{0.0, 0.0, 1.0};  // e_b of prism mode: z

// BreakageParams (the strength and the search's knobs): rubble/params.hpp.

// A contact force acting ON the particle (N), its point of application (m, world frame, already
// projected on the base plane) and the id of the contact it comes from (carried through).
struct Load {
  Vec2 point{0.0, 0.0};
  Vec2 force{0.0, 0.0};
  int contact = -1;
  // The point lies on Ω's boundary, so a plane may start at it (always in prism mode; in 3D a
  // contact on a face parallel to the base plane projects inside Ω and is a load only).
  bool origin = true;
};

// One candidate failure plane: the trace O_i -> K_j and the stresses on its critical part.
struct CandidatePlane {
  Vec2 origin{0.0, 0.0};  // O_i, m: the load point that defines the plane
  Vec2 end{0.0, 0.0};     // K_j, m: a boundary mesh point
  int contact = -1;       // contact id of the load at O_i
  int load = -1;          // index of that load in the span passed to the search
  int mesh_point = -1;    // index j of K_j in boundary_mesh(omega, mesh_spacing * w)
  int side = 0;           // the part ("the fragment") that gave F: +1 left of O->K, -1 right
  double shear_stress = 0.0;   // tau, Pa, signed along e_s
  double normal_stress = 0.0;  // sigma, Pa, compression positive
  double failure = -std::numeric_limits<double>::infinity();  // F = |tau| - (c + mu sigma), Pa

  // e_s, the unit vector along the plane's trace.
  Vec2 direction() const { return (end - origin).normalized(); }
  // e_n, the unit normal of the trace pointing into the fragment named by `side`.
  Vec2 fragment_normal() const { return static_cast<double>(side) * perp(direction()); }
};

// Omega's vertices, in order, each followed by the interior points of the edge that starts at
// it: edge k is split into ceil(|edge| / spacing) equal parts (a ratio within 1e-9 of an integer
// counts as that integer). `spacing` in m, > 0. Throws Error(invalid_input) if the mesh would
// exceed a million points.
std::vector<Vec2> boundary_mesh(const ConvexPolygon& omega, double spacing);

// Stresses of one candidate (load `origin_load` as O_i, `end` as K_j) on the part `side`
// (+1 left, -1 right), by the rules above; no skipping, no admissibility. For tests and
// diagnostics: the search uses the same arithmetic.
CandidatePlane evaluate_candidate(std::span<const Load> loads, int origin_load, const Vec2& end,
                                  int side, double thickness, const BreakageParams& p);

// The force bound of the search: no line longer than this (m) can fail, for loads whose
// magnitudes sum to `sum_of_magnitudes` (S, N) with resultant magnitude `resultant` (|R|, N) on
// a prism of thickness t (m): L_crit = sqrt(1 + mu^2) (S + |R|) / (2 c t). The World uses it to
// skip a particle before gathering its loads when L_crit < min_line_fraction * w.
double longest_failing_line(double sum_of_magnitudes, double resultant, double thickness,
                            const BreakageParams& p) noexcept;

// Admissibility predicate of the caller: (left fragment, right fragment) -> accepted.
using FragmentPredicate = std::function<bool(const ConvexPolygon&, const ConvexPolygon&)>;

struct FailureSearch {
  std::optional<CandidatePlane> best;  // the admissible failing plane of largest F, or none
  // The split of best's line: (part left of origin -> end, part right of it).
  std::optional<std::pair<ConvexPolygon, ConvexPolygon>> fragments;
  // Largest F over the evaluated candidates, admissible or not (-inf if none was evaluated).
  // A candidate skipped by the force bound has F < 0, so max_failure >= 0 iff some evaluated
  // line fails (a line the corner rule proves to be a sliver is not evaluated and may fail).
  double max_failure = -std::numeric_limits<double>::infinity();
  long evaluated = 0;  // candidate lines whose stresses were computed
  // Lines skipped as too short, along the boundary, by the force bound or by the corner rule.
  long skipped = 0;
  // Failing lines that cut a sliver (not admissible): dropped by the filter, or found by the
  // exact split of a borderline line that passed it (a part too small or too thin).
  long slivers = 0;
  // Lines within reach proven by the corner rule to cut a sliver, and so not evaluated.
  long corner_slivers = 0;
  long admissible_failing = 0;  // failing lines that passed the sliver filter
  // Of those, the admissible planes refused before `best` was found: a split degenerate for
  // another reason than a sliver's, or refused by the caller's predicate. A particle with no
  // `best` and rejected > 0 failed but was left whole; with rejected == 0 every failing line
  // was a sliver, and by the model's rule it did not fail.
  long rejected = 0;
};

// The failure check of one particle (docs/model.md, "Breakage"). `omega` valid, counter-clockwise;
// `thickness` t in m. Does no work (evaluated == 0) when breakage is disabled or there are fewer
// than two loads. Throws Error(numerical_blowup) if a load is not finite.
// `original_width`: w of the particle's original block (its generation-0 ancestor), m, the
// reference of min_fragment_width_fraction; 0: Omega's own w.
FailureSearch find_failure_plane(const ConvexPolygon& omega, double thickness,
                                 std::span<const Load> loads, const BreakageParams& p,
                                 const FragmentPredicate& admissible = {}, double original_width = 0.0);

// Smallest width of a convex polygon: the least extent across the normal of any edge, m.
double polygon_width(const ConvexPolygon& p);

// The search's corner rule (docs/engine.md, "Breakage"): true if every line
// through `o` and a point of edge `edge` (from omega[edge]) at a distance in [s_a, s_b] from the
// edge's start (m, 0 < s_a <= s_b < |edge|) is proven to cut off one of the edge's corners as a
// piece of area below `min_area` (m^2) or narrower than `min_width` (m): a sliver. False proves
// nothing (in particular for an `o` on the edge's own line, within 1e-9 of w: the search never
// asks there). Throws Error(invalid_input) for an edge index outside Omega.
bool corner_cut_is_sliver(const ConvexPolygon& omega, const Vec2& o, int edge, double s_a, double s_b,
                          double min_area, double min_width);

// Splits a convex counter-clockwise polygon along the infinite line through a and b into
// (the part left of a -> b, the part right of it); see "Splitting" above. nullopt when a == b,
// when the line misses the interior, or when either part would be degenerate (fewer than 3 or
// more than kMaxPolygonVertices vertices, validation_error, area <= min_area in m^2).
std::optional<std::pair<ConvexPolygon, ConvexPolygon>> split_polygon(const ConvexPolygon& p,
                                                                     const Vec2& a, const Vec2& b,
                                                                     double min_area);

// One particle failure (docs/model.md, "Breakage events"): the parent, its two fragments, the plane
// and the stresses on it, and the contact that defined it.
template <class Mode>
struct BreakageEvent {
  using Vec = typename Mode::Vec;
  double time = 0.0;                  // s
  double shear_displacement = 0.0;    // m, as set by the scene (set_shear_displacement)
  std::uint64_t parent_id = 0;
  int parent_generation = 0;
  std::uint64_t fragment_ids[2] = {0, 0};  // [0] keeps the parent's index, [1] is appended
  Vec plane_point = Mode::zero();     // O_i, m
  Vec plane_end = Mode::zero();       // K_j, m
  Vec plane_normal = Mode::zero();    // unit normal of the trace, into fragment [0]
  double shear_stress = 0.0;          // tau, Pa
  double normal_stress = 0.0;         // sigma, Pa, compression positive
  double failure = 0.0;               // F = |tau| - (c + mu sigma), Pa
  std::int64_t contact_particle = -1; // id of the particle at the other side of the contact at O_i
  int contact_boundary = -1;          // or the boundary index, when the contact is with a boundary
};

}  // namespace rubble
