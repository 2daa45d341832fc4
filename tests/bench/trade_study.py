#!/usr/bin/python3
"""Speed against accuracy, measured (docs/model.md, "Fidelity presets").

Runs one set of configurations at each fidelity preset and with one knob of the `paper` preset
changed at a time, over several packing seeds, and reports per variant:

  cost      wall time of the shear runs (sum over seeds), particle-steps/s, the deterministic
            work (particle-steps) and the speed-up over `paper` (wall-time ratio, same run)
  accuracy  for each ensemble statistic -- the mean over seeds of S̄, Sᵐ, τ̄_R, τ_Rᵐ, of the
            breakage count and of the dilation (the lid's rise over the shearing, a single
            point of a height that wanders by centimetres: only its mean over seeds says
            anything) -- the relative error against `paper` at the same cohesion, beside
            the noise floor: the seed-to-seed standard error of `paper`'s own mean, and the
            standard error of the paired difference (the same packings are used by every
            variant). |error| < 2 x the paired standard error is reported as "within noise".

Knobs (each changes one value of `paper`, at the breakable cohesion only):
  time_step_fraction       Δt as a fraction of the intact blocks' critical step
  shear_rate               δ̇; the inertial number I = γ̇ d √(ρ / P) is reported, with
                           γ̇ = δ̇ / H (H the box height) and d = √(4 w h / π) the block's
                           equivalent diameter
  breakage_check_interval  steps between breakage checks
  mesh_spacing             boundary mesh spacing of the breakage check, fraction of w
  fragment_time_step       what a fragment too small for Δt gets: paper's mass_scaling against
                           adaptive (exact) and refuse (the rule before «7»)
  mode                     the geometric mode: polyhedra (3D, the pseudo-2D box with front and back
                           walls) against paper's prisms; 8-15x the cost, so only when asked for

The converged reference (--reference, on by default): `paper` at half its time step with the
adaptive fragment step, at the breakable cohesion, so that the error of `paper` itself is
measured: its row "converged (paper, dt/2, adaptive)" is reported against paper like the
others, and paper's own error against it is the same number with the opposite sign.

Output in --out (default out/trade-study): runs/ (run files, packings and HDF5 results, reused
on a second call with the same arguments), trade_study.csv (one row per variant and statistic),
trade_study_cost.csv (one row per variant), the printed table, and error_vs_cost.png/.svg.

  /usr/bin/python3 tests/bench/trade_study.py [--seeds 1,2,3,4,5] [--max-shear 0.03] [--jobs 2]
        [--size small] [--pressure 5750] [--cohesions 250e3,inf] [--presets paper,fast,draft,smoke]
        [--knobs time_step_fraction,shear_rate,breakage_check_interval,mesh_spacing,fragment_time_step[,mode] | none]
        [--no-reference]
"""
import argparse
import concurrent.futures
import csv
import json
import math
import os
import subprocess
import sys
import time

import h5py

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# Values of each knob tried against `paper` (paper's own value is the reference, not rerun).
KNOB_VALUES = {
    "time_step_fraction": [0.3, 0.6],
    "shear_rate": [0.05, 0.2],
    "breakage_check_interval": [5, 20],
    "mesh_spacing": [0.1, 0.2],
    "fragment_time_step": ["adaptive", "refuse"],
    # The geometric mode: polyhedra in the pseudo-2D box (8-15x the cost of prisms; not in the
    # default --knobs, see tests/bench/mode_agreement.py for the cheaper comparison).
    "mode": ["polyhedron"],
}
DEFAULT_KNOBS = [k for k in KNOB_VALUES if k != "mode"]
STATISTICS = [
    # (summary attribute, label, unit)
    ("mean_shear_force", "S_mean", "N"),
    ("max_shear_force", "S_max", "N"),
    ("mean_shear_resistance", "tauR_mean", "Pa"),
    ("max_shear_strength", "tauR_max", "Pa"),
    ("breakage_events", "breakage", "1"),
    # The lid's rise over the shearing (end minus start): one run's value is a single point of a
    # height that wanders by centimetres while shearing, so it is read only over seeds.
    ("dilation", "dilation", "m"),
]
SIZES = {"small": (0.030, 0.020), "large": (0.060, 0.040)}


def toml_float(x):
    return "inf" if math.isinf(x) else repr(float(x))


def knob_text(knob, value):
    if isinstance(value, str):
        return f'"{value}"'
    return str(int(value)) if knob == "breakage_check_interval" else repr(float(value))


def value_label(value):
    return value if isinstance(value, str) else f"{value:g}"


class Variant:
    def __init__(self, name, study, cohesion, preset="paper", knob=None, value=None, overrides=None):
        self.name, self.study, self.cohesion = name, study, cohesion
        self.preset, self.knob, self.value = preset, knob, value
        # {fidelity key: TOML text}: the knob's value, or several for the converged reference
        self.overrides = dict(overrides or {})
        if knob is not None:
            self.overrides[knob] = knob_text(knob, value)

    def key(self):
        c = "inf" if math.isinf(self.cohesion) else f"{self.cohesion:g}"
        return f"{self.name}@c={c}"


def variants(args):
    out = []
    for c in args.cohesions:
        for p in args.presets:
            out.append(Variant(p, "preset", c, preset=p))
    breakable = [c for c in args.cohesions if not math.isinf(c)]
    for knob in args.knobs:
        for c in breakable[:1]:
            for v in KNOB_VALUES[knob]:
                out.append(Variant(f"paper {knob}={value_label(v)}", knob, c, knob=knob, value=v))
    if args.reference:
        for c in breakable[:1]:
            out.append(Variant("converged (paper, dt/2, adaptive)", "reference", c,
                               overrides={"time_step": repr(args.paper_time_step / 2.0),
                                          "fragment_time_step": '"adaptive"'}))
    return out


def run_file(args, seed, variant):
    """The run file of one (seed, variant); the packing tables are the same for every variant."""
    lines = [f'[particles]\nsize = "{args.size}"\n', f"[packing]\nseed = {seed}\n"]
    if variant is None:
        return "\n".join(lines)
    lines.append(f"[breakage]\ncohesion = {toml_float(variant.cohesion)}\n")
    lines.append(f"[loading]\npressure = {toml_float(args.pressure)}\n")
    fid = [f'[fidelity]\npreset = "{variant.preset}"', f"max_shear_displacement = {args.max_shear!r}"]
    for key, text in variant.overrides.items():
        fid.append(f"{key} = {text}")
    lines.append("\n".join(fid) + "\n")
    lines.append(f"[analysis]\nwindow = {args.max_shear!r}\n")
    return "\n".join(lines)


def slug(text):
    return "".join(ch if ch.isalnum() or ch in ".-" else "_" for ch in text)


def run(cmd, log):
    with open(log, "w") as f:
        r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT)
    if r.returncode != 0:
        with open(log) as f:
            tail = f.read()[-2000:]
        raise RuntimeError(f"{' '.join(cmd)} failed with exit {r.returncode}:\n{tail}")


def make_packing(args, seed, runs):
    path = os.path.join(runs, f"packing-{args.size}-{seed}.h5")
    if not os.path.exists(path):
        toml = os.path.join(runs, f"packing-{args.size}-{seed}.toml")
        with open(toml, "w") as f:
            f.write(run_file(args, seed, None))
        run([args.sim, "pack", toml, "-o", path], path + ".log")
    return path


def shear(args, seed, variant, packing, runs):
    stem = os.path.join(runs, f"{slug(variant.key())}-seed{seed}")
    out = stem + ".h5"
    if not os.path.exists(out):
        with open(stem + ".toml", "w") as f:
            f.write(run_file(args, seed, variant))
        run([args.sim, "shear", stem + ".toml", "--packing", packing, "-o", out, "--threads", "1"], stem + ".log")
    with h5py.File(out, "r") as f:
        s = f["summary"].attrs
        m = f["meta"].attrs
        row = {a: float(s[a]) for a, _, _ in STATISTICS}
        row.update(wall=float(m["wall_time"]), particle_steps=float(s["particle_steps"]),
                   steps=float(s["steps"]), time_step=float(s["time_step"]),
                   critical_time_step=float(s["critical_time_step"]),
                   shear_rate=float(json.loads(m["fidelity"])["shear_rate"]))
    return row


def paper_time_step(sim):
    """paper's Δt, s, as `rubble-sim presets` lists it (the presets are data, not a copy here)."""
    out = subprocess.run([sim, "presets"], capture_output=True, text=True, check=True).stdout
    for line in out.splitlines():
        words = line.split()
        if words and words[0] == "paper":
            return float(words[words.index("dt") + 1])
    raise RuntimeError("rubble-sim presets does not list paper")


def mean_se(xs):
    n = len(xs)
    m = sum(xs) / n
    if n < 2:
        return m, float("nan")
    var = sum((x - m) ** 2 for x in xs) / (n - 1)
    return m, math.sqrt(var / n)


def inertial_number(args, rate):
    w, h = SIZES[args.size]
    d = math.sqrt(4.0 * w * h / math.pi)
    return rate / args.box_height * d * math.sqrt(args.density / args.pressure)


def analyse(args, vs, results):
    """Rows of the accuracy table and of the cost table."""
    reference = {v.cohesion: v for v in vs if v.study == "preset" and v.preset == "paper"}
    acc, cost = [], []
    for v in vs:
        rows = results[v.key()]
        ref = results[reference[v.cohesion].key()]
        wall = sum(r["wall"] for r in rows)
        ps = sum(r["particle_steps"] for r in rows)
        ref_wall = sum(r["wall"] for r in ref)
        rate = rows[0]["shear_rate"]  # as the run recorded it (/meta fidelity)
        c = {"variant": v.name, "study": v.study, "cohesion_Pa": v.cohesion, "seeds": len(rows),
             "wall_s": wall, "wall_per_run_s": wall / len(rows), "particle_steps": ps,
             "particle_steps_per_s": ps / wall if wall > 0 else float("nan"),
             "speedup": ref_wall / wall if wall > 0 else float("nan"),
             "work_ratio": sum(r["particle_steps"] for r in ref) / ps,
             "time_step_s": rows[0]["time_step"], "dt_over_critical": rows[0]["time_step"] / rows[0]["critical_time_step"],
             "inertial_number": inertial_number(args, rate)}
        cost.append(c)
        for attr, label, unit in STATISTICS:
            xs = [r[attr] for r in rows]
            ys = [r[attr] for r in ref]
            m, se = mean_se(xs)
            mr, ser = mean_se(ys)
            _, se_diff = mean_se([x - y for x, y in zip(xs, ys)])
            scale = abs(mr) if mr != 0 else float("nan")
            err = (m - mr) / scale
            acc.append({"variant": v.name, "study": v.study, "cohesion_Pa": v.cohesion, "statistic": label,
                        "unit": unit, "mean": m, "se": se, "paper_mean": mr, "paper_se": ser,
                        "relative_error": err, "paper_relative_se": ser / scale,
                        "paired_relative_se": se_diff / scale,
                        "within_noise": int(abs(err) <= 2.0 * se_diff / scale) if se_diff > 0 else int(err == 0),
                        "speedup": c["speedup"], "wall_per_run_s": c["wall_per_run_s"]})
    return acc, cost


def write_csv(path, rows):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{x:.6g}" if isinstance(x, float) else x) for k, x in r.items()})


def print_table(acc, cost):
    by = {}
    for a in acc:
        by.setdefault((a["variant"], a["cohesion_Pa"]), {})[a["statistic"]] = a
    labels = [label for _, label, _ in STATISTICS]
    head = f"{'variant':<34} {'c':>7} {'wall/run':>9} {'Mps/s':>6} {'speedup':>7} {'work':>6} {'I':>8}  " + \
           "  ".join(f"{l:>15}" for l in labels)
    print(head)
    print("-" * len(head))
    for c in cost:
        cells = by[(c["variant"], c["cohesion_Pa"])]
        coh = "inf" if math.isinf(c["cohesion_Pa"]) else f"{c['cohesion_Pa'] / 1e3:g}k"
        errs = []
        for l in labels:
            a = cells[l]
            if not math.isfinite(a["relative_error"]):
                errs.append(f"{'n/a':>15}")
            else:
                mark = " " if a["within_noise"] else "*"
                errs.append(f"{100 * a['relative_error']:+6.1f}%±{100 * a['paired_relative_se']:4.1f}{mark}".rjust(15))
        print(f"{c['variant']:<34} {coh:>7} {c['wall_per_run_s']:8.1f}s {c['particle_steps_per_s'] / 1e6:6.2f} "
              f"{c['speedup']:6.1f}x {c['work_ratio']:5.1f}x {c['inertial_number']:8.2g}  " + "  ".join(errs))
    print("speedup: paper's wall time / the variant's (same study, noisy); work: paper's particle-steps / "
          "the variant's (deterministic)")
    print("errors: mean over seeds relative to paper at the same c, ± the paired standard error "
          "of the difference; * = beyond 2 standard errors")
    print("paper's own seed-to-seed standard error (noise floor): " + ", ".join(
        f"{a['statistic']} {100 * a['paper_relative_se']:.1f}% (c={a['cohesion_Pa']:g})"
        for a in acc if a["variant"] == "paper" and math.isfinite(a["paper_relative_se"])))


def plot(out, acc):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    stats = [label for _, label, _ in STATISTICS]
    fig, axes = plt.subplots(1, len(stats), figsize=(4 * len(stats), 4), sharex=True)
    markers = {"preset": "o", "time_step_fraction": "s", "shear_rate": "^",
               "breakage_check_interval": "D", "mesh_spacing": "v", "fragment_time_step": "P",
               "reference": "*"}
    for ax, stat in zip(axes, stats):
        rows = [a for a in acc if a["statistic"] == stat and a["variant"] != "paper"
                and math.isfinite(a["relative_error"])]
        for study in markers:
            pts = [a for a in rows if a["study"] == study]
            if not pts:
                continue
            ax.errorbar([a["speedup"] for a in pts], [100 * abs(a["relative_error"]) for a in pts],
                        yerr=[100 * a["paired_relative_se"] for a in pts], fmt=markers[study],
                        label=study, capsize=2)
            for a in pts:
                tag = a["variant"].replace("paper ", "")
                if not math.isinf(a["cohesion_Pa"]):
                    tag += f" c={a['cohesion_Pa'] / 1e3:g}k"
                ax.annotate(tag, (a["speedup"], 100 * abs(a["relative_error"])), fontsize=6,
                            xytext=(3, 3), textcoords="offset points")
        floor = [100 * a["paper_relative_se"] for a in acc if a["statistic"] == stat and a["variant"] == "paper"
                 and math.isfinite(a["paper_relative_se"])]
        if floor:
            ax.axhline(max(floor), color="grey", ls="--", lw=1, label="paper's seed SE")
        ax.set_xscale("log")
        ax.set_xlabel("speed-up over paper (wall time)")
        ax.set_ylabel(f"|error| of mean {stat}, %")
        ax.set_title(stat)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    for ext in ("png", "svg"):
        fig.savefig(os.path.join(out, f"error_vs_cost.{ext}"), dpi=120)
    plt.close(fig)


def parse_seeds_and_cohesions(ap, args):
    """--seeds and --cohesions (comma-separated) into lists of int and float, or ap.error."""
    try:
        args.seeds = [int(s) for s in args.seeds.split(",") if s]
        args.cohesions = [float(c) for c in args.cohesions.split(",") if c]
    except ValueError as e:
        ap.error(f"--seeds/--cohesions: {e}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim", default=os.path.join(ROOT, "build", "rubble-sim"))
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "trade-study"))
    ap.add_argument("--size", default="small", choices=sorted(SIZES))
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--pressure", type=float, default=5.75e3, help="P, Pa")
    ap.add_argument("--cohesions", default="250e3,inf", help="c values, Pa (inf: no breakage)")
    ap.add_argument("--max-shear", type=float, default=0.03, help="shortened δ_max (and window), m")
    ap.add_argument("--presets", default="paper,fast,draft,smoke")
    ap.add_argument("--knobs", default=",".join(DEFAULT_KNOBS))
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--box-height", type=float, default=0.4, help="H for the inertial number, m")
    ap.add_argument("--density", type=float, default=917.0, help="ρ for the inertial number, kg/m³")
    ap.add_argument("--no-reference", dest="reference", action="store_false",
                    help="skip the converged reference (paper at dt/2 with the adaptive fragment step)")
    args = ap.parse_args()
    parse_seeds_and_cohesions(ap, args)
    args.presets = [p for p in args.presets.split(",") if p]
    args.knobs = [] if args.knobs in ("", "none") else args.knobs.split(",")
    for k in args.knobs:
        if k not in KNOB_VALUES:
            ap.error(f"--knobs: unknown knob '{k}' (known: {', '.join(KNOB_VALUES)})")
    if "paper" not in args.presets:
        ap.error("--presets must include paper: it is the reference")
    if not os.access(args.sim, os.X_OK):
        ap.error(f"--sim: {args.sim} is not an executable (run deploy/build.sh)")
    if not args.pressure > 0.0:
        ap.error(f"--pressure = {args.pressure} Pa: must be > 0")

    args.paper_time_step = paper_time_step(args.sim)
    runs = os.path.join(args.out, "runs")
    os.makedirs(runs, exist_ok=True)
    vs = variants(args)
    t0 = time.time()
    with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
        packings = dict(zip(args.seeds, pool.map(lambda s: make_packing(args, s, runs), args.seeds)))
        print(f"packings: {len(packings)} ({time.time() - t0:.0f} s)", flush=True)
        # Most expensive first so that the pool ends evenly.
        jobs = sorted(((v, s) for v in vs for s in args.seeds), key=lambda vs_: vs_[0].preset != "paper" or bool(vs_[0].overrides))
        futures = {pool.submit(shear, args, s, v, packings[s], runs): (v, s) for v, s in jobs}
        results = {v.key(): [None] * len(args.seeds) for v in vs}
        failed = {}
        done = 0
        for fut in concurrent.futures.as_completed(futures):
            v, s = futures[fut]
            done += 1
            try:
                row = fut.result()
            except RuntimeError as e:
                # A variant the engine refuses (e.g. a time step beyond the limit) is a result
                # too: reported, left out of the table, the study goes on.
                failed.setdefault(v.key(), str(e).strip().splitlines()[-1])
                print(f"[{done}/{len(futures)}] {v.key()} seed {s}: FAILED: {failed[v.key()]}", flush=True)
                continue
            results[v.key()][args.seeds.index(s)] = row
            print(f"[{done}/{len(futures)}] {v.key()} seed {s}: {row['wall']:.1f} s"
                  f" ({time.time() - t0:.0f} s elapsed)", flush=True)
    if any(v.study == "preset" and v.preset == "paper" and v.key() in failed for v in vs):
        print("the paper reference itself failed: no table", file=sys.stderr)
        return 1
    vs = [v for v in vs if v.key() not in failed]
    acc, cost = analyse(args, vs, results)
    write_csv(os.path.join(args.out, "trade_study.csv"), acc)
    write_csv(os.path.join(args.out, "trade_study_cost.csv"), cost)
    print(f"\n{args.size} blocks, P = {args.pressure:g} Pa, δ_max = {args.max_shear:g} m, seeds {args.seeds}, "
          f"{args.jobs} jobs at once, {time.time() - t0:.0f} s in all\n")
    print_table(acc, cost)
    plot(args.out, acc)
    for key, message in failed.items():
        print(f"failed: {key}: {message}")
    print(f"\nwrote {args.out}/trade_study.csv, trade_study_cost.csv, error_vs_cost.png, error_vs_cost.svg")


if __name__ == "__main__":
    sys.exit(main())
