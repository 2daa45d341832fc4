#pragma once
// Inside the engine: the one parallel loop of a step (world.cpp, world_breakage.cpp).
#include <chrono>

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
#pragma omp parallel for schedule(static) num_threads(threads)
  for (int i = 0; i < n; ++i) f(i);
}

}  // namespace rubble::detail
