"""Issue 14 («10»): long runs survive their machine. With a real rubble-server, real rubble-worker
processes on loopback and run files read back with h5py (docs/service.md, "Checkpoints"):

  * kill -9 of a worker after its second checkpoint upload: the next worker resumes from that
    checkpoint (the run's record says so and where), and the run file equals the one of the
    same run done without interruption;
  * SIGTERM: the worker checkpoints, uploads, releases; the next worker resumes, same file;
  * a checkpoint upload under a stale lease is refused (ABORTED), a damaged one and one of
    another run are refused (INVALID_ARGUMENT) with the previous checkpoint kept;
  * the server killed with kill -9 in the middle of a checkpoint upload: after its restart the
    previous checkpoint is intact and the next worker resumes from it;
  * a finished run's checkpoint is gone (row and file);
  * a server that cannot store checkpoints (its directory unwritable) answers UNAVAILABLE and the
    run goes on to the same result;
  * a checkpoint the next worker cannot resume (another engine version) is dropped with the
    reason in the run's history, and the run starts over to the same result.

    /usr/bin/python3 tests/service/test_checkpoints.py --server build/rubble-server \\
        --worker build/rubble-worker --stubs build/proto/python [-k TEST ...]
"""
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import svc  # noqa: E402
import harness  # noqa: E402

REFERENCE = None  # run file of the shear run done without interruption
LEASE_SECONDS = 2


def flags(p):
    svc.flags(p)
    p.add_argument("--worker", required=True, help="the rubble-worker binary")


def spec(name="checkpoints"):
    """One breaking shear run of a few seconds on a small box (0.3 x 0.15 m of large blocks)
    sheared slowly, so that a worker uploads a checkpoint every quarter of a second of it."""
    pb = svc.pb
    s = pb.CampaignSpec(name=name, packing_seeds=[1])
    c = svc.configuration(s, f"{name}/c0", pressure=11030.0, cohesion=100e3)
    c.parameters.box.length = 0.3
    c.parameters.box.height = 0.15
    c.parameters.packing.vibration_time = 0.1
    c.parameters.fidelity.max_shear_displacement = 0.02
    c.parameters.fidelity.shear_rate = 0.005
    c.parameters.output.snapshot_interval = 0.005
    return s


def start_worker(tmp, server, name, *extra):
    proc, log, _ = svc.start_worker(tmp, server, name, *extra)
    return proc, log


def log_of(log):
    return open(log, errors="replace").read()


def finish(proc, log, timeout=120):
    try:
        rc = proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise AssertionError(f"the worker did not finish: {log_of(log)[-3000:]}")
    assert rc == 0, f"the worker exited {rc}: {log_of(log)[-3000:]}"


def shear_run(server, cid):
    runs = [r for r in svc.all_runs(server, cid) if r.kind == svc.pb.JOB_KIND_SHEAR]
    assert len(runs) == 1, runs
    return svc.get_run(server, runs[0].id)


def fetch(server, run_id, path):
    data, _ = svc.download_artifact(server, run_id)
    with open(path, "wb") as f:
        f.write(data)
    return path


def expect_reference(path, label):
    diffs = harness.run_file_differences(REFERENCE, path)
    assert not diffs, f"{label}: the run file differs from the uninterrupted run's:\n  " + "\n  ".join(diffs[:30])


def checkpoint_files(server):
    d = os.path.join(server.data_dir, "checkpoints")
    return sorted(os.listdir(d)) if os.path.isdir(d) else []


def history(run):
    return [(e.event, e.detail) for e in run.history]


def wait_shearing(server, cid, proc, log, timeout=60):
    def shearing():
        assert proc.poll() is None, f"the worker exited {proc.returncode}: {log_of(log)[-2000:]}"
        r = shear_run(server, cid)
        return r.state == svc.pb.RUN_STATE_RUNNING and r.progress.phase == "shearing"
    harness.wait_for(shearing, timeout, "the shear run to be shearing", 0.05)


def test_kill_9_after_the_second_checkpoint_upload(tmp, servers):
    s = svc.new_server(tmp, servers, lease_seconds=LEASE_SECONDS)
    cid = svc.submit(s, spec()).campaign.id
    w1, log1 = start_worker(tmp, s, "w1", "--checkpoint-minutes", "0.004")
    try:
        harness.wait_for(lambda: log_of(log1).count("checkpoint at step") >= 2 or w1.poll() is not None, 120,
                         "two checkpoint uploads", 0.01)
        w1.send_signal(signal.SIGKILL)
        w1.wait()
        uploads = log_of(log1).count("checkpoint at step")
        assert uploads >= 2, f"the worker ended before two uploads: {log_of(log1)[-2000:]}"
    finally:
        if w1.poll() is None:
            w1.kill()
    r = shear_run(s, cid)
    assert r.HasField("checkpoint"), f"no checkpoint kept after kill -9: {r}"
    kept = r.checkpoint
    reached = r.progress.steps
    print(f"  w1 killed after {uploads} uploads: checkpoint at step {kept.steps} ({kept.phase}, "
          f"δ = {kept.shear_displacement:.4f} m, {kept.size} bytes); w1 had reached step {reached}", flush=True)
    assert len(checkpoint_files(s)) == 1, checkpoint_files(s)
    w2, log2 = start_worker(tmp, s, "w2", "--until-drained", "--checkpoint-minutes", "0")
    finish(w2, log2)
    assert f"resuming from its checkpoint at step {kept.steps}" in log_of(log2), log_of(log2)[-2000:]
    r = shear_run(s, cid)
    assert r.state == svc.pb.RUN_STATE_SUCCEEDED, r
    assert r.resumed_steps == kept.steps, (r.resumed_steps, kept.steps)
    # Lost: what the last heartbeat reported beyond the checkpoint resumed from (the server
    # knows no more; heartbeats come every quarter of a lease, so this is a lower bound).
    assert r.lost_steps == max(0, reached - kept.steps), (r.lost_steps, reached, kept.steps)
    leased = [d for e, d in history(r) if e == "leased"]
    assert any(f"resuming from the checkpoint at step {kept.steps}" in d for d in leased), leased
    assert not r.HasField("checkpoint"), "a succeeded run still has a checkpoint"
    expect_reference(fetch(s, r.id, os.path.join(tmp, "resumed.h5")), "kill -9")
    campaign = svc.get_campaign(s, cid)
    assert campaign.lost_steps == r.lost_steps, (campaign.lost_steps, r.lost_steps)
    print(f"  w2 resumed at step {r.resumed_steps}; lost {r.lost_steps} steps; run file identical to the "
          "uninterrupted run's", flush=True)
    # The finished run's file goes at the next collection (here: the restart).
    s.stop()
    s.start()
    assert checkpoint_files(s) == [], checkpoint_files(s)


def test_a_server_that_cannot_store_checkpoints_does_not_stop_the_run(tmp, servers):
    s = svc.new_server(tmp, servers, lease_seconds=LEASE_SECONDS)
    undo = svc.make_unwritable(os.path.join(s.data_dir, "checkpoints"))
    try:
        cid = svc.submit(s, spec()).campaign.id
        w, log = start_worker(tmp, s, "w1", "--until-drained", "--checkpoint-minutes", "0.004")
        finish(w, log)
    finally:
        undo()
    text = log_of(log)
    refused = text.count("the checkpoint could not be uploaded (unavailable")
    assert refused >= 2, text[-3000:]
    r = shear_run(s, cid)
    assert r.state == svc.pb.RUN_STATE_SUCCEEDED and r.attempts == 1 and not r.HasField("checkpoint"), r
    expect_reference(fetch(s, r.id, os.path.join(tmp, "run.h5")), "checkpoints refused by a full disk")
    print(f"  {refused} uploads answered UNAVAILABLE (the checkpoint directory unwritable); the run went on to the "
          "same result", flush=True)


def upload_requests(lease, data, sha=None, size=None, chunk=64 * 1024, pause=None):
    pb = svc.pb
    yield pb.UploadCheckpointRequest(header=pb.CheckpointHeader(
        lease_id=lease.lease_id, run_id=lease.job.run_id, size=len(data) if size is None else size,
        sha256=hashlib.sha256(data).hexdigest() if sha is None else sha))
    for i in range(0, len(data), chunk):
        if pause is not None and i >= len(data) // 2:
            pause.wait(30)
            return
        yield pb.UploadCheckpointRequest(chunk=data[i:i + chunk])


def upload(server, lease, data, **kw):
    return server.workers.UploadCheckpoint(upload_requests(lease, data, **kw), metadata=server.worker_md(), timeout=30)


def test_sigterm_stale_damaged_and_a_server_killed_mid_upload(tmp, servers):
    pb = svc.pb
    s = svc.new_server(tmp, servers, lease_seconds=LEASE_SECONDS)
    cid = svc.submit(s, spec()).campaign.id
    # SIGTERM while shearing: a last checkpoint, uploaded, the lease released, exit 0.
    w1, log1 = start_worker(tmp, s, "w1", "--checkpoint-minutes", "10")
    wait_shearing(s, cid, w1, log1)
    time.sleep(0.3)
    w1.send_signal(signal.SIGTERM)
    finish(w1, log1, 60)
    assert "checkpoint at step" in log_of(log1) and "lease released" in log_of(log1), log_of(log1)[-2000:]
    r = shear_run(s, cid)
    assert r.state == pb.RUN_STATE_QUEUED and r.HasField("checkpoint"), r
    first = r.checkpoint
    assert first.phase == "shearing" and first.shear_displacement > 0.0, first
    print(f"  SIGTERM: checkpoint at step {first.steps} (δ = {first.shear_displacement:.4f} m) uploaded, run "
          "requeued", flush=True)

    # A fake worker leases it: the job names the checkpoint, which downloads with its digest.
    fake = svc.FakeWorker(s, "fake")
    lease = fake.lease()
    assert lease.granted and lease.job.checkpoint.steps == first.steps, lease
    chunks = list(s.workers.DownloadCheckpoint(pb.DownloadCheckpointRequest(lease_id=lease.lease_id,
                                                                            run_id=lease.job.run_id),
                                               metadata=s.worker_md(), timeout=30))
    data = b"".join(c.data for c in chunks)
    assert hashlib.sha256(data).hexdigest() == first.sha256 == lease.job.checkpoint.sha256
    # A damaged checkpoint (its declared digest matches the damaged bytes: only the file's own
    # check can refuse it) and one of another run: refused, the stored one kept.
    bad = bytearray(data)
    bad[len(bad) // 2] ^= 0x01
    svc.expect_error(svc.grpc.StatusCode.INVALID_ARGUMENT, upload, s, lease, bytes(bad),
                     contains=["not a valid checkpoint", "damaged"])
    foreign = make_foreign_checkpoint(tmp, data)
    svc.expect_error(svc.grpc.StatusCode.INVALID_ARGUMENT, upload, s, lease, foreign, contains=["another run"])
    assert shear_run(s, cid).checkpoint.sha256 == first.sha256
    # The same bytes again are stored (and replace nothing else).
    assert upload(s, lease, data).checkpoint.steps == first.steps
    assert len(checkpoint_files(s)) == 1, checkpoint_files(s)
    # Stale: after the release, the old lease's upload is turned away before any byte is stored.
    fake.release(lease)
    svc.expect_error(svc.grpc.StatusCode.ABORTED, upload, s, lease, data, contains=["stale lease"])
    print("  damaged, foreign and stale uploads refused; the checkpoint kept", flush=True)

    # The server killed with kill -9 while an upload is half sent.
    lease = fake.lease()
    assert lease.granted
    pause = threading.Event()
    errors = []

    def half_upload():
        try:
            upload(s, lease, data[:512] + bytes(len(data) - 512), chunk=16 * 1024, pause=pause)
        except Exception as e:  # the server dies under it
            errors.append(e)
    t = threading.Thread(target=half_upload)
    t.start()
    harness.wait_for(lambda: any(f.endswith(".tmp") for f in checkpoint_files(s)), 10, "the upload's temporary file",
                     0.01)
    s.kill9()
    pause.set()
    t.join(30)
    s.start()
    r = shear_run(s, cid)
    assert r.HasField("checkpoint") and r.checkpoint.sha256 == first.sha256, r
    files = checkpoint_files(s)
    assert len(files) == 1 and files[0].endswith(f"{first.sha256}.h5"), files
    stored = open(os.path.join(s.data_dir, "checkpoints", files[0]), "rb").read()
    assert hashlib.sha256(stored).hexdigest() == first.sha256
    print("  server killed mid-upload: after restart the previous checkpoint is intact, no partial file", flush=True)

    # The fake lease expires; a real worker resumes from the checkpoint and ends as the
    # uninterrupted run does.
    w2, log2 = start_worker(tmp, s, "w2", "--until-drained", "--checkpoint-minutes", "0")
    finish(w2, log2)
    assert f"resuming from its checkpoint at step {first.steps}" in log_of(log2), log_of(log2)[-2000:]
    r = shear_run(s, cid)
    assert r.state == pb.RUN_STATE_SUCCEEDED and r.resumed_steps == first.steps, r
    expect_reference(fetch(s, r.id, os.path.join(tmp, "resumed.h5")), "SIGTERM, then a server crash")
    print(f"  w2 resumed at step {first.steps}: run file identical to the uninterrupted run's", flush=True)


def test_a_checkpoint_the_next_worker_cannot_resume_is_dropped_with_the_reason(tmp, servers):
    """A checkpoint of another engine version (the server stores it: it cannot know which engine
    the next worker runs) is refused by the worker that leases the run; the worker says why, the
    server drops it and records the reason, and the run starts from its packing, to the same
    result."""
    pb = svc.pb
    s = svc.new_server(tmp, servers, lease_seconds=LEASE_SECONDS)
    cid = svc.submit(s, spec()).campaign.id
    w1, log1 = start_worker(tmp, s, "w1", "--checkpoint-minutes", "10")
    wait_shearing(s, cid, w1, log1)
    w1.send_signal(signal.SIGTERM)
    finish(w1, log1, 60)
    fake = svc.FakeWorker(s, "fake")
    lease = fake.lease()
    assert lease.granted and lease.job.HasField("checkpoint"), lease
    data = b"".join(c.data for c in s.workers.DownloadCheckpoint(
        pb.DownloadCheckpointRequest(lease_id=lease.lease_id, run_id=lease.job.run_id), metadata=s.worker_md(),
        timeout=30))
    foreign = rewrite_meta(tmp, data, "engine_version", "0.0.1-other")
    stored = upload(s, lease, foreign).checkpoint
    fake.release(lease)
    w2, log2 = start_worker(tmp, s, "w2", "--until-drained", "--checkpoint-minutes", "0")
    finish(w2, log2)
    assert "is not resumed" in log_of(log2) and "0.0.1-other" in log_of(log2), log_of(log2)[-2000:]
    r = shear_run(s, cid)
    assert r.state == pb.RUN_STATE_SUCCEEDED and r.resumed_steps == 0, r
    refused = [d for e, d in history(r) if e == "checkpoint_refused"]
    assert refused and "0.0.1-other" in refused[0] and f"step {stored.steps}" in refused[0], history(r)
    expect_reference(fetch(s, r.id, os.path.join(tmp, "run.h5")), "a refused checkpoint")
    print(f"  the worker refused the checkpoint at step {stored.steps} of another engine; history: "
          f"{refused[0][:120]}...; the run started over to the same result", flush=True)


def rewrite_meta(tmp, data, name, value):
    """The checkpoint with one /meta attribute changed and its digest rewritten."""
    import h5py
    path = _as_file(tmp, data)
    with h5py.File(path, "r+") as f:
        f["meta"].attrs[name] = value
    with open(path, "rb") as f:
        body = f.read()
    digest = hashlib.sha256(body[512:]).hexdigest()
    return f"rubble-checkpoint sha256 {digest}\n".encode().ljust(512, b"\0") + body[512:]


def make_foreign_checkpoint(tmp, data):
    """The checkpoint with other parameters in /meta (a valid file of another run)."""
    import h5py
    with h5py.File(_as_file(tmp, data), "r") as f:
        parameters = f["meta"].attrs["parameters"]
    return rewrite_meta(tmp, data, "parameters", parameters.replace('"confining_pressure":11030.0',
                                                                      '"confining_pressure":22060.0'))


def _as_file(tmp, data):
    path = os.path.join(tmp, "as-file.h5")
    with open(path, "wb") as f:
        f.write(data)
    return path


def setup(args):
    """The uninterrupted run, once: a server and a worker without checkpoints."""
    global REFERENCE
    svc.setup(args)
    tmp = tempfile.mkdtemp(prefix="rubble-test_checkpoints-reference-")
    import atexit
    atexit.register(shutil.rmtree, tmp, True)
    s = svc.Server(tmp).start()
    try:
        cid = svc.submit(s, spec()).campaign.id
        t0 = time.monotonic()
        w, log = start_worker(tmp, s, "reference", "--until-drained", "--checkpoint-minutes", "0")
        finish(w, log)
        r = shear_run(s, cid)
        assert r.state == svc.pb.RUN_STATE_SUCCEEDED, r
        REFERENCE = fetch(s, r.id, os.path.join(tmp, "reference.h5"))
        print(f"reference: packing + shear run in {time.monotonic() - t0:.1f} s; shear run {r.result.steps} steps, "
              f"{r.result.breakage_events} breakage events ({r.result.breakage_events_during_shearing} during "
              "shearing)", flush=True)
    finally:
        s.stop()


if __name__ == "__main__":
    harness.main(flags, setup=setup, fixture=svc.fixture)
