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
                     [--stubs DIR] [--keep] [TEST ...]
Every process started here is stopped at the end, whatever happens.
"""
import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback

ARGS = None
LEASE_SECONDS = 3
CLIENT_TOKEN = "client-secret-e2e"
WORKER_TOKEN = "worker-secret-e2e"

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


class Cluster:
    """The server and workers of one test, in a temporary directory; stop() ends them all."""

    def __init__(self, tmp):
        self.tmp = tmp
        self.procs = []  # (name, Popen, log file)
        for name, token in (("client.token", CLIENT_TOKEN), ("worker.token", WORKER_TOKEN)):
            with open(os.path.join(tmp, name), "w") as f:
                f.write(token + "\n")
        self.address = None
        self.tls_ca = None  # set: the client and the workers connect with TLS, trusting this root

    def start_server(self, tls=False):
        port_file = os.path.join(self.tmp, "server.port")
        args = [ARGS.server, "--listen", "127.0.0.1:0", "--port-file", port_file,
                "--data-dir", os.path.join(self.tmp, "data"),
                "--client-token-file", os.path.join(self.tmp, "client.token"),
                "--worker-token-file", os.path.join(self.tmp, "worker.token"),
                "--lease-seconds", str(LEASE_SECONDS)]
        if tls:
            args += ["--tls-cert", self.tls_cert, "--tls-key", self.tls_key]
        proc = self._spawn("server", args)
        deadline = time.monotonic() + 30
        while not (os.path.exists(port_file) and open(port_file).read().strip()):
            if proc.poll() is not None:
                raise AssertionError(f"rubble-server exited with {proc.returncode}:\n{self.log('server')}")
            if time.monotonic() > deadline:
                raise AssertionError("rubble-server did not write its port file")
            time.sleep(0.05)
        self.address = "127.0.0.1:" + open(port_file).read().strip()

    def start_worker(self, name):
        args = [ARGS.worker, "--server", self.address, "--token-file", os.path.join(self.tmp, "worker.token"),
                "--name", name, "--poll-seconds", "0.3", "--work-dir", os.path.join(self.tmp, "work-" + name)]
        if self.tls_ca:
            args += ["--tls-ca", self.tls_ca]
        return self._spawn(name, args)

    def make_certificate(self):
        """A self-signed certificate for 127.0.0.1, which the client and workers then trust."""
        self.tls_cert = os.path.join(self.tmp, "cert.pem")
        self.tls_key = os.path.join(self.tmp, "key.pem")
        subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
                        "-keyout", self.tls_key, "-out", self.tls_cert, "-subj", "/CN=localhost",
                        "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost"],
                       check=True, capture_output=True)
        self.tls_ca = self.tls_cert

    def _spawn(self, name, args):
        log = open(os.path.join(self.tmp, name + ".log"), "w")
        proc = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT)
        self.procs.append((name, proc, log))
        return proc

    def log(self, name):
        with open(os.path.join(self.tmp, name + ".log")) as f:
            return f.read()

    def stop(self):
        # Workers first (SIGTERM lets them release their leases), the server last.
        for name, proc, log in reversed(self.procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            log.close()
        self.procs = []

    # ---- the client ------------------------------------------------------------------------
    def rubble(self, *args, expect=0, timeout=120, token=True, tls=True):
        cmd = [ARGS.client, "--server", self.address]
        if token:
            cmd += ["--token-file", os.path.join(self.tmp, "client.token")]
        if tls and self.tls_ca:
            cmd += ["--tls-ca", self.tls_ca]
        cmd += list(args)
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        if expect is not None and r.returncode != expect:
            raise AssertionError(f"{' '.join(cmd)}: exit {r.returncode}, expected {expect}\n"
                                 f"stdout:\n{r.stdout}\nstderr:\n{r.stderr}")
        return r

    def submit(self, text, name):
        path = os.path.join(self.tmp, name + ".toml")
        with open(path, "w") as f:
            f.write(text)
        out = self.rubble("submit", path).stdout
        m = re.search(r"^campaign ([0-9a-f]+) ", out, re.M)
        assert m, f"no campaign id in: {out}"
        return m.group(1), out, path

    def runs(self, campaign, *extra):
        return json.loads(self.rubble("runs", "--campaign", campaign, "--format", "json", *extra).stdout)

    def watch(self, campaign, timeout=600, state="done"):
        r = self.rubble("status", campaign, "--watch", timeout=timeout)
        assert f'": {state}, ' in r.stdout, r.stdout
        return r.stdout


def wait_for(predicate, timeout, what, interval=0.1):
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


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
    r = subprocess.run([ARGS.client, "--server", "127.0.0.1:1", "status"], capture_output=True, text=True, timeout=60)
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


TESTS = [test_basic, test_kill9, test_sigterm, test_stale_lease, test_cancel, test_tls]


def main():
    global ARGS
    p = argparse.ArgumentParser()
    for flag in ("--server", "--worker", "--client"):
        p.add_argument(flag, required=True)
    # The Python stubs of the contract: accepted like the service tests take them, but this test
    # talks to the server only through the `rubble` client, as a user does.
    p.add_argument("--stubs")
    p.add_argument("--keep", action="store_true", help="keep the temporary directories")
    p.add_argument("tests", nargs="*")
    ARGS = p.parse_args()
    selected = [t for t in TESTS if not ARGS.tests or t.__name__ in ARGS.tests]
    failed = []
    for test in selected:
        tmp = tempfile.mkdtemp(prefix=f"rubble-e2e-{test.__name__}-")
        cluster = Cluster(tmp)
        start = time.monotonic()
        try:
            test(cluster)
            print(f"ok    {test.__name__} ({time.monotonic() - start:.1f} s)", flush=True)
        except Exception:
            failed.append(test.__name__)
            print(f"FAIL  {test.__name__} ({time.monotonic() - start:.1f} s)\n{traceback.format_exc()}", flush=True)
            for name, _, _ in cluster.procs:
                print(f"---- {name}.log (last lines)\n" + "\n".join(cluster.log(name).splitlines()[-30:]))
        finally:
            cluster.stop()
            if ARGS.keep or test.__name__ in failed:
                print(f"      files kept in {tmp}")
            else:
                shutil.rmtree(tmp, ignore_errors=True)
    print(f"{len(selected) - len(failed)} of {len(selected)} passed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
