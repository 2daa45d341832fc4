#!/usr/bin/env bash
# What checkpoints cost a paper-fidelity run (issue 14; a benchmark, not a test): the small-block
# example (engine/examples/paper_small.toml, the `paper` preset) packed once, then sheared over
# δ = 0 … SEGMENT m (default 0.02) three ways, interleaved, REPEAT times (default 2):
#   none      no --checkpoint
#   default   --checkpoint every 600 s (the worker's default interval; on a segment this short no
#             checkpoint is due: what remains is asking after every step)
#   every_5s  --checkpoint every 5 s (120 times the default rate: the writes themselves)
# Prints each run's wall time and the ratios of the means to `none`; the run files of all three
# are compared (they must be equal but for /meta's attempt record).
#
#   tests/bench/checkpoint_overhead.sh [SEGMENT_M] [REPEAT]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
sim="$root/build/rubble-sim"
segment="${1:-0.02}"
repeat="${2:-2}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
run="$work/run.toml"
{ cat "$root/engine/examples/paper_small.toml"; printf 'max_shear_displacement = %s\n\n[analysis]\nwindow = %s\n' "$segment" "$segment"; } > "$run"
"$sim" pack "$run" -o "$work/pack.h5" >/dev/null
declare -A sum
for k in none default every_5s; do sum[$k]=0; done
for r in $(seq 1 "$repeat"); do
  for k in none default every_5s; do
    case $k in
      none) extra=() ;;
      default) extra=(--checkpoint "$work/ck.h5" --checkpoint-every 600) ;;
      every_5s) extra=(--checkpoint "$work/ck.h5" --checkpoint-every 5) ;;
    esac
    t0=$(date +%s.%N)
    out="$("$sim" shear "$run" --packing "$work/pack.h5" -o "$work/$k.h5" "${extra[@]}")"
    t1=$(date +%s.%N)
    wall=$(awk -v a="$t0" -v b="$t1" 'BEGIN{printf "%.3f", b-a}')
    sum[$k]=$(awk -v s="${sum[$k]}" -v w="$wall" 'BEGIN{printf "%.3f", s+w}')
    ck=$(grep '^  checkpoints' <<<"$out" || true)
    echo "overhead run=$r variant=$k wall_s=$wall ${ck:+($(echo $ck | sed 's/^ *//'))}"
  done
done
for k in default every_5s; do
  echo "overhead ratio ${k}_over_none=$(awk -v a="${sum[$k]}" -v b="${sum[none]}" 'BEGIN{printf "%.4f", a/b}')"
done
/usr/bin/python3 -c "
import sys; sys.path.insert(0, '$root/tests')
import harness
for k in ('default', 'every_5s'):
    d = harness.run_file_differences('$work/none.h5', '$work/' + k + '.h5')
    print('overhead same_result', k, 'yes' if not d else 'NO: ' + ', '.join(d[:5]))
"
