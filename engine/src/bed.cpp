#include "rubble/bed.hpp"

#include <cmath>

#include "rubble/overlap.hpp"

namespace rubble {

BoxWalls add_open_box(PrismWorld& world, double length, double height, double wall_thickness) {
  const double w = wall_thickness;
  BoxWalls b;
  const auto slab = &ConvexPolygon::box;
  b.floor = world.add_fixed_wall("floor", slab(-w, -w, length + w, 0.0));
  b.left = world.add_fixed_wall("left wall", slab(-w, 0.0, 0.0, height));
  b.right = world.add_fixed_wall("right wall", slab(length, 0.0, length + w, height));
  return b;
}

int place_random_blocks(PrismWorld& world, Rng& rng, int count, const BlockSpec& block, double x0,
                        double x1, double y0, double y1, int max_attempts_per_block) {
  const ConvexPolygon base = ConvexPolygon::rectangle(block.width, block.height);
  const double r = 0.5 * std::hypot(block.width, block.height);
  std::vector<ConvexPolygon> placed;
  // A coarse bucket grid over the region for the overlap checks.
  const double cell = 2.0 * r;
  const int nx = std::max(1, static_cast<int>((x1 - x0) / cell) + 1);
  const int ny = std::max(1, static_cast<int>((y1 - y0) / cell) + 1);
  std::vector<std::vector<int>> buckets(static_cast<std::size_t>(nx * ny));
  auto bucket_of = [&](const Vec2& c) {
    const int cx = std::clamp(static_cast<int>((c.x() - x0) / cell), 0, nx - 1);
    const int cy = std::clamp(static_cast<int>((c.y() - y0) / cell), 0, ny - 1);
    return std::make_pair(cx, cy);
  };
  int n = 0;
  for (int k = 0; k < count; ++k) {
    bool ok = false;
    for (int attempt = 0; attempt < max_attempts_per_block && !ok; ++attempt) {
      const Vec2 c(rng.uniform(x0 + r, x1 - r), rng.uniform(y0 + r, y1 - r));
      const double angle = rng.uniform(0.0, 2.0 * M_PI);
      const ConvexPolygon shape = transformed(base, c, angle);
      auto [cx, cy] = bucket_of(c);
      bool clear = true;
      for (int y = std::max(0, cy - 1); y <= std::min(ny - 1, cy + 1) && clear; ++y)
        for (int x = std::max(0, cx - 1); x <= std::min(nx - 1, cx + 1) && clear; ++x)
          for (int other : buckets[static_cast<std::size_t>(y * nx + x)])
            // The intersection itself, not the contact geometry: polygon_overlap reports no
            // contact for two blocks crossing like a "+" (the overlap's chord has no net
            // direction), and such a pair, once placed, never pushes apart.
            if (area(overlap_polygon(shape, placed[static_cast<std::size_t>(other)])) > 0.0) {
              clear = false;
              break;
            }
      if (!clear) continue;
      buckets[static_cast<std::size_t>(cy * nx + cx)].push_back(static_cast<int>(placed.size()));
      placed.push_back(shape);
      world.add_particle(shape, block.thickness);
      ok = true;
      ++n;
    }
    if (!ok) break;
  }
  return n;
}

int place_brick_bed(PrismWorld& world, Rng& rng, int columns, int rows, const BlockSpec& block,
                    double x0, double y0, double gap, double jitter) {
  const ConvexPolygon base = ConvexPolygon::rectangle(block.width, block.height);
  // Rows are spaced so that a block rotated by `jitter` cannot reach the next row.
  const double dy = block.height + block.width * std::sin(jitter) + gap;
  const double dx = block.width + gap + block.height * std::sin(jitter);
  int n = 0;
  for (int row = 0; row < rows; ++row) {
    const double offset = (row % 2 == 0) ? 0.0 : 0.5 * dx;
    const int cols = (row % 2 == 0) ? columns : columns - 1;
    for (int col = 0; col < cols; ++col) {
      const Vec2 c(x0 + 0.5 * dx + offset + col * dx, y0 + 0.5 * dy + row * dy);
      world.add_particle(transformed(base, c, rng.uniform(-jitter, jitter)), block.thickness);
      ++n;
    }
  }
  return n;
}

}  // namespace rubble
