#!/usr/bin/env bash
# Installs what is missing (deploy/setup.sh), then configures and builds rubble into build/.
# Used by the README's commands; safe to run again (incremental).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/deploy/setup.sh"
jobs="$(nproc 2>/dev/null || echo 2)"
# Configure every time (about a second): it also records the current git revision, which the
# engine writes into its outputs.
cmake -S "$root" -B "$root/build" -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build "$root/build" -j "$jobs"
