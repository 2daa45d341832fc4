"""Issue 12 («8», trust a week-long campaign): one test per finding on the server side, each on
a real rubble-server on loopback with Python stubs and fake workers (tests/service/svc.py).
The client and worker findings (real `rubble` and `rubble-worker`): test_trust_client.py.

    /usr/bin/python3 tests/service/test_trust_server.py --server build/rubble-server \\
        --stubs build/proto/python [-k TEST ...]
"""
import hashlib
import os
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)
import svc  # noqa: E402
from svc import FakeWorker, expect_error, new_server, submit  # noqa: E402

CLIENT = "client-secret-trust-0123456789"
WORKER = "worker-secret-trust-9876543210"


def codes():
    return svc.grpc.StatusCode


def lease_of_kind(w, kind):
    l = w.lease([kind])
    assert l.granted, f"nothing of kind {kind} to lease"
    return l


def held_upload(server, lease, data, result, release, started, chunk=4096):
    """A Complete stream that sends its header (sets `started`), then waits for `release`
    (bounded: 30 s) before it sends the chunks. Returns the call's future."""
    pb = svc.pb

    def requests():
        yield pb.CompleteRequest(header=pb.CompleteHeader(lease_id=lease.lease_id, run_id=lease.job.run_id,
                                                          result=result))
        started.set()
        release.wait(30)
        for i in range(0, len(data), chunk):
            yield pb.CompleteRequest(chunk=data[i:i + chunk])

    return server.workers.Complete.future(requests(), metadata=server.worker_md(), timeout=60)


# ---- data loss ------------------------------------------------------------------------------

def test_two_completes_under_one_lease(tmp, servers):
    """Finding: two Complete streams under one lease delete the stored result. A second upload
    while the first is in progress is refused at its header (ALREADY_EXISTS); one repeated after
    the commit answers accepted + already_stored; the committed file stays intact and downloadable."""
    pb, C = svc.pb, codes()
    s = new_server(tmp, servers)
    submit(s, svc.small_spec("twice", configs=1, seeds=(1,)))
    w = FakeWorker(s, "w")
    l = w.lease()
    data = svc.artifact_for(l.job)
    result = svc.fake_result(l.job, data)
    release, started = threading.Event(), threading.Event()
    first = held_upload(s, l, data, result, release, started)
    try:
        assert started.wait(10), "the first upload did not start"
        time.sleep(0.5)  # the server has read the first header
        d = expect_error(C.ALREADY_EXISTS, w.complete, l, data=data, result=result)
        print(f"  concurrent second upload: {d}")
    finally:
        release.set()
    assert first.result(timeout=30).accepted
    again = w.complete(l, data=data, result=result)  # the worker's own retry after a dropped answer
    assert again.accepted and again.already_stored, again
    r = svc.get_run(s, l.job.run_id)
    assert r.state == pb.RUN_STATE_SUCCEEDED, r
    got, _ = svc.download_artifact(s, l.job.run_id)
    assert hashlib.sha256(got).hexdigest() == hashlib.sha256(data).hexdigest()
    stored = [f for f in os.listdir(os.path.join(s.data_dir, "artifacts")) if f.startswith(l.job.run_id)]
    assert len(stored) == 1, stored
    # The packing is usable: its shear run downloads it.
    l2 = w.lease()
    assert l2.granted and l2.job.kind == pb.JOB_KIND_SHEAR
    assert w.download_packing(l2)[0] == data


def test_storage_fault_is_unavailable(tmp, servers):
    """Finding: a server that cannot store an upload makes the worker throw the simulation away.
    With the artifacts directory unwritable, Complete answers UNAVAILABLE (keep the result and
    retry), no attempt is counted, the lease stays alive, and the same upload succeeds once
    storage is back."""
    pb, C = svc.pb, codes()
    s = new_server(tmp, servers, lease_seconds=20)
    submit(s, svc.small_spec("disk", configs=1, seeds=(1,)))
    w = FakeWorker(s, "w")
    l = w.lease()
    undo = svc.make_unwritable(os.path.join(s.data_dir, "artifacts"))
    try:
        for k in range(2):
            d = expect_error(C.UNAVAILABLE, w.complete, l)
            assert "store" in d.lower() and "retry" in d.lower(), d
            w.heartbeat(l)
            r = svc.get_run(s, l.job.run_id)
            assert r.state == pb.RUN_STATE_RUNNING and r.attempts == 1, r
        print(f"  storage fault: {d}")
    finally:
        undo()
    assert w.complete(l).accepted
    r = svc.get_run(s, l.job.run_id)
    assert r.state == pb.RUN_STATE_SUCCEEDED and r.attempts == 1, r
    got, _ = svc.download_artifact(s, l.job.run_id)
    assert got == svc.artifact_for(l.job)


def test_disk_full_is_unavailable(tmp, servers):
    """Finding: the same with a full disk (the data directory on a 4 MiB tmpfs, filled up):
    UNAVAILABLE, no attempt counted, the result accepted once there is room. Skipped where
    tmpfs cannot be mounted."""
    pb, C = svc.pb, codes()
    mnt = os.path.join(tmp, "small")
    os.makedirs(mnt)
    import subprocess
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", mnt], capture_output=True).returncode != 0:
        print("  cannot mount a tmpfs here: skipped")
        return
    try:
        s = new_server(tmp, servers, data_dir=os.path.join(mnt, "data"), lease_seconds=20)
        submit(s, svc.small_spec("full", configs=1, seeds=(1,)))
        w = FakeWorker(s, "w")
        l = w.lease()
        data = svc.run_file(l.job, pad=300_000)
        filler = os.path.join(mnt, "filler")
        with open(filler, "wb") as f:
            try:
                for _ in range(10_000):
                    f.write(b"\0" * 65536)
                    f.flush()
            except OSError:
                pass
        try:
            d = expect_error(C.UNAVAILABLE, w.complete, l, data=data)
            print(f"  disk full: {d[:200]}")
            r = svc.get_run(s, l.job.run_id)
            assert r.state == pb.RUN_STATE_RUNNING and r.attempts == 1, r
        finally:
            os.unlink(filler)
        assert w.complete(l, data=data).accepted
        assert svc.download_artifact(s, l.job.run_id)[0] == data
        assert s.stop() == 0
    finally:
        for x in servers:
            x.kill9()
        subprocess.run(["umount", "-l", mnt], capture_output=True)


def test_retry_runs_rpc(tmp, servers):
    """Finding: FAILED runs could not be revived. RetryRuns requeues a FAILED run (its failed
    packing along; the shear run WAITING), resets attempts, records "retried"; a whole cancelled
    campaign comes back; wrong requests get INVALID_ARGUMENT, NOT_FOUND, FAILED_PRECONDITION."""
    pb, C = svc.pb, codes()
    s = new_server(tmp, servers)
    c = submit(s, svc.small_spec("retry", configs=1, seeds=(1,))).campaign
    w = FakeWorker(s, "w")
    lp = w.lease()
    assert lp.job.kind == pb.JOB_KIND_PACKING
    assert w.fail(lp, "simulated crash", retryable=False).state == pb.RUN_STATE_FAILED
    shear = [r for r in svc.all_runs(s, c.id) if r.kind == pb.JOB_KIND_SHEAR][0]
    assert svc.get_run(s, shear.id).state == pb.RUN_STATE_FAILED
    RR = s.runs.RetryRuns
    md = s.client_md()
    rep = RR(pb.RetryRunsRequest(run_id=shear.id), metadata=md, timeout=10)
    print(f"  retry of the shear run: {rep}; packing {pb.RunState.Name(svc.get_run(s, lp.job.run_id).state)}, "
          f"shear run {pb.RunState.Name(svc.get_run(s, shear.id).state)}")
    assert rep.requeued == 2 and set(rep.run_ids) == {shear.id, lp.job.run_id}, rep
    p = svc.get_run(s, lp.job.run_id)
    assert p.state == pb.RUN_STATE_QUEUED and p.attempts == 0 and p.error == "", p
    assert "retried" in [e.event for e in p.history], p.history
    assert svc.get_run(s, shear.id).state == pb.RUN_STATE_WAITING
    assert len(w.drain(timeout=30)) == 2
    d = expect_error(C.FAILED_PRECONDITION, RR, pb.RetryRunsRequest(run_id=shear.id), metadata=md)
    assert "succeeded" in d.lower(), d
    expect_error(C.INVALID_ARGUMENT, RR, pb.RetryRunsRequest(), metadata=md)
    expect_error(C.INVALID_ARGUMENT, RR, pb.RetryRunsRequest(run_id=shear.id, campaign_id=c.id), metadata=md)
    expect_error(C.NOT_FOUND, RR, pb.RetryRunsRequest(run_id="0" * 32), metadata=md)
    expect_error(C.NOT_FOUND, RR, pb.RetryRunsRequest(campaign_id="nope"), metadata=md)
    # A cancelled campaign.
    c2 = submit(s, svc.small_spec("retry2", configs=2, seeds=(7,))).campaign  # runs of its own
    s.campaigns.CancelCampaign(pb.CancelCampaignRequest(id=c2.id), metadata=md)
    rep = RR(pb.RetryRunsRequest(campaign_id=c2.id), metadata=md, timeout=10)
    assert rep.requeued == 3, rep
    assert svc.get_campaign(s, c2.id).state == pb.CAMPAIGN_STATE_ACTIVE
    assert len(w.drain(timeout=30)) == 3
    assert svc.get_campaign(s, c2.id).state == pb.CAMPAIGN_STATE_DONE


def test_port_in_use_refused(tmp, servers):
    """Finding: a second server starts on a port already in use (port reuse) and the kernel
    splits the connections. It must exit 1 naming the address ("already in use")."""
    a = new_server(tmp, servers)
    rc, out, err = svc.run_server_expect_exit(["--listen", a.address, "--data-dir", os.path.join(tmp, "second")])
    print(f"  second server: exit {rc}: {err.strip().splitlines()[-1] if err.strip() else ''}")
    assert rc == 1, (rc, err)
    assert "already in use" in err and a.address in err, err
    assert a.health() == "SERVING"


def test_orphan_artifact_quarantined(tmp, servers):
    """Finding: kill -9 between the rename and the commit leaves an artifact no row points to,
    forever. Start-up moves it to quarantine/ with a warning; stored artifacts stay."""
    pb = svc.pb
    s = new_server(tmp, servers)
    submit(s, svc.small_spec("orphan", configs=1, seeds=(1,)))
    w = FakeWorker(s, "w")
    l = w.lease()
    assert w.complete(l).accepted
    l2 = w.lease()  # a shear run, leased and never completed
    assert s.stop() == 0
    art = os.path.join(s.data_dir, "artifacts")
    kept = os.listdir(art)
    assert len(kept) == 1
    orphan = f"{l2.job.run_id}.{l2.lease_id}.h5"
    orphan_bytes = svc.artifact_for(l2.job)
    with open(os.path.join(art, orphan), "wb") as f:
        f.write(orphan_bytes)
    with open(os.path.join(art, "ffffffffffffffffffffffffffffffff.x.h5"), "wb") as f:
        f.write(b"stray")
    s.start()
    assert sorted(os.listdir(art)) == kept, os.listdir(art)
    q = os.path.join(s.data_dir, "quarantine")
    assert os.path.isdir(q), "no quarantine directory"
    names = os.listdir(q)
    assert any(orphan in n for n in names), names
    with open(os.path.join(q, [n for n in names if orphan in n][0]), "rb") as f:
        assert f.read() == orphan_bytes
    log = s.log()
    lines = [x for x in log.splitlines() if "orphan artifact" in x and "quarantined" in x]
    assert len(lines) == 2, log[-3000:]
    print(f"  {lines[0][:160]}")
    got, _ = svc.download_artifact(s, l.job.run_id)
    assert got == svc.artifact_for(l.job)
    assert svc.get_run(s, l2.job.run_id).state == pb.RUN_STATE_RUNNING


# ---- starvation -----------------------------------------------------------------------------

def test_reflection_off_by_default(tmp, servers):
    """Finding: about 510 unauthenticated reflection streams use up the server's threads.
    Reflection is off unless --reflection is given."""
    C = codes()
    s = new_server(tmp, servers)
    expect_error(C.UNIMPLEMENTED, s.reflection_services)
    r = new_server(tmp, servers, name="reflect", data_dir=os.path.join(tmp, "data2"), extra=["--reflection"])
    assert "rubble.v1.WorkerService" in r.reflection_services()


def _watch(server, channel, cid, timeout=60):
    """Opens a WatchCampaign stream on `channel` and reads its first update: (call, first)."""
    pb, rpc = svc.pb, svc.rpc
    call = rpc.CampaignServiceStub(channel).WatchCampaign(pb.WatchCampaignRequest(id=cid, interval_ms=200),
                                                          metadata=server.client_md(), timeout=timeout)
    return call, next(call)


def _heartbeat_latencies(w, lease, n=20, pause=0.05):
    out = []
    for _ in range(n):
        t0 = time.monotonic()
        w.heartbeat(lease)
        out.append(time.monotonic() - t0)
        time.sleep(pause)
    return out


def test_stream_limits(tmp, servers):
    """Finding: one client token (WatchCampaign) or one worker token (stalled Complete uploads)
    could hold every server thread. Per caller (peer IP) and total stream limits answer
    RESOURCE_EXHAUSTED naming the flag, and heartbeats stay fast while an attacker holds the
    maximum. (A second caller: connections relayed from source address 127.0.0.2.)"""
    grpc, C = svc.grpc, codes()
    s = new_server(tmp, servers, client_token=CLIENT, worker_token=WORKER,
                   extra=["--max-streams", "5", "--max-streams-per-caller", "3"])
    relay = svc.SourceRelay("127.0.0.1", s.port, "127.0.0.2")
    c = submit(s, svc.small_spec("limits", configs=1, seeds=(1, 2, 3))).campaign
    w = FakeWorker(s, "w")
    l_hb, l_up = w.lease(), w.lease()
    held, releases = [], []
    other = grpc.insecure_channel(relay.address)
    try:
        # Caller 127.0.0.1: two watches and a stalled upload = its 3.
        held.append(_watch(s, s.channel, c.id)[0])
        held.append(_watch(s, s.channel, c.id)[0])
        rel, started = threading.Event(), threading.Event()
        releases.append(rel)
        data = svc.artifact_for(l_up.job)
        up = held_upload(s, l_up, data, svc.fake_result(l_up.job, data), rel, started)
        assert started.wait(10)
        time.sleep(0.3)
        d = expect_error(C.RESOURCE_EXHAUSTED, lambda: _watch(s, s.channel, c.id), contains="--max-streams-per-caller")
        print(f"  per caller: {d}")
        # Caller 127.0.0.2: two more = the total of 5.
        held.append(_watch(s, other, c.id)[0])
        held.append(_watch(s, other, c.id)[0])
        d = expect_error(C.RESOURCE_EXHAUSTED, lambda: _watch(s, other, c.id), contains="--max-streams")
        assert "--max-streams-per-caller" not in d, d
        print(f"  total: {d}")
        # The queue's own traffic still flows, quickly.
        lat = _heartbeat_latencies(w, l_hb)
        print(f"  heartbeats at the limit: max {max(lat) * 1000:.1f} ms")
        assert max(lat) < 0.25, lat
        assert w.lease().granted
        assert s.health_of("") == "SERVING"
    finally:
        for r in releases:
            r.set()
        for h in held:
            h.cancel()
    assert up.result(timeout=30).accepted
    svc.wait_for(lambda: _try_watch(s, other, c.id), 10, 0.2, "a watch to be allowed again")
    other.close()
    relay.close()


def _try_watch(server, channel, cid):
    try:
        call, _ = _watch(server, channel, cid, timeout=10)
        call.cancel()
        return True
    except svc.grpc.RpcError as e:
        if e.code() != svc.grpc.StatusCode.RESOURCE_EXHAUSTED:
            raise
        return False


def test_idle_upload_cancelled(tmp, servers):
    """Finding: stalled Complete uploads hold their stream forever. An upload that sends nothing
    for --stream-idle-seconds is cancelled by the server; the lease stays usable."""
    C = codes()
    s = new_server(tmp, servers, lease_seconds=30, extra=["--stream-idle-seconds", "1"])
    submit(s, svc.small_spec("idle", configs=1, seeds=(1,)))
    w = FakeWorker(s, "w")
    l = w.lease()
    data = svc.artifact_for(l.job)
    rel, started = threading.Event(), threading.Event()
    t0 = time.monotonic()
    up = held_upload(s, l, data, svc.fake_result(l.job, data), rel, started)
    try:
        try:
            up.result(timeout=15)
            raise AssertionError("the stalled upload was accepted")
        except svc.grpc.FutureTimeoutError:
            raise AssertionError("the stalled upload was not cancelled within 15 s")
        except svc.grpc.RpcError as e:
            elapsed = time.monotonic() - t0
            print(f"  stalled upload: {e.code()} after {elapsed:.1f} s: {e.details()}")
            assert e.code() == C.CANCELLED, (e.code(), e.details())
            assert elapsed < 6, elapsed
    finally:
        rel.set()
    assert w.complete(l).accepted


def test_capacity_health(tmp, servers):
    """Finding: health said SERVING while the server was starved. "rubble.v1.Capacity" is
    NOT_SERVING while the total stream limit is reached (logged), SERVING otherwise; "" stays
    SERVING."""
    s = new_server(tmp, servers, extra=["--max-streams", "2", "--max-streams-per-caller", "2"])
    c = submit(s, svc.small_spec("cap", configs=1, seeds=(1,))).campaign
    assert s.health_of("rubble.v1.Capacity") == "SERVING"
    held = [_watch(s, s.channel, c.id)[0] for _ in range(2)]
    try:
        assert s.health_of("rubble.v1.Capacity") == "NOT_SERVING"
        assert s.health_of("") == "SERVING"
        svc.wait_for(lambda: any("warn" in x.lower() and "stream" in x.lower() for x in s.log().splitlines()), 5,
                     what="a warning about the stream limit")
    finally:
        for h in held:
            h.cancel()
    svc.wait_for(lambda: s.health_of("rubble.v1.Capacity") == "SERVING", 10, 0.1, "Capacity SERVING again")


def test_query_limit(tmp, servers):
    """Finding (starvation through unary calls): every client query holds a server thread while
    it waits for the store. Concurrent queries are bounded (--max-queries, half of it per
    caller): while one caller's large submission holds its only query slot, its next query is
    RESOURCE_EXHAUSTED naming the flag, and heartbeats go on."""
    pb, C = svc.pb, codes()
    s = new_server(tmp, servers, extra=["--max-queries", "2"])
    submit(s, svc.small_spec("first", configs=1, seeds=(1,)))
    w = FakeWorker(s, "w")
    l = w.lease()
    spec = pb.CampaignSpec(name="large", packing_seeds=list(range(1, 101)))
    for i in range(100):
        svc.configuration(spec, f"large/P{i}", pressure=2000.0 + 10.0 * i)
    done = threading.Event()

    def submitter():
        # The query loop below may hold the caller's only slot at the moment the submission
        # arrives: the submission is then refused like any query, and tries again (bounded).
        try:
            for _ in range(200):
                try:
                    submit(s, spec)
                    return
                except svc.grpc.RpcError as e:
                    if e.code() != C.RESOURCE_EXHAUSTED:
                        raise
                    time.sleep(0.01)
        finally:
            done.set()

    t = threading.Thread(target=submitter)
    t.start()
    refused = None
    deadline = time.monotonic() + 30
    while refused is None and not done.is_set() and time.monotonic() < deadline:
        try:
            s.campaigns.ListCampaigns(pb.ListCampaignsRequest(), metadata=s.client_md(), timeout=10)
        except svc.grpc.RpcError as e:
            assert e.code() == C.RESOURCE_EXHAUSTED and "--max-queries" in e.details(), e
            refused = e.details()
        w.heartbeat(l)
    t.join(60)
    assert refused, "no query was refused while the submission held the only slot of its caller"
    print(f"  {refused}")
    # Once the submission is through, queries are served again.
    assert len(s.campaigns.ListCampaigns(pb.ListCampaignsRequest(), metadata=s.client_md()).campaigns) == 2


def test_heartbeats_not_behind_submission(tmp, servers):
    """Finding: one store mutex: submitting a large campaign held heartbeats for seconds, and
    GetCampaign on it (every WatchCampaign interval) cost 0.5 s under the mutex. While a
    10 000-run campaign (100 configurations x 100 seeds) is submitted and then watched by 4
    streams, a worker's heartbeats every 50 ms all answer within 250 ms (the benchmark,
    tests/bench/bench_starvation.py, does the 100 000-run case against p99 < 100 ms)."""
    pb = svc.pb
    s = new_server(tmp, servers)
    submit(s, svc.small_spec("first", configs=1, seeds=(1,)))
    w = FakeWorker(s, "w")
    l = w.lease()
    spec = pb.CampaignSpec(name="large", packing_seeds=list(range(1, 101)))
    for i in range(100):
        svc.configuration(spec, f"large/P{i}", pressure=2000.0 + 10.0 * i)
    done, lat, result = threading.Event(), [], {}

    def submitter():
        t0 = time.monotonic()
        try:
            result["campaign"] = submit(s, spec).campaign
        finally:
            result["seconds"] = time.monotonic() - t0
            done.set()

    t = threading.Thread(target=submitter)
    t.start()
    deadline = time.monotonic() + 60
    while not done.is_set() and time.monotonic() < deadline:
        lat += _heartbeat_latencies(w, l, n=1)
    t.join(60)
    assert "campaign" in result, "the submission did not finish within 60 s"
    during_submit = list(lat)
    cid = result["campaign"].id
    watches = [_watch(s, s.channel, cid)[0] for _ in range(4)]
    try:
        lat_watch = _heartbeat_latencies(w, l, n=40)
    finally:
        for h in watches:
            h.cancel()
    print(f"  submission of 10 000 runs: {result['seconds']:.1f} s; heartbeats during it: {len(during_submit)}, "
          f"max {max(during_submit) * 1000:.0f} ms; while watched: max {max(lat_watch) * 1000:.0f} ms")
    assert max(during_submit) < 0.25, sorted(during_submit)[-5:]
    assert max(lat_watch) < 0.25, sorted(lat_watch)[-5:]


# ---- everything stored is checked ------------------------------------------------------------

def test_worker_strings_bounded(tmp, servers):
    """Finding: strings from workers had no size limit (a 12 MB progress phase, 5 MB versions):
    worker name, progress phase, engine_version / git_revision / preset and Fail errors are
    bounded (INVALID_ARGUMENT); a long error is stored clipped."""
    pb, C = svc.pb, codes()
    IA = C.INVALID_ARGUMENT
    s = new_server(tmp, servers)
    submit(s, svc.small_spec("strings", configs=1, seeds=(1,)))
    expect_error(IA, s.workers.Lease, pb.LeaseRequest(worker="w" * 201))
    w = FakeWorker(s, "w" * 200)
    l = w.lease()
    assert l.granted
    expect_error(IA, w.heartbeat, l, pb.Progress(phase="p" * 65))
    expect_error(IA, w.heartbeat, l, pb.Progress(phase="shear\x1b[2J"))
    w.heartbeat(l, pb.Progress(phase="deposition"))
    data = svc.artifact_for(l.job)
    for field in ("engine_version", "git_revision", "preset"):
        r = svc.fake_result(l.job, data)
        setattr(r, field, "v" * 201)
        expect_error(IA, w.complete, l, data=data, result=r, contains=field)
    assert svc.get_run(s, l.job.run_id).state == pb.RUN_STATE_RUNNING
    expect_error(IA, w.fail, l, "e" * 16385)
    assert svc.get_run(s, l.job.run_id).state == pb.RUN_STATE_RUNNING
    assert w.fail(l, "e" * 16384, retryable=True).state == pb.RUN_STATE_QUEUED
    err = svc.get_run(s, l.job.run_id).error
    assert 0 < len(err.encode()) <= 8200, len(err)
    # Everyone can still list the runs.
    assert len(svc.all_runs(s)) == 2


def test_result_values_checked(tmp, servers):
    """Finding: results with NaN, inf, negative times and 2^64-1 particle counts were stored as
    sent. Every such value is refused with INVALID_ARGUMENT naming the field (every case is
    tried; those accepted are listed)."""
    pb, C = svc.pb, codes()
    s = new_server(tmp, servers)
    submit(s, svc.small_spec("values", configs=1, seeds=tuple(range(1, 41))))
    w = FakeWorker(s, "w")
    inf, nan = float("inf"), float("nan")
    accepted, wrong = [], []

    def attempt(kind, what, change, contains):
        l = state[kind]
        data = svc.artifact_for(l.job)
        r = svc.fake_result(l.job, data)
        change(r)
        try:
            w.complete(l, data=data, result=r)
        except svc.grpc.RpcError as e:
            if e.code() != C.INVALID_ARGUMENT or contains not in e.details():
                wrong.append(f"{what}: {e.code()} {e.details()[:200]}")
            return e.details()
        accepted.append(what)
        state[kind] = lease_of_kind(w, kind)  # that lease is used up
        return None

    state = {pb.JOB_KIND_PACKING: lease_of_kind(w, pb.JOB_KIND_PACKING)}
    for field, value in [("porosity", nan), ("porosity", inf), ("porosity", -0.1), ("porosity", 1.0),
                         ("time_step", 0.0), ("time_step", -1e-5), ("time_step", 2.0), ("time_step", nan),
                         ("wall_time", -1.0), ("wall_time", inf), ("particle_steps_per_second", nan),
                         ("particle_steps_per_second", -1.0), ("final_particles", 2 ** 64 - 1),
                         ("initial_particles", 10 ** 7 + 1), ("steps", 10 ** 13 + 1), ("dilation", nan),
                         ("porosity_consolidated", nan)]:
        d = attempt(pb.JOB_KIND_PACKING, f"{field} = {value}", lambda r: setattr(r, field, value), field)
    print(f"  e.g. {d}")
    l = state[pb.JOB_KIND_PACKING]
    assert w.complete(l).accepted
    state[pb.JOB_KIND_SHEAR] = lease_of_kind(w, pb.JOB_KIND_SHEAR)
    for field, value in (("mean_shear_resistance", nan), ("max_shear_strength", inf), ("mean_shear_force", -inf),
                         ("window", nan), ("window", -0.1), ("max_shear_force", nan)):
        attempt(pb.JOB_KIND_SHEAR, f"window.{field} = {value}", lambda r: setattr(r.window, field, value), field)
    assert w.complete(state[pb.JOB_KIND_SHEAR]).accepted
    assert not accepted and not wrong, f"accepted: {accepted}; refused otherwise: {wrong}"


def test_forged_worker_refused(tmp, servers):
    """Finding: forged worker names were stored. RunResult.worker is empty or the lease holder."""
    C = codes()
    s = new_server(tmp, servers)
    submit(s, svc.small_spec("forged", configs=1, seeds=(1,)))
    w = FakeWorker(s, "honest")
    l = w.lease()
    data = svc.artifact_for(l.job)
    r = svc.fake_result(l.job, data)
    r.worker = "mallory"
    expect_error(C.INVALID_ARGUMENT, w.complete, l, data=data, result=r, contains="worker")
    r.worker = "honest"
    assert w.complete(l, data=data, result=r).accepted
    assert svc.get_run(s, l.job.run_id).result.worker == "honest"


def test_artifact_must_be_run_file(tmp, servers):
    """Finding: an artifact that is not an HDF5 run file was stored. Random bytes, an HDF5 file of
    another run, a file of the wrong kind or format version: INVALID_ARGUMENT "not a run file"."""
    pb, C = svc.pb, codes()
    s = new_server(tmp, servers)
    submit(s, svc.small_spec("files", configs=1, seeds=(1, 2)))
    w = FakeWorker(s, "w")
    la, lb = w.lease(), w.lease()
    assert la.job.kind == lb.job.kind == pb.JOB_KIND_PACKING
    art = os.path.join(s.data_dir, "artifacts")

    def refused(data, what):
        d = expect_error(C.INVALID_ARGUMENT, w.complete, la, data=data, contains="not a run file")
        print(f"  {what}: {d[:150]}")
        assert os.listdir(art) == [], os.listdir(art)

    refused(os.urandom(5000), "random bytes")
    refused(b"\x89HDF\r\n\x1a\n" + os.urandom(3000), "HDF5 signature only")
    refused(svc.artifact_for(lb.job), "the file of another packing")
    # A shear job's file (rubble-run) for a packing.
    shear_like = pb.Job()
    shear_like.CopyFrom(la.job)
    shear_like.kind = pb.JOB_KIND_SHEAR
    refused(svc.run_file(shear_like), "a run file for a packing")
    # format_version 3.
    import io
    import h5py
    good = svc.artifact_for(la.job)
    bio = io.BytesIO(good)
    with h5py.File(bio, "r+") as f:
        f["meta"].attrs.modify("format_version", 3)
    refused(bio.getvalue(), "format_version 3")
    assert w.complete(la, data=good).accepted
    assert w.complete(lb).accepted


def test_huge_string_parameter(tmp, servers):
    """Finding: a 10 MB string parameter was copied whole into the error and the log (12.7 s,
    51 MB of log). INVALID_ARGUMENT quickly, the message quotes a short piece, the log stays small."""
    pb, C = svc.pb, codes()
    s = new_server(tmp, servers)
    before = s.log_size()
    for k, where in enumerate(("fidelity.preset", "particles.size", "loading.mode")):
        spec = pb.CampaignSpec(name=f"huge{k}", packing_seeds=[1])
        cfg = svc.configuration(spec, "c")
        table, key = where.split(".")
        setattr(getattr(cfg.parameters, table), key, "x" * 10_000_000)
        t0 = time.monotonic()
        d = expect_error(C.INVALID_ARGUMENT, s.campaigns.SubmitCampaign, pb.SubmitCampaignRequest(spec=spec),
                         timeout=30)
        elapsed = time.monotonic() - t0
        print(f"  {where}: {elapsed:.2f} s, {len(d)} chars: {d[:120]}")
        assert elapsed < 3.0, elapsed
        assert len(d) < 2000, len(d)
    grown = s.log_size() - before
    print(f"  log grew by {grown} bytes")
    assert grown < 100_000, grown
    assert len(s.campaigns.ListCampaigns(pb.ListCampaignsRequest()).campaigns) == 0


def test_control_characters_in_names(tmp, servers):
    """Finding: control characters were accepted in campaign, configuration, group and worker
    names (a campaign name forged a log line). Refused with INVALID_ARGUMENT."""
    pb, C = svc.pb, codes()
    s = new_server(tmp, servers)
    forged = "x\n[2026-01-01 00:00:00.000] [info] forged line"
    for what, spec in (
            ("campaign", svc.small_spec(forged, configs=1)),
            ("campaign ESC", svc.small_spec("a\x1b[31mred", configs=1)),
            ("campaign DEL", svc.small_spec("a\x7fb", configs=1))):
        expect_error(C.INVALID_ARGUMENT, svc.submit, s, spec)
    spec = pb.CampaignSpec(name="cfg", packing_seeds=[1])
    svc.configuration(spec, "c\x07bell")
    expect_error(C.INVALID_ARGUMENT, svc.submit, s, spec)
    spec = pb.CampaignSpec(name="grp", packing_seeds=[1])
    svc.configuration(spec, "c", group="g\tab")
    expect_error(C.INVALID_ARGUMENT, svc.submit, s, spec)
    assert not [x for x in s.log().splitlines() if x.startswith("[2026-01-01")], s.log()[-2000:]
    assert len(s.campaigns.ListCampaigns(pb.ListCampaignsRequest()).campaigns) == 0
    submit(s, svc.small_spec("fine", configs=1))
    expect_error(C.INVALID_ARGUMENT, s.workers.Lease, pb.LeaseRequest(worker="w\x1b[2J"))
    expect_error(C.INVALID_ARGUMENT, s.workers.Lease, pb.LeaseRequest(worker="w\nforged"))
    assert FakeWorker(s, "fine-worker").lease().granted


def test_bad_token_file_exit_2(tmp, servers):
    """Finding: a token file with a line break inside aborted inside gRPC. The server exits 2
    with a message (one reader for server, client and worker)."""
    good, bad = os.path.join(tmp, "good"), os.path.join(tmp, "bad")
    with open(good, "w") as f:
        f.write("good-token-0123456789\n")
    with open(bad, "w") as f:
        f.write("first-half\nsecond-half\n")
    for flags in (["--client-token-file", bad, "--worker-token-file", good],
                  ["--client-token-file", good, "--worker-token-file", bad]):
        rc, out, err = svc.run_server_expect_exit(["--listen", "127.0.0.1:0", "--data-dir", os.path.join(tmp, "d")]
                                                  + flags)
        print(f"  exit {rc}: {err.strip().splitlines()[-1] if err.strip() else ''}")
        assert rc == 2 and bad in err, (rc, err)


def test_listen_address_checked_first(tmp, servers):
    """Finding: --listen 127.0.0.1:99999 listened on 34463, 127.0.0.1 on 443, and 256.1.1.1:0
    failed only after creating the data directory. Exit 2 naming the value, no data dir."""
    for value in ("127.0.0.1:99999", "127.0.0.1", "256.1.1.1:0", ":50051", "127.0.0.1:-1", "127.0.0.1:80x"):
        d = os.path.join(tmp, "never")
        rc, out, err = svc.run_server_expect_exit(["--listen", value, "--data-dir", d], timeout=5)
        print(f"  --listen {value}: exit {rc}: {err.strip().splitlines()[-1] if err.strip() else ''}")
        assert rc == 2 and value in err, (value, rc, err)
        assert not os.path.exists(d), f"--listen {value} created the data directory"


def test_non_loopback_needs_tls_and_tokens(tmp, servers):
    """Finding: listening on a non-loopback address without TLS or tokens only warned. Refused
    (exit 2, naming the address) unless --insecure; with --insecure it starts."""
    tf = os.path.join(tmp, "t")
    with open(tf, "w") as f:
        f.write("token-0123456789\n")
    d = os.path.join(tmp, "d")
    for extra in ([], ["--client-token-file", tf, "--worker-token-file", tf]):
        rc, out, err = svc.run_server_expect_exit(["--listen", "0.0.0.0:0", "--data-dir", d] + extra, timeout=5)
        print(f"  0.0.0.0:0 {'tokens' if extra else 'nothing'}: exit {rc}: "
              f"{err.strip().splitlines()[-1] if err.strip() else ''}")
        assert rc == 2 and "0.0.0.0" in err and "--insecure" in err, (rc, err)
    s = new_server(tmp, servers, listen="0.0.0.0:0", extra=["--insecure"])
    assert s.health() == "SERVING"


def test_malformed_requests(tmp, servers):
    """Finding: malformed protobuf and invalid UTF-8 got INTERNAL with an empty message; now
    INVALID_ARGUMENT with a reason."""
    C = codes()
    s = new_server(tmp, servers)
    for what, method, payload in (
            ("truncated", "/rubble.v1.CampaignService/GetCampaign", b"\x0a\x05ab"),
            ("bad varint", "/rubble.v1.RunService/ListRuns", b"\x28" + b"\xff" * 11),
            ("invalid UTF-8", "/rubble.v1.CampaignService/GetCampaign", b"\x0a\x02\xff\xfe"),
            ("invalid UTF-8 name", "/rubble.v1.CampaignService/SubmitCampaign", b"\x0a\x04\x0a\x02\xc3\x28"),
            ("invalid UTF-8 worker", "/rubble.v1.WorkerService/Lease", b"\x0a\x01\x80")):
        d = expect_error(C.INVALID_ARGUMENT, s.raw_unary, method, payload)
        print(f"  {what}: {d}")
        assert d.strip(), f"{what}: empty message"
    assert s.health() == "SERVING"


def _token(tag, text):
    return "".join(f"{b:02x}" for b in f"{tag}:{text}".encode())


def test_page_token_overflow(tmp, servers):
    """Finding: a forged page token that overflows int64 was accepted."""
    pb, C = svc.pb, codes()
    s = new_server(tmp, servers)
    submit(s, svc.small_spec("pages", configs=3))
    # A real token works.
    r = s.runs.ListRuns(pb.ListRunsRequest(page_size=2), timeout=10)
    assert r.next_page_token
    s.runs.ListRuns(pb.ListRunsRequest(page_size=2, page_token=r.next_page_token), timeout=10)
    c = svc.all_runs(s)[0].campaign_id
    for big in ("9999999999999999999", "9223372036854775808"):  # 19 digits, above INT64_MAX
        expect_error(C.INVALID_ARGUMENT, s.runs.ListRuns, pb.ListRunsRequest(page_token=_token("r", big)),
                     contains="page_token")
        expect_error(C.INVALID_ARGUMENT, s.runs.ListRuns,
                     pb.ListRunsRequest(campaign_id=c, page_token=_token("l", big)), contains="page_token")
        expect_error(C.INVALID_ARGUMENT, s.campaigns.ListCampaigns,
                     pb.ListCampaignsRequest(page_token=_token("c", big)), contains="page_token")
    # The largest key is still a key.
    s.runs.ListRuns(pb.ListRunsRequest(page_token=_token("r", "9223372036854775807")), timeout=10)


def test_resubmit_cancelled_campaign(tmp, servers):
    """Finding: resubmitting a cancelled campaign said only "already present". Now
    FAILED_PRECONDITION saying it is cancelled and how to requeue it (`rubble retry`)."""
    pb, C = svc.pb, codes()
    s = new_server(tmp, servers)
    spec = svc.small_spec("again", configs=1)
    c = submit(s, spec).campaign
    s.campaigns.CancelCampaign(pb.CancelCampaignRequest(id=c.id))
    d = expect_error(C.FAILED_PRECONDITION, svc.submit, s, spec, contains=("cancelled", "rubble retry"))
    print(f"  {d}")


def test_negative_zero_same_identity(tmp, servers):
    """Finding: -0.0 and 0.0 gave different run identities."""
    pb = svc.pb
    s = new_server(tmp, servers)
    ids = []
    for name, zero in (("plus", 0.0), ("minus", -0.0)):
        spec = pb.CampaignSpec(name=name, packing_seeds=[1])
        cfg = svc.configuration(spec, "c", pressure=5000.0)
        cfg.parameters.output.snapshot_interval = zero
        cfg.parameters.packing.porosity = zero
        c = submit(s, spec).campaign
        ids.append(sorted(r.id for r in svc.all_runs(s, c.id)))
    assert ids[0] == ids[1], ids


def test_cost_ceiling(tmp, servers):
    """Finding: runs had no cost limit (about 1e14 particle-steps accepted). A configuration whose
    estimate exceeds --max-run-particle-steps is refused naming it, the estimate and the flag."""
    pb, C = svc.pb, codes()
    s = new_server(tmp, servers, extra=["--max-run-particle-steps", "1000"])
    d = expect_error(C.INVALID_ARGUMENT, svc.submit, s, svc.small_spec("costly", configs=1),
                     contains=("costly/c0", "--max-run-particle-steps"))
    print(f"  {d}")
    # The default ceiling (1e12) refuses a run of about 1e14 ...
    s2 = new_server(tmp, servers, name="default", data_dir=os.path.join(tmp, "d2"))
    spec = pb.CampaignSpec(name="huge", packing_seeds=[1])
    svc.configuration(spec, "long", preset="paper", fidelity__time_step=1e-7, box__length=3.0, box__height=1.0,
                      particles__size="small")
    expect_error(C.INVALID_ARGUMENT, svc.submit, s2, spec, contains=("long", "--max-run-particle-steps"))
    # ... and takes the ordinary one.
    assert submit(s2, svc.small_spec("ordinary", configs=1)).created


def test_unauthenticated_log_rate_limited(tmp, servers):
    """Finding: every unauthenticated call wrote a log line, without limit. 200 calls with a bad
    token write fewer than 20 lines."""
    pb, C = svc.pb, codes()
    s = new_server(tmp, servers, client_token=CLIENT, worker_token=WORKER)
    before = len(s.log().splitlines())
    for k in range(200):
        expect_error(C.UNAUTHENTICATED, s.campaigns.ListCampaigns, pb.ListCampaignsRequest(),
                     metadata=[("authorization", f"Bearer wrong-{k}")])
    time.sleep(0.3)
    added = len(s.log().splitlines()) - before
    print(f"  200 refused calls: {added} log lines")
    assert added < 20, s.log()[-3000:]


if __name__ == "__main__":
    harness.main(svc.flags, setup=svc.setup, fixture=svc.fixture)
