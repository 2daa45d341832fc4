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

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)
import svc  # noqa: E402
from svc import FakeWorker, new_server, submit  # noqa: E402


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


def downgrade_to_v1(data_dir, keep=()):
    """Makes the data directory look like a schema-1 database: shear results without the events
    before and during shearing (except the runs in `keep`), user_version 1. Returns the run ids
    whose split was taken out."""
    import sqlite3
    pb = svc.pb
    db = sqlite3.connect(os.path.join(data_dir, "rubble.sqlite3"))
    stripped = []
    try:
        rows = db.execute("SELECT id, result_pb FROM runs WHERE kind = ? AND state = ? AND result_pb IS NOT NULL",
                          (pb.JOB_KIND_SHEAR, pb.RUN_STATE_SUCCEEDED)).fetchall()
        for rid, blob in rows:
            if rid in keep:
                continue
            r = pb.RunResult.FromString(blob)
            r.ClearField("breakage_events_before_shearing")
            r.ClearField("breakage_events_during_shearing")
            db.execute("UPDATE runs SET result_pb = ? WHERE id = ?", (r.SerializeToString(), rid))
            stripped.append(rid)
        db.execute("PRAGMA user_version = 1")
        db.commit()
    finally:
        db.close()
    return stripped


SCHEMA = 4  # service/src/store.hpp kSchemaVersion


def user_version(data_dir):
    import sqlite3
    db = sqlite3.connect(os.path.join(data_dir, "rubble.sqlite3"))
    try:
        return db.execute("PRAGMA user_version").fetchone()[0]
    finally:
        db.close()


def test_schema_migration(tmp, servers):
    """A schema-1 database (results without the breakage split) is migrated to 2 at start: a run
    whose file cannot give the split (these fake artifacts are not HDF5) keeps it unset, and the
    analysis leaves it out of those two statistics only. A database newer than the server is
    refused. (The split read back from real HDF5 files: tests/e2e/test_report.py.)"""
    pb = svc.pb
    s = new_server(tmp, servers)
    spec = pb.CampaignSpec(name="migrate", packing_seeds=[1, 2, 3])
    svc.configuration(spec, "broken", pressure=5000.0, cohesion=1e5)
    c = submit(s, spec).campaign
    FakeWorker(s).drain(timeout=60)
    shear = svc.all_runs(s, c.id, kind=pb.JOB_KIND_SHEAR)
    assert len(shear) == 3 and all(r.result.HasField("breakage_events_before_shearing") for r in shear)
    assert s.stop() == 0
    assert user_version(s.data_dir) == SCHEMA
    kept = shear[0].id
    stripped = downgrade_to_v1(s.data_dir, keep={kept})
    assert len(stripped) == 2

    s.start()
    assert user_version(s.data_dir) == SCHEMA
    assert "schema 1 -> 2" in s.stderr() and "2 unknown" in s.stderr(), s.stderr()
    for r in svc.all_runs(s, c.id, kind=pb.JOB_KIND_SHEAR):
        assert r.result.HasField("breakage_events_before_shearing") == (r.id == kept), r
        assert r.result.HasField("breakage_events_during_shearing") == (r.id == kept), r
        assert r.result.breakage_events == svc.BREAKAGE_BEFORE + svc.BREAKAGE_DURING
    a = s.campaigns.GetAnalysis(pb.GetAnalysisRequest(id=c.id), metadata=s.client_md())
    x = a.configurations[0]
    assert x.succeeded == 3 and x.breakage_events.n == 3, x
    assert x.breakage_events_before_shearing.n == 1 and x.breakage_events_before_shearing.mean == svc.BREAKAGE_BEFORE
    assert x.breakage_events_during_shearing.n == 1 and x.breakage_events_during_shearing.mean == svc.BREAKAGE_DURING
    # Started again: nothing more to migrate.
    assert s.stop() == 0
    s.start()
    assert "schema 1 -> 2" not in s.stderr(), s.stderr()
    assert s.stop() == 0

    import sqlite3
    db = sqlite3.connect(os.path.join(s.data_dir, "rubble.sqlite3"))
    db.execute(f"PRAGMA user_version = {SCHEMA + 1}")
    db.commit()
    db.close()
    p = subprocess.run([svc.ARGS.server, "--listen", "127.0.0.1:0", "--data-dir", s.data_dir], capture_output=True,
                       text=True, timeout=20)
    assert p.returncode == 1 and f"database schema version {SCHEMA + 1} is newer than this server's ({SCHEMA})" in p.stderr, p.stderr


if __name__ == "__main__":
    harness.main(svc.flags, setup=svc.setup, fixture=svc.fixture)
