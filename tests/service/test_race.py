"""Four fake-worker processes race over 200 shear runs (100 configurations x 2 seeds, sharing 2
packings): every job completed exactly once, no run held by two workers at the same time, the
server accepts one Complete per run. Some leases are released and some completes repeated on
purpose, to give the races something to get wrong."""
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)
import svc  # noqa: E402
from svc import new_server, submit  # noqa: E402


def worker_main(address, name, out_path, deadline_s):
    """One fake worker process: lease -> (download packing) -> heartbeat -> complete, until the
    campaign is drained. Records (run_id, event, monotonic time) lines."""
    pb, grpc = svc.pb, svc.grpc
    ch = grpc.insecure_channel(address)
    stub = svc.rpc.WorkerServiceStub(ch)

    class S:
        workers = stub

        @staticmethod
        def worker_md():
            return []

    w = svc.FakeWorker(S, name)
    log = open(out_path, "w")
    deadline = time.monotonic() + deadline_s
    idle = 0
    n = 0
    while time.monotonic() < deadline and idle < 40:
        l = w.lease()
        t_leased = time.monotonic()
        if not l.granted:
            idle += 1
            time.sleep(0.05)
            continue
        idle = 0
        n += 1
        rid = l.job.run_id
        if l.job.kind == pb.JOB_KIND_SHEAR:
            w.download_packing(l)
        w.heartbeat(l, pb.Progress(phase="shearing", steps=n))
        if n % 9 == 0:  # give some runs back: another worker must take them over
            t_end = time.monotonic()
            w.release(l)
            log.write(json.dumps([rid, "released", t_leased, t_end, l.lease_id]) + "\n")
            continue
        t_end = time.monotonic()
        r = w.complete(l)
        assert r.accepted
        log.write(json.dumps([rid, "completed", t_leased, t_end, l.lease_id]) + "\n")
        if n % 7 == 0:  # a duplicate Complete is acknowledged as already stored, never stored twice
            try:
                again = w.complete(l)
                if not again.already_stored:
                    log.write(json.dumps([rid, "DUPLICATE-ACCEPTED", 0, 0, l.lease_id]) + "\n")
            except grpc.RpcError as e:
                assert e.code() == grpc.StatusCode.ABORTED, e
        log.flush()
    log.close()
    ch.close()


def test_four_workers_200_jobs(tmp, servers):
    pb = svc.pb
    s = new_server(tmp, servers)
    spec = pb.CampaignSpec(name="race", packing_seeds=[11, 12])
    for i in range(100):
        svc.configuration(spec, f"race/{i:03d}", pressure=1000.0 + 10.0 * i)
    c = submit(s, spec).campaign
    assert c.shear_runs.total == 200 and c.packings.total == 2
    procs, logs = [], []
    t0 = time.monotonic()
    for k in range(4):
        out = os.path.join(tmp, f"worker{k}.log")
        logs.append(out)
        procs.append(subprocess.Popen([sys.executable, os.path.abspath(__file__), "--server", svc.ARGS.server,
                                       "--stubs", svc.ARGS.stubs, "--worker-mode", s.address, f"w{k}", out]))
    try:
        for p in procs:
            p.wait(timeout=90)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    elapsed = time.monotonic() - t0
    assert all(p.returncode == 0 for p in procs), [p.returncode for p in procs]
    events = []
    for k, path in enumerate(logs):
        for line in open(path):
            rid, what, t_a, t_b, lease = json.loads(line)
            events.append((rid, what, t_a, t_b, lease, f"w{k}"))
    assert not [e for e in events if e[1] == "DUPLICATE-ACCEPTED"]
    completed = [e for e in events if e[1] == "completed"]
    ids = [e[0] for e in completed]
    assert len(ids) == 202 and len(set(ids)) == 202, (len(ids), len(set(ids)))
    per_worker = {f"w{k}": sum(1 for e in completed if e[5] == f"w{k}") for k in range(4)}
    print(f"  {len(events)} leases in {elapsed:.1f} s over 4 workers: {per_worker}; "
          f"{sum(1 for e in events if e[1] == 'released')} released and taken over")
    # No run held by two workers at once: per run, the lease windows never overlap.
    by_run = {}
    for e in events:
        by_run.setdefault(e[0], []).append(e)
    for rid, evs in by_run.items():
        evs.sort(key=lambda e: e[2])
        assert len({e[4] for e in evs}) == len(evs), f"lease id reused for {rid}"
        for a, b in zip(evs, evs[1:]):
            assert a[3] <= b[2], f"run {rid}: lease of {a[5]} [{a[2]}, {a[3]}] overlaps {b[5]} [{b[2]}, {b[3]}]"
            assert a[1] == "released", f"run {rid} leased again after it completed"
    # The server's view: every run succeeded once, by the worker that completed it.
    cc = svc.get_campaign(s, c.id)
    assert cc.state == pb.CAMPAIGN_STATE_DONE and cc.shear_runs.succeeded == 200 and cc.packings.succeeded == 2, cc
    who = {e[0]: e[5] for e in completed}
    for r in svc.all_runs(s, c.id):
        assert r.state == pb.RUN_STATE_SUCCEEDED and r.result.worker == who[r.id], r
        released = sum(1 for e in by_run[r.id] if e[1] == "released")
        assert r.attempts == 1, (r.id, r.attempts, released)  # releases do not count
    assert len(os.listdir(os.path.join(s.data_dir, "artifacts"))) == 202


if __name__ == "__main__":
    if "--worker-mode" in sys.argv:
        i = sys.argv.index("--worker-mode")
        address, name, out = sys.argv[i + 1:i + 4]
        del sys.argv[i:i + 4]
        svc.parse_args()
        worker_main(address, name, out, 80)
        sys.exit(0)
    harness.main(svc.flags, setup=svc.setup, fixture=svc.fixture)
