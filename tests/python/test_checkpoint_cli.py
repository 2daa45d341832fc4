#!/usr/bin/python3
"""Checkpoints of `rubble-sim shear`, as a user meets them (docs/client.md, "Checkpoints").

With real processes and files read back with h5py:
  * SIGTERM (and SIGINT) write a last checkpoint and exit 130 without a run file; `--resume`
    finishes the run on another thread count, and its run file equals the uninterrupted one in
    every dataset and attribute of /series, /breakage, /summary and /snapshots (only wall time,
    host, start, speed, threads and the resume record in /meta differ);
  * `kill -9` while checkpoints are written every 0.2 s leaves a complete checkpoint that
    resumes to the same result (the write is atomic);
  * a checkpoint that cannot be written (no such directory) is a warning, not the end of the run;
  * a checkpoint with a flipped byte, a truncated one, one whose engine_version was changed
    (digest recomputed, so only the version check can refuse it), and a run file with other
    parameters are refused with exit 2 and the reason; --checkpoint-every -1 is refused.

    /usr/bin/python3 tests/python/test_checkpoint_cli.py --sim build/rubble-sim
"""
import atexit
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import h5py

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)

SIM = None
SHARED = None       # directory with the packing and the reference run
REFERENCE_WALL = 0  # s the uninterrupted run took
TIMEOUT = 300

RUN_TOML = """\
[particles]
size = "large"
[breakage]
cohesion = 100e3
[fidelity]
preset = "smoke"
[output]
snapshot_interval = 0.01
"""

def check(condition, message):
    if not condition:
        raise AssertionError(message)


def sim(*args, cwd, check_rc=0):
    r = subprocess.run([SIM, *args], cwd=cwd, capture_output=True, text=True, timeout=TIMEOUT)
    if check_rc is not None:
        check(r.returncode == check_rc, f"rubble-sim {' '.join(args)}: exit {r.returncode}, expected {check_rc}\n"
                                        f"stdout: {r.stdout}\nstderr: {r.stderr}")
    return r


def differences(a_path, b_path):
    """What differs between two run files but the attempt's record in /meta."""
    out = harness.run_file_differences(a_path, b_path)
    with h5py.File(a_path, "r") as a:
        for group in ("series", "breakage", "summary", "snapshots"):
            check(group in a, f"{a_path} has no /{group}")
    return out


def run_until_killed(tmp, sig, after, extra):
    """Starts the shear run with checkpoints, sends `sig` after `after` s; returns (rc, stderr)."""
    p = subprocess.Popen([SIM, "shear", "run.toml", "--packing", os.path.join(SHARED, "packing.h5"), "-o", "cut.h5",
                          "--checkpoint", "ck.h5", *extra], cwd=tmp, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    time.sleep(after)
    p.send_signal(sig)
    out, err = p.communicate(timeout=TIMEOUT)
    return p.returncode, err


def resume_and_compare(tmp, threads, label):
    r = sim("shear", "--resume", "ck.h5", "-o", "resumed.h5", "--threads", str(threads), cwd=tmp)
    check("resumed              from ck.h5 at step" in r.stdout, f"{label}: no resume line in\n{r.stdout}")
    diffs = differences(os.path.join(SHARED, "reference.h5"), os.path.join(tmp, "resumed.h5"))
    check(not diffs, f"{label}: the resumed run file differs from the uninterrupted one:\n  " + "\n  ".join(diffs))
    with h5py.File(os.path.join(tmp, "resumed.h5"), "r") as f:
        steps = int(f["meta"].attrs["resumed_steps"])
        check(steps > 0, f"{label}: /meta resumed_steps is {steps}")
        check(len(f["meta"].attrs["resumed_from"]) == 64, f"{label}: /meta resumed_from is not a SHA-256")
    return steps


def test_sigterm_writes_a_checkpoint_and_resume_equals_the_uninterrupted_run(tmp):
    write_run_toml(tmp)
    for sig, threads in ((signal.SIGTERM, 2), (signal.SIGINT, 1)):
        for f in ("ck.h5", "resumed.h5"):
            if os.path.exists(os.path.join(tmp, f)):
                os.remove(os.path.join(tmp, f))
        rc, err = run_until_killed(tmp, sig, 0.5 * REFERENCE_WALL, ["--checkpoint-every", "0"])
        check(rc == 130, f"{sig.name}: exit {rc}, expected 130; stderr: {err}")
        check("the run's state is in the checkpoint ck.h5" in err, f"{sig.name}: stderr says {err!r}")
        check(not os.path.exists(os.path.join(tmp, "cut.h5")), f"{sig.name}: a run file was written")
        steps = resume_and_compare(tmp, threads, sig.name)
        print(f"  {sig.name} at {0.5 * REFERENCE_WALL:.1f} s: resumed from step {steps} on {threads} threads, "
              "run file identical", flush=True)


def test_kill_9_leaves_a_complete_checkpoint(tmp):
    write_run_toml(tmp)
    rc, err = run_until_killed(tmp, signal.SIGKILL, 0.6 * REFERENCE_WALL, ["--checkpoint-every", "0.2"])
    check(rc == -signal.SIGKILL, f"exit {rc}")
    check(os.path.exists(os.path.join(tmp, "ck.h5")), "no checkpoint after kill -9")
    leftovers = [f for f in os.listdir(tmp) if f.endswith(".tmp")]
    steps = resume_and_compare(tmp, 1, "kill -9")
    print(f"  kill -9 at {0.6 * REFERENCE_WALL:.1f} s: resumed from step {steps}; temporary files left: "
          f"{leftovers or 'none'}", flush=True)


def test_periodic_checkpoints_are_counted(tmp):
    write_run_toml(tmp)
    r = sim("shear", "run.toml", "--packing", os.path.join(SHARED, "packing.h5"), "-o", "run.h5", "--checkpoint",
            "ck.h5", "--checkpoint-every", "0.5", cwd=tmp)
    line = [x for x in r.stdout.splitlines() if "checkpoints" in x]
    check(line, f"no checkpoint line in\n{r.stdout}")
    written = int(line[0].split()[1])
    check(written >= max(1, int(REFERENCE_WALL / 0.5) - 4), f"{written} checkpoints in {REFERENCE_WALL:.1f} s: "
                                                           f"{line[0]}")
    diffs = differences(os.path.join(SHARED, "reference.h5"), os.path.join(tmp, "run.h5"))
    check(not diffs, "checkpointing changed the run: " + ", ".join(diffs))
    print(f"  {line[0].strip()}", flush=True)


def test_a_checkpoint_that_cannot_be_written_does_not_end_the_run(tmp):
    write_run_toml(tmp)
    r = sim("shear", "run.toml", "--packing", os.path.join(SHARED, "packing.h5"), "-o", "run.h5", "--checkpoint",
            os.path.join(tmp, "no-such-directory", "ck.h5"), "--checkpoint-every", "0.2", cwd=tmp)
    check("could not be written" in r.stderr and "the run goes on" in r.stderr, f"no warning: {r.stderr}")
    check("could not be written" in r.stdout, f"the summary does not count the failures: {r.stdout}")
    diffs = differences(os.path.join(SHARED, "reference.h5"), os.path.join(tmp, "run.h5"))
    check(not diffs, "the run changed: " + ", ".join(diffs))
    print(f"  {[x for x in r.stdout.splitlines() if 'checkpoints' in x][0].strip()}", flush=True)


def rewrite_digest(path):
    """Recomputes the SHA-256 of the bytes after the 512-byte user block and writes the header."""
    with open(path, "rb") as f:
        data = f.read()
    digest = hashlib.sha256(data[512:]).hexdigest()
    head = f"rubble-checkpoint sha256 {digest}\n".encode().ljust(512, b"\0")
    with open(path, "r+b") as f:
        f.write(head)


def a_checkpoint(tmp):
    write_run_toml(tmp)
    rc, err = run_until_killed(tmp, signal.SIGTERM, 0.3 * REFERENCE_WALL, ["--checkpoint-every", "0"])
    check(rc == 130, f"exit {rc}: {err}")
    return os.path.join(tmp, "ck.h5")


def refused(tmp, args, parts, label):
    r = sim(*args, cwd=tmp, check_rc=None)
    check(r.returncode == 2, f"{label}: exit {r.returncode}, expected 2; stderr {r.stderr}")
    for part in parts:
        check(part in r.stderr, f"{label}: stderr lacks {part!r}: {r.stderr}")
    check(not os.path.exists(os.path.join(tmp, "out.h5")), f"{label}: a run file was written")
    print(f"  {label}: {r.stderr.strip()}", flush=True)


def test_damaged_foreign_and_mismatched_checkpoints_are_refused(tmp):
    ck = a_checkpoint(tmp)
    good = open(ck, "rb").read()
    # One flipped byte, in the data.
    bad = bytearray(good)
    bad[len(bad) // 2] ^= 0x01
    open(os.path.join(tmp, "flipped.h5"), "wb").write(bad)
    refused(tmp, ["shear", "--resume", "flipped.h5", "-o", "out.h5"], ["checkpoint refused", "damaged or truncated"],
            "one byte flipped")
    open(os.path.join(tmp, "cut.h5"), "wb").write(good[: len(good) * 2 // 3])
    refused(tmp, ["shear", "--resume", "cut.h5", "-o", "out.h5"], ["checkpoint refused", "truncated"], "truncated")
    # Another engine version, with a valid digest: only the version check can refuse it.
    shutil.copy(ck, os.path.join(tmp, "foreign.h5"))
    with h5py.File(os.path.join(tmp, "foreign.h5"), "r+") as f:
        f["meta"].attrs["engine_version"] = "0.0.1-other"
    rewrite_digest(os.path.join(tmp, "foreign.h5"))
    refused(tmp, ["shear", "--resume", "foreign.h5", "-o", "out.h5"], ["written by rubble 0.0.1-other"],
            "another engine version")
    # Other parameters: a run file that is not the checkpoint's run.
    with open(os.path.join(tmp, "other.toml"), "w") as f:
        f.write(RUN_TOML + "[loading]\npressure = 22060\n")
    refused(tmp, ["shear", "other.toml", "--resume", "ck.h5", "-o", "out.h5"],
            ["other parameters", "confining_pressure"], "a run file with other parameters")
    refused(tmp, ["shear", "run.toml", "-o", "out.h5", "--checkpoint", "x.h5", "--checkpoint-every", "-1"],
            ["--checkpoint-every", "-1"], "a negative interval")
    # The good checkpoint still resumes with its own run file.
    r = sim("shear", "run.toml", "--resume", "ck.h5", "-o", "ok.h5", cwd=tmp)
    check("resumed" in r.stdout, r.stdout)


def write_run_toml(tmp):
    with open(os.path.join(tmp, "run.toml"), "w") as f:
        f.write(RUN_TOML)


def flags(p):
    p.add_argument("--sim", required=True, help="path to the rubble-sim executable")


def setup(args):
    global SIM, SHARED, REFERENCE_WALL
    SIM = os.path.abspath(args.sim)
    if not os.access(SIM, os.X_OK):
        sys.exit(f"rubble-sim not found or not executable: {SIM}")
    SHARED = tempfile.mkdtemp(prefix="rubble-checkpoint-cli-")
    atexit.register(shutil.rmtree, SHARED, True)
    write_run_toml(SHARED)
    sim("pack", "run.toml", "-o", "packing.h5", cwd=SHARED)
    t0 = time.monotonic()
    sim("shear", "run.toml", "--packing", "packing.h5", "-o", "reference.h5", cwd=SHARED)
    REFERENCE_WALL = time.monotonic() - t0
    print(f"reference run: {REFERENCE_WALL:.1f} s", flush=True)


if __name__ == "__main__":
    harness.main(flags, setup=setup)
