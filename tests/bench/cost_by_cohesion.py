#!/usr/bin/python3
"""What a weak ice costs: the cost model's table over the cohesion (docs/performance.md,
"Knowing the cost", engine/presets/cost-calibration.json, "by_cohesion").

The model's breaking classes are measured at c = 250 kPa. A weaker ice breaks most of its blocks
during the release and every failure-plane search reaches farther (L_crit is proportional to
1 / c), so a run at c = 10 kPa costs several times one at 250 kPa. This script measures, per block
size and cohesion, on the study's box (L = 0.6 m, P = 5.75 kPa, `paper`, one thread):

  segment   a shear run to --segment (2 cm) with --profile: the wall ns per particle-step before
            and while shearing;
  growth    a run to --growth-to (0.4 m, the study's δ_max; less for the dearest runs, down to
            the segment itself): the particle-steps before shearing, the particles when shearing
            starts and their mean count while shearing (the run file's series, read with h5py).

and prints each point as the calibration file's JSON: the ratios to the 250 kPa segment of the
same packing, measured in the same way (particle_steps_before, particles_at_shearing,
ns_before_shearing, ns_shearing) and the effective growth g = 2 (N̄ − N_start) / (N_ref δ_max),
Above the table's last point the model interpolates towards the class itself at 250 kPa.

Run files and logs go to --out and are reused when present (a second call only prints).

  /usr/bin/python3 tests/bench/cost_by_cohesion.py --sim build/rubble-sim --out out/cohesion-cost \\
      [--sizes small,large] [--seeds small=3,large=1] [--cohesions 10e3,50e3,100e3] \\
      [--segment 0.02] [--growth-to small=0.1,large=0.4,small@10e3=0.02] [--jobs 2]
"""
import argparse
import concurrent.futures as cf
import json
import os
import re
import subprocess
import sys

import h5py
import numpy as np

REFERENCE = 250e3


def run_toml(size, seed, cohesion, delta):
    return (f'[particles]\nsize = "{size}"\n[packing]\nseed = {seed}\n[breakage]\ncohesion = {cohesion:g}\n'
            f'[loading]\npressure = 5.75e3\n[fidelity]\npreset = "paper"\nmax_shear_displacement = {delta:g}\n'
            '[run]\nthreads = 1\n')


def shear(sim, out, name, toml, packing):
    h5, log = os.path.join(out, name + '.h5'), os.path.join(out, name + '.log')
    if not (os.path.exists(h5) and os.path.exists(log)):
        path = os.path.join(out, name + '.toml')
        with open(path, 'w') as f:
            f.write(toml)
        with open(log + '.tmp', 'w') as f:
            subprocess.run([sim, 'shear', path, '--packing', packing, '-o', h5, '--profile'], stdout=f,
                           stderr=subprocess.STDOUT, check=True)
        os.replace(log + '.tmp', log)
    return h5, log


def profile(log):
    """(total s, ns per particle-step) before and while shearing, from --profile's table."""
    text = open(log).read()
    total = re.search(r'^\s*total\s+([\d.]+)\s+([\d.]+)', text, re.M)
    ns = re.search(r'^\s*ns/particle-step\s+([\d.]+)\s+([\d.]+)', text, re.M)
    if not (total and ns):
        sys.exit(f'{log}: no profile table (was the run made with --profile?)')
    return [(float(total.group(i)), float(ns.group(i))) for i in (1, 2)]


def counts(h5):
    with h5py.File(h5, 'r') as f:
        s = f['summary'].attrs
        d = f['series/shear_displacement'][:]
        n = f['series/particle_count'][:]
        start = int(s['initial_particles']) + int(s['breakage_events_before_shearing'])
        mean = float(n[d >= 0.0].mean()) if np.any(d >= 0.0) else float(start)
        return start, mean, float(f['summary'].attrs['sample_count']), float(d.max())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--sim', default='build/rubble-sim')
    ap.add_argument('--out', default='out/cohesion-cost')
    ap.add_argument('--sizes', default='small,large')
    ap.add_argument('--cohesions', default='10e3,50e3,100e3')
    ap.add_argument('--seeds', default='small=3,large=1', help='packing seed per size (the table: 3 and 1)')
    ap.add_argument('--segment', type=float, default=0.02)
    ap.add_argument('--growth-to', default='small=0.1,large=0.4,small@10e3=0.02',
                    help='δ of the growth runs per size (or size@cohesion), m; the study runs to 0.4 m')
    ap.add_argument('--jobs', type=int, default=2)
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    sizes = a.sizes.split(',')
    cohesions = [float(c) for c in a.cohesions.split(',')]
    growth_to = {k: float(v) for k, v in (kv.split('=') for kv in a.growth_to.split(','))}
    seeds = {k: int(v) for k, v in (kv.split('=') for kv in a.seeds.split(','))}

    def delta_of(size, c):
        for key, v in growth_to.items():
            if '@' in key and key.split('@')[0] == size and float(key.split('@')[1]) == c:
                return v
        return growth_to[size]

    def name(size, c, kind):
        if kind == 'growth' and delta_of(size, c) == a.segment:
            kind = 'segment'  # the segment is the growth run
        return f'{size}_seed{seeds[size]}_c{c / 1e3:g}k_{kind}'

    packings = {}
    for size in sizes:
        pk = os.path.join(a.out, f'{size}_seed{seeds[size]}.pack.h5')
        if not os.path.exists(pk):
            path = os.path.join(a.out, f'{size}_seed{seeds[size]}.pack.toml')
            with open(path, 'w') as f:
                f.write(run_toml(size, seeds[size], REFERENCE, a.segment))
            subprocess.run([a.sim, 'pack', path, '-o', pk], check=True, stdout=subprocess.DEVNULL)
        packings[size] = pk

    jobs = {}
    for size in sizes:
        for c in [REFERENCE] + cohesions:
            jobs[name(size, c, 'segment')] = (size, c, a.segment)
            if c != REFERENCE:
                jobs.setdefault(name(size, c, 'growth'), (size, c, delta_of(size, c)))
    with cf.ThreadPoolExecutor(max_workers=a.jobs) as ex:
        done = {k: ex.submit(shear, a.sim, a.out, k, run_toml(j[0], seeds[j[0]], j[1], j[2]), packings[j[0]])
                for k, j in jobs.items()}
        files = {k: v.result() for k, v in done.items()}

    table = {}
    for size in sizes:
        ref_h5, ref_log = files[name(size, REFERENCE, 'segment')]
        (rb_s, rb_ns), (_, rs_ns) = profile(ref_log)
        ref_start = counts(ref_h5)[0]
        with h5py.File(ref_h5, 'r') as f:
            n0 = int(f['summary'].attrs['initial_particles'])  # the model's N0: its counts are per block
        points = []
        print(f'{size} blocks (c = 250 kPa segment: {ref_start} particles at shearing, '
              f'{rb_ns:.1f} / {rs_ns:.1f} ns per particle-step before / while shearing)')
        print(f'  {"c, kPa":>7} {"ps before":>9} {"N start":>8} {"ns before":>9} {"ns shear":>8} '
              f'{"N mean":>8} {"to δ, m":>7} {"g, 1/m":>7}')
        for c in cohesions:
            # The rates from the segment (measured as the reference's was), what the run does
            # (its particle-steps before shearing, its count) from the longer run: the
            # preparation is chaotic, and one sample should give all three.
            _, log = files[name(size, c, 'segment')]
            (_, b_ns), (_, s_ns) = profile(log)
            g_h5, g_log = files[name(size, c, 'growth')]
            (g_b_s, g_b_ns), _ = profile(g_log)
            g_start, g_mean, _, g_delta = counts(g_h5)
            growth = max(0.0, 2.0 * (g_mean - g_start) / (n0 * g_delta))
            p = {'cohesion': c,
                 'particle_steps_before': round((g_b_s / g_b_ns) / (rb_s / rb_ns), 4),
                 'particles_at_shearing': round(g_start / n0, 4),
                 'growth_per_metre': round(growth, 3),
                 'ns_before_shearing': round(b_ns / rb_ns, 4),
                 'ns_shearing': round(s_ns / rs_ns, 4)}
            points.append(p)
            print(f'  {c / 1e3:7g} {p["particle_steps_before"]:9.3f} {p["particles_at_shearing"]:8.3f} '
                  f'{p["ns_before_shearing"]:9.3f} {p["ns_shearing"]:8.3f} {g_mean:8.1f} {g_delta:7.3g} {growth:7.3f}')
        table[f'{size}/breaking'] = points
    print(json.dumps(table, indent=2))


if __name__ == '__main__':
    main()
