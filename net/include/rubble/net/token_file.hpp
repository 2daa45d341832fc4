#pragma once
// One reader of bearer-token files for the server, the client and the worker, with one set of
// rules: the file holds one token of printable ASCII without white space (0x21..0x7e), at most
// kMaxTokenBytes long; white space around it (a trailing newline) is dropped. Anything else is
// refused with TokenFileError naming the file and the rule it breaks, before the token can reach
// gRPC's metadata (where a line break aborts the process).
#include <cstddef>
#include <stdexcept>
#include <string>

namespace rubble {

inline constexpr std::size_t kMaxTokenBytes = 4096;

class TokenFileError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// The token in `path`; TokenFileError when the file cannot be read, is empty or breaks a rule.
std::string read_token_file(const std::string& path);

// The same rules for a token given directly (for tests and tools): an empty string when
// `token` is valid, otherwise why not.
std::string token_problem(const std::string& token);

}  // namespace rubble
