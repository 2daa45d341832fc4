"""What the end-to-end tests share: a real rubble-server on 127.0.0.1 with fresh tokens, real
rubble-worker processes and the `rubble` client, in one temporary directory per test
(`Cluster`), and what a test file gives tests/harness.py (`flags`, `setup`, `fixture`): each
test_* function is called as test(cluster) with a new Cluster in its own temporary directory
(kept with --keep or when the test fails). Every process a Cluster starts is stopped by
`stop()`, whatever happens.
"""
import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)

ARGS = None  # the command line of the test file: --server, --worker, --client, --stubs, --keep
CLIENT_TOKEN = "client-secret-e2e"
WORKER_TOKEN = "worker-secret-e2e"


class Cluster:
    """The server and workers of one test, in a temporary directory; stop() ends them all."""

    def __init__(self, tmp, lease_seconds=None):
        self.tmp = tmp
        self.lease_seconds = lease_seconds  # the server's --lease-seconds (None: its default)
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
                "--worker-token-file", os.path.join(self.tmp, "worker.token")]
        if self.lease_seconds is not None:
            args += ["--lease-seconds", str(self.lease_seconds)]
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

    def restart_server(self, while_stopped=None):
        """SIGTERM the server, wait for it, call while_stopped() (if given), and start it again on
        the same data directory (a new port; running workers are not told)."""
        for k, (name, proc, log) in enumerate(self.procs):
            if name == "server":
                proc.send_signal(signal.SIGTERM)
                assert proc.wait(timeout=20) == 0, f"rubble-server exited with {proc.returncode}"
                log.close()
                del self.procs[k]
                break
        os.remove(os.path.join(self.tmp, "server.port"))
        if while_stopped is not None:
            while_stopped()
        self.start_server()

    def start_worker(self, name, until_drained=False, extra=()):
        args = [ARGS.worker, "--server", self.address, "--token-file", os.path.join(self.tmp, "worker.token"),
                "--name", name, "--poll-seconds", "0.3", "--work-dir", os.path.join(self.tmp, "work-" + name)]
        if until_drained:
            args.append("--until-drained")
        args += list(extra)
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
    def rubble(self, *args, expect=0, timeout=120, token=True, tls=True, env=None):
        cmd = [ARGS.client, "--server", self.address]
        if token:
            cmd += ["--token-file", os.path.join(self.tmp, "client.token")]
        if tls and self.tls_ca:
            cmd += ["--tls-ca", self.tls_ca]
        cmd += list(args)
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                           env=None if env is None else {**os.environ, **env})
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


wait_for = harness.wait_for


def strength_campaign(name, seed, cohesions, pressures="5.75e3, 11.03e3, 22.06e3", delta_max=0.02):
    """A small strength study: large blocks at the smoke preset sheared `delta_max` m, every
    pressure x cohesion (TOML lists, Pa) from one packing of `seed`."""
    return f"""
name = "{name}"
packing_seeds = [{seed}]
[defaults.particles]
size = "large"
[defaults.fidelity]
preset = "smoke"
max_shear_displacement = {delta_max}
[defaults.analysis]
window = {delta_max}
[[set]]
name = "strength"
[set.vary]
"loading.pressure" = [{pressures}]
"breakage.cohesion" = [{cohesions}]
"""


def flags(p, stubs_required=False):
    """The command line of an end-to-end test file."""
    for flag in ("--server", "--worker", "--client"):
        p.add_argument(flag, required=True)
    # The generated Python stubs of the contract (build/proto/python), for tests that check the
    # client's output against the RPCs themselves.
    p.add_argument("--stubs", required=stubs_required)
    p.add_argument("--keep", action="store_true", help="keep the temporary directories")


def setup(args):
    global ARGS
    ARGS = args


def fixture(make_cluster=Cluster):
    """The harness fixture of a test file: (a new make_cluster(tmp),), stopped after the test;
    the last lines of its processes' logs are shown when the test fails."""
    @contextlib.contextmanager
    def cluster_of(test, tmp):
        cluster = make_cluster(tmp)
        try:
            yield (cluster,)
        except BaseException:
            for name, _, _ in cluster.procs:
                print(f"---- {name}.log (last lines)\n" + "\n".join(cluster.log(name).splitlines()[-30:]), flush=True)
            raise
        finally:
            cluster.stop()
    return cluster_of
