#!/usr/bin/python3
"""Polyhedron mode through the runner (issue 15): `fidelity.mode = "polyhedron"` in a run file,
the note with the cost measured on the packing, the run file read back as a user would (h5py,
and VTK's XDMF readers for the snapshots), and what a polyhedron run refuses.

    /usr/bin/python3 tests/python/test_polyhedron_cli.py --sim build/rubble-sim [-k TEST]
"""
import os
import re
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import check_run_file  # noqa: E402
import harness  # noqa: E402  (tests/harness.py)

SIM = None

RUN_TOML = """\
[particles]
size = "large"
[breakage]
cohesion = 100e3
[fidelity]
preset = "smoke"
mode = "{mode}"
max_shear_displacement = 0.01
[analysis]
window = 0.01
[output]
snapshot_interval = 0.005
"""


def sim(*args, cwd, expect=0):
    p = subprocess.run([SIM, *args], cwd=cwd, capture_output=True, text=True, timeout=540)
    if p.returncode != expect:
        raise AssertionError(f"`rubble-sim {' '.join(args)}` exited {p.returncode}, expected {expect}\n"
                             f"--- stdout\n{p.stdout[-2000:]}\n--- stderr\n{p.stderr[-2000:]}")
    return p


def write(tmp, name, mode):
    with open(os.path.join(tmp, name), "w") as f:
        f.write(RUN_TOML.format(mode=mode))


def test_a_polyhedron_run_says_what_it_costs_and_writes_a_readable_run_file(tmp):
    import h5py
    write(tmp, "prism.toml", "prism")
    write(tmp, "poly.toml", "polyhedron")
    sim("pack", "prism.toml", "-o", "packing.h5", cwd=tmp)
    flat = sim("shear", "prism.toml", "--packing", "packing.h5", "-o", "prism.h5", cwd=tmp)
    solid = sim("shear", "poly.toml", "--packing", "packing.h5", "-o", "poly.h5", cwd=tmp)
    if "note:" in flat.stderr:
        raise AssertionError(f"a prism run printed a note:\n{flat.stderr}")
    m = re.search(r"polyhedron mode costs ([0-9.]+)x prism mode per particle-step", solid.stderr)
    if not m or not float(m.group(1)) > 1.5:
        raise AssertionError(f"no cost note (or a ratio below 1.5):\n{solid.stderr}")
    if "Running in polyhedron mode, as asked" not in solid.stderr:
        raise AssertionError(f"the note does not say the choice stands:\n{solid.stderr}")
    print(f"cost note: {m.group(1)}x")
    # The whole file as a user reads it, snapshots opened by VTK's XDMF readers.
    result = check_run_file.check_run_file(os.path.join(tmp, "poly.h5"), os.path.join(tmp, "poly.xdmf"))
    with h5py.File(os.path.join(tmp, "poly.h5"), "r") as f, h5py.File(os.path.join(tmp, "prism.h5"), "r") as g:
        if int(f["summary"].attrs["geometry_dimension"]) != 3:
            raise AssertionError(f"geometry_dimension {f['summary'].attrs['geometry_dimension']}, expected 3")
        if int(g["summary"].attrs["geometry_dimension"]) != 2:
            raise AssertionError("the prism run's geometry_dimension is not 2")
        params = f["meta"].attrs["parameters"]
        if '"mode":"polyhedron"' not in params.replace(" ", ""):
            raise AssertionError(f"/meta parameters do not record the mode: {params[:300]}")
        if f["meta"].attrs["preset"] != "smoke+custom":
            raise AssertionError(f"preset {f['meta'].attrs['preset']!r}, expected 'smoke+custom'")
        if f["summary"].attrs["initial_particles"] != g["summary"].attrs["initial_particles"]:
            raise AssertionError("the two modes did not start from the same packing")
    # The bodies in 3D (check_run_file has checked each against its faces, and VTK's
    # polyhedra against them): every snapshot has them, read by the XDMF 3 reader, and breakage
    # conserves their volume, snapshot to snapshot.
    snapshots = result["snapshots"]
    if not all("solid" in s for s in snapshots):
        raise AssertionError("a snapshot of the polyhedron run has no /solid group")
    if result["xdmf_readers"] != ["vtkXdmf3Reader"]:
        raise AssertionError(f"XDMF read by {result['xdmf_readers']}, expected vtkXdmf3Reader")
    volumes = [s["solid"]["volume_sum"] for s in snapshots]
    if result["breakage_count"] == 0 or snapshots[-1]["n"] <= snapshots[0]["n"]:
        raise AssertionError(f"nothing broke between the snapshots ({result['breakage_count']} events)")
    if max(volumes) - min(volumes) > 1e-9 * volumes[0]:
        raise AssertionError(f"the particles' volume changed over the run: {volumes}")
    print(f"run file read back: {len(snapshots)} snapshots of {snapshots[0]['n']} -> {snapshots[-1]['n']} "
          f"polyhedra, volume {volumes[0]:.6g} m^3 throughout")


def test_a_polyhedron_run_refuses_checkpoints_and_a_bad_mode_is_named(tmp):
    write(tmp, "poly.toml", "polyhedron")
    p = sim("shear", "poly.toml", "-o", "out.h5", "--checkpoint", "ck.h5", cwd=tmp, expect=2)
    if "--checkpoint" not in p.stderr or "prism mode only" not in p.stderr:
        raise AssertionError(p.stderr)
    if os.path.exists(os.path.join(tmp, "out.h5")) or os.path.exists(os.path.join(tmp, "ck.h5")):
        raise AssertionError("a refused run wrote a file")
    write(tmp, "bad.toml", "sphere")
    p = sim("shear", "bad.toml", "-o", "out.h5", cwd=tmp, expect=2)
    for needle in ("fidelity.mode", "sphere", "prism, polyhedron"):
        if needle not in p.stderr:
            raise AssertionError(f"{needle!r} not in: {p.stderr}")


def flags(p):
    p.add_argument("--sim", required=True, help="path to the rubble-sim executable")


def setup(args):
    global SIM
    SIM = os.path.abspath(args.sim)
    if not os.access(SIM, os.X_OK):
        sys.exit(f"rubble-sim not found or not executable: {SIM}")


if __name__ == "__main__":
    harness.main(flags, setup=setup)
