#pragma once
// One error type for every boundary of the engine: a code and a message that names the bad
// value and its unit. The engine throws rubble::Error; callers (runner, worker, server) map the
// code to an exit status or a gRPC status in one place.
#include <stdexcept>
#include <string>

namespace rubble {

enum class ErrorCode {
  invalid_input,         // a parameter outside its allowed range, a malformed shape
  degenerate_geometry,   // a polygon that is not convex / counter-clockwise / has no area
  numerical_blowup,      // NaN or Inf in the state, unbounded overlap
  io,                    // file could not be read or written
  cancelled,             // the caller asked the run to stop
};

const char* to_string(ErrorCode code) noexcept;

class Error : public std::runtime_error {
 public:
  Error(ErrorCode code, const std::string& message);
  ErrorCode code() const noexcept { return code_; }

 private:
  ErrorCode code_;
};

}  // namespace rubble
