#pragma once
// A spatial order of points: their ranks along a Hilbert curve through the square that holds
// them. Points close in the order are close in space, and every contiguous range of the order
// covers a compact region. The engine's threads own contiguous ranges of the particle index
// (World's static schedule), so a packing numbered in this order gives each thread one region
// of the bed and puts few contacts between particles of two threads; a packing numbered in the
// order its blocks were placed at random puts half of them there (docs/performance.md, Threads).
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <numeric>
#include <utility>
#include <vector>

#include <Eigen/Core>

namespace rubble {

// The distance along the Hilbert curve of order `bits` (a 2^bits x 2^bits grid; bits <= 31) of
// the cell (x, y), x, y < 2^bits. Consecutive distances are cells that share a side, and the
// map is a bijection onto [0, 4^bits).
inline std::uint64_t hilbert_index(std::uint32_t x, std::uint32_t y, int bits) {
  const std::uint64_t n = std::uint64_t{1} << bits;
  std::uint64_t px = x, py = y, d = 0;
  for (std::uint64_t s = n >> 1; s > 0; s >>= 1) {
    const std::uint64_t rx = (px & s) ? 1 : 0;
    const std::uint64_t ry = (py & s) ? 1 : 0;
    d += s * s * ((3 * rx) ^ ry);
    // Turn the quadrant so that the curve inside it starts and ends where the next level expects.
    if (ry == 0) {
      if (rx == 1) {
        px = n - 1 - px;
        py = n - 1 - py;
      }
      std::swap(px, py);
    }
  }
  return d;
}

// The permutation that lists `points` along a Hilbert curve over their bounding square
// (2^16 cells a side); points in one cell keep their given order. order[k] is the index of the
// k-th point.
inline std::vector<std::size_t> spatial_order(const std::vector<Eigen::Vector2d>& points) {
  constexpr int kBits = 16;
  std::vector<std::size_t> order(points.size());
  std::iota(order.begin(), order.end(), std::size_t{0});
  if (points.size() < 2) return order;
  Eigen::Vector2d lo = points.front(), hi = points.front();
  for (const Eigen::Vector2d& p : points) {
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  const double side = std::max((hi - lo).maxCoeff(), 1e-300);
  const double cells = static_cast<double>(std::uint64_t{1} << kBits);
  const auto cell = [&](double v, double origin) {
    const double c = std::floor((v - origin) / side * cells);
    return static_cast<std::uint32_t>(std::clamp(c, 0.0, cells - 1.0));
  };
  std::vector<std::uint64_t> key(points.size());
  for (std::size_t i = 0; i < points.size(); ++i)
    key[i] = hilbert_index(cell(points[i].x(), lo.x()), cell(points[i].y(), lo.y()), kBits);
  std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return key[a] < key[b]; });
  return order;
}

}  // namespace rubble
