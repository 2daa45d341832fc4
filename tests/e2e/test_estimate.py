#!/usr/bin/python3
"""The cost of a campaign before and while it runs (issue 17): `rubble submit --dry-run
--estimate` and the cost-model line of `rubble status`, against a real rubble-server on loopback.

  dry_run     the reference campaign priced: the sets add up to the total, the classes to the
              same total, the box-length set is priced by its blocks (L), the wall time on N
              workers is max(total / N, critical path); bad flags and calibrations are refused
              naming the flag, the path or the field
  status      a submitted campaign with no worker yet: `rubble status` shows the remaining
              core-hours of the same model (every run and packing still to run) and no ETA
              without a running run; after a worker finished it, nothing is left

    /usr/bin/python3 tests/e2e/test_estimate.py --server S --worker W --client C --stubs DIR
"""
import json
import math
import os
import re
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import cluster as e2e  # noqa: E402

REFERENCE = os.path.join(HERE, "..", "..", "client", "campaigns", "prasanna2023.toml")

CAMPAIGN = e2e.strength_campaign("estimate", 1, "250e3, inf", pressures="5.75e3")


def cli(*args, expect=0):
    r = subprocess.run([e2e.ARGS.client, *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == expect, f"{args}: exit {r.returncode}, expected {expect}\n{r.stdout}\n{r.stderr}"
    return r


def table_rows(text, header):
    """The rows of the table that starts at the line beginning with `header`."""
    lines = text.splitlines()
    start = next(i for i, l in enumerate(lines) if l.startswith(header))
    rows = []
    for line in lines[start + 1:]:
        cells = re.split(r"\s{2,}", line.strip())
        if len(cells) < 5 or not re.match(r"^\d+$", cells[1]):
            break
        rows.append(cells)
    return rows


def parse_duration(s):
    days = 0
    m = re.match(r"^(\d+)d (.*)$", s)
    if m:
        days, s = int(m.group(1)), m.group(2)
    parts = [int(x) for x in s.split(":")]
    while len(parts) < 3:
        parts.insert(0, 0)
    return days * 86400 + parts[0] * 3600 + parts[1] * 60 + parts[2]


def test_dry_run(cluster):
    out = cli("submit", REFERENCE, "--dry-run", "--estimate", "--workers", "16").stdout
    print(out)
    assert "395 shear runs, from 30 distinct packings" in out, out
    sets = {r[0]: r for r in table_rows(out, "set ")}
    assert set(sets) == {"strength", "confinement", "box_length", "material", "packings", "total"}, sets
    runs = sum(int(sets[s][1]) for s in ("strength", "confinement", "box_length", "material"))
    assert runs == 395 and int(sets["packings"][1]) == 30 and int(sets["total"][1]) == 425, sets
    hours = {s: float(r[3]) for s, r in sets.items()}
    parts = sum(hours[s] for s in ("strength", "confinement", "box_length", "material", "packings"))
    assert abs(parts - hours["total"]) <= 0.011 * 5, (parts, hours)
    # Steps add up too (printed to 3 digits).
    steps = sum(float(sets[s][2]) for s in ("strength", "confinement", "box_length", "material", "packings"))
    assert abs(steps / float(sets["total"][2]) - 1) < 0.01, (steps, sets["total"])
    # The classes partition the shear runs.
    classes = table_rows(out, "class ")
    assert sum(int(r[1]) for r in classes) == 395, classes
    assert abs(sum(float(r[3]) for r in classes) + hours["packings"] - hours["total"]) <= 0.011 * 8, classes
    by = {r[0]: r for r in classes}
    # Small blocks in boxes of 1.2 ... 3 m (mean L = 2.1 m) against L = 0.6 m: 3.5x the blocks a
    # run, each particle-step dearer by up to the calibration's factor at 3 m.
    long_b = float(by["small/breaking, L > 0.6 m"][4])
    short_b = float(by["small/breaking, L = 0.6 m"][4])
    with open(os.path.join(HERE, "..", "..", "engine", "presets", "cost-calibration.json")) as f:
        factor = json.load(f)["classes"]["small/breaking"]["factor_at_3m"]
    assert 3.4 < long_b / short_b < 3.6 * factor, (long_b, short_b, factor)
    # Breaking costs more than its intact twin; a weak ice (the strength set's c = 10 ... 200 kPa)
    # more than c >= 250 kPa, in both sizes (the calibration's table over the cohesion).
    assert float(by["small/intact, L = 0.6 m"][4]) < short_b
    assert int(by["small/breaking, L = 0.6 m, c < 250 kPa"][1]) == 2 * 4 * 5, by
    assert float(by["small/breaking, L = 0.6 m, c < 250 kPa"][4]) > 1.5 * short_b, by
    assert float(by["large/breaking, L = 0.6 m, c < 250 kPa"][4]) > 1.5 * float(by["large/breaking, L = 0.6 m"][4]), by
    # Wall time on 16 workers: max(total / 16, critical path).
    m = re.search(r"wall time on 16 workers \(one core each\): (\S+(?: \S+)?) \(total / workers (\S+(?: \S+)?), "
                  r"critical path (\S+):", out)
    assert m, out
    wall, share, critical = (parse_duration(g) for g in m.groups())
    # The total is printed to 4 significant digits ("111" stands for 110.95 ... 111.05 h).
    total_half_unit = 0.5 * 10 ** (math.floor(math.log10(abs(hours["total"]))) - 3)
    assert abs(share - hours["total"] * 3600 / 16) <= total_half_unit * 3600 / 16 + 2, (share, hours["total"])
    assert wall == max(share, critical), (wall, share, critical)
    one = re.search(r"wall time on 1 worker \(one core each\): (\S+(?: \S+)?) ", out)
    assert one and abs(parse_duration(one.group(1)) - hours["total"] * 3600) <= total_half_unit * 3600 + 2, out

    # Bad input: named, exit 2, nothing printed as if it worked.
    r = cli("submit", REFERENCE, "--dry-run", "--estimate", "--workers", "0", expect=2)
    assert "--workers = 0" in r.stderr, r.stderr
    r = cli("submit", REFERENCE, "--estimate", expect=2)
    assert "need --dry-run" in r.stderr, r.stderr
    missing = os.path.join(cluster.tmp, "no-such-calibration.json")
    r = cli("submit", REFERENCE, "--dry-run", "--estimate", "--calibration", missing, expect=2)
    assert missing in r.stderr, r.stderr
    bad = os.path.join(cluster.tmp, "bad-calibration.json")
    with open(bad, "w") as f:
        json.dump({"format": "rubble-cost-calibration-1", "polyhedron_factor": 14.7, "packing_length_exponent": 0.38,
                   "classes": {"small/breaking": {"porosity": 0.2}}}, f)
    r = cli("submit", REFERENCE, "--dry-run", "--estimate", "--calibration", bad, expect=2)
    assert "classes.small/breaking.growth_per_metre" in r.stderr and bad in r.stderr, r.stderr

    # A calibration of one's own prices the same runs in proportion to its rates.
    with open(os.path.join(os.path.dirname(e2e.ARGS.client), "cost-calibration.json")
              if os.path.exists(os.path.join(os.path.dirname(e2e.ARGS.client), "cost-calibration.json"))
              else os.path.join(HERE, "..", "..", "engine", "presets", "cost-calibration.json")) as f:
        cal = json.load(f)
    for c in cal["classes"].values():
        for k in ("ns_before_shearing", "ns_shearing", "ns_packing"):
            c[k] *= 2.0
    doubled = os.path.join(cluster.tmp, "doubled.json")
    with open(doubled, "w") as f:
        json.dump(cal, f)
    out2 = cli("submit", REFERENCE, "--dry-run", "--estimate", "--calibration", doubled).stdout
    total2 = float({r[0]: r for r in table_rows(out2, "set ")}["total"][3])
    assert abs(total2 / (2 * hours["total"]) - 1) < 0.002, (total2, hours["total"])
    assert doubled in out2


def test_status(cluster):
    cluster.start_server()
    campaign, out, path = cluster.submit(CAMPAIGN, "estimate")
    estimate = cli("submit", path, "--dry-run", "--estimate").stdout
    total = float({r[0]: r for r in table_rows(estimate, "set ")}["total"][3])
    status = cluster.rubble("status", campaign).stdout
    print(status)
    m = re.search(r"cost model: ([0-9.e+-]+) core-hours remaining in (\d+) runs not ended; ETA unknown at the 0 runs "
                  r"running now", status)
    assert m, status
    assert int(m.group(2)) == 2 + 1, status  # two shear runs and their packing
    assert abs(float(m.group(1)) - total) <= 0.002 * total + 1e-6, (m.group(1), total)
    # --threads auto: 65 large blocks get one thread on any machine (one per 700 blocks).
    cluster.start_worker("w1", until_drained=True, extra=("--threads", "auto"))
    cluster.watch(campaign)
    status = cluster.rubble("status", campaign).stdout
    assert "cost model: nothing left to run" in status, status
    log = cluster.log("w1")
    assert "threads auto: one per 700 blocks" in log, log
    assert len(re.findall(r"run [0-9a-f]+: \d+ blocks, \d+ cores? -> 1 thread \(--threads auto\)", log)) == 3, log
    # A bad --threads stops the worker at once, naming the flag and the value.
    r = subprocess.run([e2e.ARGS.worker, "--server", cluster.address, "--threads", "many"], capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 2 and "--threads many" in r.stderr, (r.returncode, r.stderr)


if __name__ == "__main__":
    e2e.harness.main(lambda p: e2e.flags(p, stubs_required=True), setup=e2e.setup, keep_failed=True,
                     fixture=e2e.fixture())
