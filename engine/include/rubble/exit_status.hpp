#pragma once
// The exit statuses of every rubble program (rubble, rubble-worker, rubble-sim, rubble-server):
// one meaning each, whichever program exits with it, so that scripts can rely on them
// (docs/client.md, "Exit statuses"). Part of rubble_core.
#include "rubble/error.hpp"

namespace rubble {

enum ExitStatus : int {
  exit_ok = 0,
  exit_other = 1,            // any other error
  exit_invalid_input = 2,    // a bad file, flag or parameter (or the server said INVALID_ARGUMENT)
  exit_not_found = 3,        // no such campaign or run
  exit_unauthenticated = 4,  // UNAUTHENTICATED or PERMISSION_DENIED
  exit_unavailable = 5,      // the server cannot be reached
  exit_io = 6,               // a file could not be read or written
  exit_numerical = 7,        // the simulation became unstable (NaN, unbounded overlap); nothing written
  exit_interrupted = 130,    // SIGINT / cancelled (the shell's 128 + 2)
};

// The exit status of a program that stops on an engine error of `code`.
ExitStatus exit_status_of(ErrorCode code) noexcept;

}  // namespace rubble
