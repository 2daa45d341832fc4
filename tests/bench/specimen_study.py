#!/usr/bin/python3
"""The specimen study: what preparation, consolidation and the time step do to a shear run.

Runs `rubble-sim shear` for block sizes x cohesions x packing seeds at one preset (one run per
core at a time, one thread each), reads every run file back with h5py, and prints, per size and
cohesion, the mean ± sd over seeds of S̄, Sᵐ, τ̄_R, τ_Rᵐ, the breakage events before and during
shearing, the porosity of the packing and after consolidation, the block count and the wall time.
Writes one CSV row per run and one per group to OUT/specimen_runs.csv and OUT/specimen_table.csv.

    /usr/bin/python3 tests/bench/specimen_study.py --sim build/rubble-sim --out out/specimen \
        [--preset fast] [--sizes small large] [--cohesions 250e3 inf] [--seeds 1 2 3 4 5] \
        [--max-displacement 0.4] [--jobs 2] [--extra KEY=VALUE ...]

Runs already in OUT (same run file text) are reused, so an interrupted study resumes. Works with
run files of older engines too: the events before shearing are then counted from /breakage
times against the consolidation time.
"""
import argparse
import concurrent.futures as cf
import csv
import hashlib
import math
import os
import statistics
import subprocess
import sys
import time

import h5py


def run_file_text(size, cohesion, seed, preset, max_disp, extra):
    tables = {
        "particles": {"size": f'"{size}"'},
        "packing": {"seed": str(seed)},
        "breakage": {"cohesion": "inf" if math.isinf(cohesion) else repr(cohesion)},
        "loading": {"pressure": "5.75e3"},
        "fidelity": {"preset": f'"{preset}"', "max_shear_displacement": repr(max_disp)},
    }
    for item in extra:
        key, value = item.split("=", 1)
        table, name = key.rsplit(".", 1)
        tables.setdefault(table, {})[name] = value
    lines = []
    for table, keys in tables.items():
        lines.append(f"[{table}]")
        lines += [f"{k} = {v}" for k, v in keys.items()]
    return "\n".join(lines) + "\n"


def read_run(path):
    with h5py.File(path, "r") as f:
        s = f["summary"].attrs
        meta = f["meta"].attrs
        times = f["breakage"]["time"][()] if "time" in f["breakage"] else []
        row = {
            "mean_shear_force": float(s["mean_shear_force"]),
            "max_shear_force": float(s["max_shear_force"]),
            "mean_shear_resistance": float(s["mean_shear_resistance"]),
            "max_shear_strength": float(s["max_shear_strength"]),
            "porosity": float(s["porosity"]),
            "porosity_consolidated": float(s["porosity_consolidated"]),
            "blocks": int(s["initial_particles"]),
            "events": int(s["breakage_events"]),
            "wall_time": float(meta["wall_time"]),
        }
        if "breakage_events_before_shearing" in s:
            row["events_before"] = int(s["breakage_events_before_shearing"])
        else:  # older engines: shearing starts when consolidation ends
            t0 = float(s["consolidation_time"])
            row["events_before"] = int(sum(1 for t in times if t <= t0 + 1e-12))
        row["events_during"] = row["events"] - row["events_before"]
        for key in ("breakage_refused_failures", "breakage_refused_time_step", "fragment_added_mass",
                    "smallest_time_step"):
            if key in s:
                row[key] = float(s[key])
    return row


def one_run(sim, out, size, cohesion, seed, args):
    text = run_file_text(size, cohesion, seed, args.preset, args.max_displacement, args.extra)
    tag = hashlib.sha256((text + os.path.realpath(sim)).encode()).hexdigest()[:10]
    name = f"{size}_c{'inf' if math.isinf(cohesion) else int(cohesion)}_s{seed}_{tag}"
    toml_path = os.path.join(out, name + ".toml")
    h5_path = os.path.join(out, name + ".h5")
    if not os.path.exists(h5_path):
        with open(toml_path, "w") as f:
            f.write(text)
        t0 = time.time()
        p = subprocess.run([sim, "shear", toml_path, "-o", h5_path, "--threads", "1"],
                           capture_output=True, text=True)
        if p.returncode != 0:
            return name, None, p.stderr.strip()
        print(f"  {name}: {time.time() - t0:.0f} s", flush=True)
    return name, read_run(h5_path), ""


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--sizes", nargs="+", default=["small", "large"])
    ap.add_argument("--cohesions", nargs="+", type=float, default=[250e3, math.inf])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3, 4, 5])
    ap.add_argument("--max-displacement", type=float, default=0.4)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--extra", nargs="*", default=[], help="run-file keys, TABLE.KEY=VALUE (TOML)")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    sim = os.path.abspath(args.sim)

    jobs = [(size, c, seed) for size in args.sizes for c in args.cohesions for seed in args.seeds]
    rows = {}
    failed = 0
    with cf.ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = {pool.submit(one_run, sim, args.out, *j, args): j for j in jobs}
        for fut in cf.as_completed(futures):
            j = futures[fut]
            name, row, err = fut.result()
            if row is None:
                failed += 1
                print(f"  {name}: FAILED: {err}", file=sys.stderr)
            else:
                rows[j] = row

    keys = ["mean_shear_force", "max_shear_force", "mean_shear_resistance", "max_shear_strength",
            "events_before", "events_during", "porosity", "porosity_consolidated", "blocks", "wall_time"]
    with open(os.path.join(args.out, "specimen_runs.csv"), "w", newline="") as f:
        w = csv.writer(f)
        extra_keys = sorted({k for r in rows.values() for k in r} - set(keys) - {"events"})
        w.writerow(["size", "cohesion_Pa", "seed"] + keys + extra_keys)
        for (size, c, seed), r in sorted(rows.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2])):
            w.writerow([size, c, seed] + [r[k] for k in keys] + [r.get(k, "") for k in extra_keys])

    def ms(values, fmt):
        if not values:
            return "-"
        sd = statistics.stdev(values) if len(values) > 1 else 0.0
        return f"{fmt.format(statistics.mean(values))} ± {fmt.format(sd)}"

    formats = {"mean_shear_force": "{:.0f}", "max_shear_force": "{:.0f}", "mean_shear_resistance": "{:.0f}",
               "max_shear_strength": "{:.0f}", "events_before": "{:.1f}", "events_during": "{:.1f}",
               "porosity": "{:.3f}", "porosity_consolidated": "{:.3f}", "blocks": "{:.0f}", "wall_time": "{:.0f}"}
    heads = ["S̄ N", "Sᵐ N", "τ̄_R Pa", "τ_Rᵐ Pa", "events before", "events during", "φ packing",
             "φ consolidated", "blocks", "wall s"]
    table = []
    print("| size | c | n | " + " | ".join(heads) + " |")
    print("|" + "---|" * (len(heads) + 3))
    for size in args.sizes:
        for c in args.cohesions:
            group = [rows[(size, c, s)] for s in args.seeds if (size, c, s) in rows]
            cells = [ms([r[k] for r in group], formats[k]) for k in keys]
            label = "∞" if math.isinf(c) else f"{c / 1e3:g} kPa"
            print(f"| {size} | {label} | {len(group)} | " + " | ".join(cells) + " |")
            table.append([size, c, len(group)] + cells)
    with open(os.path.join(args.out, "specimen_table.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["size", "cohesion_Pa", "runs"] + keys)
        w.writerows(table)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
