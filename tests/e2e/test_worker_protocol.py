"""rubble-worker against a scripted WorkerService (Python, from the generated stubs): the paths
a real server rarely takes on purpose.

  failures       a job with malformed parameters -> Fail(retryable=false); a packing download
                 whose checksum does not match -> Fail(retryable=true); a shear run naming no
                 packing -> Fail(retryable=false); then --until-drained exits 0; every call
                 carries "authorization: Bearer <token>"
  unauthenticated  Lease answered UNAUTHENTICATED -> the worker exits 4 at once
  unreachable    no server -> the worker retries, then exits 5 after --give-up-seconds

Run with Debian's /usr/bin/python3:
  test_worker_protocol.py --worker rubble-worker --stubs DIR [-k TEST ...]
"""
import os
import subprocess
import sys
import time
from concurrent import futures

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)

ARGS = None
grpc = pb = rpc = None
TOKEN = "worker-secret-protocol"


def load_stubs(path):
    global grpc, pb, rpc
    sys.path.insert(0, path)
    import grpc as _grpc
    from rubble.v1 import rubble_pb2 as _pb, rubble_pb2_grpc as _rpc
    grpc, pb, rpc = _grpc, _pb, _rpc


def make_service(jobs, refuse_with=None):
    """A WorkerService that hands out `jobs` in order and records what the worker says."""

    class Service(rpc.WorkerServiceServicer):
        def __init__(self):
            self.jobs = list(jobs)
            self.fails, self.releases, self.completes, self.tokens = [], [], [], []

        def _note(self, context):
            self.tokens.append(dict(context.invocation_metadata()).get("authorization"))
            if refuse_with is not None:
                context.abort(refuse_with, "scripted refusal")

        def Lease(self, request, context):
            self._note(context)
            if not self.jobs:
                return pb.LeaseResponse(granted=False)
            job = self.jobs.pop(0)
            return pb.LeaseResponse(granted=True, job=job, lease_id="lease-" + job.run_id, lease_seconds=4)

        def Heartbeat(self, request, context):
            self._note(context)
            return pb.HeartbeatResponse()

        def DownloadPacking(self, request, context):
            self._note(context)
            yield pb.ArtifactChunk(data=b"not an HDF5 file", offset=0, total_size=16, sha256="0" * 64)

        def Complete(self, request_iterator, context):
            self._note(context)
            self.completes.append(list(request_iterator))
            return pb.CompleteResponse(accepted=True)

        def Fail(self, request, context):
            self._note(context)
            self.fails.append(request)
            return pb.FailResponse(state=pb.RUN_STATE_FAILED if not request.retryable else pb.RUN_STATE_QUEUED)

        def Release(self, request, context):
            self._note(context)
            self.releases.append(request)
            return pb.ReleaseResponse()

    return Service()


def serve(service):
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    rpc.add_WorkerServiceServicer_to_server(service, server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    return server, f"127.0.0.1:{port}"


def run_worker(tmp, address, *extra, timeout=60):
    token = os.path.join(tmp, "token")
    with open(token, "w") as f:
        f.write(TOKEN + "\n")
    cmd = [ARGS.worker, "--server", address, "--token-file", token, "--name", "wp", "--poll-seconds", "0.1",
           "--work-dir", os.path.join(tmp, "work")] + list(extra)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def job(run_id, kind, parameters_json, packing_id=""):
    return pb.Job(run_id=run_id, kind=kind, parameters_json=parameters_json, packing_seed=1, packing_id=packing_id,
                  attempt=1)


def test_failures(tmp):
    service = make_service([
        job("r-bad-json", pb.JOB_KIND_PACKING, "{}"),
        job("r-bad-download", pb.JOB_KIND_SHEAR, "{}", packing_id="p-1"),
        job("r-no-packing", pb.JOB_KIND_SHEAR, "{}"),
    ])
    server, address = serve(service)
    try:
        r = run_worker(tmp, address, "--until-drained")
    finally:
        server.stop(0)
    assert r.returncode == 0, (r.returncode, r.stderr)
    by_run = {f.run_id: f for f in service.fails}
    assert set(by_run) == {"r-bad-json", "r-bad-download", "r-no-packing"}, r.stderr
    assert not by_run["r-bad-json"].retryable and "canonical JSON" in by_run["r-bad-json"].error, by_run
    assert by_run["r-bad-json"].lease_id == "lease-r-bad-json"
    assert by_run["r-bad-download"].retryable and "SHA-256" in by_run["r-bad-download"].error, by_run
    assert not by_run["r-no-packing"].retryable and "packing_id" in by_run["r-no-packing"].error, by_run
    assert not service.completes and not service.releases
    assert service.tokens and all(t == "Bearer " + TOKEN for t in service.tokens), set(service.tokens)
    assert "nothing left to run" in r.stderr, r.stderr
    assert not os.listdir(os.path.join(tmp, "work")), "the worker left files behind"


def test_unauthenticated(tmp):
    server, address = serve(make_service([], refuse_with=grpc.StatusCode.UNAUTHENTICATED))
    try:
        start = time.monotonic()
        r = run_worker(tmp, address)
    finally:
        server.stop(0)
    assert r.returncode == 4, (r.returncode, r.stderr)
    assert time.monotonic() - start < 10, "an unauthenticated worker should not retry"
    assert "refused the worker" in r.stderr, r.stderr


def test_unreachable(tmp):
    r = run_worker(tmp, "127.0.0.1:1", "--give-up-seconds", "2")
    assert r.returncode == 5, (r.returncode, r.stderr)
    assert "giving up" in r.stderr and "127.0.0.1:1" in r.stderr, r.stderr


def flags(p):
    p.add_argument("--worker", required=True)
    p.add_argument("--stubs", required=True)


def setup(args):
    global ARGS
    ARGS = args
    load_stubs(ARGS.stubs)


if __name__ == "__main__":
    harness.main(flags, setup=setup)
