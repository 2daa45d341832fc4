#!/usr/bin/env bash
# Wall time of paper-fidelity shear tests (issue «3 · The direct shear box»): for each example
# run file, makes the packing, shears over a real segment (δ = 0 … SEGMENT m, default 0.02 m) at
# the file's own fidelity, and extrapolates the shearing wall time to δ_max = 0.4 m.
#
#   tests/bench/shear_timing.sh [SEGMENT_M] [CASE ...]     cases: paper_small paper_large paper_box_3m
#
# Prints one line per case:
#   timing case=… blocks=… packing_s=… shear_s_per_cm=… particle_steps_per_s=… extrapolated_s=…
# (extrapolated_s = consolidation + shearing to 0.4 m, from this machine's measured rate).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
sim="$root/build/rubble-sim"
segment="${1:-0.02}"
shift || true
cases=("$@")
[ ${#cases[@]} -gt 0 ] || cases=(paper_small paper_large paper_box_3m)
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
for c in "${cases[@]}"; do
  src="$root/engine/examples/$c.toml"
  run="$work/$c.toml"
  # The examples end with their [fidelity] table: shorten δ_max there, and the window with it.
  { cat "$src"; printf 'max_shear_displacement = %s\n\n[analysis]\nwindow = %s\n' "$segment" "$segment"; } > "$run"
  t0=$(date +%s.%N)
  pack_out="$("$sim" pack "$run" -o "$work/$c.pack.h5" 2>/dev/null)"
  t1=$(date +%s.%N)
  shear_out="$("$sim" shear "$run" --packing "$work/$c.pack.h5" -o "$work/$c.run.h5")"
  blocks=$(sed -n 's/^packing: \([0-9]*\) blocks.*/\1/p' <<<"$pack_out")
  line=$(grep '^  shearing ' <<<"$shear_out")
  per_cm=$(sed -n 's/.* \([0-9.]*\) s per cm.*/\1/p' <<<"$line")
  rate=$(sed -n 's/.*, \([0-9.e+]*\) particle-steps\/s.*/\1/p' <<<"$line")
  consol=$(/usr/bin/python3 -c "import h5py,sys; print(h5py.File(sys.argv[1])['summary'].attrs['consolidation_time'])" "$work/$c.run.h5" 2>/dev/null || echo 0)
  total=$(awk -v p="$per_cm" 'BEGIN{printf "%.0f", p*40}')
  echo "timing case=$c blocks=$blocks packing_s=$(awk -v a="$t0" -v b="$t1" 'BEGIN{printf "%.1f", b-a}') shear_s_per_cm=$per_cm particle_steps_per_s=$rate shear_to_0.4m_s=$total consolidation_simulated_s=$consol"
done
