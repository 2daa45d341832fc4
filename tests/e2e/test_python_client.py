#!/usr/bin/python3
"""The Python package (client/python/rubble, issue 16) against a real rubble-server and a real
rubble-worker on loopback, each function checked against the `rubble` CLI's answers on the same
campaign:

  against_cli   submit (the CLI then finds the same campaign already stored), campaigns,
                campaign(id).status, runs (every column of `rubble runs --format csv`), analysis
                (every part of `rubble analysis --format csv`), fetch (the bytes of `rubble
                fetch`), series and breakage (the run file read with h5py)
  bad_input     bad arguments raise ValueError / FileNotFoundError naming the argument; the
                server's refusals raise the exception named after the gRPC status with its
                message; a refused campaign file stores nothing
  tls           a TLS server through tls_ca; without it, Unavailable
  lost_server   a server that is gone raises rubble.Unavailable naming the address, in bounded time

    /usr/bin/python3 tests/e2e/test_python_client.py --server S --worker W --client C --stubs DIR
"""
import csv
import hashlib
import io
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import cluster as e2e  # noqa: E402

sys.path.insert(0, os.path.join(HERE, "..", "..", "client", "python"))

# Three pressures x four strengths of large blocks at the smoke preset, sheared 2 cm: twelve shear
# runs from one packing, the least for Mohr-Coulomb fits (3 pressures) and strength-effect fits (3
# finite strengths) with one packing seed.
CAMPAIGN = e2e.strength_campaign("python-client", 3, "100e3, 250e3, 1e6, inf")


def rubble_module():
    os.environ["RUBBLE_STUBS"] = e2e.ARGS.stubs
    os.environ["RUBBLE_CLI"] = e2e.ARGS.client
    import rubble
    return rubble


def connect(cluster, **kw):
    rubble = rubble_module()
    return rubble.connect(cluster.address, token_file=os.path.join(cluster.tmp, "client.token"), **kw)


def strip_unit(name):
    return name.split(" [")[0]


def same(cli_cell, value):
    """A CSV cell of the CLI against the DataFrame's value (numbers exactly: both print/parse the
    shortest round-trip form)."""
    import numpy as np
    if cli_cell == "":
        return value is None or value == ""
    if cli_cell == "nan":  # a fit's undefined standard error
        return value is None
    if isinstance(value, (bool, np.bool_)):
        return cli_cell == ("true" if value else "false")
    if isinstance(value, (int, float, np.integer, np.floating)):
        return float(cli_cell) == float(value)
    return cli_cell == str(value)


def compare_frame(frame, cli_csv, keys, what):
    """Every cell of the CLI's CSV equals the DataFrame's (columns matched without their units,
    rows by `keys`); returns the number of cells compared."""
    rows = list(csv.DictReader(io.StringIO(cli_csv)))
    assert len(rows) == len(frame), f"{what}: {len(frame)} rows, the CLI has {len(rows)}"
    columns = {strip_unit(c): c for c in frame.columns}
    by_key = {tuple(str(r[columns[k]]) for k in keys): r for _, r in frame.iterrows()}
    checked = 0
    for cli in rows:
        mine = by_key[tuple(cli[k] for k in keys)]
        for name, cell in cli.items():
            assert name in columns, f"{what}: the CLI's column {name} is not in the DataFrame {list(frame.columns)}"
            value = mine[columns[name]]
            if isinstance(value, float) and math.isnan(value):
                value = None
            assert same(cell, value), f"{what} {[cli[k] for k in keys]}: {name} = {value!r}, the CLI says {cell!r}"
            checked += 1
    return checked


def test_against_cli(cluster):
    import h5py
    import pandas as pd
    cluster.start_server()
    cluster.start_worker("wp")
    path = os.path.join(cluster.tmp, "campaign.toml")
    with open(path, "w") as f:
        f.write(CAMPAIGN)
    client = connect(cluster)
    campaign = client.submit(path)
    assert campaign.created and campaign.new_runs == 13, (campaign.created, campaign.new_runs)
    # The CLI expands the same file to the same campaign: it is already there.
    out = cluster.rubble("submit", path).stdout
    assert f"campaign {campaign.id} " in out and "already present" in out, out
    again = client.submit(path)
    assert again.id == campaign.id and not again.created and again.new_runs == 0

    status = client.campaign(campaign.id).status()
    assert status["shear_runs"]["total"] == 12 and status["packings"]["total"] == 1, status
    cluster.watch(campaign.id)
    status = client.campaign(campaign.id).status()
    assert status["state"] == "done" and status["shear_runs"]["succeeded"] == 12, status
    assert status["runs_per_hour"] > 0 and status["eta_seconds"] in (None, 0.0), status
    cli_status = cluster.rubble("status", campaign.id).stdout
    assert campaign.id in cli_status and "done" in cli_status, cli_status

    # campaigns(): the row of this campaign holds the server's counts.
    frame = client.campaigns()
    row = frame[frame["id"] == campaign.id].iloc[0]
    assert row["name"] == "python-client" and row["state"] == "done", row
    assert (row["shear_runs"], row["succeeded"], row["configurations"]) == (12, 12, 12), row
    assert isinstance(row["created"], pd.Timestamp) and row["created"].tzinfo is not None, row["created"]

    # runs(): every column of `rubble runs --format csv`, run by run.
    runs = client.runs(campaign=campaign.id)
    assert "mean_shear_force [N]" in runs.columns and "dilation [m]" in runs.columns, list(runs.columns)
    n = compare_frame(runs, cluster.rubble("runs", "--campaign", campaign.id, "--format", "csv").stdout,
                      ["run_id"], "runs")
    shear = client.runs(campaign=campaign.id, state="succeeded", kind="shear")
    assert len(shear) == 12 and set(shear["kind"]) == {"shear"}, shear
    n += compare_frame(shear, cluster.rubble("runs", "--campaign", campaign.id, "--format", "csv", "--state",
                                             "succeeded", "--kind", "shear").stdout, ["run_id"], "shear runs")
    print(f"runs: {n} cells equal to the CLI's")

    # analysis(): each part as `rubble analysis --format csv --part PART` gives it.
    fits = client.analysis(campaign.id)
    assert set(fits) == {"configurations", "mohr_coulomb", "strength_effect", "box_length_effect"}
    assert len(fits["configurations"]) == 12 and len(fits["mohr_coulomb"]) >= 1 and len(fits["strength_effect"]) >= 1
    cells = 0
    for part, keys in (("configurations", ["configuration"]), ("mohr_coulomb", ["key", "quantity"]),
                       ("strength_effect", ["key", "quantity"])):
        text = cluster.rubble("analysis", campaign.id, "--format", "csv", "--part", part).stdout
        cells += compare_frame(fits[part], text, keys, part)
    print(f"analysis: {cells} cells equal to the CLI's; Mohr-Coulomb "
          f"{fits['mohr_coulomb'][['quantity', 'cohesion [Pa]', 'friction_angle [deg]']].values.tolist()}")

    # fetch(): the same bytes as `rubble fetch`, checked by the server's digest.
    breaking = shear[shear["breakage_events"] > 0]
    run = (breaking if len(breaking) else shear).iloc[0]["run_id"]
    mine = client.fetch(run, os.path.join(cluster.tmp, "mine.h5"))
    cluster.rubble("fetch", run, "-o", os.path.join(cluster.tmp, "cli.h5"))
    digest = lambda p: hashlib.sha256(open(p, "rb").read()).hexdigest()  # noqa: E731
    assert digest(mine) == digest(os.path.join(cluster.tmp, "cli.h5"))
    assert not [f for f in os.listdir(cluster.tmp) if f.startswith(".rubble-fetch-")], os.listdir(cluster.tmp)

    # series() and breakage(): the run file's datasets, with their units.
    s = client.series(run)
    b = client.breakage(run)
    with h5py.File(mine, "r") as f:
        delta = f["series/shear_displacement"][()]
        force = f["series/shear_force"][()]
        unit = f["series/shear_force"].attrs["unit"]
        unit = unit.decode() if isinstance(unit, bytes) else unit
        events = int(f["breakage"].attrs["count"]) if "count" in f["breakage"].attrs else len(f["breakage/time"])
        times = f["breakage/time"][()] if events else []
    assert len(s) == len(delta) and (s["shear_displacement [m]"].to_numpy() == delta).all()
    assert (s[f"shear_force [{unit}]"].to_numpy() == force).all(), list(s.columns)
    assert len(b) == events and (events == 0 or (b["time [s]"].to_numpy() == times).all()), (len(b), events)
    if events:
        assert "plane_point_x [m]" in b.columns and "plane_point_y [m]" in b.columns, list(b.columns)
    print(f"run {run[:12]}: {len(s)} samples, {len(b)} breakage events read through the package")

    # The example of docs/python.md, as written there, on this campaign.
    import matplotlib
    matplotlib.use("Agg")
    with open(os.path.join(HERE, "..", "..", "docs", "python.md")) as f:
        doc = f.read()
    example = doc.split("```python\n", 1)[1].split("```", 1)[0]
    example = example.replace('"127.0.0.1:50051", token_file="out/demo-campaign/client.token"',
                              f'"{cluster.address}", token_file="{os.path.join(cluster.tmp, "client.token")}"')
    example = example.replace('"mohr_coulomb.png"', repr(os.path.join(cluster.tmp, "mohr_coulomb.png")))
    cwd = os.getcwd()
    exec(compile(example, "docs/python.md", "exec"), {"campaign_id": campaign.id})
    os.chdir(cwd)
    with open(os.path.join(cluster.tmp, "mohr_coulomb.png"), "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    print("docs/python.md's example drew mohr_coulomb.png")
    client.close()


def test_bad_input(cluster):
    rubble = rubble_module()
    cluster.start_server()
    client = connect(cluster)
    for call, needle in ((lambda: client.runs(state="done"), "state = 'done'"),
                         (lambda: client.runs(kind="sphere"), "kind = 'sphere'"),
                         (lambda: client.campaign(""), "campaign id"),
                         (lambda: client.analysis(42), "campaign 42"),
                         (lambda: rubble.connect("no-port"), "HOST:PORT"),
                         (lambda: rubble.connect(cluster.address, timeout=-1), "timeout = -1")):
        try:
            call()
        except ValueError as e:
            assert needle in str(e), (needle, str(e))
        else:
            raise AssertionError(f"no ValueError for {needle}")
    for call, needle in ((lambda: client.submit(os.path.join(cluster.tmp, "missing.toml")), "missing.toml"),
                         (lambda: rubble.connect(cluster.address, token_file="/no/such/token"), "/no/such/token"),
                         (lambda: client.fetch("abc", "/no/such/dir/x.h5"), "/no/such/dir")):
        try:
            call()
        except FileNotFoundError as e:
            assert needle in str(e), (needle, str(e))
        else:
            raise AssertionError(f"no FileNotFoundError for {needle}")
    # The server's refusals, named after their status, with its message.
    for call, cls in ((lambda: client.campaign("no-such-campaign"), rubble.NotFound),
                      (lambda: client.analysis("no-such-campaign"), rubble.NotFound),
                      (lambda: client.fetch("no-such-run", os.path.join(cluster.tmp, "x.h5")), rubble.NotFound)):
        try:
            call()
        except cls as e:
            assert isinstance(e, rubble.RubbleError) and e.details and e.details in str(e), str(e)
            print(f"{cls.__name__}: {e}")
        else:
            raise AssertionError(f"no {cls.__name__}")
    assert not os.path.exists(os.path.join(cluster.tmp, "x.h5"))
    # A wrong token: Unauthenticated.
    bad = os.path.join(cluster.tmp, "bad.token")
    with open(bad, "w") as f:
        f.write("not-the-token\n")
    try:
        rubble.connect(cluster.address, token_file=bad).campaigns()
    except rubble.Unauthenticated as e:
        print(f"Unauthenticated: {e}")
    else:
        raise AssertionError("a wrong token was accepted")
    # A campaign file the CLI refuses: InvalidArgument with its message; nothing stored.
    path = os.path.join(cluster.tmp, "bad.toml")
    with open(path, "w") as f:
        f.write(e2e.strength_campaign("bad", 3, "100e3", pressures="-5.75e3"))
    try:
        client.submit(path)
    except rubble.InvalidArgument as e:
        assert "pressure" in str(e) and "-5750" in str(e).replace("-5.75e+03", "-5750"), str(e)
        print(f"InvalidArgument: {e}")
    else:
        raise AssertionError("a negative pressure was submitted")
    assert len(client.campaigns()) == 0


def test_tls(cluster):
    # A server with TLS: the package connects through tls_ca (the server verified against it),
    # and without it gets a clear Unavailable, as the CLI does.
    rubble = rubble_module()
    cluster.make_certificate()
    cluster.start_server(tls=True)
    client = connect(cluster, tls_ca=cluster.tls_ca)
    assert len(client.campaigns()) == 0
    client.close()
    start = time.monotonic()
    try:
        connect(cluster, timeout=2)
    except rubble.Unavailable as e:
        assert cluster.address in str(e), str(e)
        print(f"without tls_ca: {e}")
    else:
        raise AssertionError("a plaintext connection to a TLS server did not raise Unavailable")
    assert time.monotonic() - start < 10


def test_lost_server(cluster):
    rubble = rubble_module()
    cluster.start_server()
    client = connect(cluster, timeout=5)
    assert len(client.campaigns()) == 0
    cluster.stop()  # the server is gone
    start = time.monotonic()
    try:
        client.campaigns()
    except rubble.Unavailable as e:
        assert cluster.address in str(e), str(e)
        print(f"Unavailable after {time.monotonic() - start:.2f} s: {e}")
    else:
        raise AssertionError("a call to a stopped server did not raise Unavailable")
    assert time.monotonic() - start < 10
    start = time.monotonic()
    try:
        rubble.connect(cluster.address, timeout=1)
    except rubble.Unavailable as e:
        assert cluster.address in str(e) and "did not answer within 1 s" in str(e), str(e)
    else:
        raise AssertionError("connect to a stopped server did not raise Unavailable")
    assert time.monotonic() - start < 5


if __name__ == "__main__":
    e2e.harness.main(lambda p: e2e.flags(p, stubs_required=True), setup=e2e.setup, keep_failed=True,
                     fixture=e2e.fixture())
