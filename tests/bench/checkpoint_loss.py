"""Work lost to killed workers, with and without checkpoints (issue 14; a study, not a test).

A campaign of shear runs of about a minute each (one packing of large blocks in the 0.6 m box,
sheared slowly to 8 cm) on a real rubble-server; one real rubble-worker at a time. For each run, the
worker that takes it is killed with kill -9 at a random moment of the run (uniform over its
expected duration, from the uninterrupted run's wall time), the lease expires, and the next
worker finishes it. Lost work is what the server records (Run.lost_steps: the steps the killed
attempt had reported beyond the step the next attempt started from), in steps and in seconds of
this machine. Done twice: --checkpoint-minutes 0 (none) and a checkpoint every
CHECKPOINT_SECONDS (the default is 10 minutes on runs of hours; here the interval is scaled with
the runs, so the ratio interval / run length is what carries over).

    /usr/bin/python3 tests/bench/checkpoint_loss.py --server build/rubble-server \\
        --worker build/rubble-worker --stubs build/proto/python [--kills 10] [--seed 1]
"""
import argparse
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "service"))
import svc  # noqa: E402

CHECKPOINT_SECONDS = 6.0


def spec(name, runs):
    pb = svc.pb
    s = pb.CampaignSpec(name=name, packing_seeds=[1])
    for i in range(runs):
        c = svc.configuration(s, f"{name}/c{i}", pressure=5000.0 + 500.0 * i, cohesion=250e3)
        c.parameters.fidelity.max_shear_displacement = 0.08
        c.parameters.fidelity.shear_rate = 0.002
    return s


def worker(tmp, server, name, minutes, *extra):
    proc, log, _ = svc.start_worker(tmp, server, name, "--checkpoint-minutes", str(minutes), *extra)
    return proc, log


def shear_runs(server, cid):
    return [r for r in svc.all_runs(server, cid) if r.kind == svc.pb.JOB_KIND_SHEAR]


def study(tmp, label, minutes, kills, rng, run_wall):
    """Kills a worker at a random moment of a shear run, `kills` times; the runs are finished by
    the next workers. Returns the runs, the kills made, the mean step rate and the wall time."""
    d = os.path.join(tmp, label)
    os.makedirs(d)
    s = svc.Server(d, lease_seconds=2, max_attempts=20).start()
    try:
        cid = svc.submit(s, spec(label, kills)).campaign.id
        made = 0
        t_start = time.monotonic()
        while made < kills:
            w, _ = worker(d, s, f"w{made}", minutes)
            # Wait until it is on a shear run (the first worker makes the packing first), then kill
            # it after a random part of a run's wall time.
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline and w.poll() is None:
                if any(r.state == svc.pb.RUN_STATE_RUNNING for r in shear_runs(s, cid)):
                    break
                time.sleep(0.05)
            else:
                raise SystemExit(f"worker w{made} found no shear run to be killed on")
            time.sleep(rng.uniform(0.0, run_wall))
            w.send_signal(signal.SIGKILL)
            w.wait()
            made += 1
        w, _ = worker(d, s, "drain", minutes, "--until-drained")
        w.wait(1800)
        total = time.monotonic() - t_start
        runs = [svc.get_run(s, r.id) for r in shear_runs(s, cid)]
        assert all(r.state == svc.pb.RUN_STATE_SUCCEEDED for r in runs), [svc.pb.RunState.Name(r.state) for r in runs]
        rate = statistics.mean(r.result.steps / max(r.result.wall_time, 1e-9) for r in runs)
        return runs, made, rate, total
    finally:
        s.stop()


def main():
    p = argparse.ArgumentParser()
    svc.flags(p)
    p.add_argument("--worker", required=True)
    p.add_argument("--kills", type=int, default=10)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    svc.setup(args)
    rng = random.Random(args.seed)
    tmp = tempfile.mkdtemp(prefix="rubble-checkpoint-loss-")
    # The uninterrupted run's wall time: one run, one worker.
    s = svc.Server(tmp, name="probe").start()
    try:
        cid = svc.submit(s, spec("probe", 1)).campaign.id
        w, log = worker(tmp, s, "probe", 0, "--until-drained")
        w.wait(600)
        r = svc.get_run(s, shear_runs(s, cid)[0].id)
        run_wall, run_steps = r.result.wall_time, r.result.steps
    finally:
        s.stop()
    print(f"one run uninterrupted: {run_wall:.1f} s, {run_steps} steps; checkpoints every {CHECKPOINT_SECONDS} s "
          f"({CHECKPOINT_SECONDS / run_wall:.1%} of a run)", flush=True)
    rows = []
    for label, minutes in (("none", 0), ("checkpoints", CHECKPOINT_SECONDS / 60.0)):
        runs, made, rate, total = study(tmp, label, minutes, args.kills, rng, run_wall)
        lost = sum(r.lost_steps for r in runs)
        mean_lost = lost / made
        resumed = sum(1 for r in runs if r.resumed_steps > 0)
        rows.append((label, mean_lost, mean_lost / rate, resumed, len(runs)))
        print(f"{label:12} {made} kills: mean lost {mean_lost:.0f} steps = {mean_lost / rate:.2f} s "
              f"({mean_lost / run_steps:.1%} of a run); runs resumed from a checkpoint: {resumed} of {len(runs)}; "
              f"campaign {total:.0f} s", flush=True)
    print("\n| checkpoints | mean work lost per kill | as a share of a run | runs resumed |")
    print("| --- | --- | --- | --- |")
    for label, mean_lost, seconds, resumed, n in rows:
        print(f"| {label} | {mean_lost:.0f} steps ({seconds:.2f} s) | {mean_lost / run_steps:.1%} | {resumed} of {n} |")


if __name__ == "__main__":
    main()
