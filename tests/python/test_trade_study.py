#!/usr/bin/python3
"""The trade-study command (tests/bench/trade_study.py) on a study small enough for CI.

Runs it on large blocks, two packing seeds, δ_max = 6 mm, presets paper and smoke, and the
shear-rate knob, then checks what a user reads:
  * every output exists: the two CSVs (one row per variant and statistic, one per variant),
    error_vs_cost.png (a PNG matplotlib can read) and .svg (XML with an <svg> root);
  * the numbers: each variant's mean, standard error and relative error against paper are
    recomputed here from the HDF5 files it wrote (read with h5py), the paired standard error
    from the seed-by-seed differences, the particle-steps and wall times from /summary and /meta;
  * paper against itself has error 0, and a run file's variant is what it claims (preset, knob);
  * a second call reuses the runs (no run is redone) and gives the same CSV;
  * bad arguments are refused with the option named, before anything runs.

    /usr/bin/python3 tests/python/test_trade_study.py --sim build/rubble-sim [-k TEST]
"""
import csv
import math
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import h5py

HERE = os.path.dirname(os.path.abspath(__file__))
STUDY = os.path.join(os.path.dirname(HERE), "bench", "trade_study.py")
sys.path.insert(0, os.path.dirname(STUDY))
sys.path.insert(0, os.path.dirname(HERE))
from trade_study import slug  # noqa: E402  (the study's file names; the numbers are recomputed here)
import harness  # noqa: E402  (tests/harness.py)

SIM = None  # the rubble-sim executable (--sim)

STATS = {"S_mean": "mean_shear_force", "S_max": "max_shear_force", "tauR_mean": "mean_shear_resistance",
         "tauR_max": "max_shear_strength", "breakage": "breakage_events",
         "dilation": "dilation"}
ARGS = ["--size", "large", "--seeds", "1,2", "--max-shear", "0.006", "--presets", "paper,smoke",
        "--knobs", "shear_rate,fragment_time_step", "--cohesions", "100e3,inf", "--jobs", "2"]
REFERENCE = "converged (paper, dt/2, adaptive)"


def study(sim, out, *extra):
    return subprocess.run([sys.executable, STUDY, "--sim", sim, "--out", out, *extra], capture_output=True,
                          text=True, timeout=900)


def close(a, b, what, rel=1e-5):
    a, b = float(a), float(b)
    if math.isnan(a) and math.isnan(b):
        return
    assert abs(a - b) <= rel * max(abs(a), abs(b), 1e-300), f"{what}: {a} vs {b}"


def mean_se(xs):
    n = len(xs)
    m = sum(xs) / n
    return m, math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1) / n)


def test_bad_arguments_refused(out):
    """Refused arguments: named, nothing run."""
    for bad, words in ((["--knobs", "warp"], ["--knobs", "warp"]), (["--presets", "fast"], ["paper"]),
                       (["--pressure", "-1"], ["--pressure", "Pa"]), (["--seeds", "a"], ["--seeds"])):
        p = study(SIM, os.path.join(out, "bad"), *bad)
        assert p.returncode == 2, (bad, p.returncode, p.stderr)
        for w in words:
            assert w in p.stderr, (bad, w, p.stderr)
        assert not os.path.exists(os.path.join(out, "bad")), bad
    print("bad arguments refused with the option named, nothing written")


def test_study(out):
    """The study's outputs, its numbers recomputed from its runs, and a second call that reuses them."""
    sim = SIM
    p = study(sim, out, *ARGS)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    for name in ("trade_study.csv", "trade_study_cost.csv", "error_vs_cost.png", "error_vs_cost.svg"):
        assert os.path.getsize(os.path.join(out, name)) > 0, name
    with open(os.path.join(out, "error_vs_cost.png"), "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.image
    assert matplotlib.image.imread(os.path.join(out, "error_vs_cost.png")).shape[0] > 100
    assert ET.parse(os.path.join(out, "error_vs_cost.svg")).getroot().tag.endswith("svg")
    assert "paper shear_rate=0.2" in p.stdout and "tauR_mean" in p.stdout, p.stdout

    with open(os.path.join(out, "trade_study.csv")) as f:
        acc = list(csv.DictReader(f))
    with open(os.path.join(out, "trade_study_cost.csv")) as f:
        cost = list(csv.DictReader(f))
    variants = {(r["variant"], float(r["cohesion_Pa"])) for r in cost}
    expected = {("paper", 100e3), ("smoke", 100e3), ("paper", math.inf), ("smoke", math.inf),
                ("paper shear_rate=0.05", 100e3), ("paper shear_rate=0.2", 100e3),
                ("paper fragment_time_step=adaptive", 100e3), ("paper fragment_time_step=refuse", 100e3),
                (REFERENCE, 100e3)}
    assert variants == expected, variants
    assert len(acc) == len(expected) * len(STATS), len(acc)

    runs = os.path.join(out, "runs")

    def summaries(variant, c):
        key = f"{variant}@c={'inf' if math.isinf(c) else f'{c:g}'}"
        rows = []
        for seed in (1, 2):
            path = os.path.join(runs, f"{slug(key)}-seed{seed}.h5")
            with h5py.File(path, "r") as f:
                s, m = dict(f["summary"].attrs), dict(f["meta"].attrs)
                preset = m["preset"]
                preset = preset.decode() if isinstance(preset, bytes) else preset
                # δ_max (and the window) are shortened for the study: every run is "+custom".
                base = "paper" if variant == REFERENCE else variant.split()[0]
                assert preset == base + "+custom", (path, preset)
                rows.append((s, m))
        return rows

    checked = 0
    for r in acc:
        variant, c, stat = r["variant"], float(r["cohesion_Pa"]), r["statistic"]
        own = [float(s[STATS[stat]]) for s, _ in summaries(variant, c)]
        ref = [float(s[STATS[stat]]) for s, _ in summaries("paper", c)]
        m, se = mean_se(own)
        mr, ser = mean_se(ref)
        close(r["mean"], m, f"{variant} {stat} mean")
        close(r["se"], se, f"{variant} {stat} se")
        close(r["paper_mean"], mr, f"{variant} {stat} paper mean")
        if mr != 0:
            close(r["relative_error"], (m - mr) / abs(mr), f"{variant} {stat} error")
            _, se_d = mean_se([a - b for a, b in zip(own, ref)])
            close(r["paired_relative_se"], se_d / abs(mr), f"{variant} {stat} paired se")
        if variant == "paper" and mr != 0:
            assert float(r["relative_error"]) == 0.0
        checked += 1
    for r in cost:
        variant, c = r["variant"], float(r["cohesion_Pa"])
        rows = summaries(variant, c)
        ref = summaries("paper", c)
        wall = sum(float(mm["wall_time"]) for _, mm in rows)
        ps = sum(float(s["particle_steps"]) for s, _ in rows)
        close(r["wall_s"], wall, f"{variant} wall")
        close(r["particle_steps"], ps, f"{variant} particle steps")
        close(r["work_ratio"], sum(float(s["particle_steps"]) for s, _ in ref) / ps, f"{variant} work")
        close(r["speedup"], sum(float(mm["wall_time"]) for _, mm in ref) / wall, f"{variant} speedup")
        # A faster shearing rate needs fewer steps for the same δ_max: 10 x fewer shearing
        # steps (release and consolidation, before shearing, are the same for both).
        if variant == "paper shear_rate=0.2":
            assert float(r["work_ratio"]) > 1.1, r
            for (s, _), (ps, _) in zip(rows, ref):
                shearing = float(s["steps"]) - float(s["shear_start_time"]) / float(s["time_step"])
                paper_shearing = float(ps["steps"]) - float(ps["shear_start_time"]) / float(ps["time_step"])
                close(paper_shearing / shearing, 10.0, "shearing steps at 10 x paper's rate", rel=0.02)
            close(r["inertial_number"], 10 * float([q for q in cost if q["variant"] == "paper"][0]["inertial_number"]),
                  "I at 10 x paper's rate")
        checked += 1
    print(f"{checked} rows of the two CSVs recomputed from the runs' HDF5 files")

    # The fragment time-step variants and the converged reference ran what they say.
    def rule(s):
        r = s["fragment_time_step"]
        return r.decode() if isinstance(r, bytes) else str(r)
    for (s, _), (ps, _) in zip(summaries(REFERENCE, 100e3), summaries("paper", 100e3)):
        assert rule(s) == "adaptive" and rule(ps) == "mass_scaling", (rule(s), rule(ps))
        close(s["time_step"], 0.5 * float(ps["time_step"]), "the reference's time step")
        assert float(s["fragment_added_mass"]) == 0.0
    for s, _ in summaries("paper fragment_time_step=refuse", 100e3):
        assert rule(s) == "refuse" and float(s["fragment_added_mass"]) == 0.0
    print("the reference runs paper at dt/2 with the adaptive step; the refuse variant refuses")

    # A second call reuses every run and writes the same numbers.
    before = {n: os.path.getmtime(os.path.join(runs, n)) for n in os.listdir(runs) if n.endswith(".h5")}
    with open(os.path.join(out, "trade_study.csv")) as f:
        first = f.read()
    p = study(sim, out, *ARGS)
    assert p.returncode == 0, p.stderr[-3000:]
    after = {n: os.path.getmtime(os.path.join(runs, n)) for n in os.listdir(runs) if n.endswith(".h5")}
    assert before == after, "runs were redone"
    with open(os.path.join(out, "trade_study.csv")) as f:
        assert f.read() == first
    print("a second call reuses the runs and gives the same table")


def flags(p):
    p.add_argument("--sim", required=True)


def setup(args):
    global SIM
    SIM = os.path.abspath(args.sim)


if __name__ == "__main__":
    harness.main(flags, setup=setup)
