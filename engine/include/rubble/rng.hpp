#pragma once
// The engine's one random generator: xoshiro256** seeded through splitmix64. Uniform doubles
// are made from the top 53 bits by hand, so that a seed gives the same numbers with every
// standard library (std::uniform_real_distribution is implementation-defined).
#include <cstdint>

namespace rubble {

class Rng {
 public:
  explicit Rng(std::uint64_t seed) noexcept;
  std::uint64_t next_u64() noexcept;
  // Uniform in [0, 1).
  double uniform() noexcept { return static_cast<double>(next_u64() >> 11) * 0x1.0p-53; }
  // Uniform in [lo, hi).
  double uniform(double lo, double hi) noexcept { return lo + (hi - lo) * uniform(); }
  // Uniform integer in [0, n), n > 0, unbiased.
  std::uint64_t below(std::uint64_t n) noexcept;

 private:
  std::uint64_t s_[4];
};

}  // namespace rubble
