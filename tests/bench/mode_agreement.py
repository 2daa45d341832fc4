#!/usr/bin/python3
"""Polyhedron (3D) mode against prism (2.5D) mode on the shear box, measured.

docs/model.md, "Polyhedron mode": on a block of the shear box both modes run the same contact
law with the same length scale, so they agree step for step until the out-of-plane mode of the
3D bodies has grown ("Out of the plane"), and are expected to agree beyond that only in their
statistics. This study checks that: for each packing seed it makes ONE packing
(`rubble-sim pack`) and shears it in both modes (`[fidelity] mode = "prism"` and
`"polyhedron"`, everything else equal) at each cohesion, then reports per cohesion and
statistic

  prism      mean over seeds ± the seed-to-seed standard error
  polyhedron the same
  difference the mean paired difference (polyhedron − prism; the same packing is used by both
             modes) ± the standard error of the paired differences, the difference relative to
             prism's mean, and "within noise" when |difference| < 2 × the paired standard error

for the /summary statistics S̄, Sᵐ, τ̄_R, τ_Rᵐ, the breakage events (all, and before shearing)
and the consolidated porosity, and the cost of each mode: the wall time of the shear runs
(/meta wall_time, summed over seeds), the particle-steps (/summary particle_steps) per second,
and the ratio of the wall times (polyhedron / prism), per cohesion and in all.

The helpers (run file, packing, shear run, mean and standard error) are tests/bench/trade_study.py's.
Wall times are of runs side by side (--jobs at once) on a machine that may be doing other work:
the ratio is the number to read, not the seconds.

Output in --out (default out/mode-agreement): runs/ (run files, logs, packings and HDF5 results,
reused on a second call with the same arguments, so that a second call only re-analyses),
mode_agreement.csv (one row per cohesion and statistic), mode_agreement_cost.csv (one row per
mode and cohesion, and per mode over all cohesions), and the printed table.

  /usr/bin/python3 tests/bench/mode_agreement.py [--seeds 1,2,3,4,5] [--size large]
        [--preset smoke] [--max-shear 0.03] [--pressure 5750] [--cohesions 100e3,inf] [--jobs 2]
        [--sim build/rubble-sim] [--out out/mode-agreement]
"""
import argparse
import concurrent.futures
import json
import math
import os
import sys
import time

import h5py

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import trade_study  # noqa: E402  (the run file, packing, shear run and statistics helpers)

ROOT = trade_study.ROOT
MODES = ("prism", "polyhedron")
STATISTICS = trade_study.STATISTICS + [
    # (summary attribute, label, unit), beyond the trade study's
    ("breakage_events_before_shearing", "breakage_before", "1"),
    ("porosity_consolidated", "porosity", "1"),
]


def cohesion_label(c):
    return "inf" if math.isinf(c) else f"{c / 1e3:g}k"


def variant(args, mode, cohesion):
    """The trade study's Variant for one (mode, cohesion): the preset with fidelity.mode set."""
    return trade_study.Variant(mode, "mode", cohesion, preset=args.preset,
                               overrides={"mode": f'"{mode}"'})


def shear(args, seed, v, packing, runs):
    """trade_study.shear (runs once, cached), then the attributes it does not read."""
    row = trade_study.shear(args, seed, v, packing, runs)
    path = os.path.join(runs, f"{trade_study.slug(v.key())}-seed{seed}.h5")
    with h5py.File(path, "r") as f:
        s = f["summary"].attrs
        for attr, _, _ in STATISTICS:
            row[attr] = float(s[attr])
        row["geometry_dimension"] = int(s["geometry_dimension"]) if "geometry_dimension" in s else None
        row["recorded_mode"] = json.loads(f["meta"].attrs["fidelity"]).get("mode")
        row["preset"] = str(f["meta"].attrs.get("preset", ""))
    return row


def analyse(args, results):
    """Rows of the agreement table (per cohesion and statistic) and of the cost table."""
    acc, cost = [], []
    for c in args.cohesions:
        pr = results[variant(args, "prism", c).key()]
        po = results[variant(args, "polyhedron", c).key()]
        # Only seeds where both modes succeeded are paired.
        pairs = [(a, b) for a, b in zip(pr, po) if a is not None and b is not None]
        if not pairs:
            continue
        for attr, label, unit in STATISTICS:
            xs = [a[attr] for a, _ in pairs]
            ys = [b[attr] for _, b in pairs]
            m_pr, se_pr = trade_study.mean_se(xs)
            m_po, se_po = trade_study.mean_se(ys)
            d, se_d = trade_study.mean_se([y - x for x, y in zip(xs, ys)])
            scale = abs(m_pr) if m_pr != 0 else float("nan")
            if se_d > 0:
                within = int(abs(d) < 2.0 * se_d)
            elif math.isfinite(se_d):
                within = int(d == 0)  # every pair identical
            else:
                within = ""  # one seed: no noise estimate
            acc.append({"cohesion_Pa": c, "statistic": label, "attribute": attr, "unit": unit,
                        "seeds": len(pairs), "prism_mean": m_pr, "prism_se": se_pr,
                        "polyhedron_mean": m_po, "polyhedron_se": se_po,
                        "difference": d, "difference_se": se_d,
                        "relative_difference": d / scale, "relative_difference_se": se_d / scale,
                        "within_noise": within})
        for mode, rows in (("prism", [a for a, _ in pairs]), ("polyhedron", [b for _, b in pairs])):
            cost.append(cost_row(mode, c, rows))
    for mode in MODES:
        rows = [r for c in args.cohesions for r in results[variant(args, mode, c).key()] if r is not None]
        if rows:
            cost.append(cost_row(mode, "all", rows))
    walls = {(r["mode"], r["cohesion_Pa"]): r["wall_s"] for r in cost}
    for r in cost:
        prism_wall = walls.get(("prism", r["cohesion_Pa"]))
        r["wall_ratio_over_prism"] = r["wall_s"] / prism_wall if prism_wall else float("nan")
    return acc, cost


def cost_row(mode, cohesion, rows):
    wall = sum(r["wall"] for r in rows)
    ps = sum(r["particle_steps"] for r in rows)
    return {"mode": mode, "cohesion_Pa": cohesion, "runs": len(rows), "wall_s": wall,
            "wall_per_run_s": wall / len(rows), "particle_steps": ps,
            "particle_steps_per_s": ps / wall if wall > 0 else float("nan")}


def fmt(x, se, unit):
    """x ± se with a precision fit for the statistic."""
    if unit == "1" and abs(x) < 1.0 and x != 0:
        return f"{x:.4f} ± {se:.4f}"
    if abs(x) >= 1e4:
        return f"{x / 1e3:.2f}k ± {se / 1e3:.2f}k"
    return f"{x:.1f} ± {se:.1f}"


def print_table(acc, cost):
    head = (f"{'c':>5} {'statistic':<16} {'prism':>20} {'polyhedron':>20} {'poly − prism':>20} "
            f"{'relative':>16}  within noise")
    print(head)
    print("-" * len(head))
    for a in acc:
        rel = (f"{100 * a['relative_difference']:+.1f}% ± {100 * a['relative_difference_se']:.1f}%"
               if math.isfinite(a["relative_difference"]) else "n/a")
        within = {1: "yes", 0: "NO", "": "?"}[a["within_noise"]]
        print(f"{cohesion_label(a['cohesion_Pa']):>5} {a['statistic']:<16} "
              f"{fmt(a['prism_mean'], a['prism_se'], a['unit']):>20} "
              f"{fmt(a['polyhedron_mean'], a['polyhedron_se'], a['unit']):>20} "
              f"{fmt(a['difference'], a['difference_se'], a['unit']):>20} {rel:>16}  {within}")
    print("mean over seeds ± seed-to-seed standard error; the difference is the mean paired "
          "difference ± its standard error; within noise: |difference| < 2 standard errors\n")
    head = f"{'mode':<11} {'c':>5} {'runs':>4} {'wall':>9} {'wall/run':>9} {'Mps/s':>7} {'wall / prism':>12}"
    print(head)
    print("-" * len(head))
    for r in cost:
        coh = r["cohesion_Pa"] if r["cohesion_Pa"] == "all" else cohesion_label(r["cohesion_Pa"])
        print(f"{r['mode']:<11} {coh:>5} {r['runs']:>4} {r['wall_s']:8.1f}s {r['wall_per_run_s']:8.1f}s "
              f"{r['particle_steps_per_s'] / 1e6:7.3f} {r['wall_ratio_over_prism']:11.2f}x")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim", default=os.path.join(ROOT, "build", "rubble-sim"),
                    help="the runner (default build/rubble-sim; a copy keeps a study apart from rebuilds)")
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "mode-agreement"))
    ap.add_argument("--size", default="large", choices=sorted(trade_study.SIZES))
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--preset", default="smoke")
    ap.add_argument("--pressure", type=float, default=5750.0, help="P, Pa")
    ap.add_argument("--cohesions", default="100e3,inf", help="c values, Pa (inf: no breakage)")
    ap.add_argument("--max-shear", type=float, default=0.03, help="δ_max (and the analysis window), m")
    ap.add_argument("--jobs", type=int, default=2, help="runs at once")
    args = ap.parse_args()
    trade_study.parse_seeds_and_cohesions(ap, args)
    if not args.seeds or not args.cohesions:
        ap.error("--seeds and --cohesions need at least one value each")
    if not os.access(args.sim, os.X_OK):
        ap.error(f"--sim: {args.sim} is not an executable")
    if not args.pressure > 0.0 or not args.max_shear > 0.0 or args.jobs < 1:
        ap.error("--pressure and --max-shear must be > 0, --jobs ≥ 1")

    runs = os.path.join(args.out, "runs")
    os.makedirs(runs, exist_ok=True)
    t0 = time.time()
    with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
        packings = dict(zip(args.seeds, pool.map(lambda s: trade_study.make_packing(args, s, runs), args.seeds)))
        print(f"packings: {len(packings)} ({time.time() - t0:.0f} s)", flush=True)
        # Polyhedron runs (the expensive ones) first, so that the pool ends evenly.
        jobs = [(variant(args, m, c), s) for m in reversed(MODES) for c in args.cohesions for s in args.seeds]
        futures = {pool.submit(shear, args, s, v, packings[s], runs): (v, s) for v, s in jobs}
        results = {v.key(): [None] * len(args.seeds) for v, _ in jobs}
        failed = []
        for done, fut in enumerate(concurrent.futures.as_completed(futures), 1):
            v, s = futures[fut]
            try:
                row = fut.result()
            except RuntimeError as e:
                failed.append((v.key(), s, str(e).strip().splitlines()[-1]))
                print(f"[{done}/{len(futures)}] {v.key()} seed {s}: FAILED: {failed[-1][2]}", flush=True)
                continue
            results[v.key()][args.seeds.index(s)] = row
            print(f"[{done}/{len(futures)}] {v.key()} seed {s}: {row['wall']:.1f} s, "
                  f"{row['breakage_events']:.0f} breakage events ({time.time() - t0:.0f} s elapsed)", flush=True)
    # A run that does not record the mode it was asked for would make the comparison meaningless.
    for key, rows in results.items():
        for s, r in zip(args.seeds, rows):
            if r is not None and r["recorded_mode"] != key.split("@")[0]:
                print(f"warning: {key} seed {s} records fidelity.mode = {r['recorded_mode']!r}", file=sys.stderr)
    acc, cost = analyse(args, results)
    if not acc:
        print("no seed succeeded in both modes: no table", file=sys.stderr)
        return 1
    trade_study.write_csv(os.path.join(args.out, "mode_agreement.csv"), acc)
    trade_study.write_csv(os.path.join(args.out, "mode_agreement_cost.csv"), cost)
    print(f"\n{args.size} blocks, preset {args.preset}, P = {args.pressure:g} Pa, δ_max = window = "
          f"{args.max_shear:g} m, seeds {args.seeds}, {args.jobs} jobs at once, {time.time() - t0:.0f} s in all\n")
    print_table(acc, cost)
    for key, s, message in failed:
        print(f"failed: {key} seed {s}: {message}")
    print(f"\nwrote {args.out}/mode_agreement.csv, mode_agreement_cost.csv")
    return 0


if __name__ == "__main__":
    sys.exit(main())
