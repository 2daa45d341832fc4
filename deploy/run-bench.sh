#!/usr/bin/env bash
# Benchmarks (not tests): builds, then runs rubble-bench with the given arguments
# (none: every case).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/deploy/build.sh" >/dev/null
exec "$root/build/rubble-bench" "$@"
