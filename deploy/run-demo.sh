#!/usr/bin/env bash
# The README's main job. Until the service exists (issue «4 · The job-queue service»), one
# direct shear test on this machine: the packing of engine/examples/demo.toml is made and
# saved, the shear test runs from it, and the summary is printed. Files go to out/demo/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/deploy/build.sh" >/dev/null
out="$root/out/demo"
mkdir -p "$out"
sim="$root/build/rubble-sim"
"$sim" pack "$root/engine/examples/demo.toml" -o "$out/packing.h5" "$@"
echo
"$sim" shear "$root/engine/examples/demo.toml" --packing "$out/packing.h5" -o "$out/run.h5" "$@"
echo
echo "Open $out/run.xdmf in ParaView for the particle snapshots; docs/hdf5-layout.md describes $out/run.h5."
