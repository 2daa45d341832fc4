#pragma once
// One error type for every boundary of the engine: a code and a message that names the bad
// value and its unit, and the same facts as data (field, value, unit; the line of a run file),
// so that callers (runner, worker, server, the run-file parser) never parse the message. The
// engine throws rubble::Error; callers map the code to an exit status or a gRPC status in one
// place.
#include <cstdint>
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

// What an error is about, where known ("" / 0 otherwise).
struct ErrorSubject {
  std::string field;       // the parameter's path as the engine names it, e.g. "fidelity.time_step"
  std::string value;       // as written in the message, e.g. "-1"
  std::string unit;        // e.g. "s", "1" for dimensionless
  std::uint32_t line = 0;  // line of the run file that set it (0: not from a file, or unknown)
};

class Error : public std::runtime_error {
 public:
  Error(ErrorCode code, const std::string& message);
  // `message` without the location: what() is `message`, then " (line N)" when subject.line > 0.
  Error(ErrorCode code, const std::string& message, ErrorSubject subject);
  ErrorCode code() const noexcept { return code_; }
  const ErrorSubject& subject() const noexcept { return subject_; }
  const std::string& field() const noexcept { return subject_.field; }
  const std::string& value() const noexcept { return subject_.value; }
  const std::string& unit() const noexcept { return subject_.unit; }
  std::uint32_t line() const noexcept { return subject_.line; }
  // The message without the " (line N)" of the location.
  const std::string& message() const noexcept { return message_; }

 private:
  ErrorCode code_;
  ErrorSubject subject_;
  std::string message_;
};

// Validation helpers that every parameter check uses (the subject of the Error they throw is the
// field, the value and the unit).
// Throws Error(invalid_input): "<field> = <value> <unit> is outside [lo, hi]" (NaN included).
void require_range(const std::string& field, double value, const std::string& unit, double lo,
                   double hi);
// Strictly positive and finite.
void require_positive(const std::string& field, double value, const std::string& unit);

}  // namespace rubble
