#!/usr/bin/env bash
# The README's main job. Until the service exists (issue 4), a short local simulation: a bed of
# blocks dropped into a box settles under gravity, and its summary is printed.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/deploy/build.sh" >/dev/null
exec "$root/build/rubble-sim" settle --blocks 80 --length 0.3 --time 0.6 "$@"
