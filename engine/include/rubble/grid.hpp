#pragma once
// The broad phase: a uniform grid over the centres of the particles' bounding boxes, in any
// dimension D. Cells are at least as large as the largest inflated box, so two boxes that
// overlap have their centres in the same or adjacent cells (3^D cells to visit); the cell size
// grows by 1.5 until the grid has at most max(16, 4 n) cells, so a sparse scene (a bed and one
// far-off block) does not allocate a huge grid. Rebuilt from scratch by every neighbour rebuild
// (World::rebuild_neighbours); the storage is kept between rebuilds.
#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <vector>

#include <Eigen/Core>

namespace rubble {

template <int D>
class UniformGrid {
 public:
  using Vec = Eigen::Matrix<double, D, 1>;

  // Bins boxes (members lo, hi of type Vec) inflated by `margin` on every side.
  template <class Box>
  void build(const std::vector<Box>& boxes, double margin) {
    const std::size_t n = boxes.size();
    lo_ = Vec::Constant(std::numeric_limits<double>::infinity());
    Vec hi = -lo_;
    cell_ = 0.0;
    for (const Box& b : boxes) {
      const Vec c = 0.5 * (b.lo + b.hi);
      lo_ = lo_.cwiseMin(c);
      hi = hi.cwiseMax(c);
      const Vec ext = b.hi - b.lo;
      cell_ = std::max(cell_, ext.maxCoeff() + 2.0 * margin);
    }
    const double max_cells = std::max<double>(16.0, 4.0 * static_cast<double>(n));
    auto size_for = [&](double c) {
      double total = 1.0;
      for (int d = 0; d < D; ++d) {
        count_[d] = static_cast<long>((hi[d] - lo_[d]) / c) + 1;
        total *= static_cast<double>(count_[d]);
      }
      return total;
    };
    while (size_for(cell_) > max_cells) cell_ *= 1.5;
    std::size_t ncell = 1;
    for (int d = 0; d < D; ++d) ncell *= static_cast<std::size_t>(count_[d]);

    cell_of_.resize(n);
    cell_start_.assign(ncell + 1, 0);
    order_.resize(n);
    for (std::size_t i = 0; i < n; ++i) {
      cell_of_[i] = static_cast<std::uint32_t>(index(coordinates(boxes[i])));
      ++cell_start_[cell_of_[i] + 1];
    }
    for (std::size_t c = 0; c < ncell; ++c) cell_start_[c + 1] += cell_start_[c];
    fill_.assign(cell_start_.begin(), cell_start_.end() - 1);
    for (std::size_t i = 0; i < n; ++i) order_[fill_[cell_of_[i]]++] = static_cast<std::uint32_t>(i);
  }

  // Calls f(j) for every box j (i itself included) whose centre lies in the cell of box i or in
  // an adjacent cell; `boxes` as given to build().
  template <class Box, class F>
  void for_each_candidate(const std::vector<Box>& boxes, std::size_t i, F&& f) const {
    const std::array<long, D> c = coordinates(boxes[i]);
    std::array<long, D> from, to, at;
    for (int d = 0; d < D; ++d) {
      from[d] = std::max(0L, c[d] - 1);
      to[d] = std::min(count_[d] - 1, c[d] + 1);
    }
    at = from;
    while (true) {
      const std::size_t cell = index(at);
      for (std::uint32_t k = cell_start_[cell]; k < cell_start_[cell + 1]; ++k) f(order_[k]);
      int d = 0;
      while (d < D && at[d] == to[d]) {
        at[d] = from[d];
        ++d;
      }
      if (d == D) break;
      ++at[d];
    }
  }

  std::size_t memory_bytes() const noexcept {
    return (cell_start_.capacity() + order_.capacity() + cell_of_.capacity() + fill_.capacity()) *
           sizeof(std::uint32_t);
  }

 private:
  template <class Box>
  std::array<long, D> coordinates(const Box& b) const {
    const Vec c = 0.5 * (b.lo + b.hi);
    std::array<long, D> out;
    for (int d = 0; d < D; ++d) out[d] = std::clamp(static_cast<long>((c[d] - lo_[d]) / cell_), 0L, count_[d] - 1);
    return out;
  }
  // Row-major with the first axis fastest: x + nx (y + ny z).
  std::size_t index(const std::array<long, D>& c) const noexcept {
    long k = c[D - 1];
    for (int d = D - 2; d >= 0; --d) k = k * count_[d] + c[d];
    return static_cast<std::size_t>(k);
  }

  Vec lo_ = Vec::Zero();
  double cell_ = 0.0;
  std::array<long, D> count_{};
  std::vector<std::uint32_t> cell_start_, order_, cell_of_, fill_;
};

}  // namespace rubble
