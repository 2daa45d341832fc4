"""`rubble report` end to end: a real rubble-server on 127.0.0.1 (port 0), real rubble-worker
processes (--until-drained) running a small campaign that has data for every figure, then
`rubble report CAMPAIGN -o DIR`, checked against the server's own numbers:

  figures   every expected figure exists as a PNG (signature, opened by matplotlib) and an SVG
            (parses as XML, <svg> root); nothing else is written
  numbers   every CSV number equals GetAnalysis / ListRuns (called here with the Python stubs);
            the Mohr–Coulomb points refit by numpy give the RPC's fits; the box-length fits equal
            an independent least-squares fit (numpy for the line, scipy for the exponential); the
            S–δ records equal the fetched HDF5 file read with h5py; the cumulative breakage
            against δ equals the mean over packings recomputed from every run's /series and
            /summary
  breakage  every run's events before and during shearing (ListRuns, `rubble runs` csv/json)
            equal its HDF5 /summary attributes and add up to breakage_events; the analysis's mean
            ± sd of both (GetAnalysis, `rubble analysis --format csv`) equal those recomputed
            from the runs; a schema-1 database without them gets them back from the HDF5 files
  errors    an unknown campaign id: exit 3, a clear message, nothing written; a missing Python:
            exit 1 and nothing written; --csv-only needs no Python

The campaign (large blocks unless said, smoke preset sheared 2 cm, 2 packing seeds):
  strength        L = 0.6 m, P {5.75, 11.03} kPa x c {50 kPa, 200 kPa, inf}
  strength_small  small blocks, L = 0.3 m, P = 5.75 kPa, c {50 kPa, 200 kPa, inf}
  box_length      L {0.3, 0.45, 0.75, 0.9} m x P {5.75, 11.03} kPa, c = inf (with the strength
                  set's L = 0.6 m, c = inf runs: five box lengths)
= 34 shear runs from 12 packings, about a minute with two workers on two cores.

Run with Debian's /usr/bin/python3 (grpcio, h5py, matplotlib, numpy, scipy):
  test_report.py --server rubble-server --worker rubble-worker --client rubble --stubs DIR [--keep]
Every process started here is stopped at the end, whatever happens.
"""
import csv
import math
import os
import sqlite3
import statistics
import sys
import time
import xml.etree.ElementTree as ET

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)
import cluster as e2e  # noqa: E402  (Cluster, the fixture: tests/e2e/cluster.py)

CAMPAIGN = """
name = "e2e-report"
packing_seeds = [1, 2]
[defaults.particles]
size = "large"
[defaults.fidelity]
preset = "smoke"
max_shear_displacement = 0.02

[[set]]
name = "strength"
[set.vary]
"loading.pressure" = [5.75e3, 11.03e3]
"breakage.cohesion" = [50e3, 200e3, inf]

[[set]]
name = "strength_small"
[set.defaults.particles]
size = "small"
[set.defaults.box]
length = 0.3
[set.vary]
"breakage.cohesion" = [50e3, 200e3, inf]

[[set]]
name = "box_length"
[set.vary]
"box.length" = [0.3, 0.45, 0.75, 0.9]
"loading.pressure" = [5.75e3, 11.03e3]
"""

# The figures drawn from the HDF5 files (left out by --no-records) ...
HDF5_FIGURES = ["shear_force_records_large", "shear_force_records_small", "cumulative_breakage_strength_large",
                "cumulative_breakage_strength_small_small"]
FIGURES = HDF5_FIGURES + ["shear_force_strength", "shear_force_strength_small", "shear_force_box_length",
                          "strength_effect", "strength_effect_normalised", "mohr_coulomb_strength",
                          "mohr_coulomb_box_length", "box_length_effect"]
CSVS = ["configurations", "runs", "mohr_coulomb", "mohr_coulomb_points", "strength_effect",
        "strength_effect_points", "box_length_effect", "box_length_effect_points", "shear_force_records",
        "cumulative_breakage"]
SPLIT = ("breakage_events_before_shearing", "breakage_events_during_shearing")


class ReportCluster(e2e.Cluster):
    """The shared test cluster (tests/e2e/cluster.py) with an independent client: the stubs."""

    def stubs(self):
        """GetAnalysis and ListRuns straight from the generated Python stubs (an independent client)."""
        sys.path.insert(0, e2e.ARGS.stubs)
        import grpc
        from rubble.v1 import rubble_pb2 as pb, rubble_pb2_grpc as rpc
        channel = grpc.insecure_channel(self.address)
        md = [("authorization", f"Bearer {e2e.CLIENT_TOKEN}")]
        return pb, rpc.CampaignServiceStub(channel), rpc.RunServiceStub(channel), md, channel

    def analysis_and_runs(self, campaign):
        """GetAnalysis and the succeeded shear runs (ListRuns), from the stubs."""
        pb, campaigns, runs_svc, md, channel = self.stubs()
        try:
            a = campaigns.GetAnalysis(pb.GetAnalysisRequest(id=campaign), metadata=md, timeout=30)
            runs, token = [], ""
            while True:
                r = runs_svc.ListRuns(pb.ListRunsRequest(campaign_id=campaign, kind=pb.JOB_KIND_SHEAR,
                                                         state=pb.RUN_STATE_SUCCEEDED, page_size=1000,
                                                         page_token=token), metadata=md, timeout=30)
                runs += r.runs
                token = r.next_page_token
                if not token:
                    break
        finally:
            channel.close()
        return a, runs

    def run_files(self, runs):
        """Every run's HDF5 file (DownloadArtifact through the stubs, read with h5py): /summary's
        breakage counts and /series' δ and cumulative breakage, by run id."""
        import h5py
        import hashlib
        pb, _, runs_svc, md, channel = self.stubs()
        files = {}
        try:
            for run in runs:
                chunks = list(runs_svc.DownloadArtifact(pb.DownloadArtifactRequest(run_id=run.id), metadata=md,
                                                        timeout=60))
                data = b"".join(c.data for c in chunks)
                assert hashlib.sha256(data).hexdigest() == run.result.artifact_sha256, run.id
                path = os.path.join(self.tmp, f"split-{run.id}.h5")
                with open(path, "wb") as f:
                    f.write(data)
                with h5py.File(path, "r") as f:
                    attrs = f["summary"].attrs
                    files[run.id] = {"events": int(attrs["breakage_events"]),
                                     "before": int(attrs["breakage_events_before_shearing"]),
                                     "during": int(attrs["breakage_events_during_shearing"]),
                                     "delta": [float(x) for x in f["series/shear_displacement"][()]],
                                     "count": [int(x) for x in f["series/breakage_count"][()]]}
                os.remove(path)
        finally:
            channel.close()
        return files


# ---- checks -------------------------------------------------------------------------------

def read_csv(path):
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    return rows[0], [dict(zip(rows[0], r)) for r in rows[1:]]


def close(a, b, rel=1e-12, what=""):
    """Equal within `rel` (NaN equals NaN: an undefined standard error is "nan" in both)."""
    a, b = float(a), float(b)
    if a == b or (math.isnan(a) and math.isnan(b)):
        return
    assert abs(a - b) <= rel * max(abs(a), abs(b)), f"{what}: {a!r} != {b!r}"


def check_png(path):
    with open(path, "rb") as f:
        head = f.read(8)
    assert head == b"\x89PNG\r\n\x1a\n", f"{path}: not a PNG ({head!r})"
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.image
    img = matplotlib.image.imread(path)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100, (path, img.shape)
    assert img.std() > 0.01, f"{path}: a blank image"


def check_svg(path):
    root = ET.parse(path).getroot()
    assert root.tag in ("svg", "{http://www.w3.org/2000/svg}svg"), (path, root.tag)
    assert len(list(root.iter())) > 50, f"{path}: an almost empty SVG"


def line_fit(x, y):
    import numpy as np
    slope, intercept = np.polyfit(np.asarray(x, float), np.asarray(y, float), 1)
    return intercept, slope


def exponential_fit(x, y):
    """Independent least squares for y = a − (a − b) exp(−k x), by variable projection: for each k
    the best (a, b) is a linear least-squares solution, so the residual is a function of k alone,
    scanned over k = 1e-4 … 1e3 / median(x) (log-spaced) and refined by scipy's bounded scalar
    minimisation. Returns (a, b, k) and the residual sum of squares."""
    import numpy as np
    from scipy.optimize import minimize_scalar
    x, y = np.asarray(x, float), np.asarray(y, float)

    def solve(log_k):
        e = np.exp(-math.exp(log_k) * x)
        A = np.column_stack([1 - e, e])
        p, *_ = np.linalg.lstsq(A, y, rcond=None)
        return p, float(np.sum((A @ p - y) ** 2))

    grid = np.log(np.geomspace(1e-4, 1e3, 701) / np.median(x))
    ssr = [solve(g)[1] for g in grid]
    i = int(np.argmin(ssr))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    r = minimize_scalar(lambda g: solve(g)[1], bounds=(lo, hi), method="bounded", options={"xatol": 1e-10})
    log_k = r.x if r.fun <= ssr[i] else grid[i]
    (a, b), best = solve(log_k)
    return (float(a), float(b), math.exp(log_k)), best


def ssr_exponential(x, y, a, b, k):
    return sum((a - (a - b) * math.exp(-k * xi) - yi) ** 2 for xi, yi in zip(x, y))


def check_numbers(out, cluster, campaign):
    a, runs = cluster.analysis_and_runs(campaign)
    assert len(runs) == 34, len(runs)
    checked = 0

    # Per configuration: mean ± sd equal the RPC's.
    _, rows = read_csv(os.path.join(out, "configurations.csv"))
    summaries = {c.configuration: c for c in a.configurations}
    assert [r["configuration"] for r in rows] == [c.configuration for c in a.configurations]
    for r in rows:
        c = summaries[r["configuration"]]
        assert r["group"] == c.group and r["size"] == c.size and int(r["succeeded"]) == c.succeeded == 2, r
        close(r["box_length_m"], c.box_length)
        close(r["pressure_Pa"], c.pressure)
        close(r["cohesion_Pa"], c.cohesion)
        for q, unit in (("mean_shear_force", "_N"), ("max_shear_force", "_N"), ("mean_shear_resistance", "_Pa"),
                        ("max_shear_strength", "_Pa"), ("breakage_events", "")) + tuple((q, "") for q in SPLIT):
            s = getattr(c, q)
            close(r[f"{q}_mean{unit}"], s.mean, what=f"{c.configuration} {q} mean")
            close(r[f"{q}_sd{unit}"], s.sd, what=f"{c.configuration} {q} sd")
            checked += 2

    # Per run: the summaries the server keeps.
    _, rows = read_csv(os.path.join(out, "runs.csv"))
    by_id = {r.id: r for r in runs}
    assert sorted(r["run_id"] for r in rows) == sorted(by_id), "runs.csv lists other runs than ListRuns"
    for r in rows:
        run = by_id[r["run_id"]]
        w = run.result.window
        assert r["configuration"] == run.configuration and int(r["packing_seed"]) == run.packing_seed
        for col, v in (("mean_shear_force_N", w.mean_shear_force), ("max_shear_force_N", w.max_shear_force),
                       ("mean_shear_resistance_Pa", w.mean_shear_resistance),
                       ("max_shear_strength_Pa", w.max_shear_strength), ("breakage_events", run.result.breakage_events)):
            close(r[col], v, what=f"{run.id} {col}")
            checked += 1
        for q in SPLIT:
            assert int(r[q]) == getattr(run.result, q), (run.id, q, r[q])
            checked += 1
    assert any(int(r["breakage_events"]) > 0 for r in rows), "c = 50 kPa should break something"

    # Mohr–Coulomb: the fits, and their points refit independently.
    _, fits = read_csv(os.path.join(out, "mohr_coulomb.csv"))
    _, points = read_csv(os.path.join(out, "mohr_coulomb_points.csv"))
    rpc_mc = {(f.key, f.quantity): f for f in a.mohr_coulomb}
    assert sorted((f["key"], f["quantity"]) for f in fits) == sorted(rpc_mc) and len(rpc_mc) == 14, sorted(rpc_mc)
    for f in fits:
        m = rpc_mc[(f["key"], f["quantity"])]
        assert int(f["points"]) == m.points == 4 and f["configurations"] == ";".join(m.configurations)
        for col, v in (("cohesion_Pa", m.cohesion), ("cohesion_se_Pa", m.cohesion_se),
                       ("friction_angle_deg", m.friction_angle), ("friction_angle_se_deg", m.friction_angle_se),
                       ("r_squared", m.r_squared)):
            close(f[col], v, what=f"{m.key} {col}")
            checked += 1
        pts = [p for p in points if p["key"] == m.key and p["quantity"] == m.quantity]
        assert len(pts) == m.points, (m.key, len(pts))
        intercept, slope = line_fit([float(p["pressure_Pa"]) for p in pts], [float(p["shear_stress_Pa"]) for p in pts])
        close(intercept, m.cohesion, 1e-6, f"{m.key} refit c_R")
        close(math.degrees(math.atan(slope)), m.friction_angle, 1e-8, f"{m.key} refit φ_R")

    # Strength effect: the fits, and the normalised points as the RPC lists them.
    _, fits = read_csv(os.path.join(out, "strength_effect.csv"))
    _, points = read_csv(os.path.join(out, "strength_effect_points.csv"))
    rpc_se = {(f.key, f.quantity): f for f in a.strength_effect}
    assert sorted((f["key"], f["quantity"]) for f in fits) == sorted(rpc_se) and len(rpc_se) == 6, sorted(rpc_se)
    assert {f["size"] for f in fits} == {"small", "large"}
    for f in fits:
        s = rpc_se[(f["key"], f["quantity"])]
        for col, v in (("a_Pa", s.a), ("b_Pa", s.b), ("b_se_Pa", s.b_se), ("c0_Pa", s.c0), ("c0_se_Pa", s.c0_se)):
            close(f[col], v, what=f"{s.key} {col}")
            checked += 1
        assert f["converged"] == ("true" if s.converged else "false")
        pts = [p for p in points if p["key"] == s.key and p["quantity"] == s.quantity]
        finite = sorted((float(p["cohesion_Pa"]), float(p["normalised"])) for p in pts
                        if math.isfinite(float(p["cohesion_Pa"])))
        assert finite == sorted(zip(s.cohesion, s.normalised)), (s.key, finite, list(zip(s.cohesion, s.normalised)))
        checked += 2 * len(finite)
        inf_values = [float(p["value_Pa"]) for p in pts if math.isinf(float(p["cohesion_Pa"]))]
        assert len(inf_values) == 2
        close(sum(inf_values) / len(inf_values), s.a, 1e-14, f"{s.key} a = the c = inf mean")

    # Box length: the RPC's fits, and an independent least-squares fit of its points.
    _, fits = read_csv(os.path.join(out, "box_length_effect.csv"))
    _, points = read_csv(os.path.join(out, "box_length_effect_points.csv"))
    rpc_bl = {(f.key, f.quantity): f for f in a.box_length_effect}
    assert sorted((f["key"], f["quantity"]) for f in fits) == sorted(rpc_bl) and len(rpc_bl) == 2, sorted(rpc_bl)
    for f in fits:
        b = rpc_bl[(f["key"], f["quantity"])]
        # The family joins the strength set's L = 0.6 m, c = inf runs to the box-length set's
        # (as the study does, docs/model.md, "Campaign"): five box lengths.
        assert f["key"].startswith("strength+box_length: ") and b.points == 5, f["key"]
        assert list(b.box_length) == [0.3, 0.45, 0.6, 0.75, 0.9], list(b.box_length)
        assert b.HasField("cohesion_fit") and b.HasField("friction_fit"), b
        close(f["block_width_m"], b.block_width)
        assert b.block_width == 0.06
        for col, v in (("a_Pa", b.cohesion_fit.a), ("a_se_Pa", b.cohesion_fit.a_se), ("b_Pa", b.cohesion_fit.b),
                       ("b_se_Pa", b.cohesion_fit.b_se), ("k", b.cohesion_fit.k), ("k_se", b.cohesion_fit.k_se),
                       ("residual_sd_Pa", b.cohesion_fit.residual_sd),
                       ("friction_intercept_deg", b.friction_fit.intercept),
                       ("friction_intercept_se_deg", b.friction_fit.intercept_se),
                       ("friction_slope_deg", b.friction_fit.slope), ("friction_slope_se_deg", b.friction_fit.slope_se),
                       ("friction_r_squared", b.friction_fit.r_squared)):
            close(f[col], v, what=f"{b.key} {col}")
            checked += 1
        pts = [p for p in points if p["key"] == b.key and p["quantity"] == b.quantity]
        assert len(pts) == 5, len(pts)
        for k, p in enumerate(pts):
            m = rpc_mc[(p["mohr_coulomb_key"], b.quantity)]  # each point is one Mohr–Coulomb fit
            assert f"box.length={b.box_length[k]:g}" in m.key, (m.key, b.box_length[k])
            close(p["x"], b.box_length[k] / 0.06, 1e-15)
            close(p["cohesion_Pa"], m.cohesion, what="c_R point")
            close(p["friction_angle_deg"], m.friction_angle, what="φ_R point")
            close(p["cohesion_se_Pa"], m.cohesion_se)
            close(p["friction_angle_se_deg"], m.friction_angle_se)
            checked += 5
        x = [float(p["x"]) for p in pts]
        intercept, slope = line_fit(x, [float(p["friction_angle_deg"]) for p in pts])
        close(b.friction_fit.intercept, intercept, 1e-9, f"{b.key} φ_R intercept against numpy")
        close(b.friction_fit.slope, slope, 1e-8, f"{b.key} φ_R slope against numpy")
        c_r = [float(p["cohesion_Pa"]) for p in pts]
        (ea, eb, ek), best_ssr = exponential_fit(x, c_r)
        cf = b.cohesion_fit
        ssr = ssr_exponential(x, c_r, cf.a, cf.b, cf.k)
        identified = cf.converged and math.isfinite(cf.k_se) and cf.k_se < cf.k
        print(f"      box-length fit {b.quantity}: server a={cf.a:.6g} b={cf.b:.6g} k={cf.k:.6g} SSR {ssr:.6g} "
              f"(converged {cf.converged}); scipy a={ea:.6g} b={eb:.6g} k={ek:.6g} SSR {best_ssr:.6g}")
        # The same least-squares minimum: the server's residual is not above scipy's, and the fitted
        # values at the points agree (they are defined even where the parameters are not, e.g. when
        # noisy points drive k to infinity and only b exp(−k x_min) is determined) ...
        assert ssr <= best_ssr * (1 + 1e-6) + 1e-12 * sum(v * v for v in c_r), (ssr, best_ssr)
        scale = max(abs(v) for v in c_r)
        for xi in x:
            mine = cf.a - (cf.a - cf.b) * math.exp(-cf.k * xi)
            theirs = ea - (ea - eb) * math.exp(-ek * xi)
            assert abs(mine - theirs) <= 1e-4 * scale, (xi, mine, theirs)
        # ... and where the minimum is a well-defined point, the same parameters.
        if identified:
            close(cf.a, ea, 1e-4, "a against scipy")
            close(cf.b, eb, 1e-4, "b against scipy")
            close(cf.k, ek, 1e-3, "k against scipy")
    return checked, runs


def check_records(out, cluster):
    """The S–δ records: two panels per size, every sample equal to the fetched file's /series."""
    import h5py
    _, rows = read_csv(os.path.join(out, "shear_force_records.csv"))
    by_run = {}
    for r in rows:
        by_run.setdefault(r["run_id"], []).append(r)
    panels = {(r["size"], r["panel"], r["cohesion_Pa"]) for r in rows}
    assert panels == {("large", "no_breakage", "inf"), ("large", "breakage", "200000"),
                      ("small", "no_breakage", "inf"), ("small", "breakage", "200000")}, panels
    assert len(by_run) == 8, sorted(by_run)
    assert {r["configuration"] for r in rows} == {
        "strength/pressure=5750/cohesion=inf", "strength/pressure=5750/cohesion=200000",
        "strength_small/cohesion=inf", "strength_small/cohesion=200000"}, {r["configuration"] for r in rows}
    run_id = sorted(by_run)[0]
    h5 = os.path.join(cluster.tmp, "record.h5")
    cluster.rubble("fetch", run_id, "-o", h5)
    with h5py.File(h5, "r") as f:
        delta = f["series/shear_displacement"][()]
        force = f["series/shear_force"][()]
    mine = by_run[run_id]
    assert len(mine) == len(delta) > 5, (len(mine), len(delta))
    for r, d, s in zip(mine, delta, force):
        assert float(r["shear_displacement_m"]) == d and float(r["shear_force_N"]) == s, (r, d, s)
    return len(rows)


def check_split(cluster, campaign, a, runs, files):
    """The events before and during shearing: each run's (ListRuns, `rubble runs`) equal its file's
    /summary and add up; the analysis's statistics (GetAnalysis, `rubble analysis`) equal those
    recomputed from the runs. Returns how many numbers were compared."""
    checked = 0
    for run in runs:
        f = files[run.id]
        assert f["before"] + f["during"] == f["events"] == run.result.breakage_events, (run.id, f)
        for q, key in zip(SPLIT, ("before", "during")):
            assert run.result.HasField(q), (run.id, q)
            assert getattr(run.result, q) == f[key], (run.id, q, getattr(run.result, q), f[key])
            checked += 1
    # c = 50 kPa breaks blocks; whether before or during shearing is the engine's business.
    assert sum(f["events"] for f in files.values()) > 0
    print(f"      breakage events: {sum(f['before'] for f in files.values())} before shearing, "
          f"{sum(f['during'] for f in files.values())} during, over {len(runs)} runs")

    # The analysis: mean and sample sd over packings, recomputed.
    for c in a.configurations:
        mine = [files[r.id] for r in runs if r.configuration == c.configuration]
        for q, key in zip(SPLIT, ("before", "during")):
            xs = [f[key] for f in mine]
            stat = getattr(c, q)
            assert stat.n == len(xs) == c.succeeded, (c.configuration, q, stat)
            close(stat.mean, statistics.mean(xs), what=f"{c.configuration} {q} mean")
            close(stat.sd, statistics.stdev(xs) if len(xs) > 1 else 0.0, what=f"{c.configuration} {q} sd")
            checked += 2

    # The CLI: runs (csv, json, table) and analysis (csv, table).
    rows = list(csv.DictReader(cluster.rubble("runs", "--campaign", campaign, "--format", "csv", "--kind",
                                              "shear").stdout.splitlines()))
    assert len(rows) == len(runs)
    for r in rows:
        f = files[r["run_id"]]
        assert (int(r["breakage_events_before_shearing"]), int(r["breakage_events_during_shearing"])) == \
               (f["before"], f["during"]), r
        checked += 2
    for r in cluster.runs(campaign):
        if r["kind"] == "JOB_KIND_SHEAR":
            f = files[r["id"]]
            assert int(r["result"]["breakage_events_before_shearing"]) == f["before"], r["result"]
            assert int(r["result"]["breakage_events_during_shearing"]) == f["during"], r["result"]
        else:  # packings do not split their (zero) breakage events
            assert "breakage_events_before_shearing" not in r.get("result", {}), r
    table = cluster.rubble("runs", "--campaign", campaign).stdout
    assert "events before" in table.splitlines()[0] and "events during" in table.splitlines()[0], table
    rows = list(csv.DictReader(cluster.rubble("analysis", campaign, "--format", "csv").stdout.splitlines()))
    by_name = {c.configuration: c for c in a.configurations}
    for r in rows:
        c = by_name[r["configuration"]]
        for q in SPLIT:
            stat = getattr(c, q)
            assert float(r[f"{q}_mean"]) == stat.mean and float(r[f"{q}_sd"]) == stat.sd, (r, stat)
            assert int(r[f"{q}_n"]) == stat.n
            checked += 2
    table = cluster.rubble("analysis", campaign).stdout
    assert "events before" in table and "events during" in table, table
    return checked


def check_cumulative_breakage(out, a, runs, files):
    """cumulative_breakage.csv: per configuration with breakage (finite c), sample 0 at δ = 0 the
    mean ± sd over packings of the events before shearing (/summary), then every /series sample's δ
    and the mean ± sd of breakage_count, recomputed from the runs' files."""
    _, rows = read_csv(os.path.join(out, "cumulative_breakage.csv"))
    breaking = [c for c in a.configurations if math.isfinite(c.cohesion) and c.succeeded > 0]
    assert [c for c in by_first(rows, "configuration")] == [c.configuration for c in breaking], \
        (list(by_first(rows, "configuration")), [c.configuration for c in breaking])
    mine = by_first(rows, "configuration")
    checked = 0
    for c in breaking:
        fs = [files[r.id] for r in runs if r.configuration == c.configuration]
        crows = mine[c.configuration]
        samples = len(fs[0]["delta"])
        assert all(len(f["delta"]) == samples for f in fs)
        assert len(crows) == samples + 1, (c.configuration, len(crows), samples)
        for k, r in enumerate(crows):
            assert (r["group"], r["size"]) == (c.group, c.size), r
            close(r["box_length_m"], c.box_length)
            close(r["pressure_Pa"], c.pressure)
            close(r["cohesion_Pa"], c.cohesion)
            assert int(r["sample"]) == k and int(r["runs"]) == len(fs), r
            if k == 0:
                delta, counts = 0.0, [f["before"] for f in fs]
            else:
                deltas = {f["delta"][k - 1] for f in fs}
                assert len(deltas) == 1, (c.configuration, k, deltas)  # one sampling grid
                delta, counts = deltas.pop(), [f["count"][k - 1] for f in fs]
            assert float(r["shear_displacement_m"]) == delta, (r, delta)
            close(r["breakage_count_mean"], statistics.mean(counts), what=f"{c.configuration} sample {k} mean")
            close(r["breakage_count_sd"], statistics.stdev(counts) if len(counts) > 1 else 0.0,
                  what=f"{c.configuration} sample {k} sd")
            checked += 3
        # The last sample holds every event of the run.
        close(crows[-1]["breakage_count_mean"], statistics.mean(f["events"] for f in fs))
    return checked


def by_first(rows, field):
    out = {}
    for r in rows:
        out.setdefault(r[field], []).append(r)
    return out


def strip_split(cluster):
    """The data directory as a schema-1 server left it: results without the split."""
    pb, _, _, _, channel = cluster.stubs()
    channel.close()
    db = sqlite3.connect(os.path.join(cluster.tmp, "data", "rubble.sqlite3"))
    try:
        for rid, blob in db.execute("SELECT id, result_pb FROM runs WHERE result_pb IS NOT NULL").fetchall():
            r = pb.RunResult.FromString(blob)
            for q in SPLIT:
                r.ClearField(q)
            db.execute("UPDATE runs SET result_pb = ? WHERE id = ?", (r.SerializeToString(), rid))
        db.execute("PRAGMA user_version = 1")
        db.commit()
    finally:
        db.close()


def test_report(cluster):
    t0 = time.monotonic()
    cluster.start_server()
    campaign, out, _ = cluster.submit(CAMPAIGN, "campaign")
    assert "34 shear runs + 12 packings" in out, out
    workers = [cluster.start_worker("w1", until_drained=True), cluster.start_worker("w2", until_drained=True)]
    for w in workers:
        assert w.wait(timeout=600) == 0, f"worker exited with {w.returncode}"
    status = cluster.rubble("status", campaign).stdout
    assert '": done' in status, status
    t_campaign = time.monotonic() - t0

    # The analysis command shows the box-length fits too.
    table = cluster.rubble("analysis", campaign).stdout
    assert "box-length fit" in table, table
    bl_csv = cluster.rubble("analysis", campaign, "--format", "csv", "--part", "box_length_effect").stdout.splitlines()
    assert len(bl_csv) == 3 and bl_csv[0].startswith("key,quantity,points,block_width,"), bl_csv

    report_dir = os.path.join(cluster.tmp, "report")
    t1 = time.monotonic()
    r = cluster.rubble("report", campaign, "-o", report_dir)
    t_report = time.monotonic() - t1
    listed = sorted(os.path.basename(p) for p in r.stdout.split())
    expected = sorted([f"{n}.{e}" for n in FIGURES for e in ("png", "svg")] + [f"{n}.csv" for n in CSVS])
    assert listed == expected, f"listed {listed}\nexpected {expected}\nstderr:\n{r.stderr}"
    assert sorted(os.listdir(report_dir)) == expected, sorted(os.listdir(report_dir))
    for n in FIGURES:
        check_png(os.path.join(report_dir, n + ".png"))
        check_svg(os.path.join(report_dir, n + ".svg"))
    checked, runs = check_numbers(report_dir, cluster, campaign)
    samples = check_records(report_dir, cluster)
    a, _ = cluster.analysis_and_runs(campaign)
    files = cluster.run_files(runs)
    split = check_split(cluster, campaign, a, runs, files)
    cumulative = check_cumulative_breakage(report_dir, a, runs, files)
    # Each file fetched once: the records' runs and every run with breakage.
    _, records = read_csv(os.path.join(report_dir, "shear_force_records.csv"))
    breaking = {c.configuration for c in a.configurations if math.isfinite(c.cohesion)}
    fetched = {r["run_id"] for r in records} | {r.id for r in runs if r.configuration in breaking}
    assert f"fetching {len(fetched)} artifacts" in r.stderr, (len(fetched), r.stderr)
    print(f"      campaign {t_campaign:.1f} s, report {t_report:.1f} s; {len(FIGURES)} figures, {checked} numbers "
          f"checked against the RPCs, {samples} S–δ samples, {split} breakage splits and statistics, "
          f"{cumulative} cumulative-breakage numbers against the HDF5 files")

    # Again into the same directory, without the records: the files it writes are replaced, the
    # others (the records' figures) left alone.
    r = cluster.rubble("report", campaign, "-o", report_dir, "--no-records")
    again = sorted(os.path.basename(p) for p in r.stdout.split())
    assert again == [e for e in expected if e.rpartition(".")[0] not in HDF5_FIGURES], again
    assert sorted(os.listdir(report_dir)) == expected, sorted(os.listdir(report_dir))
    assert "no S–δ records" in r.stderr and "fetching" not in r.stderr, r.stderr
    assert read_csv(os.path.join(report_dir, "cumulative_breakage.csv"))[1] == []

    # CSVs only: no Python is needed, not even a working one.
    csv_dir = os.path.join(cluster.tmp, "csv-only")
    cluster.rubble("report", campaign, "-o", csv_dir, "--csv-only", "--no-records", "--python", "/nonexistent/python3")
    assert sorted(os.listdir(csv_dir)) == sorted(f"{n}.csv" for n in CSVS)

    # Errors: nothing written, a clear message, the documented status.
    bad_dir = os.path.join(cluster.tmp, "bad")
    r = cluster.rubble("report", "no-such-campaign", "-o", bad_dir, expect=3)
    assert r.stderr.startswith("rubble: not found: ") and "no-such-campaign" in r.stderr, r.stderr
    assert not os.path.exists(bad_dir), "a failed report left its directory behind"
    os.mkdir(bad_dir)
    cluster.rubble("report", "no-such-campaign", "-o", bad_dir, expect=3)
    assert os.listdir(bad_dir) == [], os.listdir(bad_dir)
    r = cluster.rubble("report", campaign, "-o", bad_dir, "--python", "/nonexistent/python3", expect=1)
    assert "cannot run /nonexistent/python3" in r.stderr and "--csv-only" in r.stderr, r.stderr
    assert os.listdir(bad_dir) == [], os.listdir(bad_dir)
    r = cluster.rubble("report", campaign, "-o", bad_dir, env={"RUBBLE_REPORT_SCRIPT": "/nonexistent/figures.py"},
                       expect=1)
    assert "figure script /nonexistent/figures.py does not exist" in r.stderr, r.stderr
    assert os.listdir(bad_dir) == [], os.listdir(bad_dir)
    r = cluster.rubble("report", campaign, expect=2)  # -o is required
    assert "--output" in r.stderr, r.stderr

    # A schema-1 database (results without the split, as a server before it stored them) is
    # migrated at start: the split comes back from the HDF5 files, equal to what the workers sent.
    cluster.restart_server(while_stopped=lambda: strip_split(cluster))
    assert f"{len(runs)} read from their HDF5 files, 0 already in the result, 0 unknown" in cluster.log("server"), \
        cluster.log("server")
    a2, runs2 = cluster.analysis_and_runs(campaign)
    assert sorted(r.SerializeToString(deterministic=True) for r in runs2) == \
           sorted(r.SerializeToString(deterministic=True) for r in runs)
    assert a2.SerializeToString(deterministic=True) == a.SerializeToString(deterministic=True)


if __name__ == "__main__":
    harness.main(lambda p: e2e.flags(p, stubs_required=True), setup=e2e.setup, keep_failed=True,
                 fixture=e2e.fixture(ReportCluster))
