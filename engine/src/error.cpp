#include "rubble/error.hpp"
#include "rubble/exit_status.hpp"

#include <cmath>

#include <fmt/format.h>

namespace rubble {

const char* to_string(ErrorCode code) noexcept {
  switch (code) {
    case ErrorCode::invalid_input: return "invalid input";
    case ErrorCode::degenerate_geometry: return "degenerate geometry";
    case ErrorCode::numerical_blowup: return "numerical blow-up";
    case ErrorCode::io: return "i/o error";
    case ErrorCode::cancelled: return "cancelled";
  }
  return "error";
}

Error::Error(ErrorCode code, const std::string& message)
    : std::runtime_error(message), code_(code), message_(message) {}

Error::Error(ErrorCode code, const std::string& message, ErrorSubject subject)
    : std::runtime_error(subject.line > 0 ? message + " (line " + std::to_string(subject.line) + ")" : message),
      code_(code),
      subject_(std::move(subject)),
      message_(message) {}

void require_range(const std::string& field, double value, const std::string& unit, double lo,
                   double hi) {
  if (!(value >= lo && value <= hi)) {
    // Dimensionless quantities carry the unit "1", which reads badly after a number.
    const std::string u = unit == "1" ? std::string("(dimensionless)") : unit;
    throw Error(ErrorCode::invalid_input,
                fmt::format("{} = {} {} is outside the allowed range [{}, {}]{}", field, value,
                            u, lo, hi, unit == "1" ? "" : " " + unit),
                ErrorSubject{field, fmt::format("{}", value), unit});
  }
}

void require_positive(const std::string& field, double value, const std::string& unit) {
  if (!(value > 0.0) || !std::isfinite(value)) {
    throw Error(ErrorCode::invalid_input, fmt::format("{} = {} {} must be positive and finite", field, value, unit),
                ErrorSubject{field, fmt::format("{}", value), unit});
  }
}

ExitStatus exit_status_of(ErrorCode code) noexcept {
  switch (code) {
    case ErrorCode::invalid_input:
    case ErrorCode::degenerate_geometry: return exit_invalid_input;
    case ErrorCode::io: return exit_io;
    case ErrorCode::numerical_blowup: return exit_numerical;
    case ErrorCode::cancelled: return exit_interrupted;
  }
  return exit_other;
}

}  // namespace rubble
