#pragma once
// Inside the engine: the parallel loops of a step (world.cpp, world_breakage.cpp).
#include <algorithm>
#include <chrono>
#include <cmath>

namespace rubble::detail {

// Wall time between calls, for the step profile (StepProfile): lap() returns the seconds since
// the last lap() (or construction) and starts the next interval. About 20 ns per call.
class Lap {
 public:
  double operator()() noexcept {
    const auto now = std::chrono::steady_clock::now();
    const double s = std::chrono::duration<double>(now - last_).count();
    last_ = now;
    return s;
  }

 private:
  std::chrono::steady_clock::time_point last_ = std::chrono::steady_clock::now();
};

// f(i) for i in [0, n): serially when one thread is asked for or the loop is short (entering an
// OpenMP region costs microseconds, a whole step of a 260-block bed about 60), otherwise over
// `threads` threads. Each i writes only its own data, so the result is the same either way.
template <class F>
void parallel_for(int n, int threads, int min_parallel, F&& f) {
  if (threads <= 1 || n < min_parallel) {
    for (int i = 0; i < n; ++i) f(i);
    return;
  }
  // Static: a thread gets the same items in every loop of every step, so the data it writes
  // stays in its core's cache (handing chunks out on demand measured no better here, and moves
  // the data between the cores; docs/performance.md, "Threads").
#pragma omp parallel for schedule(static) num_threads(threads)
  for (int i = 0; i < n; ++i) f(i);
}

// The largest finite f(i) over i in [0, n) with the first i whose f(i) is not finite (n if none),
// serially or over `threads` threads like parallel_for. Both are exact (a maximum and a minimum
// do not round), so the result does not depend on the thread count. f is called for every i
// (it may do work of its own), also after a value that is not finite.
struct MaxResult {
  double max = 0.0;  // of the finite values, and of 0
  int first_non_finite = 0;
};
// One value of parallel_max into its running maximum and first non-finite index.
inline void fold_max(double d, int i, double& worst, int& bad) {
  if (!std::isfinite(d)) {
    bad = std::min(bad, i);
  } else {
    worst = std::max(worst, d);
  }
}
template <class F>
MaxResult parallel_max(int n, int threads, int min_parallel, F&& f) {
  double worst = 0.0;
  int bad = n;
  if (threads <= 1 || n < min_parallel) {
    for (int i = 0; i < n; ++i) fold_max(f(i), i, worst, bad);
    return {worst, bad};
  }
#pragma omp parallel for schedule(static) num_threads(threads) reduction(max : worst) reduction(min : bad)
  for (int i = 0; i < n; ++i) fold_max(f(i), i, worst, bad);
  return {worst, bad};
}

}  // namespace rubble::detail
