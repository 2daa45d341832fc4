"""kill -9 of the server mid-campaign, restart on the same data directory: every acknowledged
submission and completed result is still there (with its artifact), leases survive or expire,
and the campaign then completes. Also: a clean SIGTERM exits 0, and a second server on the same
data directory is refused."""
import hashlib
import os
import subprocess
import sys
import threading
import time

import svc
from svc import FakeWorker, new_server, submit


def test_kill9_and_restart(tmp, servers):
    pb, grpc = svc.pb, svc.grpc
    s = new_server(tmp, servers, lease_seconds=30)
    acknowledged = []
    for k in range(3):
        acknowledged.append(submit(s, svc.small_spec(f"crash{k}", configs=10, seeds=(1, 2),
                                                     pressures=[1000.0 * (k * 10 + i + 1) for i in range(10)])).campaign)
    w = FakeWorker(s, "before")
    done = {}
    for _ in range(15):
        l = w.lease()
        assert l.granted
        data = svc.artifact_for(l.job)
        if l.job.kind == pb.JOB_KIND_SHEAR:
            w.download_packing(l)
        assert w.complete(l, data=data).accepted
        done[l.job.run_id] = hashlib.sha256(data).hexdigest()
    held = w.lease()  # running at the crash
    assert held.granted
    # Submissions racing the kill: those acknowledged must survive.
    racing, stop = [], threading.Event()

    def submitter():
        k = 0
        while not stop.is_set():
            try:
                r = submit(s, svc.small_spec(f"race{k}", configs=2, seeds=(7,), pressures=[111.0 + k, 222.0 + k]))
                racing.append(r.campaign.id)
            except grpc.RpcError:
                return
            except ValueError:  # channel closed under us
                return
            k += 1

    t = threading.Thread(target=submitter)
    t.start()
    time.sleep(0.3)
    s.kill9()
    stop.set()
    t.join(10)
    print(f"  killed with {len(done)} results, 1 running lease, {len(racing)} racing submissions acknowledged")

    s.start()
    for c in acknowledged:
        cc = svc.get_campaign(s, c.id)
        assert cc.name == c.name and cc.shear_runs.total == 20, cc
    for cid in racing:
        assert svc.get_campaign(s, cid).shear_runs.total == 2
    for rid, sha in done.items():
        r = svc.get_run(s, rid)
        assert r.state == pb.RUN_STATE_SUCCEEDED and r.result.artifact_sha256 == sha, r
        data, _ = svc.download_artifact(s, rid)
        assert hashlib.sha256(data).hexdigest() == sha
    r = svc.get_run(s, held.job.run_id)
    assert r.state == pb.RUN_STATE_RUNNING  # the lease survived the restart ...
    w2 = FakeWorker(s, "after")
    w2.heartbeat(held)  # ... and is still current for its worker
    assert w2.complete(held).accepted
    assert not [f for f in os.listdir(os.path.join(s.data_dir, "artifacts")) if f.endswith(".tmp")]
    w2.drain(timeout=60)
    for c in acknowledged:
        cc = svc.get_campaign(s, c.id)
        assert cc.state == pb.CAMPAIGN_STATE_DONE and cc.shear_runs.succeeded == 20, cc
    assert s.stop() == 0


def test_lease_expires_across_restart(tmp, servers):
    pb = svc.pb
    s = new_server(tmp, servers, lease_seconds=2)
    submit(s, svc.small_spec("exp", configs=1, seeds=(1,)))
    l = FakeWorker(s).lease()
    s.kill9()
    time.sleep(2.5)
    s.start()
    # The server requeues the expired lease on its own (sweeper) or at the next Lease.
    l2 = svc.wait_for(lambda: (lambda x: x if x.granted else None)(FakeWorker(s, "new").lease()), 5, 0.1, "requeue")
    assert l2.job.run_id == l.job.run_id and l2.job.attempt == 2


def test_sigterm_and_single_server(tmp, servers):
    s = new_server(tmp, servers)
    submit(s, svc.small_spec("one"))
    p = subprocess.run([svc.ARGS.server, "--listen", "127.0.0.1:0", "--data-dir", s.data_dir], capture_output=True,
                       text=True, timeout=20)
    assert p.returncode != 0 and "in use by another rubble-server" in p.stderr, p.stderr
    # A long watch does not hold up the shutdown.
    stream = s.campaigns.WatchCampaign(svc.pb.WatchCampaignRequest(
        id=s.campaigns.ListCampaigns(svc.pb.ListCampaignsRequest()).campaigns[0].id, interval_ms=60000))
    next(stream)
    t0 = time.monotonic()
    proc = s.proc
    s.proc = None
    proc.terminate()
    rc = proc.wait(timeout=10)
    assert rc == 0, rc
    assert time.monotonic() - t0 < 7
    assert "shutting down" in s.stderr()
    s.proc = None
    # The data directory is free again.
    s.start()
    assert len(s.campaigns.ListCampaigns(svc.pb.ListCampaignsRequest()).campaigns) == 1


if __name__ == "__main__":
    svc.parse_args()
    sys.exit(svc.run_tests(globals()))
