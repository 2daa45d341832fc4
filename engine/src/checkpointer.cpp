#include "rubble/checkpointer.hpp"

#include <fmt/format.h>

#include "rubble/error.hpp"
#include "rubble/h5io.hpp"

namespace rubble {

Checkpointer::Checkpointer(Options options) : options_(std::move(options)), start_(Clock::now()), last_(start_) {
  require_range("checkpoint interval", options_.every_seconds, "s", 0.0, 1.0e9);
  if (options_.path.empty()) throw Error(ErrorCode::invalid_input, "a checkpointer needs a checkpoint file name");
}

bool Checkpointer::due(std::uint64_t steps) {
  if (stop_requested()) return true;
  if (options_.every_seconds <= 0.0 || steps % 64 != 0) return false;
  return std::chrono::duration<double>(Clock::now() - last_).count() >= options_.every_seconds;
}

void Checkpointer::write(const ShearCheckpoint& checkpoint) {
  const auto t0 = Clock::now();
  CheckpointMeta meta;
  meta.host = host_name();
  meta.created = utc_timestamp();
  meta.wall_time = options_.prior_wall_time + std::chrono::duration<double>(t0 - start_).count();
  bool ok = true;
  try {
    write_checkpoint(options_.path, checkpoint, meta);
  } catch (const Error& e) {
    if (e.code() == ErrorCode::cancelled) throw;
    ok = false;
    ++failed_;
    if (options_.on_error)
      options_.on_error(fmt::format("the checkpoint at step {} could not be written ({}); the run goes on, the "
                                    "previous checkpoint stays",
                                    checkpoint.steps, e.what()));
  }
  last_ = Clock::now();
  if (ok) {
    ++written_;
    write_seconds_ += std::chrono::duration<double>(last_ - t0).count();
    if (options_.after_write) options_.after_write(options_.path, checkpoint);
  }
  if (stop_requested())
    throw Error(ErrorCode::cancelled,
                ok ? fmt::format("interrupted at step {} ({} at t = {:.4f} s, δ = {:.4f} m); the run's state is in the "
                                 "checkpoint {} (resume with --resume)",
                                 checkpoint.steps, checkpoint.phase, checkpoint.time, checkpoint.shear_displacement,
                                 options_.path)
                   : fmt::format("interrupted at step {}; its checkpoint could not be written (the last one written, "
                                 "if any, is in {})",
                                 checkpoint.steps, options_.path));
}

}  // namespace rubble
