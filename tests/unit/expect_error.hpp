#pragma once
// The one helper of the C++ tests for calls that must fail with a rubble::Error: the call must
// throw one (of `code`, when given), and its message must hold every one of `parts`. Each failed
// expectation is a gtest failure that shows the message.
#include <gtest/gtest.h>

#include <functional>
#include <initializer_list>
#include <optional>
#include <string>
#include <string_view>

#include "rubble/error.hpp"

namespace rubble::checks {

// The Error thrown by `f`; a failure (and Error(io, "no rubble::Error thrown")) when it throws none.
inline Error caught(const std::function<void()>& f, std::optional<ErrorCode> code = ErrorCode::invalid_input) {
  try {
    f();
  } catch (const Error& e) {
    if (code) {
      EXPECT_EQ(e.code(), *code) << e.what();
    }
    return e;
  }
  ADD_FAILURE() << "no rubble::Error thrown";
  return Error(ErrorCode::io, "no rubble::Error thrown");
}

// caught(f, code), whose message must contain every part.
inline Error expect_error(const std::function<void()>& f, std::optional<ErrorCode> code,
                          std::initializer_list<std::string_view> parts) {
  Error e = caught(f, code);
  const std::string message = e.what();
  for (std::string_view part : parts)
    EXPECT_NE(message.find(part), std::string::npos) << "message '" << message << "' does not contain '" << part << "'";
  return e;
}

// The message of the Error thrown by `f` (of `code`).
inline std::string error_of(const std::function<void()>& f, std::optional<ErrorCode> code = ErrorCode::invalid_input) {
  return caught(f, code).what();
}

}  // namespace rubble::checks
