#!/usr/bin/python3
"""End to end through the runner: make a packing, shear it with snapshots, read both files back
as a user would (h5py, and VTK's XDMF readers for the .xdmf), and compare `rubble-sim summary
--json` with the file's /summary.

    /usr/bin/python3 tests/python/test_run_file.py --sim build/rubble-sim [--keep DIR] [--no-vtk] [-k TEST]
"""
import contextlib
import json
import math
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import check_run_file  # noqa: E402
import harness  # noqa: E402  (tests/harness.py)

ARGS = None  # --sim, --keep DIR, --no-vtk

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

# The window statistics and counts that `summary --json` must report; other /summary
# attributes are compared when it reports them.
REQUIRED_IN_JSON = ("window", "sample_count", "mean_shear_force", "max_shear_force",
                    "mean_shear_resistance", "max_shear_strength", "breakage_events",
                    "initial_particles", "final_particles")


class Failure(AssertionError):
    """A check that failed (a test failure, not an error)."""


def checked(check, *args, **kwargs):
    """Calls one of check_run_file's checks; its CheckError is a Failure."""
    try:
        return check(*args, **kwargs)
    except check_run_file.CheckError as e:
        raise Failure(str(e)) from e


def run(sim, args, cwd, timeout=540):
    command = [sim] + args
    p = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0:
        raise Failure(f"`{' '.join(command)}` exited {p.returncode}\n--- stdout\n{p.stdout[-3000:]}\n"
                      f"--- stderr\n{p.stderr[-3000:]}")
    return p


def check_time_step_warning(stderr, path):
    """The runner warns exactly when the time step held breakage back (refused fragments)."""
    import h5py
    with h5py.File(path, "r") as f:
        refused = int(f["summary"].attrs["breakage_refused_time_step"])
    warned = "failing planes were refused because a fragment's critical step" in stderr
    if warned != (refused > 0):
        raise Failure(f"breakage_refused_time_step = {refused} but the time-step warning was "
                      f"{'' if warned else 'not '}printed:\n{stderr[-2000:]}")
    if refused > 0 and f"rubble-sim: warning: {refused} failing planes" not in stderr:
        raise Failure(f"the warning does not give the count {refused}:\n{stderr[-2000:]}")
    print(f"time-step warning consistent with breakage_refused_time_step = {refused}")


def leaves(value, path=()):
    """(path, number) for every number of a nested JSON object."""
    if isinstance(value, dict):
        for k, v in value.items():
            yield from leaves(v, path + (k,))
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        yield path, value


def find_in_json(report, name):
    """The value the JSON gives for a /summary attribute: a key path whose joined form ends in
    `name` ("engine_steps" matches engine.steps or engine_steps), the shortest prefix winning so
    that a top-level "steps" is not confused with engine.steps. None when absent."""
    best = None
    for path, value in leaves(report):
        if path and path[0] == "parameters":
            continue
        for cut in range(len(path)):
            if "_".join(path[cut:]) == name:
                if best is None or cut < best[0]:
                    best = (cut, value)
                break
    return None if best is None else best[1]


def same_number(a, b):
    if isinstance(a, int) and isinstance(b, int):
        return a == b
    return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=0.0)


def check_summary_json(report, result):
    failures = []
    summary = result["summary"]
    for name, value in summary.items():
        reported = find_in_json(report, name)
        if reported is None:
            if name in REQUIRED_IN_JSON:
                failures.append(f"summary --json does not report {name}")
            continue
        if not same_number(reported, value):
            failures.append(f"summary --json {name} = {reported} but /summary {name} = {value}")
    for name, expected in (("samples", result["samples"]), ("snapshots", len(result["snapshots"]))):
        if name in report and report[name] != expected:
            failures.append(f"summary --json {name} = {report[name]} but the file has {expected}")
    if "preset" in report and report["preset"] != result["meta"].get("preset"):
        failures.append(f"summary --json preset = {report['preset']!r} "
                        f"but /meta preset = {result['meta'].get('preset')!r}")
    if failures:
        raise Failure("\n".join(failures))


def check_packing(path):
    meta = checked(check_run_file.check_packing_file, path)
    if meta["particle_count"] != meta["particle_rows"]:
        raise Failure(f"{path}: particle_count {meta['particle_count']} but vertex_offset has "
                      f"{meta['particle_rows']} + 1 entries")
    # The default fills the box to its height: the surface at rest within one block height
    # (large blocks: 0.04 m) of H = 0.4 m, the excess struck off, the bed at rest when stored.
    if meta["target_porosity"] != 0 or abs(meta["surface_height"] - 0.4) > 0.04:
        raise Failure(f"{path}: surface height {meta['surface_height']:.4f} m is not within a block height "
                      f"of the box height 0.4 m (target_porosity {meta['target_porosity']})")
    if meta["blocks_removed"] <= 0 or meta["particle_count"] != meta["blocks_placed"] - meta["blocks_removed"]:
        raise Failure(f"{path}: {meta['blocks_placed']} placed - {meta['blocks_removed']} struck off != "
                      f"{meta['particle_count']} particles")
    if not meta["rest_speed"] < 1e-4:
        raise Failure(f"{path}: the stored packing is not at rest (largest speed {meta['rest_speed']} m/s)")
    return meta


def check_reload_is_bit_identical(sim, work):
    """The same run made from the saved packing and from a packing made in memory: every series
    and breakage column must be equal bit for bit (the saved packing is the packing)."""
    import h5py
    import numpy as np
    run(sim, ["shear", "run.toml", "-o", "memory.h5"], work)
    with h5py.File(os.path.join(work, "run.h5"), "r") as a, h5py.File(os.path.join(work, "memory.h5"), "r") as b:
        for group in ("series", "breakage"):
            names = sorted(a[group].keys())
            if names != sorted(b[group].keys()):
                raise Failure(f"/{group} differs in its datasets: {names} vs {sorted(b[group].keys())}")
            for name in names:
                x, y = a[group][name][()], b[group][name][()]
                if x.shape != y.shape or x.tobytes() != y.tobytes():
                    raise Failure(f"/{group}/{name} differs between the run from packing.h5 and the run "
                                  f"that made its packing in memory")
        n = len(a["series"]["shear_force"])
        if n == 0 or not np.all(np.isfinite(a["series"]["shear_force"][()])):
            raise Failure("the compared series is empty or not finite")


def check_foreign_file_is_refused(sim, work):
    """A valid HDF5 file that is not a rubble run: `summary` must fail and say which file."""
    import h5py
    path = os.path.join(work, "foreign.h5")
    with h5py.File(path, "w") as f:
        f.create_group("meta").attrs["format"] = "someone-else"
    p = subprocess.run([sim, "summary", path, "--json"], capture_output=True, text=True, timeout=60)
    if p.returncode == 0:
        raise Failure(f"`summary {path}` succeeded on a file that is not a rubble run")
    if "foreign.h5" not in p.stderr or "rubble-run" not in p.stderr:
        raise Failure(f"`summary {path}` failed without naming the file and the format: {p.stderr.strip()}")


def test_run_file(work):
    sim = ARGS.sim
    with open(os.path.join(work, "run.toml"), "w") as f:
        f.write(RUN_TOML)
    run(sim, ["pack", "run.toml", "-o", "packing.h5"], work)
    packing = check_packing(os.path.join(work, "packing.h5"))
    print(f"packing.h5: {packing['particle_count']} particles, porosity {packing['porosity']:.4f}, "
          f"surface at {packing['surface_height']:.4f} m")

    p = run(sim, ["shear", "run.toml", "--packing", "packing.h5", "-o", "run.h5"], work)
    check_time_step_warning(p.stderr, os.path.join(work, "run.h5"))
    leftovers = sorted(n for n in os.listdir(work) if n.endswith(".tmp"))
    if leftovers:
        raise Failure(f"temporary files left beside the outputs: {leftovers}")
    result = checked(check_run_file.check_run_file, os.path.join(work, "run.h5"), vtk=not ARGS.no_vtk)
    if not result["snapshots"]:
        raise Failure("run.h5 has no snapshots although snapshot_interval = 0.01 m")
    print(f"run.h5: {result['samples']} samples, {result['breakage_count']} breakage events, "
          f"{len(result['snapshots'])} snapshots; XDMF read by "
          f"{', '.join(result['xdmf_readers']) or 'no VTK reader (--no-vtk)'}")

    p = run(sim, ["summary", "run.h5", "--json"], work)
    try:
        report = json.loads(p.stdout)
    except ValueError as e:
        raise Failure(f"summary --json did not print JSON ({e}):\n{p.stdout[:2000]}")
    check_summary_json(report, result)
    print("summary --json agrees with /summary")

    check_reload_is_bit_identical(sim, work)
    print("a run from the saved packing equals, bit for bit, one that packs in memory")


def test_foreign_file_is_refused(work):
    check_foreign_file_is_refused(ARGS.sim, work)
    print("a foreign HDF5 file is refused with its name")


def flags(p):
    p.add_argument("--sim", required=True, help="path of rubble-sim")
    p.add_argument("--keep", help="work in this directory and keep the files")
    p.add_argument("--no-vtk", action="store_true", help="skip the VTK read of the XDMF")


def setup(args):
    global ARGS
    ARGS = args
    ARGS.sim = os.path.abspath(ARGS.sim)


@contextlib.contextmanager
def work_dir(test, tmp):
    """The directory a test works in: --keep DIR, or the harness's temporary directory."""
    work = os.path.abspath(ARGS.keep) if ARGS.keep else tmp
    os.makedirs(work, exist_ok=True)
    yield (work,)


if __name__ == "__main__":
    harness.main(flags, setup=setup, fixture=work_dir)
