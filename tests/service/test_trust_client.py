"""Issue 12 («8», trust a week-long campaign): the client and worker findings, with the real
`rubble` and `rubble-worker` binaries against a real rubble-server on loopback (the server-side
findings: test_trust_server.py).

    /usr/bin/python3 tests/service/test_trust_client.py --server build/rubble-server \\
        --client build/rubble --worker build/rubble-worker --stubs build/proto/python [-k TEST ...]
"""
import glob
import os
import sqlite3
import stat
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)
import svc  # noqa: E402
from svc import FakeWorker, new_server, submit  # noqa: E402


def flags(p):
    svc.flags(p)
    p.add_argument("--client", required=True, help="the rubble binary")
    p.add_argument("--worker", required=True, help="the rubble-worker binary")


def rubble(server, *args, timeout=30, token_file=None):
    """Runs `rubble --server ADDR ARGS`; returns the CompletedProcess (bytes: output is checked raw)."""
    cmd = [svc.ARGS.client, "--server", server.address]
    if token_file:
        cmd += ["--token-file", token_file]
    try:
        return subprocess.run(cmd + list(args), capture_output=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"`rubble {' '.join(args)}` did not finish within {timeout} s")


def text(p):
    return (p.stdout + p.stderr).decode(errors="replace")


def quick_spec(name, configs=1, seeds=(1,)):
    """A campaign whose runs take about 2 s of a real worker (a 0.3 x 0.15 m box of large blocks,
    short vibration, smoke preset, 5 mm of shear)."""
    pb = svc.pb
    spec = pb.CampaignSpec(name=name, packing_seeds=list(seeds))
    for i in range(configs):
        c = svc.configuration(spec, f"{name}/c{i}", pressure=4000.0 + 1000.0 * i)
        c.parameters.box.length = 0.3
        c.parameters.box.height = 0.15
        c.parameters.packing.vibration_time = 0.1
        c.parameters.fidelity.max_shear_displacement = 0.005
    return spec


start_worker = svc.start_worker


def stop_process(proc):
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def test_worker_keeps_result_on_storage_fault(tmp, servers):
    """Finding: a server that cannot store an upload makes the worker throw the simulation away
    (three attempts later the run is FAILED for good). A real rubble-worker facing an unwritable
    artifacts directory keeps its result and its lease, retries, and succeeds once storage is
    back, with no attempt counted."""
    pb = svc.pb
    s = new_server(tmp, servers, lease_seconds=10)
    c = submit(s, quick_spec("disk")).campaign
    packing = [r for r in svc.all_runs(s, c.id) if r.kind == pb.JOB_KIND_PACKING][0]
    undo = svc.make_unwritable(os.path.join(s.data_dir, "artifacts"))
    proc, log, work = start_worker(tmp, s, "w1", "--until-drained")
    try:
        try:
            svc.wait_for(lambda: glob.glob(os.path.join(work, "**", "*.h5"), recursive=True), 60, 0.1,
                         "the worker's result file")
            t_end = time.monotonic() + 4.0  # the first upload and at least one retry (1 s backoff)
            while time.monotonic() < t_end:
                r = svc.get_run(s, packing.id)
                assert r.state == pb.RUN_STATE_RUNNING and r.attempts == 1 and not r.error, r
                assert proc.poll() is None, f"the worker exited {proc.returncode}: {open(log).read()[-2000:]}"
                time.sleep(0.2)
            kept = glob.glob(os.path.join(work, "**", "*.h5"), recursive=True)
            assert kept, f"the worker deleted its result: {open(log).read()[-2000:]}"
            print(f"  during the fault: run RUNNING, attempt 1, the worker keeps {os.path.basename(kept[0])}")
        finally:
            undo()
        wait_worker_done(proc, log)
    finally:
        stop_process(proc)
    for r in svc.all_runs(s, c.id):
        assert r.state == pb.RUN_STATE_SUCCEEDED and r.attempts == 1, r
    assert "failed" not in [e.event for e in svc.get_run(s, packing.id).history]


def wait_worker_done(proc, log, timeout=60):
    """The worker ends by itself within `timeout` s, with status 0."""
    try:
        rc = proc.wait(timeout)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"the worker did not finish: {open(log).read()[-2000:]}")
    assert rc == 0, (rc, open(log).read()[-2000:])


def test_worker_waits_when_server_busy(tmp, servers):
    """Finding (starvation, the worker's side): at the stream limit the server answers
    RESOURCE_EXHAUSTED; a real rubble-worker keeps its result and its lease and retries until
    the server has room, with no attempt counted."""
    pb = svc.pb
    s = new_server(tmp, servers, lease_seconds=10, extra=["--max-streams", "1", "--max-streams-per-caller", "1"])
    c = submit(s, quick_spec("busy")).campaign
    packing = [r for r in svc.all_runs(s, c.id) if r.kind == pb.JOB_KIND_PACKING][0]
    watch = s.campaigns.WatchCampaign(pb.WatchCampaignRequest(id=c.id, interval_ms=200), timeout=120)
    next(watch)  # holds the only stream
    proc, log, work = start_worker(tmp, s, "w1", "--until-drained")
    try:
        try:
            svc.wait_for(lambda: glob.glob(os.path.join(work, "**", "*.h5"), recursive=True), 60, 0.1,
                         "the worker's result file")
            t_end = time.monotonic() + 3.0
            while time.monotonic() < t_end:
                r = svc.get_run(s, packing.id)
                assert r.state == pb.RUN_STATE_RUNNING and r.attempts == 1 and not r.error, r
                assert proc.poll() is None, f"the worker exited {proc.returncode}: {open(log).read()[-2000:]}"
                time.sleep(0.2)
        finally:
            watch.cancel()
        wait_worker_done(proc, log)
    finally:
        stop_process(proc)
    for r in svc.all_runs(s, c.id):
        assert r.state == pb.RUN_STATE_SUCCEEDED and r.attempts == 1, r


def test_rubble_retry(tmp, servers):
    """Finding: no explicit way to requeue FAILED runs. `rubble retry --run ID | --campaign ID`
    requeues them (exit 0, says how many); neither or both: exit 2; unknown: exit 3; a run that
    did not fail: exit 1 with the server's message."""
    pb = svc.pb
    s = new_server(tmp, servers)
    c = submit(s, svc.small_spec("retry", configs=1, seeds=(1,))).campaign
    w = FakeWorker(s, "w")
    lp = w.lease()
    assert w.fail(lp, "simulated crash", retryable=False).state == pb.RUN_STATE_FAILED
    p = rubble(s, "retry", "--run", lp.job.run_id)
    print(f"  retry --run: exit {p.returncode}: {text(p).strip()[:200]}")
    assert p.returncode == 0, text(p)
    assert "1" in p.stdout.decode() and lp.job.run_id[:8] in p.stdout.decode(), text(p)
    assert svc.get_run(s, lp.job.run_id).state == pb.RUN_STATE_QUEUED
    assert rubble(s, "retry").returncode == 2
    assert rubble(s, "retry", "--run", lp.job.run_id, "--campaign", c.id).returncode == 2
    p = rubble(s, "retry", "--run", "0" * 32)
    assert p.returncode == 3, (p.returncode, text(p))
    p = rubble(s, "retry", "--run", lp.job.run_id)  # QUEUED now
    assert p.returncode == 1 and "queued" in text(p).lower(), (p.returncode, text(p))
    s.campaigns.CancelCampaign(pb.CancelCampaignRequest(id=c.id))
    p = rubble(s, "retry", "--campaign", c.id)
    assert p.returncode == 0 and "2" in p.stdout.decode(), (p.returncode, text(p))
    assert svc.get_campaign(s, c.id).state == pb.CAMPAIGN_STATE_ACTIVE
    assert len(w.drain(timeout=30)) == 2


def test_fetch_never_replaces(tmp, servers):
    """Finding: `rubble fetch RUN -o PATH` replaced whatever was at PATH (a file, a symlink, a
    device node as root), and a directory target said "internal error". An existing file needs
    --force; a symlink, directory, device or FIFO is never replaced (exit 2, naming it)."""
    s = new_server(tmp, servers)
    submit(s, svc.small_spec("fetch", configs=1, seeds=(1,)))
    w = FakeWorker(s, "w")
    l = w.lease()
    assert w.complete(l).accepted
    data = svc.artifact_for(l.job)
    rid = l.job.run_id
    out = os.path.join(tmp, "out")
    os.makedirs(out)

    path = os.path.join(out, "new.h5")
    p = rubble(s, "fetch", rid, "-o", path)
    assert p.returncode == 0 and open(path, "rb").read() == data, text(p)

    existing = os.path.join(out, "existing.h5")
    with open(existing, "wb") as f:
        f.write(b"precious")
    p = rubble(s, "fetch", rid, "-o", existing)
    print(f"  existing file: exit {p.returncode}: {text(p).strip()[:160]}")
    assert p.returncode == 2 and "exists" in text(p) and "--force" in text(p), (p.returncode, text(p))
    assert open(existing, "rb").read() == b"precious"
    p = rubble(s, "fetch", rid, "-o", existing, "--force")
    assert p.returncode == 0 and open(existing, "rb").read() == data, (p.returncode, text(p))

    target = os.path.join(out, "target")
    with open(target, "wb") as f:
        f.write(b"target of a link")
    link = os.path.join(out, "link.h5")
    os.symlink(target, link)
    devlink = os.path.join(out, "devnull.h5")
    os.symlink("/dev/null", devlink)
    directory = os.path.join(out, "dir.h5")
    os.makedirs(directory)
    fifo = os.path.join(out, "fifo.h5")
    os.mkfifo(fifo)
    device = os.path.join(out, "device.h5")
    try:
        os.mknod(device, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
    except OSError:
        device = None
    cases = [("symlink", link), ("symlink to /dev/null", devlink), ("directory", directory), ("FIFO", fifo)]
    if device:
        cases.append(("device", device))
    for what, target_path in cases:
        for force in ((), ("--force",)):
            p = rubble(s, "fetch", rid, "-o", target_path, *force, timeout=15)
            print(f"  {what} {' '.join(force)}: exit {p.returncode}: {text(p).strip()[:160]}")
            assert p.returncode == 2, (what, force, p.returncode, text(p))
            assert "internal error" not in text(p).lower(), text(p)
    assert os.path.islink(link) and open(target, "rb").read() == b"target of a link"
    assert os.path.islink(devlink) and stat.S_ISCHR(os.stat("/dev/null").st_mode)
    assert os.path.isdir(directory) and not os.listdir(directory)
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    if device:
        assert stat.S_ISCHR(os.lstat(device).st_mode)
    leftovers = sorted(set(os.listdir(out)) - {"new.h5", "existing.h5", "target", "link.h5", "devnull.h5", "dir.h5",
                                                 "fifo.h5", "device.h5"})
    assert not leftovers, leftovers


def test_output_escapes_control_characters(tmp, servers):
    """Finding: `rubble status` and `runs` printed raw terminal escapes from names and errors.
    Everything from the server is printed with control bytes escaped (\\xNN). (The names are
    put into the database directly, as a server before this issue stored them.)"""
    s = new_server(tmp, servers)
    c = submit(s, svc.small_spec("plain", configs=1, seeds=(1,))).campaign
    w = FakeWorker(s, "w")
    lp = w.lease()
    w.fail(lp, "boom \x1b[2J\x07 cleared your screen", retryable=False)
    assert s.stop() == 0
    db = sqlite3.connect(os.path.join(s.data_dir, "rubble.sqlite3"))
    db.execute("UPDATE campaigns SET name = ? WHERE id = ?", ("evil\x1b]0;owned\x07\x1b[31m", c.id))
    db.execute("UPDATE campaign_runs SET configuration = ? WHERE campaign_id = ?", ("cfg\x1b[1mbold\r", c.id))
    db.execute("UPDATE configurations SET name = ? WHERE campaign_id = ?", ("cfg\x1b[1mbold\r", c.id))
    db.commit()
    db.close()
    s.start()
    outputs = {}
    for args in (("status",), ("status", c.id), ("runs", "--campaign", c.id), ("runs", "--campaign", c.id,
                                                                                   "--format", "csv")):
        p = rubble(s, *args)
        outputs[args] = p
        assert p.returncode == 0, (args, p.returncode, text(p))
        raw = p.stdout + p.stderr
        bad = sorted(set(b for b in raw if (b < 0x20 and b not in (0x0a,)) or b == 0x7f))
        print(f"  rubble {' '.join(args)}: control bytes {[hex(b) for b in bad]}")
        assert not bad, (args, raw[:1000])
    # The escapes are there (hex digits in either case), in place of the bytes.
    for args, p in outputs.items():
        assert b"\\x1b" in p.stdout.lower(), (args, p.stdout[:1000])


def test_token_file_with_line_break(tmp, servers):
    """Finding: a token file with a line break inside made `rubble` and `rubble-worker` abort
    inside gRPC (SIGABRT). Both exit 2 with a message naming the file."""
    s = new_server(tmp, servers)
    bad = os.path.join(tmp, "bad.token")
    with open(bad, "w") as f:
        f.write("first-half\nsecond-half\n")
    p = rubble(s, "status", token_file=bad)
    print(f"  rubble: exit {p.returncode}: {text(p).strip()[:160]}")
    assert p.returncode == 2 and bad in text(p), (p.returncode, text(p))
    try:
        p = subprocess.run([svc.ARGS.worker, "--server", s.address, "--token-file", bad, "--work-dir",
                            os.path.join(tmp, "wk"), "--give-up-seconds", "5"], capture_output=True, timeout=30)
    except subprocess.TimeoutExpired:
        raise AssertionError("rubble-worker kept running with a bad token file")
    print(f"  rubble-worker: exit {p.returncode}: {text(p).strip()[:160]}")
    assert p.returncode == 2 and bad in text(p), (p.returncode, text(p))


def test_worker_name_checked(tmp, servers):
    """Finding: control characters in worker names (they went into logs and results). The worker
    checks its own name at start: at most 200 bytes, no control characters, else exit 2."""
    s = new_server(tmp, servers)
    for name in ("w\x1b[31m", "w\nforged", "w" * 201):
        try:
            p = subprocess.run([svc.ARGS.worker, "--server", s.address, "--name", name, "--work-dir",
                                os.path.join(tmp, "wk"), "--until-drained", "--poll-seconds", "0.1"],
                               capture_output=True, timeout=30)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"rubble-worker --name {name!r} kept running")
        print(f"  --name {name[:20]!r}: exit {p.returncode}: {text(p).strip()[:120]!r}")
        assert p.returncode == 2, (name, p.returncode, text(p))


if __name__ == "__main__":
    harness.main(flags, setup=svc.setup, fixture=svc.fixture)
