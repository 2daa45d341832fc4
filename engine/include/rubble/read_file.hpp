#pragma once
// The one reader of a whole (small) file, for every program: run files, campaign files, TLS
// certificates and keys. Part of rubble_core. Token files have their own reader with stricter
// rules (rubble/net/token_file.hpp).
#include <string>

#include "rubble/error.hpp"

namespace rubble {

// The bytes of the file at `path`. A file that cannot be opened or read, or a directory, is an
// Error(`code`) "cannot read the <what> <path>: <reason>", its subject the path.
std::string read_file(const std::string& path, const std::string& what, ErrorCode code = ErrorCode::io);

}  // namespace rubble
