#pragma once
// Exact narrow phase of prism mode: the overlap of two convex polygons.
//
// The overlap region is computed by clipping polygon A by every edge of polygon B
// (Sutherland–Hodgman), keeping for every edge of the result a label that says whose boundary
// it lies on. That label gives the gradient of the overlap area with respect to the relative
// translation of the pair exactly (docs/model.md, "Contact geometry"): the outward normals of A
// along the part of A's boundary inside B integrate to
//     S = sum over A-labelled edges e of rot_cw(e),    rot_cw(x, y) = (y, -x),
// so |S| is the length of the chord joining the points where the boundaries cross and
// n = S / |S| points from A into B, perpendicular to that chord. Moving B along +n by dd
// reduces the overlap area by |S| dd. In 2.5D the volume gradient is S times the thickness.
#include <cstdint>

#include "rubble/polygon.hpp"

namespace rubble {

struct OverlapGeometry {
  double area = 0.0;            // overlap area, m^2 (0: no contact)
  Vec2 centroid{0.0, 0.0};      // centroid of the overlap, m (point of application)
  Vec2 normal{0.0, 0.0};        // unit normal, from A into B
  double chord = 0.0;           // |S|: length of the chord between the crossings, m
  int vertices = 0;             // vertices of the overlap polygon
  bool touching() const noexcept { return area > 0.0 && chord > 0.0; }
};

// Overlap of two convex, counter-clockwise polygons given in world coordinates.
OverlapGeometry polygon_overlap(const ConvexPolygon& a, const ConvexPolygon& b) noexcept;

// Same, with raw vertex arrays (the engine's hot path: no copies).
OverlapGeometry polygon_overlap(const Vec2* a, int na, const Vec2* b, int nb) noexcept;

// Same, for a pair that is tested step after step: `separator` remembers an edge that separated
// the two polygons at the last call that found no overlap: k + 1 for edge k of B (every vertex
// of A strictly outside it), -(k + 1) for edge k of A (every vertex of B strictly outside it),
// 0 when none is known. While that edge still separates them, the call is one edge test
// instead of the clipping (pairs whose bounding boxes overlap but that do not touch are a third
// of the engine's calls and more). The result is the clipping's but for round-off: where an edge
// separates strictly, the clipping can find at most a sliver along it as thin as the rounding of
// its crossing points (~1e-16 of the coordinates; the engine drops overlaps below 1e-12 of the
// particle's volume, so its contacts are the same). Start a pair at 0; any value is safe (a
// wrong one costs one test).
OverlapGeometry polygon_overlap(const Vec2* a, int na, const Vec2* b, int nb,
                                std::int8_t& separator) noexcept;

// The overlap polygon itself (for tests and drawing).
ConvexPolygon overlap_polygon(const ConvexPolygon& a, const ConvexPolygon& b);

}  // namespace rubble
