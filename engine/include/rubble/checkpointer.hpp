#pragma once
// Checkpointer: when a long run writes its checkpoints, and writing them. The local runner and
// the worker hand due() and write() to a ShearRunControl (rubble/shear_box.hpp):
//
//   - every `every_seconds` of wall time (0: never on time), asked after every step but looking
//     at the clock only every 64 steps;
//   - at once when `*stop` becomes true (a signal): write() then throws Error(cancelled) saying
//     where the last checkpoint went, which ends the run.
//
// Each checkpoint replaces the previous one atomically (rubble/h5io.hpp write_checkpoint);
// `after_write` sees every file written (the worker uploads it). A checkpoint that cannot be
// written (a full disk) does not end the run: `on_error` hears why, the previous checkpoint
// stays, and the next one is tried at the next interval.
#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <string>

#include "rubble/scene_data.hpp"

namespace rubble {

class Checkpointer {
 public:
  struct Options {
    std::string path;                 // the checkpoint file
    double every_seconds = 600.0;     // s of wall time between checkpoints (0: only on stop)
    const std::atomic<bool>* stop = nullptr;
    double prior_wall_time = 0.0;     // s of computing before this attempt (a resumed run's)
    std::function<void(const std::string& path, const ShearCheckpoint& checkpoint)> after_write;
    std::function<void(const std::string& message)> on_error;
  };
  explicit Checkpointer(Options options);

  bool due(std::uint64_t steps);
  void write(const ShearCheckpoint& checkpoint);

  std::uint64_t written() const noexcept { return written_; }
  std::uint64_t failed() const noexcept { return failed_; }
  double write_seconds() const noexcept { return write_seconds_; }  // wall time spent writing, s
  bool stop_requested() const noexcept { return options_.stop != nullptr && options_.stop->load(); }

 private:
  using Clock = std::chrono::steady_clock;
  Options options_;
  Clock::time_point start_, last_;
  std::uint64_t written_ = 0;
  std::uint64_t failed_ = 0;
  double write_seconds_ = 0.0;
};

}  // namespace rubble
