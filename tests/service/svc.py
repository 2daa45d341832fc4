"""Helpers of the service tests: a real rubble-server on 127.0.0.1 (port 0 + --port-file, own data
directory), stubs from the generated Python modules, fake workers that lease and complete jobs
with small dummy artifacts, and a tiny test runner. No mocks of the server.

Run with Debian's /usr/bin/python3 (grpcio, protobuf). Every test file takes
  --server PATH   the rubble-server binary
  --stubs DIR     the directory holding rubble/v1/rubble_pb2*.py
"""
import argparse
import hashlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback

ARGS = None
pb = None
rpc = None
grpc = None


def parse_args(extra=None):
    """Parses the common flags and imports grpc and the stubs (module globals pb, rpc, grpc)."""
    global ARGS, pb, rpc, grpc
    p = argparse.ArgumentParser()
    p.add_argument("--server", required=True)
    p.add_argument("--stubs", required=True)
    p.add_argument("--keep", action="store_true", help="keep temporary directories")
    p.add_argument("tests", nargs="*", help="run only these test functions")
    if extra:
        extra(p)
    ARGS = p.parse_args()
    sys.path.insert(0, ARGS.stubs)
    import grpc as _grpc
    from rubble.v1 import rubble_pb2 as _pb, rubble_pb2_grpc as _rpc
    grpc, pb, rpc = _grpc, _pb, _rpc
    return ARGS


def wait_for(predicate, timeout=10.0, interval=0.02, what="condition"):
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


def expect_error(code, fn, *args, contains=(), **kwargs):
    """Calls fn, expects a grpc error with `code`; returns its details."""
    try:
        fn(*args, **kwargs)
    except grpc.RpcError as e:
        assert e.code() == code, f"expected {code}, got {e.code()}: {e.details()}"
        for c in ([contains] if isinstance(contains, str) else contains):
            assert c in e.details(), f"expected {c!r} in {e.details()!r}"
        return e.details()
    raise AssertionError(f"expected {code}, the call succeeded")


class Server:
    """One rubble-server process on 127.0.0.1:0 with its own data directory."""

    def __init__(self, tmp, *, client_token=None, worker_token=None, lease_seconds=None, max_attempts=None,
                 extra=(), data_dir=None, name="server"):
        self.tmp = tmp
        self.data_dir = data_dir or os.path.join(tmp, "data")
        self.name = name
        self.client_token = client_token
        self.worker_token = worker_token
        self.args = [ARGS.server, "--listen", "127.0.0.1:0", "--data-dir", self.data_dir]
        if client_token is not None:
            cf, wf = os.path.join(tmp, "client.token"), os.path.join(tmp, "worker.token")
            with open(cf, "w") as f:
                f.write(client_token + "\n")
            with open(wf, "w") as f:
                f.write(worker_token + "\n")
            self.args += ["--client-token-file", cf, "--worker-token-file", wf]
        if lease_seconds is not None:
            self.args += ["--lease-seconds", str(lease_seconds)]
        if max_attempts is not None:
            self.args += ["--max-attempts", str(max_attempts)]
        self.args += list(extra)
        self.proc = None
        self.channel = None
        self.starts = 0

    def start(self, timeout=15.0):
        self.starts += 1
        self.port_file = os.path.join(self.tmp, f"{self.name}.port{self.starts}")
        self.stdout_path = os.path.join(self.tmp, f"{self.name}.stdout{self.starts}")
        self.stderr_path = os.path.join(self.tmp, f"{self.name}.stderr{self.starts}")
        self.proc = subprocess.Popen(self.args + ["--port-file", self.port_file],
                                     stdout=open(self.stdout_path, "w"), stderr=open(self.stderr_path, "w"))
        deadline = time.monotonic() + timeout
        while not os.path.exists(self.port_file):
            if self.proc.poll() is not None:
                raise AssertionError(f"rubble-server exited with {self.proc.returncode}: {self.stderr()}")
            if time.monotonic() > deadline:
                raise AssertionError("rubble-server did not write its port file")
            time.sleep(0.02)
        self.port = int(open(self.port_file).read().strip())
        self.address = f"127.0.0.1:{self.port}"
        wait_for(lambda: f"listening on 127.0.0.1:{self.port}" in open(self.stdout_path).read(), 5,
                 what="the listening line")
        self.channel = grpc.insecure_channel(self.address)
        grpc.channel_ready_future(self.channel).result(timeout=10)
        self.campaigns = rpc.CampaignServiceStub(self.channel)
        self.runs = rpc.RunServiceStub(self.channel)
        self.workers = rpc.WorkerServiceStub(self.channel)
        return self

    def stderr(self):
        try:
            return open(self.stderr_path).read()
        except OSError:
            return ""

    def client_md(self):
        return [("authorization", f"Bearer {self.client_token}")] if self.client_token else []

    def worker_md(self):
        return [("authorization", f"Bearer {self.worker_token}")] if self.worker_token else []

    def health(self):
        """SERVING / NOT_SERVING through the standard grpc.health.v1 service, without a token."""
        call = self.channel.unary_unary("/grpc.health.v1.Health/Check",
                                        request_serializer=lambda x: x, response_deserializer=lambda b: b)
        reply = call(b"", timeout=5)  # HealthCheckRequest{service: ""} is the empty message
        # HealthCheckResponse: field 1 (status) varint: 1 = SERVING.
        return {b"\x08\x01": "SERVING", b"\x08\x02": "NOT_SERVING"}.get(reply, repr(reply))

    def reflection_services(self):
        """Service names listed by the server reflection service (v1alpha), without a token."""
        call = self.channel.stream_stream("/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
                                          request_serializer=lambda x: x, response_deserializer=lambda b: b)
        # ServerReflectionRequest{list_services: ""}: field 7, length-delimited, empty.
        replies = list(call(iter([b"\x3a\x00"]), timeout=5))
        # The names are plain strings inside the reply; pick out the dotted ones.
        import re
        return sorted(set(m.decode() for m in re.findall(rb"[A-Za-z_][\w.]*\.[A-Z]\w*", replies[0])))

    def close_channel(self):
        if self.channel is not None:
            self.channel.close()
            self.channel = None

    def stop(self, timeout=10.0):
        """SIGTERM and wait; returns the exit code."""
        self.close_channel()
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                raise AssertionError("rubble-server did not stop within 10 s of SIGTERM")
        rc = self.proc.returncode
        self.proc = None
        return rc

    def kill9(self):
        self.close_channel()
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()
        self.proc = None


# ---- campaigns ------------------------------------------------------------------------------

def configuration(spec, name, group="g", size="large", preset="smoke", pressure=None, cohesion=None, **fields):
    c = spec.configurations.add(name=name, group=group)
    c.parameters.particles.size = size
    c.parameters.fidelity.preset = preset
    if pressure is not None:
        c.parameters.loading.pressure = pressure
    if cohesion is not None:
        c.parameters.breakage.cohesion = cohesion
    for path, value in fields.items():
        table, key = path.split("__")
        setattr(getattr(c.parameters, table), key, value)
    return c


def small_spec(name="small", configs=2, seeds=(1, 2), pressures=None, **kw):
    spec = pb.CampaignSpec(name=name, packing_seeds=list(seeds), **kw)
    for i in range(configs):
        p = pressures[i] if pressures else 4000.0 + 1000.0 * i
        configuration(spec, f"{name}/c{i}", pressure=p)
    return spec


def submit(server, spec):
    return server.campaigns.SubmitCampaign(pb.SubmitCampaignRequest(spec=spec), metadata=server.client_md(), timeout=60)


def all_runs(server, campaign_id="", **filters):
    out, token = [], ""
    for _ in range(100000):
        r = server.runs.ListRuns(pb.ListRunsRequest(campaign_id=campaign_id, page_size=1000, page_token=token, **filters),
                                 metadata=server.client_md(), timeout=30)
        out.extend(r.runs)
        token = r.next_page_token
        if not token:
            return out
    raise AssertionError("ListRuns did not end")


def get_campaign(server, cid):
    return server.campaigns.GetCampaign(pb.GetCampaignRequest(id=cid), metadata=server.client_md(), timeout=10)


def get_run(server, rid):
    return server.runs.GetRun(pb.GetRunRequest(id=rid), metadata=server.client_md(), timeout=10)


# ---- fake workers ---------------------------------------------------------------------------

C_R = 1000.0                  # Pa: the cohesion the fake results follow
PHI_DEG = 30.0                # degrees
MAX_FACTOR = 1.25             # max_shear_strength = factor x mean_shear_resistance
STRENGTH_B_FRACTION = 0.5     # strength effect: b = fraction x a
STRENGTH_C0 = 5.0e5           # Pa
BREAKAGE_BEFORE = 2           # events before shearing of a run with breakage (finite c) ...
BREAKAGE_DURING = 5           # ... and during shearing


def fake_result(job, artifact):
    """A RunResult consistent with τ̄_R = c_R + P tan φ_R (and a strength effect in c)."""
    r = pb.RunResult(artifact_size=len(artifact), artifact_sha256=hashlib.sha256(artifact).hexdigest())
    params = json.loads(job.parameters_json)
    if job.kind == pb.JOB_KIND_SHEAR:
        pressure = params["confining_pressure"]
        a = C_R + pressure * math.tan(math.radians(PHI_DEG))
        c = params["breakage"]["internal_cohesion"]
        tau = a
        if not isinstance(c, str):
            b = STRENGTH_B_FRACTION * a
            tau = a - (a - b) * math.exp(-c / STRENGTH_C0)
        L = params["packing"]["box_length"]
        t = params["packing"]["block"]["thickness"]
        r.window.window = 0.3
        r.window.sample_count = 300
        r.window.mean_shear_resistance = tau
        r.window.max_shear_strength = MAX_FACTOR * tau
        r.window.mean_shear_force = tau * L * t
        r.window.max_shear_force = MAX_FACTOR * tau * L * t
        r.breakage_events = 0 if isinstance(c, str) else BREAKAGE_BEFORE + BREAKAGE_DURING
        r.breakage_events_before_shearing = 0 if isinstance(c, str) else BREAKAGE_BEFORE
        r.breakage_events_during_shearing = r.breakage_events - r.breakage_events_before_shearing
    else:
        r.porosity = 0.35
        r.reached_target_porosity = True
    return r


def artifact_for(job):
    return (f"FAKE-HDF5 {job.run_id} kind={job.kind} attempt={job.attempt}\n".encode() * 40)


def complete_requests(lease_id, run_id, result, data, chunk=64 * 1024):
    yield pb.CompleteRequest(header=pb.CompleteHeader(lease_id=lease_id, run_id=run_id, result=result))
    for i in range(0, len(data), chunk):
        yield pb.CompleteRequest(chunk=data[i:i + chunk])


class FakeWorker:
    def __init__(self, server, name="fake"):
        self.s = server
        self.name = name

    def lease(self, kinds=()):
        return self.s.workers.Lease(pb.LeaseRequest(worker=self.name, kinds=list(kinds)), metadata=self.s.worker_md(),
                                    timeout=10)

    def heartbeat(self, lease, progress=None):
        return self.s.workers.Heartbeat(pb.HeartbeatRequest(lease_id=lease.lease_id, run_id=lease.job.run_id,
                                                            progress=progress),
                                        metadata=self.s.worker_md(), timeout=10)

    def complete(self, lease, data=None, result=None, chunk=64 * 1024):
        data = artifact_for(lease.job) if data is None else data
        result = fake_result(lease.job, data) if result is None else result
        return self.s.workers.Complete(complete_requests(lease.lease_id, lease.job.run_id, result, data, chunk),
                                       metadata=self.s.worker_md(), timeout=30)

    def fail(self, lease, error, retryable=True):
        return self.s.workers.Fail(pb.FailRequest(lease_id=lease.lease_id, run_id=lease.job.run_id, error=error,
                                                  retryable=retryable), metadata=self.s.worker_md(), timeout=10)

    def release(self, lease):
        return self.s.workers.Release(pb.ReleaseRequest(lease_id=lease.lease_id, run_id=lease.job.run_id),
                                      metadata=self.s.worker_md(), timeout=10)

    def download_packing(self, lease, packing_id=None):
        chunks = list(self.s.workers.DownloadPacking(
            pb.DownloadPackingRequest(lease_id=lease.lease_id, packing_id=packing_id or lease.job.packing_id),
            metadata=self.s.worker_md(), timeout=30))
        return b"".join(c.data for c in chunks), chunks

    def drain(self, limit=100000, timeout=60.0):
        """Leases and completes until nothing is runnable; returns the completed run ids."""
        done = []
        deadline = time.monotonic() + timeout
        while len(done) < limit and time.monotonic() < deadline:
            l = self.lease()
            if not l.granted:
                break
            if l.job.kind == pb.JOB_KIND_SHEAR:
                self.download_packing(l)
            assert self.complete(l).accepted
            done.append(l.job.run_id)
        return done


def download_artifact(server, run_id):
    chunks = list(server.runs.DownloadArtifact(pb.DownloadArtifactRequest(run_id=run_id), metadata=server.client_md(),
                                               timeout=30))
    return b"".join(c.data for c in chunks), chunks


# ---- runner ---------------------------------------------------------------------------------

def run_tests(module_globals):
    """Runs every test_* function (or those named on the command line) with a fresh temp dir."""
    names = [n for n in module_globals if n.startswith("test_") and callable(module_globals[n])]
    if ARGS.tests:
        names = [n for n in names if n in ARGS.tests]
    failed = []
    t_all = time.monotonic()
    for n in names:
        tmp = tempfile.mkdtemp(prefix=f"rubble-{n}-")
        t0 = time.monotonic()
        servers = []
        try:
            module_globals[n](tmp, servers)
            print(f"PASS {n} ({time.monotonic() - t0:.1f} s)", flush=True)
        except Exception:
            failed.append(n)
            print(f"FAIL {n} ({time.monotonic() - t0:.1f} s)", flush=True)
            traceback.print_exc()
            for s in servers:
                print(f"--- stderr of {s.name} (last 3000 chars) ---\n{s.stderr()[-3000:]}", flush=True)
        finally:
            for s in servers:
                try:
                    s.kill9() if s.proc is not None and n in failed else s.stop()
                except Exception:
                    s.kill9()
            if not ARGS.keep:
                shutil.rmtree(tmp, ignore_errors=True)
            else:
                print(f"  kept {tmp}")
    print(f"{len(names) - len(failed)} of {len(names)} passed in {time.monotonic() - t_all:.1f} s", flush=True)
    return 1 if failed else 0


def new_server(tmp, servers, **kw):
    s = Server(tmp, **kw)
    servers.append(s)
    return s.start()
