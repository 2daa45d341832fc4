#!/usr/bin/env bash
# The README's main job: the demo campaign through the whole service on this machine.
# Starts rubble-server on 127.0.0.1 (embedded SQLite in out/demo-campaign/server), one
# rubble-worker per core, submits client/campaigns/demo.toml with the rubble client, watches it
# to the end, prints the results table and the analysis, and stops what it started.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/deploy/build.sh" >/dev/null
bin="$root/build"
out="$root/out/demo-campaign"
rm -rf "$out"
mkdir -p "$out/server"
# Tokens: one for clients, one for workers (the server refuses calls without them).
head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n' > "$out/client.token"
head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n' > "$out/worker.token"
chmod 600 "$out"/*.token

pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
}
trap cleanup EXIT

"$bin/rubble-server" --listen 127.0.0.1:0 --port-file "$out/port" --data-dir "$out/server" \
  --client-token-file "$out/client.token" --worker-token-file "$out/worker.token" \
  2> "$out/server.log" > "$out/server.out" &
pids+=($!)
for _ in $(seq 1 100); do [ -s "$out/port" ] && break; sleep 0.1; done
[ -s "$out/port" ] || { echo "run-demo: the server did not start; see $out/server.log" >&2; exit 1; }
server="127.0.0.1:$(cat "$out/port")"
echo "server     $server (data in $out/server)"

workers=$(nproc 2>/dev/null || echo 1)
for i in $(seq 1 "$workers"); do
  "$bin/rubble-worker" --server "$server" --token-file "$out/worker.token" --until-drained \
    --name "demo-worker-$i" 2> "$out/worker-$i.log" &
  pids+=($!)
done
echo "workers    $workers (logs in $out)"

client=("$bin/rubble" --server "$server" --token-file "$out/client.token")
campaign=$("${client[@]}" submit "$root/client/campaigns/demo.toml" | tee /dev/stderr | sed -n 's/^campaign \([0-9a-f]*\).*/\1/p' | head -1)
"${client[@]}" status "$campaign" --watch
echo
"${client[@]}" runs --campaign "$campaign" --format table
echo
"${client[@]}" analysis "$campaign"
