"""Issue 15 («11»): polyhedron mode through the service. With a real rubble-server and a real
rubble-worker on loopback: a campaign whose configurations differ only in `fidelity.mode` runs
both modes from the same packing (the run files read back with h5py: geometry_dimension 3 and 2,
the mode in /meta parameters); a box several blocks thick in prism mode is refused at submission
naming the fields, and nothing is stored.

    /usr/bin/python3 tests/service/test_polyhedron_campaign.py --server build/rubble-server \\
        --worker build/rubble-worker --stubs build/proto/python [-k TEST ...]
"""
import json
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import svc  # noqa: E402
import harness  # noqa: E402


def flags(p):
    svc.flags(p)
    p.add_argument("--worker", required=True, help="the rubble-worker binary")


def spec(name, modes, layers=None):
    """A small box (0.3 x 0.15 m of large blocks) sheared 1 cm at the smoke preset, one
    configuration per mode."""
    s = svc.pb.CampaignSpec(name=name, packing_seeds=[1])
    for mode in modes:
        c = svc.configuration(s, f"{name}/{mode}", pressure=5750.0, cohesion=100e3)
        c.parameters.box.length = 0.3
        c.parameters.box.height = 0.15
        if layers is not None:
            c.parameters.box.layers = layers
        c.parameters.packing.vibration_time = 0.1
        c.parameters.fidelity.mode = mode
        c.parameters.fidelity.max_shear_displacement = 0.01
        c.parameters.analysis.window = 0.01
    return s


def test_a_campaign_runs_both_modes_from_the_same_packing(tmp, servers):
    import h5py
    s = svc.new_server(tmp, servers)
    cid = svc.submit(s, spec("modes", ["prism", "polyhedron"])).campaign.id
    proc, log, _ = svc.start_worker(tmp, s, "w1", "--until-drained")
    try:
        rc = proc.wait(240)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise AssertionError("the worker did not finish: " + open(log, errors="replace").read()[-3000:])
    assert rc == 0, open(log, errors="replace").read()[-3000:]
    shear = [svc.get_run(s, r.id) for r in svc.all_runs(s, cid) if r.kind == svc.pb.JOB_KIND_SHEAR]
    assert len(shear) == 2, shear
    dims, packings = {}, set()
    for r in shear:
        assert r.state == svc.pb.RUN_STATE_SUCCEEDED, r
        data, _ = svc.download_artifact(s, r.id)
        path = os.path.join(tmp, f"{r.id}.h5")
        with open(path, "wb") as f:
            f.write(data)
        with h5py.File(path, "r") as f:
            mode = json.loads(f["meta"].attrs["parameters"])["fidelity"]["mode"]
            dims[mode] = int(f["summary"].attrs["geometry_dimension"])
            packings.add(int(f["summary"].attrs["initial_particles"]))
        print(f"{mode}: {r.result.steps} steps, {r.result.breakage_events} breakage events, "
              f"S mean {r.result.window.mean_shear_force:.2f} N")
    assert dims == {"prism": 2, "polyhedron": 3}, dims
    assert len(packings) == 1, f"the two modes started from different packings: {packings}"


def test_several_layers_in_prism_mode_are_refused_naming_the_fields(tmp, servers):
    s = svc.new_server(tmp, servers)
    svc.expect_error(svc.grpc.StatusCode.INVALID_ARGUMENT, svc.submit, s, spec("layers", ["prism"], layers=2),
                     contains=("box.layers", "polyhedron"))
    assert not svc.all_runs(s), "a refused campaign stored runs"
    # In polyhedron mode the same box is accepted.
    svc.submit(s, spec("layers", ["polyhedron"], layers=2))
    assert len(svc.all_runs(s)) > 0


if __name__ == "__main__":
    harness.main(flags, setup=svc.setup, fixture=svc.fixture)
