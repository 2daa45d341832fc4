#!/usr/bin/python3
"""The service's overhead in the demo campaign, as a fraction of the workers' job time.

Run `deploy/run-demo.sh` first; then

    /usr/bin/python3 tests/bench/service_overhead.py [out/demo-campaign]

restarts rubble-server on the demo's data directory, reads every run's engine wall time
(`rubble runs --format json`), and compares it with the workers' logs: the time from a job's
"started" to its "succeeded" line holds the engine plus the service's part (packing download,
HDF5 writing, hashing, upload, the server's commit); the gaps between one job's end and the
next one's start are Lease calls. Prints one `bench service_overhead ...` line.
"""
import datetime
import json
import os
import re
import subprocess
import sys
import time

root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
out = os.path.abspath(sys.argv[1] if len(sys.argv) > 1 else os.path.join(root, "out", "demo-campaign"))
build = os.path.join(root, "build")
port_file = os.path.join(out, "overhead.port")
if os.path.exists(port_file):
    os.remove(port_file)
server = subprocess.Popen([os.path.join(build, "rubble-server"), "--listen", "127.0.0.1:0", "--port-file", port_file,
                           "--data-dir", os.path.join(out, "server"),
                           "--client-token-file", os.path.join(out, "client.token"),
                           "--worker-token-file", os.path.join(out, "worker.token")],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
try:
    for _ in range(100):
        if os.path.exists(port_file) and open(port_file).read().strip():
            break
        time.sleep(0.1)
    address = "127.0.0.1:" + open(port_file).read().strip()
    listing = subprocess.run([os.path.join(build, "rubble"), "--server", address, "--token-file",
                              os.path.join(out, "client.token"), "runs", "--format", "json"],
                             capture_output=True, text=True, check=True, timeout=60).stdout
finally:
    server.terminate()
    server.wait(timeout=30)
engine = {r["id"][:12]: float(r["result"]["wall_time"]) for r in json.loads(listing)}


def stamp(text):
    return datetime.datetime.strptime(text, "%Y-%m-%d %H:%M:%S.%f").timestamp()


line_re = re.compile(r"(\S+ \S+) rubble-worker info: run (\w+): \w+(?: run)? (started|succeeded)")
inside = engine_total = 0.0
gaps = []
jobs = 0
for name in sorted(os.listdir(out)):
    if not (name.startswith("worker-") and name.endswith(".log")):
        continue
    started, previous_end = {}, None
    for line in open(os.path.join(out, name)):
        m = line_re.match(line)
        if not m:
            continue
        t, run, what = stamp(m.group(1)), m.group(2), m.group(3)
        if what == "started":
            started[run] = t
            if previous_end is not None:
                gaps.append(t - previous_end)
        else:
            inside += t - started[run]
            engine_total += engine[run]
            previous_end = t
            jobs += 1
service = inside - engine_total + sum(gaps)
print(f"bench service_overhead jobs={jobs} engine_s={engine_total:.3f} service_s={service:.3f} "
      f"per_job_ms={service / max(jobs, 1) * 1e3:.1f} fraction={service / (inside + sum(gaps)) * 100:.2f}%")
