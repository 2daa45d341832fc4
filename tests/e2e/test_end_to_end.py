"""End to end: a real rubble-server on 127.0.0.1, real rubble-worker processes running the
engine, and the `rubble` client driving them as a user would.

  basic        submit a tiny campaign, watch it finish, list results, fetch a file and read it
               with h5py, resubmit (idempotent), analysis, exit statuses of common mistakes
  kill -9      SIGKILL a worker mid-run; after the lease expires a second worker finishes the
               run; one result stored, the lost attempt counted
  SIGTERM      SIGTERM a worker mid-run; the run is requeued at once without counting an
               attempt, and another worker finishes it
  stale lease  SIGSTOP a worker mid-run past its lease; another worker takes the run over; the
               first, woken, is refused at its next heartbeat and drops its result
  cancel       `rubble cancel --campaign` while a run is shearing: the worker stops it and
               releases the lease, the run ends CANCELLED, the worker carries on
  TLS          the same pipeline over TLS (a self-signed certificate made with openssl)

Run with Debian's /usr/bin/python3 (h5py, grpcio):
  test_end_to_end.py --server rubble-server --worker rubble-worker --client rubble
                     [--stubs DIR] [--keep] [-k TEST ...]
Every process started here is stopped at the end, whatever happens.
"""
import json
import os
import shutil
import signal
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)
import cluster as e2e  # noqa: E402  (Cluster, wait_for, the fixture: tests/e2e/cluster.py)
from cluster import wait_for  # noqa: E402

LEASE_SECONDS = 3

# The basic campaign: one packing of large blocks, two shear runs at the smoke preset.
BASIC = """
name = "e2e-basic"
packing_seeds = [1]
[defaults.particles]
size = "large"
[defaults.fidelity]
preset = "smoke"
[[set]]
name = "strength"
[set.vary]
"loading.pressure" = [5.75e3]
"breakage.cohesion" = [100e3, inf]
"""

# A shear run long enough (several seconds of wall time) to be caught in the middle.
SLOW = """
name = "{name}"
packing_seeds = [{seed}]
[defaults.particles]
size = "large"
[defaults.fidelity]
preset = "smoke"
shear_rate = 0.05
max_shear_displacement = 0.2
[[set]]
name = "slow"
[set.vary]
"breakage.cohesion" = [inf]
"""


def shear_run(cluster, campaign):
    runs = [r for r in cluster.runs(campaign) if r["kind"] == "JOB_KIND_SHEAR"]
    assert len(runs) == 1, runs
    return runs[0]


def shearing_now(cluster, campaign):
    """The campaign's shear run once it is RUNNING and its heartbeats report shearing."""
    r = shear_run(cluster, campaign)
    p = r.get("progress", {})
    if r["state"] == "RUN_STATE_RUNNING" and p.get("phase") == "shearing" and int(p.get("steps", "0")) > 0:
        return r
    assert r["state"] != "RUN_STATE_SUCCEEDED", "the run finished before it could be interrupted"
    return None


# ---- tests --------------------------------------------------------------------------------

def test_basic(cluster):
    cluster.start_server()
    cluster.start_worker("w1")
    cluster.start_worker("w2")
    campaign, out, path = cluster.submit(BASIC, "basic")
    assert "created" in out and "3 new runs" in out, out

    cluster.watch(campaign)
    runs = cluster.runs(campaign)
    assert len(runs) == 3, runs
    assert all(r["state"] == "RUN_STATE_SUCCEEDED" for r in runs), [r["state"] for r in runs]
    shear = [r for r in runs if r["kind"] == "JOB_KIND_SHEAR"]
    assert len(shear) == 2
    for r in shear:
        w = r["result"]["window"]
        assert w["mean_shear_force"] > 0 and w["max_shear_strength"] > 0, w
        assert r["result"]["preset"] == "smoke", r["result"]
        assert r["result"]["worker"] in ("w1", "w2"), r["result"]
    assert sum(int(r["result"]["breakage_events"]) for r in shear) > 0, "c = 100 kPa should break something"

    # The table and the CSV show the same runs.
    table = cluster.rubble("runs", "--campaign", campaign).stdout
    assert table.count("succeeded") == 3, table
    csv = cluster.rubble("runs", "--campaign", campaign, "--format", "csv", "--kind", "shear").stdout.splitlines()
    assert len(csv) == 3 and csv[0].startswith("run_id,"), csv

    # The file of a run: verified download, the same S̄ as the summary the server keeps.
    import h5py
    target = shear[0]
    h5 = os.path.join(cluster.tmp, "fetched.h5")
    cluster.rubble("fetch", target["id"][:12], "-o", h5)
    with h5py.File(h5, "r") as f:
        stored = f["summary"].attrs["mean_shear_force"]
        assert stored == target["result"]["window"]["mean_shear_force"], (stored, target["result"])
        assert f["meta"].attrs["format"] in (b"rubble-run", "rubble-run")
    assert not [n for n in os.listdir(cluster.tmp) if ".partial." in n], "a temporary download was left behind"

    # Resubmitting is idempotent.
    again = cluster.rubble("submit", path).stdout
    assert "already present" in again and "0 new runs" in again, again
    assert cluster.rubble("runs", "--campaign", campaign, "--format", "json").stdout.count('"id"') == 3

    # Analysis: one summary per configuration.
    analysis = json.loads(cluster.rubble("analysis", campaign, "--format", "json").stdout)
    confs = analysis["configurations"]
    assert sorted(c["configuration"] for c in confs) == sorted(r["configuration"] for r in shear), confs
    assert all(c["succeeded"] == 1 for c in confs), confs
    cluster.rubble("analysis", campaign)
    status = cluster.rubble("status", campaign).stdout
    assert "done" in status, status
    assert campaign in cluster.rubble("status").stdout

    # Exit statuses scripts rely on.
    cluster.rubble("status", "no-such-campaign", expect=3)
    r = cluster.rubble("status", expect=4, token=False)
    assert r.stderr.startswith("rubble: unauthenticated: "), r.stderr
    bad = os.path.join(cluster.tmp, "bad.toml")
    with open(bad, "w") as f:
        f.write(BASIC.replace('"loading.pressure"', '"loading.presure"'))
    r = cluster.rubble("submit", bad, expect=2)
    assert "loading.presure" in r.stderr and r.stderr.startswith("rubble: invalid input: "), r.stderr
    r = subprocess.run([e2e.ARGS.client, "--server", "127.0.0.1:1", "status"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 5 and r.stderr.startswith("rubble: unavailable: "), (r.returncode, r.stderr)

    # Idle workers stop cleanly on SIGTERM.
    for name, proc, _ in cluster.procs:
        if name.startswith("w"):
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=20) == 0, f"{name} exited with {proc.returncode}:\n{cluster.log(name)}"


def test_kill9(cluster):
    cluster.start_server()
    a = cluster.start_worker("wa")
    campaign, _, _ = cluster.submit(SLOW.format(name="e2e-kill", seed=11), "kill")
    running = wait_for(lambda: shearing_now(cluster, campaign), 240, "the shear run to be shearing")
    a.send_signal(signal.SIGKILL)
    a.wait()
    cluster.start_worker("wb")
    cluster.watch(campaign)

    runs = cluster.runs(campaign)
    assert len(runs) == 2, runs  # one packing, one shear run: nothing stored twice
    shear = shear_run(cluster, campaign)
    assert shear["state"] == "RUN_STATE_SUCCEEDED", shear
    assert shear["attempts"] == 2, f"the killed attempt should count: {shear['attempts']}"
    assert shear["result"]["worker"] == "wb", shear["result"]
    assert shear["result"]["window"]["mean_shear_force"] > 0
    log = cluster.log("wb")
    assert log.count(shear["id"][:12] + ": shear run succeeded") == 1, log
    cluster.rubble("fetch", shear["id"], "-o", os.path.join(cluster.tmp, "after-kill.h5"))


def test_sigterm(cluster):
    cluster.start_server()
    b = cluster.start_worker("wb")
    campaign, _, _ = cluster.submit(SLOW.format(name="e2e-term", seed=12), "term")
    running = wait_for(lambda: shearing_now(cluster, campaign), 240, "the shear run to be shearing")
    attempts_running = running["attempts"]
    b.send_signal(signal.SIGTERM)
    assert b.wait(timeout=30) == 0, f"worker exited with {b.returncode}:\n{cluster.log('wb')}"
    assert "lease released" in cluster.log("wb"), cluster.log("wb")

    # Requeued at once (well within the lease), the interrupted attempt not counted.
    requeued = shear_run(cluster, campaign)
    assert requeued["state"] == "RUN_STATE_QUEUED", requeued["state"]
    assert requeued["attempts"] == attempts_running - 1, (attempts_running, requeued["attempts"])

    cluster.start_worker("wc")
    cluster.watch(campaign)
    done = shear_run(cluster, campaign)
    assert done["state"] == "RUN_STATE_SUCCEEDED", done
    assert done["attempts"] == attempts_running, (attempts_running, done["attempts"])
    assert done["result"]["worker"] == "wc", done["result"]


def test_stale_lease(cluster):
    cluster.start_server()
    a = cluster.start_worker("wa")
    campaign, _, _ = cluster.submit(SLOW.format(name="e2e-stale", seed=14), "stale")
    wait_for(lambda: shearing_now(cluster, campaign), 240, "the shear run to be shearing")
    # Frozen past its lease, the worker's run is given to another worker ...
    a.send_signal(signal.SIGSTOP)
    try:
        b = cluster.start_worker("wb")
        wait_for(lambda: shear_run(cluster, campaign)["attempts"] == 2, 60, "the run to be leased again")
    finally:
        a.send_signal(signal.SIGCONT)
    # ... and once it wakes, its heartbeat is refused and it drops its result.
    wait_for(lambda: "the lease was lost" in cluster.log("wa"), 30, "the first worker to notice")
    cluster.watch(campaign)
    run = shear_run(cluster, campaign)
    assert run["state"] == "RUN_STATE_SUCCEEDED" and run["result"]["worker"] == "wb", run
    assert "succeeded" not in cluster.log("wa").split("shear run started")[-1], cluster.log("wa")
    assert a.poll() is None and b.poll() is None


def test_tls(cluster):
    if shutil.which("openssl") is None:
        print("      (openssl not found: TLS not tested)")
        return
    cluster.make_certificate()
    cluster.start_server(tls=True)
    cluster.start_worker("wt")
    campaign, _, _ = cluster.submit(BASIC.replace("[100e3, inf]", "[inf]").replace("e2e-basic", "e2e-tls"), "tls")
    cluster.watch(campaign)
    assert all(r["state"] == "RUN_STATE_SUCCEEDED" for r in cluster.runs(campaign))
    # Without the root certificate the client cannot talk to a TLS server.
    r = cluster.rubble("status", expect=5, tls=False)
    assert r.stderr.startswith("rubble: unavailable: "), r.stderr


def test_cancel(cluster):
    cluster.start_server()
    cluster.start_worker("wd")
    campaign, _, _ = cluster.submit(SLOW.format(name="e2e-cancel", seed=13), "cancel")
    wait_for(lambda: shearing_now(cluster, campaign), 240, "the shear run to be shearing")
    out = cluster.rubble("cancel", "--campaign", campaign).stdout
    assert campaign in out, out
    # The worker hears of it with its next heartbeat, stops the engine and gives the lease back.
    wait_for(lambda: "cancelled on the server" in cluster.log("wd"), 30, "the worker to stop the run")
    cluster.watch(campaign, timeout=60, state="cancelled")
    run = shear_run(cluster, campaign)
    assert run["state"] == "RUN_STATE_CANCELLED", run["state"]
    # The worker goes on serving: it is still running and polling.
    assert cluster.procs[-1][1].poll() is None, cluster.log("wd")


if __name__ == "__main__":
    harness.main(e2e.flags, setup=e2e.setup, keep_failed=True,
                 fixture=e2e.fixture(lambda tmp: e2e.Cluster(tmp, lease_seconds=LEASE_SECONDS)))
