"""Helpers of the service tests: a real rubble-server on 127.0.0.1 (port 0 + --port-file, own data
directory), stubs from the generated Python modules, fake workers that lease and complete jobs
with small dummy artifacts, and the fixture the test files give tests/harness.py. No mocks of
the server.

Run with Debian's /usr/bin/python3 (grpcio, protobuf). Every test file takes
  --server PATH   the rubble-server binary
  --stubs DIR     the directory holding rubble/v1/rubble_pb2*.py
  --keep          keep the temporary directories
and ends with `harness.main(svc.flags, setup=svc.setup, fixture=svc.fixture)`: each test_*
function is called as test(tmp, servers) with a fresh temporary directory and a list in which
it puts the Server objects it starts (new_server does); they are stopped after the test.
"""
import argparse
import contextlib
import hashlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)

ARGS = None
pb = None
rpc = None
grpc = None


def flags(p):
    """The command-line flags of every service test file."""
    p.add_argument("--server", required=True)
    p.add_argument("--stubs", required=True)
    p.add_argument("--keep", action="store_true", help="keep temporary directories")


def setup(args):
    """Keeps the arguments (ARGS) and imports grpc and the stubs (module globals pb, rpc, grpc)."""
    global ARGS, pb, rpc, grpc
    ARGS = args
    sys.path.insert(0, ARGS.stubs)
    import grpc as _grpc
    from rubble.v1 import rubble_pb2 as _pb, rubble_pb2_grpc as _rpc
    grpc, pb, rpc = _grpc, _pb, _rpc
    return ARGS


def parse_args(extra=None):
    """flags + setup for the scripts that are not tests (benchmarks, helper processes)."""
    p = argparse.ArgumentParser()
    flags(p)
    if extra:
        extra(p)
    return setup(p.parse_args())


@contextlib.contextmanager
def fixture(test, tmp):
    """A test's arguments (tmp, servers); after it, the servers it started are stopped (killed if
    it failed, when their stderr is shown)."""
    servers = []
    failed = False
    try:
        yield tmp, servers
    except BaseException:
        failed = True
        for s in servers:
            print(f"--- stderr of {s.name} (last 3000 chars) ---\n{s.stderr()[-3000:]}", flush=True)
        raise
    finally:
        for s in servers:
            try:
                s.kill9() if s.proc is not None and failed else s.stop()
            except Exception:
                s.kill9()


def wait_for(predicate, timeout=10.0, interval=0.02, what="condition"):
    return harness.wait_for(predicate, timeout, what, interval)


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
                 extra=(), data_dir=None, name="server", listen="127.0.0.1:0", connect_host="127.0.0.1"):
        self.tmp = tmp
        self.listen = listen
        self.connect_host = connect_host
        self.data_dir = data_dir or os.path.join(tmp, "data")
        self.name = name
        self.client_token = client_token
        self.worker_token = worker_token
        self.args = [ARGS.server, "--listen", listen, "--data-dir", self.data_dir]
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
        host = self.listen.rsplit(":", 1)[0]
        self.address = f"{self.connect_host}:{self.port}"
        wait_for(lambda: f"listening on {host}:{self.port}" in open(self.stdout_path).read(), 5,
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

    def health_of(self, service=""):
        """SERVING / NOT_SERVING of one service name ("" = the server, "rubble.v1.Capacity", ...)."""
        call = self.channel.unary_unary("/grpc.health.v1.Health/Check",
                                        request_serializer=lambda x: x, response_deserializer=lambda b: b)
        name = service.encode()
        reply = call((b"\x0a" + bytes([len(name)]) + name) if name else b"", timeout=5)
        return {b"\x08\x01": "SERVING", b"\x08\x02": "NOT_SERVING", b"": "UNKNOWN"}.get(reply, repr(reply))

    def log(self):
        """stdout + stderr of the current process (the server logs to both)."""
        out = ""
        for p in (getattr(self, "stdout_path", None), getattr(self, "stderr_path", None)):
            try:
                out += open(p, errors="replace").read() if p else ""
            except OSError:
                pass
        return out

    def log_size(self):
        return sum(os.path.getsize(p) for p in (self.stdout_path, self.stderr_path) if os.path.exists(p))

    def raw_unary(self, method, payload, metadata=(), timeout=10):
        """Calls /pkg.Service/Method with these raw request bytes (no serialisation); returns raw bytes."""
        call = self.channel.unary_unary(method, request_serializer=lambda x: x, response_deserializer=lambda b: b)
        return call(payload, metadata=list(metadata), timeout=timeout)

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


FAKE_PARTICLES = 1            # blocks in the fake run files (run_file)


def fake_breakage_events(job):
    """The breakage events of a fake shear result (and of its fake run file's /summary)."""
    if job.kind != pb.JOB_KIND_SHEAR:
        return 0
    c = json.loads(job.parameters_json).get("breakage", {}).get("internal_cohesion", "inf")
    return 0 if isinstance(c, str) else BREAKAGE_BEFORE + BREAKAGE_DURING


def fake_result(job, artifact):
    """A RunResult consistent with τ̄_R = c_R + P tan φ_R (and a strength effect in c)."""
    r = pb.RunResult(artifact_size=len(artifact), artifact_sha256=hashlib.sha256(artifact).hexdigest())
    r.time_step = 1.0e-5  # s: results are checked to be physical (time_step > 0)
    r.initial_particles = r.final_particles = FAKE_PARTICLES  # as many as the fake run file holds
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


_RUN_FILES = {}


def run_file(job, pad=0, tag=None):
    """A minimal but complete HDF5 file of this job, as rubble-sim and the worker write it
    (docs/hdf5-layout.md): a packing file for a packing job, a run file for a shear job, with
    /meta format, format_version 2, the job's parameters (the worker writes the job's canonical
    JSON) and seed. The numbers are small and fake: one block, one sample, no breakage in the
    file. /summary's breakage_events is the fake result's (the server compares them), but its
    split before / during shearing is 0 / 0: the fake results carry their own split, and a
    schema-1 result migrated from such a file stays "unknown" (test_crash.test_schema_migration).
    `pad` adds a dataset of that many random bytes (a bigger file); `tag` goes into /meta host
    (different bytes for different attempts). Made in memory with h5py in a few ms; cached."""
    key = (job.run_id, job.kind, job.parameters_json, job.packing_seed, pad, tag if tag is not None else job.attempt)
    if key in _RUN_FILES:
        return _RUN_FILES[key]
    import io
    import h5py
    import numpy as np
    params = json.loads(job.parameters_json)
    tag = f"fake-worker attempt {job.attempt}" if tag is None else tag
    bio = io.BytesIO()
    S, U64, F64, I32 = h5py.string_dtype(), np.uint64, np.float64, np.int32

    def dataset(g, name, data, unit, dtype):
        d = g.create_dataset(name, data=np.asarray(data, dtype=dtype))
        d.attrs.create("unit", unit, dtype=S)
        d.attrs.create("description", name, dtype=S)

    with h5py.File(bio, "w", track_order=False) as f:
        m = f.create_group("meta")
        for k, v in (("engine_version", "0.1.0"), ("git_revision", "fake"), ("parameters", job.parameters_json)):
            m.attrs.create(k, v, dtype=S)
        m.attrs.create("format_version", 2, dtype=I32)
        m.attrs.create("seed", int(job.packing_seed), dtype=U64)
        m.attrs.create("host", tag, dtype=S)
        if job.kind == pb.JOB_KIND_PACKING:
            m.attrs.create("format", "rubble-packing", dtype=S)
            for k in ("target_porosity",):
                m.attrs.create(k, float(params.get("target_porosity", 0.0)), dtype=F64)
            for k, v in (("porosity", 0.35), ("surface_height", 0.39), ("porosity_after_deposition", 0.36),
                         ("deposition_time", 1.0), ("vibration_time", 0.5), ("settle_time", 0.2), ("rest_time", 0.1),
                         ("rest_speed", 5e-5), ("rest_drift", 1e-5)):
                m.attrs.create(k, v, dtype=F64)
            for k, v in (("rest_releases", 1), ("blocks_placed", 1), ("blocks_removed", 0), ("steps", 1000),
                         ("particle_steps", 1000), ("particle_count", 1)):
                m.attrs.create(k, v, dtype=U64)
            m.attrs.create("reached_target", 1, dtype=I32)
            p = f.create_group("particles")
            dataset(p, "vertex_offset", [0, 4], "1", np.uint32)
            dataset(p, "vertices", [[0.0, 0.0], [0.06, 0.0], [0.06, 0.04], [0.0, 0.04]], "m", F64)
            dataset(p, "velocity", [[0.0, 0.0]], "m/s", F64)
            dataset(p, "angular_velocity", [0.0], "rad/s", F64)
        else:
            m.attrs.create("format", "rubble-run", dtype=S)
            m.attrs.create("fidelity", json.dumps(params.get("fidelity", {}), separators=(",", ":"), sort_keys=True),
                           dtype=S)
            m.attrs.create("preset", str(params.get("fidelity", {}).get("preset", "smoke")), dtype=S)
            m.attrs.create("started", "2026-01-01T00:00:00Z", dtype=S)
            m.attrs.create("wall_time", 1.0, dtype=F64)
            m.attrs.create("particle_steps_per_second", 1000.0, dtype=F64)
            m.attrs.create("threads", 1, dtype=I32)
            se = f.create_group("series")
            for k, u in (("shear_displacement", "m"), ("time", "s"), ("shear_force", "N"), ("shear_area", "m^2"),
                         ("shear_stress", "Pa"), ("normal_load", "N"), ("lid_height", "m"), ("lid_rotation", "rad"),
                         ("floor_force", "N"), ("kinetic_energy", "J"), ("max_overlap", "m")):
                dataset(se, k, [0.001], u, F64)
            dataset(se, "particle_count", [1], "1", U64)
            dataset(se, "breakage_count", [0], "1", U64)
            b = f.create_group("breakage")
            b.attrs.create("count", 0, dtype=U64)
            for k, u, dt, shape in (("time", "s", F64, (0,)), ("shear_displacement", "m", F64, (0,)),
                                    ("parent_id", "1", U64, (0,)), ("parent_generation", "1", I32, (0,)),
                                    ("fragment_ids", "1", U64, (0, 2)), ("plane_point", "m", F64, (0, 2)),
                                    ("plane_end", "m", F64, (0, 2)), ("plane_normal", "1", F64, (0, 2)),
                                    ("shear_stress", "Pa", F64, (0,)), ("normal_stress", "Pa", F64, (0,)),
                                    ("failure", "Pa", F64, (0,)), ("contact_particle", "1", np.int64, (0,)),
                                    ("contact_boundary", "1", I32, (0,))):
                dataset(b, k, np.zeros(shape, dtype=dt), u, dt)
            su = f.create_group("summary")
            counts = ("breakage_candidates", "breakage_events", "breakage_events_before_shearing",
                      "breakage_events_during_shearing", "breakage_particle_checks", "breakage_passes",
                      "breakage_refused_failures", "breakage_refused_planes", "breakage_refused_time_step",
                      "breakage_skipped_few_contacts", "breakage_skipped_generation", "breakage_sliver_planes",
                      "breakage_splits", "mass_scaled_fragments", "snapshot_contacts", "snapshot_particles",
                      "snapshots", "time_step_reductions")
            for k in counts:
                su.attrs.create(k, fake_breakage_events(job) if k == "breakage_events" else 0, dtype=U64)
            for k, v in (("engine_contact_evaluations", 10), ("engine_lid_updates", 100), ("engine_neighbour_rebuilds", 1),
                         ("engine_pair_tests", 10), ("engine_particle_steps", 100), ("engine_steps", 100),
                         ("final_particles", FAKE_PARTICLES), ("initial_particles", FAKE_PARTICLES),
                         ("geometry_dimension", 2), ("lids", 1),
                         ("particle_steps", 100), ("sample_count", 1), ("steps", 100)):
                su.attrs.create(k, v, dtype=U64)
            ts = float(params.get("fidelity", {}).get("time_step", 1e-5) or 1e-5)
            for k, v in (("consolidation_time", 0.4), ("critical_time_step", 3e-5), ("dilation", 0.0),
                         ("fragment_added_mass", 0.0), ("lid_height_consolidated", 0.4), ("max_shear_force", 100.0),
                         ("max_shear_strength", 4000.0), ("mean_shear_force", 50.0), ("mean_shear_resistance", 2000.0),
                         ("porosity", 0.35), ("porosity_consolidated", 0.34), ("release_time", 0.3),
                         ("shear_start_time", 0.8), ("smallest_time_step", ts), ("time_step", ts),
                         ("window", float(params.get("analysis_window", 0.03)))):
                su.attrs.create(k, v, dtype=F64)
            su.attrs.create("fragment_time_step",
                            str(params.get("fidelity", {}).get("fragment_time_step", "mass_scaling")), dtype=S)
            su.attrs.create("units", "{}", dtype=S)
        if pad:
            f.create_dataset("padding", data=np.frombuffer(os.urandom(pad), dtype=np.uint8))
    data = bio.getvalue()
    _RUN_FILES[key] = data
    return data


def artifact_for(job):
    """The fake worker's artifact: a minimal HDF5 file of this job (run_file), one per run and attempt."""
    return run_file(job)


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


def run_server_expect_exit(args, timeout=8.0):
    """Runs rubble-server with these arguments; returns (returncode, stdout, stderr) once it exits,
    or (None, stdout, stderr) when it is still running after `timeout` s (then it is killed)."""
    p = subprocess.Popen([ARGS.server] + list(args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = p.communicate(timeout=timeout)
        return p.returncode, out, err
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
        return None, out, err


class SourceRelay:
    """A TCP relay on 127.0.0.1:<port> to target_host:target_port whose outgoing connections come
    from `source_ip` (e.g. 127.0.0.2): a second caller, by peer address, on one machine. Threads;
    close() ends it."""

    def __init__(self, target_host, target_port, source_ip):
        import socket
        import threading
        self.target = (target_host, target_port)
        self.source_ip = source_ip
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(64)
        self.listener.settimeout(0.2)
        self.port = self.listener.getsockname()[1]
        self.address = f"127.0.0.1:{self.port}"
        self.closed = threading.Event()
        self.sockets = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        import socket
        import threading
        while not self.closed.is_set():
            try:
                a, _ = self.listener.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            b = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            try:
                b.bind((self.source_ip, 0))
                b.connect(self.target)
            except OSError:
                a.close()
                b.close()
                continue
            self.sockets += [a, b]
            for x, y in ((a, b), (b, a)):
                threading.Thread(target=self._pump, args=(x, y), daemon=True).start()

    def _pump(self, src, dst):
        import socket
        try:
            while True:
                data = src.recv(65536)
                if not data:
                    break
                dst.sendall(data)
        except OSError:
            pass
        for x in (src, dst):
            try:
                x.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def close(self):
        self.closed.set()
        self.listener.close()
        for x in self.sockets:
            try:
                x.close()
            except OSError:
                pass


def make_unwritable(path):
    """Makes directory `path` refuse new files even for root: `chattr +i` where the filesystem
    supports it, else the directory is moved aside and a plain file put in its place. Returns a
    function that undoes it."""
    probe = os.path.join(path, ".probe")
    if shutil.which("chattr") and subprocess.run(["chattr", "+i", path], capture_output=True).returncode == 0:
        try:
            open(probe, "w").close()
            os.unlink(probe)
        except OSError:
            return lambda: subprocess.run(["chattr", "-i", path], check=True, capture_output=True)
        subprocess.run(["chattr", "-i", path], capture_output=True)
    aside = path + ".aside"
    os.rename(path, aside)
    with open(path, "w") as f:
        f.write("not a directory\n")

    def undo():
        os.unlink(path)
        os.rename(aside, path)
    return undo


def start_worker(tmp, server, name, *extra):
    """A real rubble-worker (ARGS.worker: the test file's --worker flag) leasing from `server`,
    polling every 0.2 s, logging to tmp/NAME.log; returns (process, log path, work directory)."""
    log = os.path.join(tmp, f"{name}.log")
    work = os.path.join(tmp, f"{name}.work")
    os.makedirs(work, exist_ok=True)
    proc = subprocess.Popen([ARGS.worker, "--server", server.address, "--work-dir", work, "--name", name,
                             "--poll-seconds", "0.2"] + list(extra),
                            stdout=open(log, "w"), stderr=subprocess.STDOUT)
    return proc, log, work


def new_server(tmp, servers, **kw):
    s = Server(tmp, **kw)
    servers.append(s)
    return s.start()
