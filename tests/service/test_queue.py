"""The queue with fake workers: packings first, shear runs after their packing, stale leases
(ABORTED, result dropped, exactly one result), Release, Fail with retries, lease expiry,
cancellation, artifacts (download, checksum and size checks)."""
import hashlib
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)
import svc  # noqa: E402
from svc import FakeWorker, expect_error, new_server, submit  # noqa: E402


def test_packings_first_then_shear(tmp, servers):
    pb, grpc = svc.pb, svc.grpc
    s = new_server(tmp, servers)
    c = submit(s, svc.small_spec("order", configs=2, seeds=(1, 2))).campaign
    w = FakeWorker(s, "w1")
    assert not w.lease([pb.JOB_KIND_SHEAR]).granted  # all shear runs wait for their packing
    l1 = w.lease()
    assert l1.granted and l1.job.kind == pb.JOB_KIND_PACKING and l1.job.attempt == 1 and l1.lease_seconds == 60
    assert l1.job.packing_id == "" and '"seed"' in l1.job.parameters_json
    assert abs(l1.expires.seconds - time.time() - 60) < 5
    hb = w.heartbeat(l1, pb.Progress(phase="deposition", steps=10, particles=50))
    assert not hb.cancel_requested and hb.expires.seconds >= l1.expires.seconds
    run = svc.get_run(s, l1.job.run_id)
    assert run.state == pb.RUN_STATE_RUNNING and run.progress.phase == "deposition" and run.progress.steps == 10
    l2 = w.lease()
    assert l2.job.kind == pb.JOB_KIND_PACKING and l2.job.run_id != l1.job.run_id
    empty = w.lease()
    # Nothing to give now, but 2 packings running and 4 shear runs waiting: not drained.
    assert not empty.granted and empty.unfinished == 6, empty
    packing_bytes = svc.artifact_for(l1.job)
    assert w.complete(l1, data=packing_bytes).accepted
    cc = svc.get_campaign(s, c.id)
    assert cc.packings.succeeded == 1 and cc.shear_runs.queued == 2 and cc.shear_runs.waiting == 2, cc
    l3 = w.lease()
    assert l3.job.kind == pb.JOB_KIND_SHEAR and l3.job.packing_id == l1.job.run_id, l3
    assert '"confining_pressure"' in l3.job.parameters_json
    data, chunks = w.download_packing(l3)
    assert data == packing_bytes and chunks[0].total_size == len(data)
    assert chunks[0].sha256 == hashlib.sha256(packing_bytes).hexdigest()
    # The other packing (still running) or a wrong one: FAILED_PRECONDITION; a made-up lease: ABORTED.
    expect_error(grpc.StatusCode.FAILED_PRECONDITION, w.download_packing, l3, l2.job.run_id)
    l_bad = pb.LeaseResponse(lease_id="0" * 32, job=l3.job)
    expect_error(grpc.StatusCode.ABORTED, w.download_packing, l_bad)
    # Packing leases cannot download packings.
    expect_error(grpc.StatusCode.FAILED_PRECONDITION, w.download_packing, l2, l1.job.run_id)
    assert w.complete(l3).accepted
    assert w.complete(l2).accepted
    rest = w.drain()
    assert len(rest) == 3, rest
    drained = w.lease()
    assert not drained.granted and drained.unfinished == 0, drained  # a draining worker may go
    cc = svc.get_campaign(s, c.id)
    assert cc.state == pb.CAMPAIGN_STATE_DONE and cc.shear_runs.succeeded == 4 and cc.packings.succeeded == 2, cc
    assert cc.finished.seconds > 0
    r = svc.get_run(s, l3.job.run_id)
    assert r.state == pb.RUN_STATE_SUCCEEDED and r.result.worker == "w1" and r.attempts == 1
    assert r.result.artifact_sha256 == hashlib.sha256(svc.artifact_for(l3.job)).hexdigest()
    data, chunks = svc.download_artifact(s, l3.job.run_id)
    assert data == svc.artifact_for(l3.job) and hashlib.sha256(data).hexdigest() == chunks[-1].sha256
    # Completed: heartbeats and completes with the old lease are stale.
    expect_error(grpc.StatusCode.ABORTED, w.heartbeat, l3, contains="stale lease")
    # The same completion again (a worker's retry after a lost answer) is acknowledged as stored;
    # other bytes under the old lease are stale.
    again = w.complete(l3)
    assert again.accepted and again.already_stored, again
    expect_error(grpc.StatusCode.ABORTED, w.complete, l3, data=b"other bytes")
    expect_error(grpc.StatusCode.ABORTED, w.fail, l3, "x")
    expect_error(grpc.StatusCode.ABORTED, w.release, l3)


def test_stale_lease_after_expiry(tmp, servers):
    pb, grpc = svc.pb, svc.grpc
    s = new_server(tmp, servers, lease_seconds=2)
    submit(s, svc.small_spec("stale", configs=1, seeds=(1,)))
    a, b = FakeWorker(s, "slow"), FakeWorker(s, "fast")
    la = a.lease()
    assert la.granted and la.lease_seconds == 2
    lb = svc.wait_for(lambda: (lambda l: l if l.granted else None)(b.lease()), 8, 0.2, "the expired lease requeued")
    assert lb.job.run_id == la.job.run_id and lb.job.attempt == 2 and lb.lease_id != la.lease_id
    expect_error(grpc.StatusCode.ABORTED, a.heartbeat, la, contains="stale lease")
    expect_error(grpc.StatusCode.ABORTED, a.complete, la, data=b"slow worker's result")
    assert os.listdir(os.path.join(s.data_dir, "artifacts")) == []
    fast = svc.artifact_for(lb.job)  # a run file of this run (the server checks), of attempt 2
    assert b.complete(lb, data=fast).accepted
    expect_error(grpc.StatusCode.ABORTED, a.complete, la, data=b"again")
    expect_error(grpc.StatusCode.ABORTED, b.complete, lb, data=b"twice")  # other bytes under a stored lease
    r = svc.get_run(s, la.job.run_id)
    assert r.state == pb.RUN_STATE_SUCCEEDED and r.result.worker == "fast" and r.attempts == 2
    assert svc.download_artifact(s, r.id)[0] == fast
    # exactly one artifact: the accepted lease's (<run>.<lease>.h5); the stale one left nothing
    stored = os.listdir(os.path.join(s.data_dir, "artifacts"))
    assert len(stored) == 1 and stored[0].startswith(r.id + ".") and stored[0].endswith(".h5"), stored


def test_heartbeat_keeps_lease(tmp, servers):
    pb = svc.pb
    s = new_server(tmp, servers, lease_seconds=2)
    submit(s, svc.small_spec("hb", configs=1, seeds=(1,)))
    w, other = FakeWorker(s, "w"), FakeWorker(s, "other")
    l = w.lease()
    t_end = time.monotonic() + 4.5
    while time.monotonic() < t_end:
        w.heartbeat(l)
        assert not other.lease().granted
        time.sleep(0.4)
    assert w.complete(l).accepted


def test_expiry_exhausts_attempts(tmp, servers):
    pb = svc.pb
    s = new_server(tmp, servers, lease_seconds=1)
    spec = svc.small_spec("expire", configs=1, seeds=(1,), max_attempts=2)
    c = submit(s, spec).campaign
    w = FakeWorker(s)
    l1 = w.lease()
    assert w.fail(l1, "disk full", retryable=True).state == pb.RUN_STATE_QUEUED
    l2 = w.lease()
    assert l2.job.attempt == 2
    # Let it expire: attempts (2) exhausted -> FAILED; the shear run follows its packing.
    r = svc.wait_for(lambda: (lambda r: r if r.state == pb.RUN_STATE_FAILED else None)(svc.get_run(s, l1.job.run_id)),
                     6, 0.2, "the packing to fail")
    assert "lease expired after 2 attempts" in r.error and "disk full" in r.error, r.error
    cc = svc.get_campaign(s, c.id)
    assert cc.state == pb.CAMPAIGN_STATE_DONE and cc.shear_runs.failed == 1, cc
    shear = svc.all_runs(s, c.id, kind=pb.JOB_KIND_SHEAR)[0]
    assert shear.error.startswith(f"packing {l1.job.run_id} failed: lease expired"), shear.error


def test_release_and_fail(tmp, servers):
    pb, grpc = svc.pb, svc.grpc
    s = new_server(tmp, servers)
    c = submit(s, svc.small_spec("retry", configs=2, seeds=(1,), max_attempts=3)).campaign
    w = FakeWorker(s)
    l = w.lease()
    w.release(l)
    r = svc.get_run(s, l.job.run_id)
    assert r.state == pb.RUN_STATE_QUEUED and r.attempts == 0, r
    l = w.lease()
    assert l.job.attempt == 1
    assert w.complete(l).accepted  # the packing
    # Shear run 1: retryable failures until max_attempts, then FAILED with the last error.
    l = w.lease()
    rid = l.job.run_id
    for attempt in (1, 2, 3):
        assert l.job.run_id == rid and l.job.attempt == attempt
        st = w.fail(l, f"boom {attempt}", retryable=True).state
        assert st == (pb.RUN_STATE_QUEUED if attempt < 3 else pb.RUN_STATE_FAILED), (attempt, st)
        if attempt < 3:
            r = svc.get_run(s, rid)
            assert r.error == f"boom {attempt}" and r.state == pb.RUN_STATE_QUEUED
            l = w.lease()
            if l.job.run_id != rid:  # the other shear run came first: finish it
                assert w.complete(l).accepted
                l = w.lease()
    r = svc.get_run(s, rid)
    assert r.state == pb.RUN_STATE_FAILED and r.error == "boom 3" and r.attempts == 3
    expect_error(grpc.StatusCode.ABORTED, w.fail, l, "again")
    # A non-retryable failure is final at once.
    rest = w.lease()
    if rest.granted:
        assert w.fail(rest, "invalid parameters", retryable=False).state == pb.RUN_STATE_FAILED
    cc = svc.get_campaign(s, c.id)
    assert cc.state == pb.CAMPAIGN_STATE_DONE, cc
    expect_error(grpc.StatusCode.FAILED_PRECONDITION, svc.download_artifact, s, rid, contains="no artifact")
    expect_error(grpc.StatusCode.NOT_FOUND, svc.download_artifact, s, "nope")


def test_failed_packing_fails_its_shear_runs(tmp, servers):
    pb = svc.pb
    s = new_server(tmp, servers)
    c = submit(s, svc.small_spec("pfail", configs=3, seeds=(1,), max_attempts=1)).campaign
    w = FakeWorker(s)
    l = w.lease()
    assert w.fail(l, "porosity not reached", retryable=True).state == pb.RUN_STATE_FAILED
    runs = svc.all_runs(s, c.id, kind=pb.JOB_KIND_SHEAR)
    assert all(r.state == pb.RUN_STATE_FAILED and r.error == f"packing {l.job.run_id} failed: porosity not reached"
               for r in runs), runs
    assert svc.get_campaign(s, c.id).state == pb.CAMPAIGN_STATE_DONE
    # A later campaign needing the failed packing gets its shear runs FAILED at once, not WAITING.
    spec = svc.small_spec("pfail2", configs=1, seeds=(1,), pressures=[9000.0])
    c2 = submit(s, spec).campaign
    assert c2.shear_runs.failed == 1 and c2.state == pb.CAMPAIGN_STATE_DONE, c2


def test_cancellation(tmp, servers):
    pb, grpc = svc.pb, svc.grpc
    s = new_server(tmp, servers)
    c = submit(s, svc.small_spec("cancel", configs=3, seeds=(1,))).campaign
    w = FakeWorker(s)
    lp = w.lease()
    assert w.complete(lp).accepted
    l = w.lease()
    assert l.job.kind == pb.JOB_KIND_SHEAR
    r = s.runs.CancelRun(pb.CancelRunRequest(id=l.job.run_id), metadata=s.client_md())
    assert r.state == pb.RUN_STATE_RUNNING
    assert w.heartbeat(l).cancel_requested
    w.release(l)
    r = svc.get_run(s, l.job.run_id)
    assert r.state == pb.RUN_STATE_CANCELLED and r.attempts == 0, r
    assert w.lease().job.run_id != l.job.run_id  # never requeued
    # Cancel a queued run: at once.
    queued = [x for x in svc.all_runs(s, c.id, state=pb.RUN_STATE_QUEUED)]
    assert len(queued) == 1
    r = s.runs.CancelRun(pb.CancelRunRequest(id=queued[0].id), metadata=s.client_md())
    assert r.state == pb.RUN_STATE_CANCELLED
    expect_error(grpc.StatusCode.NOT_FOUND, s.runs.CancelRun, pb.CancelRunRequest(id="nope"), metadata=s.client_md())

    # CancelCampaign: queued and waiting runs at once, running ones flagged.
    c2 = submit(s, svc.small_spec("cancel2", configs=4, seeds=(5, 6))).campaign
    l = w.lease([pb.JOB_KIND_PACKING])
    cc = s.campaigns.CancelCampaign(pb.CancelCampaignRequest(id=c2.id), metadata=s.client_md())
    assert cc.state == pb.CAMPAIGN_STATE_CANCELLED, cc
    assert cc.shear_runs.cancelled == 8 and cc.packings.cancelled == 1 and cc.packings.running == 1, cc
    assert w.heartbeat(l).cancel_requested
    # A cancelled run whose lease expires (or that fails) ends CANCELLED: here the worker fails it.
    assert w.fail(l, "stopped", retryable=True).state == pb.RUN_STATE_CANCELLED
    assert not w.lease().granted
    cc = svc.get_campaign(s, c2.id)
    assert cc.state == pb.CAMPAIGN_STATE_CANCELLED and cc.packings.cancelled == 2
    # Cancelling again is harmless.
    s.campaigns.CancelCampaign(pb.CancelCampaignRequest(id=c2.id), metadata=s.client_md())

    # Shared runs stay while another live campaign needs them.
    a = submit(s, svc.small_spec("shared", configs=2, seeds=(9,))).campaign
    spec_b = svc.small_spec("shared", configs=2, seeds=(9,))
    spec_b.name = "shared-b"
    b = submit(s, spec_b).campaign
    s.campaigns.CancelCampaign(pb.CancelCampaignRequest(id=a.id), metadata=s.client_md())
    bb = svc.get_campaign(s, b.id)
    assert bb.state == pb.CAMPAIGN_STATE_ACTIVE and bb.shear_runs.waiting == 2 and bb.packings.queued == 1, bb
    # Resubmitting a cancelled configuration in a new campaign revives its runs.
    s.campaigns.CancelCampaign(pb.CancelCampaignRequest(id=b.id), metadata=s.client_md())
    spec_c = svc.small_spec("shared", configs=2, seeds=(9,))
    spec_c.name = "shared-c"
    cc = submit(s, spec_c).campaign
    assert cc.state == pb.CAMPAIGN_STATE_ACTIVE and cc.shear_runs.waiting == 2 and cc.packings.queued == 1, cc


def test_watch(tmp, servers):
    pb, grpc = svc.pb, svc.grpc
    s = new_server(tmp, servers)
    c = submit(s, svc.small_spec("watch", configs=2, seeds=(1,))).campaign
    stream = s.campaigns.WatchCampaign(pb.WatchCampaignRequest(id=c.id, interval_ms=100), metadata=s.client_md(),
                                       timeout=30)
    first = next(stream)
    assert first.campaign.id == c.id and first.eta_seconds == -1
    FakeWorker(s).drain()
    updates = list(stream)
    assert updates[-1].campaign.state == pb.CAMPAIGN_STATE_DONE and updates[-1].runs_per_hour > 0
    assert updates[-1].eta_seconds == 0
    expect_error(grpc.StatusCode.INVALID_ARGUMENT,
                 lambda: list(s.campaigns.WatchCampaign(pb.WatchCampaignRequest(id=c.id, interval_ms=50))))
    expect_error(grpc.StatusCode.NOT_FOUND, lambda: list(s.campaigns.WatchCampaign(pb.WatchCampaignRequest(id="x"))))
    # A client that goes away ends its stream (the server keeps serving).
    c2 = submit(s, svc.small_spec("watch2", configs=1, seeds=(1,))).campaign
    stream = s.campaigns.WatchCampaign(pb.WatchCampaignRequest(id=c2.id, interval_ms=100), metadata=s.client_md())
    next(stream)
    stream.cancel()
    assert s.health() == "SERVING"


def test_uploads_checked(tmp, servers):
    pb, grpc = svc.pb, svc.grpc
    s = new_server(tmp, servers)
    submit(s, svc.small_spec("upload", configs=1, seeds=(1,)))
    w = FakeWorker(s)
    l = w.lease()
    data = os.urandom(300_000)
    good = svc.fake_result(l.job, data)
    art = os.path.join(s.data_dir, "artifacts")

    def bad(code, result, payload, contains=(), chunk=64 * 1024, lease=None):
        lease = lease or l
        stored = sorted(os.listdir(art))
        expect_error(code, w.complete, lease, data=payload, result=result, chunk=chunk, contains=contains)
        assert sorted(os.listdir(art)) == stored, os.listdir(art)
        assert svc.get_run(s, lease.job.run_id).state == pb.RUN_STATE_RUNNING

    wrong_sha = pb.RunResult()
    wrong_sha.CopyFrom(good)
    wrong_sha.artifact_sha256 = hashlib.sha256(b"other").hexdigest()
    bad(grpc.StatusCode.DATA_LOSS, wrong_sha, data, "sha256")
    bad(grpc.StatusCode.INVALID_ARGUMENT, good, data[:-1], "received 299999 bytes")
    bad(grpc.StatusCode.INVALID_ARGUMENT, good, data + b"x", "more bytes")
    bad(grpc.StatusCode.INVALID_ARGUMENT, good, data, "limit", chunk=(1 << 20) + 1) if len(data) > (1 << 20) else None
    big = pb.RunResult()
    big.CopyFrom(good)
    big.artifact_size = 3 << 30
    bad(grpc.StatusCode.RESOURCE_EXHAUSTED, big, b"", "upload limit")
    no_sha = pb.RunResult(artifact_size=len(data))
    bad(grpc.StatusCode.INVALID_ARGUMENT, no_sha, data, "artifact_sha256")
    # Oversized chunk (more than 1 MiB in one message).
    blob = os.urandom((1 << 20) + 10)
    bad(grpc.StatusCode.INVALID_ARGUMENT, svc.fake_result(l.job, blob), blob, "chunk", chunk=len(blob))
    # No header / two headers.
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, s.workers.Complete, iter([]), metadata=s.worker_md())
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, s.workers.Complete, iter([pb.CompleteRequest(chunk=b"x")]),
                 metadata=s.worker_md(), contains="header")
    hdr = pb.CompleteRequest(header=pb.CompleteHeader(lease_id=l.lease_id, run_id=l.job.run_id, result=good))
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, s.workers.Complete, iter([hdr, hdr]), metadata=s.worker_md(),
                 contains="second header")
    assert os.listdir(art) == []
    # A packing need not split its breakage events, but a split it gives must add up.
    assert l.job.kind == pb.JOB_KIND_PACKING
    split = pb.RunResult()
    split.CopyFrom(good)
    split.breakage_events_before_shearing = 1
    split.breakage_events_during_shearing = 0
    bad(grpc.StatusCode.INVALID_ARGUMENT, split, data, ("breakage_events_before_shearing = 1 events",
                                                        "breakage_events = 0 events"))
    # Now the right upload, in 1 MiB chunks, of a file bigger than one chunk.
    blob = svc.artifact_for(l.job)  # a run file of this run (checked), padded past 2 MiB (HDF5 reads
    blob += os.urandom(2_500_000 - len(blob))  # a file longer than its end-of-allocation)
    assert w.complete(l, data=blob, chunk=1 << 20).accepted
    got, chunks = svc.download_artifact(s, l.job.run_id)
    assert got == blob and len(chunks) == 3 and all(len(c.data) <= (1 << 20) for c in chunks)
    assert [c.offset for c in chunks] == [0, 1 << 20, 2 << 20] and chunks[0].total_size == len(blob)
    assert chunks[0].sha256 == hashlib.sha256(blob).hexdigest()
    # A shear run's result splits breakage_events into the events before and during shearing:
    # both given, adding up; a worker that sends anything else is refused before any byte is kept.
    l2 = w.lease()
    assert l2.job.kind == pb.JOB_KIND_SHEAR
    w.download_packing(l2)
    shear = svc.fake_result(l2.job, b"")
    shear.breakage_events = 7
    for before, during, contains in ((None, None, ("breakage_events_before_shearing is unset", "= 7 events")),
                                     (3, None, "breakage_events_during_shearing is unset"),
                                     (None, 7, "breakage_events_before_shearing is unset"),
                                     (3, 5, ("breakage_events_before_shearing = 3 events",
                                             "breakage_events_during_shearing = 5 events",
                                             "breakage_events = 7 events")),
                                     (8, 0, "do not add up"),
                                     (2 ** 64 - 1, 8, "do not add up")):
        r = pb.RunResult()
        r.CopyFrom(shear)
        r.ClearField("breakage_events_before_shearing")
        r.ClearField("breakage_events_during_shearing")
        if before is not None:
            r.breakage_events_before_shearing = before
        if during is not None:
            r.breakage_events_during_shearing = during
        bad(grpc.StatusCode.INVALID_ARGUMENT, r, b"", contains, lease=l2)
    # An empty artifact is not a run file of the run: refused (and the run is still leased).
    bad(grpc.StatusCode.INVALID_ARGUMENT, svc.fake_result(l2.job, b""), b"", "is not a run file of run", lease=l2)
    assert w.complete(l2).accepted


def test_bad_worker_requests(tmp, servers):
    pb, grpc = svc.pb, svc.grpc
    s = new_server(tmp, servers)
    submit(s, svc.small_spec("badw", configs=1, seeds=(1,)))
    W = s.workers
    IA = grpc.StatusCode.INVALID_ARGUMENT
    expect_error(IA, W.Lease, pb.LeaseRequest(worker="w", kinds=[pb.JOB_KIND_UNSPECIFIED]), contains="kinds[0]")
    expect_error(IA, W.Lease, pb.LeaseRequest(worker="w", kinds=[7]))
    expect_error(IA, W.Lease, pb.LeaseRequest(worker="w" * 300))
    expect_error(IA, W.Heartbeat, pb.HeartbeatRequest())
    expect_error(grpc.StatusCode.NOT_FOUND, W.Heartbeat, pb.HeartbeatRequest(run_id="nope", lease_id="x"))
    expect_error(IA, W.Fail, pb.FailRequest(run_id="a"))
    expect_error(IA, W.Release, pb.ReleaseRequest(lease_id="a"))
    l = FakeWorker(s).lease([pb.JOB_KIND_PACKING, pb.JOB_KIND_PACKING])
    assert l.granted
    expect_error(grpc.StatusCode.ABORTED, W.Heartbeat, pb.HeartbeatRequest(run_id=l.job.run_id, lease_id="wrong"))
    expect_error(IA, s.runs.ListRuns, pb.ListRunsRequest(state=42))
    expect_error(IA, s.campaigns.GetCampaign, pb.GetCampaignRequest())
    assert s.health() == "SERVING"


if __name__ == "__main__":
    harness.main(svc.flags, setup=svc.setup, fixture=svc.fixture)
