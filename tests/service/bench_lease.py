"""Benchmark of rubble-server (run by hand, not a ctest test):

  /usr/bin/python3 tests/service/bench_lease.py --server build/rubble-server --stubs build/proto/python

Prints `bench ...` lines:
  * lease -> complete round trips per second with trivial jobs (1 and 4 client processes);
  * submission time of a 395-run campaign (79 configurations x 5 packing seeds);
  * server RSS (VmRSS) with 10000 queued runs.
The Python client is part of what is measured (it is slower than the server per call).
"""
import hashlib
import sys
import tempfile
import time

import svc


def rss_kib(pid):
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


def bench_worker(address, name, go_file):
    """A worker process: waits for go_file, then leases and completes until drained."""
    import os
    pb, grpc = svc.pb, svc.grpc
    ch = grpc.insecure_channel(address)

    class S:
        workers = svc.rpc.WorkerServiceStub(ch)

        @staticmethod
        def worker_md():
            return []

    ww = svc.FakeWorker(S, name)
    data = b"x" * 64
    sha = hashlib.sha256(data).hexdigest()
    while not os.path.exists(go_file):
        time.sleep(0.005)
    n = 0
    while True:
        l = ww.lease([pb.JOB_KIND_SHEAR])
        if not l.granted:
            break
        r = pb.RunResult(artifact_size=len(data), artifact_sha256=sha)
        assert ww.complete(l, data=data, result=r).accepted
        n += 1
    print(n)


def round_trips(s, tmp, spec_name, n_configs, procs, offset):
    """Lease -> complete of n_configs trivial shear runs by `procs` client processes."""
    import os
    import subprocess
    pb = svc.pb
    spec = pb.CampaignSpec(name=spec_name, packing_seeds=[1])
    for i in range(n_configs):
        svc.configuration(spec, f"{spec_name}/{i}", pressure=100.0 + i + offset)
    svc.submit(s, spec)
    w = svc.FakeWorker(s, "bench")
    lp = w.lease([pb.JOB_KIND_PACKING])
    if lp.granted:  # later rounds share the first round's packing
        assert w.complete(lp).accepted
    go = os.path.join(tmp, f"go-{spec_name}")
    ps = [subprocess.Popen([sys.executable, os.path.abspath(__file__), "--server", svc.ARGS.server, "--stubs",
                            svc.ARGS.stubs, "--bench-worker", s.address, f"b{k}", go], stdout=subprocess.PIPE, text=True)
          for k in range(procs)]
    time.sleep(1.0)  # let the processes import grpc and connect
    t0 = time.perf_counter()
    open(go, "w").close()
    total = sum(int(p.communicate(timeout=300)[0].split()[-1]) for p in ps)
    dt = time.perf_counter() - t0
    assert total == n_configs, total
    return total / dt, dt


def main():
    svc.parse_args()
    pb = svc.pb
    with tempfile.TemporaryDirectory(prefix="rubble-bench-") as tmp:
        s = svc.Server(tmp).start()
        try:
            print(f"bench rss_idle_kib {rss_kib(s.proc.pid)}", flush=True)
            for procs in (1, 4):
                rate, dt = round_trips(s, tmp, f"rt{procs}", 2000, procs, 10000.0 * procs)
                print(f"bench lease_complete_per_s client_processes={procs} {rate:.0f} (2000 jobs in {dt:.2f} s)",
                      flush=True)

            # The reference-sized campaign: 79 configurations x 5 seeds.
            spec = pb.CampaignSpec(name="reference-sized", packing_seeds=[1, 2, 3, 4, 5])
            k = 0
            for size in ("small", "large"):
                for L in (0.6, 1.2, 1.8):
                    for P in (2000.0, 5750.0, 9500.0):
                        for c in (float("inf"), 1e5, 3e5, 1e6, 3e6):
                            if k < 79:
                                svc.configuration(spec, f"ref/{k}", size=size, pressure=P, cohesion=c, box__length=L)
                                k += 1
            t0 = time.perf_counter()
            r = svc.submit(s, spec)
            dt = time.perf_counter() - t0
            print(f"bench submit_395_runs_s {dt:.3f} (new runs {r.new_runs}, packings {r.campaign.packings.total})",
                  flush=True)
            t0 = time.perf_counter()
            svc.submit(s, spec)
            print(f"bench resubmit_395_runs_s {time.perf_counter() - t0:.3f}", flush=True)

            # 10000 queued runs (plus the above), then RSS.
            spec = pb.CampaignSpec(name="ten-thousand", packing_seeds=[1, 2])
            for i in range(5000):
                svc.configuration(spec, f"tt/{i}", pressure=10.0 + i)
            t0 = time.perf_counter()
            r = svc.submit(s, spec)
            dt = time.perf_counter() - t0
            print(f"bench submit_10000_runs_s {dt:.2f} (new runs {r.new_runs})", flush=True)
            t0 = time.perf_counter()
            rr = s.runs.ListRuns(pb.ListRunsRequest(page_size=1000), timeout=60)
            print(f"bench list_runs_1000_s {time.perf_counter() - t0:.3f} (total {rr.total_size})", flush=True)
            t0 = time.perf_counter()
            svc.get_campaign(s, r.campaign.id)
            print(f"bench get_campaign_10000_s {time.perf_counter() - t0:.4f}", flush=True)
            print(f"bench rss_with_10000_queued_kib {rss_kib(s.proc.pid)}", flush=True)
        finally:
            s.stop()


if __name__ == "__main__":
    if "--bench-worker" in sys.argv:
        i = sys.argv.index("--bench-worker")
        args = sys.argv[i + 1:i + 4]
        del sys.argv[i:i + 4]
        svc.parse_args()
        bench_worker(*args)
    else:
        main()
