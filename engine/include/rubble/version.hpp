#pragma once
// The engine's version and the git revision it was built from (recorded in every output).
namespace rubble {
const char* engine_version() noexcept;  // "MAJOR.MINOR.PATCH"
const char* git_revision() noexcept;    // short hash, or "unknown" outside a checkout
}  // namespace rubble
