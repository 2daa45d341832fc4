#!/usr/bin/python3
"""Checks rubble's HDF5 files the way a user reads them: h5py for the .h5, VTK's own XDMF
readers (the ones ParaView uses) for the .xdmf beside a run.

Every group, dataset and attribute of docs/hdf5-layout.md is looked for with its dtype kind,
shape and unit, and the values are checked against each other (all series one length, offsets
monotone and ending at the vertex count, breakage columns as long as `count`, the summary
consistent with the series). The XDMF is then read by vtkXdmfReader and vtkXdmf3Reader; each
time step must have as many polygon cells as its snapshot has particles, with the cell arrays
velocity, generation and mean_stress. A run in polyhedron mode (snapshots with a `solid` group)
is checked in 3D: closed, outward face loops whose volume centroids are the stored positions,
unit quaternions, and one VTK polyhedron per particle with the same volume (vtkXdmf3Reader only:
XDMF 2 has no polyhedron cells).

    /usr/bin/python3 tests/python/check_run_file.py RUN.h5 [--xdmf RUN.xdmf] [--no-vtk]
    /usr/bin/python3 tests/python/check_run_file.py PACKING.h5

Exits 1 with one line per failure. As a module: check_run_file(path) and check_packing_file(path)
raise CheckError listing every failure and return the attributes they read.

Debian's python3-vtk9 (VTK 9.1) is built without Xdmf; the readers come with python3-paraview
(which replaces python3-vtk9 and provides the same vtkmodules). The VTK read runs in a child
process: the readers link ParaView's own HDF5 library, which is kept apart from h5py's, and
vtkXdmf3Reader aborts the process on some errors instead of raising.
"""
import argparse
import datetime
import json
import math
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

FORMAT_VERSION = 2

# dtype kinds: 'f' float64, 'u' unsigned, 'i' signed, 's' string.
META_COMMON = {
    "format": "s", "format_version": "i", "engine_version": "s", "git_revision": "s",
    "parameters": "s",
}
META_PACKING = dict(META_COMMON, **{
    "seed": "u", "target_porosity": "f", "porosity": "f", "surface_height": "f",
    "porosity_after_deposition": "f", "deposition_time": "f", "vibration_time": "f",
    "settle_time": "f", "rest_time": "f", "rest_speed": "f", "rest_releases": "u", "rest_drift": "f",
    "blocks_placed": "u", "blocks_removed": "u",
    "reached_target": "i", "steps": "u", "particle_steps": "u",
    "particle_count": "u",
})
META_RUN = dict(META_COMMON, **{
    "fidelity": "s", "preset": "s", "seed": "u", "host": "s", "started": "s", "wall_time": "f",
    "particle_steps_per_second": "f", "threads": "i",
})

# name: (unit, kind)
SERIES = {
    "shear_displacement": ("m", "f"), "time": ("s", "f"), "shear_force": ("N", "f"),
    "shear_area": ("m^2", "f"), "shear_stress": ("Pa", "f"), "normal_load": ("N", "f"),
    "lid_height": ("m", "f"), "lid_rotation": ("rad", "f"), "floor_force": ("N", "f"),
    "kinetic_energy": ("J", "f"), "max_overlap": ("m", "f"), "particle_count": ("1", "u"),
    "breakage_count": ("1", "u"),
}

# name: (unit, kind, columns; 0 for 1-D)
BREAKAGE = {
    "time": ("s", "f", 0), "shear_displacement": ("m", "f", 0), "parent_id": ("1", "u", 0),
    "parent_generation": ("1", "i", 0), "fragment_ids": ("1", "u", 2),
    "plane_point": ("m", "f", 2), "plane_end": ("m", "f", 2), "plane_normal": ("1", "f", 2),
    "shear_stress": ("Pa", "f", 0), "normal_stress": ("Pa", "f", 0), "failure": ("Pa", "f", 0),
    "contact_particle": ("1", "i", 0), "contact_boundary": ("1", "i", 0),
}

# name: (unit, kind)
SUMMARY = {
    "window": ("m", "f"), "sample_count": ("1", "u"), "mean_shear_force": ("N", "f"),
    "max_shear_force": ("N", "f"), "mean_shear_resistance": ("Pa", "f"),
    "max_shear_strength": ("Pa", "f"), "breakage_events": ("1", "u"),
    "breakage_events_before_shearing": ("1", "u"), "breakage_events_during_shearing": ("1", "u"),
    "initial_particles": ("1", "u"), "final_particles": ("1", "u"), "porosity": ("1", "f"),
    "porosity_consolidated": ("1", "f"), "lid_height_consolidated": ("m", "f"), "dilation": ("m", "f"), "time_step": ("s", "f"),
    "critical_time_step": ("s", "f"), "release_time": ("s", "f"), "consolidation_time": ("s", "f"),
    "shear_start_time": ("s", "f"), "steps": ("1", "u"),
    "particle_steps": ("1", "u"),
    "engine_steps": ("1", "u"), "engine_particle_steps": ("1", "u"),
    "engine_neighbour_rebuilds": ("1", "u"), "engine_pair_tests": ("1", "u"),
    "engine_contact_evaluations": ("1", "u"),
    "breakage_passes": ("1", "u"), "breakage_particle_checks": ("1", "u"),
    "breakage_candidates": ("1", "u"), "breakage_skipped_few_contacts": ("1", "u"),
    "breakage_skipped_generation": ("1", "u"), "breakage_splits": ("1", "u"),
    "breakage_sliver_planes": ("1", "u"),
    "breakage_refused_planes": ("1", "u"), "breakage_refused_time_step": ("1", "u"),
    "breakage_refused_failures": ("1", "u"), "time_step_reductions": ("1", "u"),
    "smallest_time_step": ("s", "f"), "mass_scaled_fragments": ("1", "u"), "fragment_added_mass": ("kg", "f"),
    "engine_lid_updates": ("1", "u"), "geometry_dimension": ("1", "u"), "lids": ("1", "u"),
    "snapshots": ("1", "u"), "snapshot_particles": ("1", "u"), "snapshot_contacts": ("1", "u"),
}

# name: (unit, kind, columns, rows) with rows in terms of n particles, m vertices, b boundaries,
# mb boundary vertices.
SNAPSHOT = {
    "id": ("1", "u", 0, "n"), "generation": ("1", "i", 0, "n"), "position": ("m", "f", 2, "n"),
    "velocity": ("m/s", "f", 2, "n"), "velocity3": ("m/s", "f", 3, "n"),
    "angular_velocity": ("rad/s", "f", 0, "n"), "mean_stress": ("Pa", "f", 0, "n"),
    "vertex_offset": ("1", "u", 0, "n+1"), "vertices": ("m", "f", 2, "m"),
    "boundary_offset": ("1", "u", 0, "b+1"), "boundary_vertices": ("m", "f", 2, "mb"),
    "xdmf_topology": ("1", "i", 0, "2n+m"),
}

PACKING_PARTICLES = {
    "vertex_offset": ("1", "u", 0), "vertices": ("m", "f", 2), "velocity": ("m/s", "f", 2),
    "angular_velocity": ("rad/s", "f", 0),
}

# Polyhedron mode: /snapshots/NNNNNN/solid (rows: n particles, m3 corners, F faces, L loop entries).
SOLID = {
    "position": ("m", "f", 3, "n"), "velocity": ("m/s", "f", 3, "n"), "angular_velocity": ("rad/s", "f", 3, "n"),
    "orientation": ("1", "f", 4, "n"), "vertex_offset": ("1", "u", 0, "n+1"), "vertices": ("m", "f", 3, None),
    "face_offset": ("1", "u", 0, "n+1"), "loop_offset": ("1", "u", 0, None), "loop": ("1", "u", 0, None),
    "xdmf_topology": ("1", "i", 0, None),
}

XDMF_CELL_ARRAYS = ("velocity", "generation", "mean_stress")
VTK_POLYGON = 7
VTK_POLYHEDRON = 42


class CheckError(Exception):
    pass


class Checker:
    """Collects failures so that one run reports all of them."""

    def __init__(self, path):
        self.path = path
        self.failures = []

    def fail(self, message):
        self.failures.append(f"{self.path}: {message}")

    def expect(self, condition, message):
        if not condition:
            self.fail(message)
        return bool(condition)

    def raise_if_failed(self):
        if self.failures:
            raise CheckError("\n".join(self.failures))


# ---- HDF5 ---------------------------------------------------------------------------------

def _kind_of(value):
    import numpy as np
    if isinstance(value, str):
        return "s"
    if isinstance(value, bytes):
        return "bytes"
    return np.asarray(value).dtype.kind


def read_attributes(c, obj, spec):
    """Reads the attributes of `spec` (name: kind) from obj, checking presence and kind."""
    values = {}
    for name, kind in spec.items():
        if name not in obj.attrs:
            c.fail(f"missing attribute {name} of {obj.name}")
            continue
        value = obj.attrs[name]
        found = _kind_of(value)
        if found != kind:
            c.fail(f"attribute {name} of {obj.name} has kind {found!r}, expected {kind!r}")
            continue
        if kind != "s" and getattr(value, "shape", ()) not in ((), (1,)):
            c.fail(f"attribute {name} of {obj.name} is not a single value")
            continue
        values[name] = value if kind == "s" else value.item()
        if kind == "f" and not math.isfinite(values[name]):
            c.fail(f"attribute {name} of {obj.name} = {values[name]} is not finite")
    return values


def read_dataset(c, group, name, unit, kind, columns, rows=None, description=False):
    """The dataset as a numpy array, or None after recording what is wrong with it."""
    import numpy as np
    if name not in group:
        c.fail(f"missing dataset {group.name}/{name}")
        return None
    d = group[name]
    where = d.name
    ok = c.expect(d.dtype.kind == kind, f"{where} has dtype {d.dtype}, expected kind {kind!r}")
    ok &= c.expect(d.ndim == (1 if columns == 0 else 2), f"{where} has shape {d.shape}")
    if ok and columns:
        ok &= c.expect(d.shape[1] == columns, f"{where} has shape {d.shape}, expected (k, {columns})")
    if ok and rows is not None:
        ok &= c.expect(d.shape[0] == rows, f"{where} has {d.shape[0]} rows, expected {rows}")
    found = d.attrs.get("unit")
    c.expect(found == unit, f"{where} unit is {found!r}, expected {unit!r}")
    if description:
        text = d.attrs.get("description")
        c.expect(isinstance(text, str) and text, f"{where} has no description")
    if not ok:
        return None
    data = d[()]
    if kind == "f" and data.size and not np.all(np.isfinite(data)):
        c.fail(f"{where} has non-finite values")
    return data


def check_format(c, meta, spec, expected):
    values = read_attributes(c, meta, spec)
    if values.get("format") != expected:
        c.fail(f"/meta format is {values.get('format')!r}, expected {expected!r}")
    if values.get("format_version") != FORMAT_VERSION:
        c.fail(f"/meta format_version is {values.get('format_version')!r}, expected {FORMAT_VERSION}")
    for key in ("parameters", "fidelity"):
        if key in values:
            try:
                parsed = json.loads(values[key])
                c.expect(isinstance(parsed, dict), f"/meta {key} is JSON but not an object")
            except ValueError as e:
                c.fail(f"/meta {key} is not JSON: {e}")
    return values


def check_outlines(c, where, offsets, vertices, items):
    """Offsets start at 0, never decrease, end at the vertex count; polygons have >= 3 vertices
    and are counter-clockwise (positive shoelace area)."""
    import numpy as np
    if offsets is None or vertices is None:
        return False
    ok = c.expect(len(offsets) == items + 1, f"{where} offsets: {len(offsets)} entries for {items} outlines")
    ok = ok and c.expect(offsets[0] == 0, f"{where} offsets start at {offsets[0]}, not 0")
    ok = ok and c.expect(np.all(np.diff(offsets.astype(np.int64)) >= 3),
                         f"{where} offsets decrease or give an outline of fewer than 3 vertices")
    ok = ok and c.expect(offsets[-1] == len(vertices),
                         f"{where} offsets end at {offsets[-1]}, but there are {len(vertices)} vertices")
    if ok and items:
        starts = offsets[:-1].astype(np.int64)
        nxt = np.arange(len(vertices)) + 1
        ends = offsets[1:].astype(np.int64)
        nxt[ends - 1] = starts  # each outline's last vertex wraps to its first
        x, y = vertices[:, 0], vertices[:, 1]
        area2 = np.add.reduceat(x * y[nxt] - x[nxt] * y, starts)
        c.expect(np.all(area2 > 0), f"{where}: {int(np.sum(area2 <= 0))} outlines are not counter-clockwise")
    return ok


def expected_topology(offsets):
    """XDMF mixed topology of polygons: 3, vertex count, vertex rows, per outline."""
    import numpy as np
    parts = []
    for k in range(len(offsets) - 1):
        a, b = int(offsets[k]), int(offsets[k + 1])
        parts.append(np.concatenate(([3, b - a], np.arange(a, b))))
    return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)


# ---- Packing file -------------------------------------------------------------------------

def check_packing_file(path):
    """Checks a packing file; returns /meta's attributes plus particle_rows (vertex_offset - 1)."""
    import h5py
    c = Checker(path)
    with h5py.File(path, "r") as f:
        if "meta" not in f:
            raise CheckError(f"{path}: no /meta group: not a rubble file")
        meta = check_format(c, f["meta"], META_PACKING, "rubble-packing")
        if "particles" not in f:
            c.fail("missing group /particles")
            c.raise_if_failed()
        g = f["particles"]
        data = {name: read_dataset(c, g, name, unit, kind, cols)
                for name, (unit, kind, cols) in PACKING_PARTICLES.items()}
        offsets = data["vertex_offset"]
        n = len(offsets) - 1 if offsets is not None else 0
        meta["particle_rows"] = n
        check_outlines(c, "/particles", offsets, data["vertices"], n)
        for name in ("velocity", "angular_velocity"):
            if data[name] is not None:
                c.expect(len(data[name]) == n, f"/particles/{name} has {len(data[name])} rows for {n} particles")
        if "solid" in g:
            meta["solid"] = check_packing_solid(c, g["solid"], n, data)
        if "particle_count" in meta:
            c.expect(meta["particle_count"] == n,
                     f"/meta particle_count = {meta['particle_count']} but vertex_offset has {n} + 1 entries")
        if "porosity" in meta:
            c.expect(0.0 < meta["porosity"] < 1.0, f"/meta porosity = {meta['porosity']} outside (0, 1)")
        if "reached_target" in meta:
            c.expect(meta["reached_target"] in (0, 1), f"/meta reached_target = {meta['reached_target']}")
    c.raise_if_failed()
    return meta


def check_packing_solid(c, g, n, flat):
    """A packing deposited in 3D: /particles/solid, each body's corners spanning its outline's x
    and y, unit base normals. Returns the number of corners."""
    import numpy as np
    d = {name: read_dataset(c, g, name, unit, kind, cols)
         for name, (unit, kind, cols) in (("vertex_offset", ("1", "u", 0)), ("vertices", ("m", "f", 3)),
                                          ("velocity", ("m/s", "f", 3)), ("angular_velocity", ("rad/s", "f", 3)),
                                          ("base_normal", ("1", "f", 3)))}
    if any(v is None for v in d.values()):
        return None
    vo, corners = d["vertex_offset"].astype(np.int64), d["vertices"]
    if not c.expect(len(vo) == n + 1 and vo[0] == 0 and vo[-1] == len(corners) and np.all(np.diff(vo) >= 4),
                    f"{g.name}/vertex_offset does not run from 0 to {len(corners)} over {n} bodies of 4+ corners"):
        return None
    for name in ("velocity", "angular_velocity", "base_normal"):
        c.expect(len(d[name]) == n, f"{g.name}/{name} has {len(d[name])} rows for {n} particles")
    c.expect(np.allclose(np.linalg.norm(d["base_normal"], axis=1), 1.0, atol=1e-9),
             f"{g.name}/base_normal holds vectors that are not unit")
    if flat.get("vertices") is not None and flat.get("vertex_offset") is not None:
        fo = flat["vertex_offset"].astype(np.int64)
        for k in range(n):
            mine, outline = corners[vo[k]:vo[k + 1], :2], flat["vertices"][fo[k]:fo[k + 1]]
            size = np.ptp(mine, axis=0).max()
            c.expect(np.allclose(outline.min(axis=0), mine.min(axis=0), atol=1e-12 * size, rtol=0) and
                     np.allclose(outline.max(axis=0), mine.max(axis=0), atol=1e-12 * size, rtol=0),
                     f"{g.name}: body {k}'s outline on the box plane does not span its corners' x and y")
    return len(corners)


# ---- Run file -----------------------------------------------------------------------------

def check_meta(c, f):
    if "meta" not in f:
        raise CheckError(f"{c.path}: no /meta group: not a rubble file")
    meta = check_format(c, f["meta"], META_RUN, "rubble-run")
    if "fidelity" in meta and "preset" in meta:
        fidelity = json.loads(meta["fidelity"]) if meta["fidelity"].startswith("{") else {}
        if "preset" in fidelity:
            c.expect(fidelity["preset"] == meta["preset"],
                     f"/meta preset {meta['preset']!r} differs from fidelity's {fidelity['preset']!r}")
    if "started" in meta:
        try:
            datetime.datetime.fromisoformat(meta["started"].replace("Z", "+00:00"))
        except ValueError:
            c.fail(f"/meta started = {meta['started']!r} is not ISO 8601")
    for key in ("wall_time", "particle_steps_per_second"):
        if key in meta:
            c.expect(meta[key] >= 0, f"/meta {key} = {meta[key]} is negative")
    if "threads" in meta:
        c.expect(meta["threads"] >= 1, f"/meta threads = {meta['threads']}")
    return meta


def check_series(c, f):
    import numpy as np
    if "series" not in f:
        c.fail("missing group /series")
        return {}
    g = f["series"]
    series = {}
    for name, (unit, kind) in SERIES.items():
        data = read_dataset(c, g, name, unit, kind, 0, description=True)
        if data is not None:
            series[name] = data
    lengths = {name: len(v) for name, v in series.items()}
    if len(set(lengths.values())) > 1:
        c.fail(f"/series datasets differ in length: {lengths}")
        return series
    n = next(iter(lengths.values()), 0)
    c.expect(n >= 1, "/series has no samples")
    for name in ("shear_displacement", "time", "breakage_count"):
        if name in series and n > 1:
            c.expect(np.all(np.diff(series[name].astype(float)) >= 0), f"/series/{name} decreases")
    if "shear_area" in series and n:
        c.expect(np.all(series["shear_area"] > 0), "/series/shear_area has values <= 0")
    return series


def check_breakage(c, f):
    import numpy as np
    if "breakage" not in f:
        c.fail("missing group /breakage")
        return None, {}
    g = f["breakage"]
    count = read_attributes(c, g, {"count": "u"}).get("count")
    columns = {}
    for name, (unit, kind, cols) in BREAKAGE.items():
        data = read_dataset(c, g, name, unit, kind, cols, rows=count, description=True)
        if data is not None:
            columns[name] = data
    if count:
        if "plane_normal" in columns:
            norms = np.linalg.norm(columns["plane_normal"], axis=1)
            c.expect(np.allclose(norms, 1.0, atol=1e-9), "/breakage/plane_normal is not of unit length")
        if "parent_generation" in columns:
            c.expect(np.all(columns["parent_generation"] >= 0), "/breakage/parent_generation < 0")
        if "fragment_ids" in columns:
            ids = columns["fragment_ids"]
            c.expect(np.all(ids[:, 0] != ids[:, 1]), "/breakage/fragment_ids: a split with two equal ids")
            c.expect(len(np.unique(ids[:, 1])) == len(ids), "/breakage/fragment_ids: a new id used twice")
        if "time" in columns and count > 1:
            c.expect(np.all(np.diff(columns["time"]) >= 0), "/breakage/time decreases")
    return count, columns


def check_summary(c, f, series, breakage_count):
    import numpy as np
    if "summary" not in f:
        c.fail("missing group /summary")
        return {}
    g = f["summary"]
    s = read_attributes(c, g, {name: kind for name, (_, kind) in SUMMARY.items()})
    units = g.attrs.get("units")
    try:
        units = json.loads(units) if isinstance(units, str) else None
    except ValueError:
        units = None
    if c.expect(isinstance(units, dict), "/summary units attribute is missing or not a JSON object"):
        for name, (unit, _) in SUMMARY.items():
            c.expect(units.get(name) == unit, f"/summary units[{name!r}] = {units.get(name)!r}, expected {unit!r}")

    def have(*names):
        return all(n in s for n in names)

    if have("max_shear_force", "mean_shear_force"):
        c.expect(s["max_shear_force"] >= s["mean_shear_force"], "/summary max_shear_force < mean_shear_force")
    if have("max_shear_strength", "mean_shear_resistance"):
        c.expect(s["max_shear_strength"] >= s["mean_shear_resistance"],
                 "/summary max_shear_strength < mean_shear_resistance")
    if have("breakage_events") and breakage_count is not None:
        c.expect(s["breakage_events"] == breakage_count,
                 f"/summary breakage_events = {s['breakage_events']} but /breakage count = {breakage_count}")
    if have("breakage_events", "initial_particles", "final_particles"):
        c.expect(s["final_particles"] == s["initial_particles"] + s["breakage_events"],
                 f"/summary final_particles = {s['final_particles']} is not initial_particles "
                 f"{s['initial_particles']} + breakage_events {s['breakage_events']} (each split adds one)")
    if have("breakage_events", "breakage_events_before_shearing", "breakage_events_during_shearing"):
        c.expect(s["breakage_events_before_shearing"] + s["breakage_events_during_shearing"] == s["breakage_events"],
                 f"/summary events before ({s['breakage_events_before_shearing']}) + during "
                 f"({s['breakage_events_during_shearing']}) shearing != breakage_events {s['breakage_events']}")
    if have("breakage_events_before_shearing", "shear_start_time") and "time" in f.get("breakage", {}):
        times = f["breakage"]["time"][()]
        before = int(sum(1 for t in times if t <= s["shear_start_time"]))
        c.expect(before == s["breakage_events_before_shearing"],
                 f"/breakage has {before} events at or before shear_start_time, the summary says "
                 f"{s['breakage_events_before_shearing']}")
    if "fragment_time_step" in g.attrs:
        rule = g.attrs["fragment_time_step"]
        rule = rule.decode() if isinstance(rule, bytes) else str(rule)
        c.expect(rule in ("adaptive", "mass_scaling", "refuse"), f"/summary fragment_time_step = {rule!r}")
        if have("fragment_added_mass", "breakage_refused_time_step"):
            c.expect(rule == "mass_scaling" or s["fragment_added_mass"] == 0,
                     f"/summary fragment_added_mass = {s['fragment_added_mass']} kg under {rule}")
            c.expect(rule == "refuse" or s["breakage_refused_time_step"] == 0,
                     f"/summary breakage_refused_time_step = {s['breakage_refused_time_step']} under {rule}")
    else:
        c.fail("/summary has no fragment_time_step attribute")
    if have("porosity"):
        c.expect(0 < s["porosity"] < 1, f"/summary porosity = {s['porosity']} outside (0, 1)")
    if have("time_step", "critical_time_step"):
        c.expect(0 < s["time_step"] <= s["critical_time_step"],
                 f"/summary time_step = {s['time_step']} s not in "
                 f"(0, critical_time_step = {s['critical_time_step']} s]")
    if have("window"):
        c.expect(s["window"] > 0, f"/summary window = {s['window']} m")

    d = series.get("shear_displacement")
    if d is None or not len(d):
        return s
    if have("final_particles") and "particle_count" in series:
        c.expect(s["final_particles"] == series["particle_count"][-1],
                 f"/summary final_particles = {s['final_particles']} but the last /series/particle_count "
                 f"is {series['particle_count'][-1]}")
    if breakage_count is not None and "breakage_count" in series:
        c.expect(series["breakage_count"][-1] == breakage_count,
                 f"the last /series/breakage_count is {series['breakage_count'][-1]} "
                 f"but /breakage count = {breakage_count}")
    # The window statistics are those of the stored series over [0, window].
    if have("window", "sample_count") and "shear_force" in series and "shear_area" in series:
        inside = (d >= 0) & (d <= s["window"])
        c.expect(s["sample_count"] == int(np.count_nonzero(inside)),
                 f"/summary sample_count = {s['sample_count']} but {np.count_nonzero(inside)} samples have "
                 f"δ in [0, {s['window']}] m")
        if np.any(inside) and have("mean_shear_force", "max_shear_force", "mean_shear_resistance",
                                   "max_shear_strength"):
            force = series["shear_force"][inside]
            resistance = force / series["shear_area"][inside]
            for name, value in (("mean_shear_force", force.mean()), ("max_shear_force", force.max()),
                                ("mean_shear_resistance", resistance.mean()),
                                ("max_shear_strength", resistance.max())):
                c.expect(math.isclose(s[name], value, rel_tol=1e-9, abs_tol=1e-12),
                         f"/summary {name} = {s[name]} but the window's series give {value}")
    return s


def check_snapshot(c, g):
    """Checks one /snapshots/NNNNNN group; returns what the XDMF check compares against."""
    import numpy as np
    attrs = read_attributes(c, g, {"shear_displacement": "f", "time": "f"})
    n = len(g["id"]) if "id" in g else 0
    m = len(g["vertices"]) if "vertices" in g else 0
    b = len(g["boundary_offset"]) - 1 if "boundary_offset" in g else 0
    mb = len(g["boundary_vertices"]) if "boundary_vertices" in g else 0
    rows = {"n": n, "n+1": n + 1, "m": m, "b+1": b + 1, "mb": mb, "2n+m": 2 * n + m}
    data = {}
    for name, (unit, kind, cols, rel) in SNAPSHOT.items():
        data[name] = read_dataset(c, g, name, unit, kind, cols, rows=rows[rel])
    check_outlines(c, g.name + " particles", data["vertex_offset"], data["vertices"], n)
    check_outlines(c, g.name + " boundaries", data["boundary_offset"], data["boundary_vertices"], b)
    if data["vertex_offset"] is not None and data["xdmf_topology"] is not None:
        c.expect(np.array_equal(data["xdmf_topology"], expected_topology(data["vertex_offset"])),
                 f"{g.name}/xdmf_topology does not match vertex_offset")
    if b > 0:
        topology = read_dataset(c, g, "xdmf_boundary_topology", "1", "i", 0, rows=2 * b + mb)
        if topology is not None and data["boundary_offset"] is not None:
            c.expect(np.array_equal(topology, expected_topology(data["boundary_offset"])),
                     f"{g.name}/xdmf_boundary_topology does not match boundary_offset")
    if data["velocity"] is not None and data["velocity3"] is not None:
        c.expect(np.array_equal(data["velocity3"][:, :2], data["velocity"]) and not np.any(data["velocity3"][:, 2]),
                 f"{g.name}/velocity3 is not velocity with z = 0")
    if data["id"] is not None:
        c.expect(len(np.unique(data["id"])) == n, f"{g.name}/id has duplicates")
    if data["generation"] is not None:
        c.expect(np.all(data["generation"] >= 0), f"{g.name}/generation < 0")
    if n and all(data[k] is not None for k in ("position", "vertices", "vertex_offset")):
        starts = data["vertex_offset"][:-1].astype(np.int64)
        lo = np.minimum.reduceat(data["vertices"], starts, axis=0)
        hi = np.maximum.reduceat(data["vertices"], starts, axis=0)
        p = data["position"]
        c.expect(np.all((p >= lo - 1e-12) & (p <= hi + 1e-12)),
                 f"{g.name}/position lies outside its particle's outline")
    summary = dict(attrs, n=n, m=m, b=b)
    if "solid" in g:
        solid = check_solid(c, g["solid"], n, data)
        if solid is not None:
            summary["solid"] = solid
        else:
            summary["solid_failed"] = True  # reported; the VTK side is not compared with it
    if data["vertex_offset"] is not None:
        summary["cell_sizes"] = np.diff(data["vertex_offset"].astype(np.int64)).tolist()
    for name in ("generation", "mean_stress", "id", "angular_velocity"):
        if data[name] is not None:
            summary[name + "_sum"] = float(np.sum(data[name], dtype=np.float64))
    if data["velocity"] is not None:
        summary["velocity_sum"] = data["velocity"].sum(axis=0).tolist() + [0.0]
    if data["vertices"] is not None and m:
        summary["bounds"] = [float(data["vertices"][:, 0].min()), float(data["vertices"][:, 0].max()),
                             float(data["vertices"][:, 1].min()), float(data["vertices"][:, 1].max())]
    return summary


def expected_polyhedron_topology(face_offset, loop_offset, loop):
    """XDMF mixed topology of polyhedra: 16, face count, then per face its corner count and rows."""
    import numpy as np
    out = []
    for k in range(len(face_offset) - 1):
        out += [16, int(face_offset[k + 1] - face_offset[k])]
        for f in range(int(face_offset[k]), int(face_offset[k + 1])):
            a, b = int(loop_offset[f]), int(loop_offset[f + 1])
            out += [b - a] + [int(v) for v in loop[a:b]]
    return np.array(out, np.int64)


def polyhedron_volume_centroid(corners, loops):
    """Volume and centroid of a closed polyhedron from its face loops (fans of tetrahedra on the
    origin of `corners`' first row, divergence theorem)."""
    import numpy as np
    o = corners[0]
    volume, moment = 0.0, np.zeros(3)
    for loop in loops:
        p = corners[loop] - o
        for j in range(1, len(loop) - 1):
            v = np.dot(p[0], np.cross(p[j], p[j + 1])) / 6.0
            volume += v
            moment += v * (p[0] + p[j] + p[j + 1]) / 4.0
    return volume, o + moment / volume if volume else o


def check_solid(c, g, n, flat):
    """Checks /snapshots/NNNNNN/solid (polyhedron mode) against itself and against the box-plane
    fields `flat` of the same snapshot; returns what the VTK check compares against."""
    import numpy as np
    where = g.name
    rows = {"n": n, "n+1": n + 1, None: None}
    d = {name: read_dataset(c, g, name, unit, kind, cols, rows=rows[rel])
         for name, (unit, kind, cols, rel) in SOLID.items()}
    if any(v is None for v in d.values()):
        return None
    vo, fo, lo, loop, corners = d["vertex_offset"], d["face_offset"], d["loop_offset"], d["loop"], d["vertices"]
    ok = c.expect(vo[0] == 0 and vo[-1] == len(corners) and np.all(np.diff(vo.astype(np.int64)) >= 4),
                  f"{where}/vertex_offset does not run from 0 to {len(corners)} in steps of at least 4")
    ok &= c.expect(fo[0] == 0 and fo[-1] == len(lo) - 1 and np.all(np.diff(fo.astype(np.int64)) >= 4),
                   f"{where}/face_offset does not run from 0 to {len(lo) - 1} in steps of at least 4")
    ok &= c.expect(lo[0] == 0 and lo[-1] == len(loop) and np.all(np.diff(lo.astype(np.int64)) >= 3),
                   f"{where}/loop_offset does not run from 0 to {len(loop)} in steps of at least 3")
    if not ok:
        return None
    c.expect(np.array_equal(d["xdmf_topology"], expected_polyhedron_topology(fo, lo, loop)),
             f"{where}/xdmf_topology does not match face_offset, loop_offset and loop")
    c.expect(np.allclose(np.linalg.norm(d["orientation"], axis=1), 1.0, atol=1e-12, rtol=0),
             f"{where}/orientation holds quaternions that are not unit")
    volumes = []
    for k in range(n):
        loops = [loop[lo[f]:lo[f + 1]].astype(np.int64) for f in range(fo[k], fo[k + 1])]
        if not c.expect(all(((l >= vo[k]) & (l < vo[k + 1])).all() for l in loops),
                        f"{where}: a face of particle {k} names corners of another particle"):
            return None
        # Closed and consistently oriented: every directed edge has its reverse exactly once.
        edges = [(int(l[j]), int(l[(j + 1) % len(l)])) for l in loops for j in range(len(l))]
        if not c.expect(len(set(edges)) == len(edges) and all((b, a) in set(edges) for a, b in edges),
                        f"{where}: particle {k}'s faces are not a closed, consistently oriented surface"):
            return None
        volume, centroid = polyhedron_volume_centroid(corners, loops)
        size = np.ptp(corners[vo[k]:vo[k + 1]], axis=0).max()
        if not c.expect(volume > 0, f"{where}: particle {k} has volume {volume} (faces inward?)"):
            return None
        c.expect(np.allclose(centroid, d["position"][k], atol=1e-9 * size, rtol=0),
                 f"{where}: particle {k}'s faces have their centroid at {centroid}, position says {d['position'][k]}")
        volumes.append(volume)
        if flat.get("vertices") is not None and flat.get("vertex_offset") is not None:
            # Its outline on the box plane spans the same x and y as its corners.
            outline = flat["vertices"][flat["vertex_offset"][k]:flat["vertex_offset"][k + 1]]
            mine = corners[vo[k]:vo[k + 1], :2]
            c.expect(np.allclose(outline.min(axis=0), mine.min(axis=0), atol=1e-12 * size, rtol=0) and
                     np.allclose(outline.max(axis=0), mine.max(axis=0), atol=1e-12 * size, rtol=0),
                     f"{where}: particle {k}'s box-plane outline does not span its corners' x and y")
    for name, cols in (("position", 2), ("velocity", 2)):
        if flat.get(name) is not None:
            c.expect(np.array_equal(d[name][:, :cols], flat[name]), f"{where}/{name} differs from the box plane's")
    if flat.get("angular_velocity") is not None:
        c.expect(np.array_equal(d["angular_velocity"][:, 2], flat["angular_velocity"]),
                 f"{where}/angular_velocity's z differs from the box plane's angular_velocity")
    return {"m": len(corners), "volume_sum": float(np.sum(volumes)),
            "velocity_sum": d["velocity"].sum(axis=0).tolist(),
            "angular_velocity_sum": d["angular_velocity"].sum(axis=0).tolist(),
            "faces": np.diff(fo.astype(np.int64)).tolist(),
            "bounds": [float(v) for a in range(3) for v in (corners[:, a].min(), corners[:, a].max())]}


def check_snapshots(c, f):
    import numpy as np
    if "snapshots" not in f:
        return []
    g = f["snapshots"]
    count = read_attributes(c, g, {"count": "u"}).get("count", 0)
    names = sorted(g.keys())
    expected = [f"{k:06d}" for k in range(count)]
    c.expect(names == expected, f"/snapshots holds {names[:5]}... but count = {count}")
    c.expect(count >= 1, "/snapshots is present but empty (it should be omitted)")
    snapshots = [check_snapshot(c, g[name]) for name in expected if name in g]
    times = [s.get("time") for s in snapshots if "time" in s]
    if len(times) > 1:
        c.expect(np.all(np.diff(times) > 0), "/snapshots times are not increasing")
    return snapshots


def check_run_file(path, xdmf=None, vtk=True):
    """Checks a run file and, when it has snapshots, the XDMF beside it (or `xdmf`). Returns
    {"meta": ..., "summary": ..., "samples": n, "snapshots": [...], "breakage_count": k,
    "xdmf_readers": [...]}."""
    import h5py
    c = Checker(path)
    with h5py.File(path, "r") as f:
        meta = check_meta(c, f)
        series = check_series(c, f)
        breakage_count, _ = check_breakage(c, f)
        summary = check_summary(c, f, series, breakage_count)
        snapshots = check_snapshots(c, f)
    samples = len(series.get("shear_displacement", []))
    result = {"meta": meta, "summary": summary, "samples": samples, "snapshots": snapshots,
              "breakage_count": breakage_count, "xdmf_readers": []}
    xdmf = xdmf or os.path.splitext(path)[0] + ".xdmf"
    if snapshots:
        if c.expect(os.path.exists(xdmf), f"has snapshots but no XDMF beside it ({xdmf})"):
            check_xdmf_structure(c, xdmf, path, snapshots)
            if vtk:
                result["xdmf_readers"] = check_xdmf_with_vtk(c, xdmf, snapshots)
    else:
        c.expect(not os.path.exists(xdmf), f"has no snapshots but {xdmf} exists")
    c.raise_if_failed()
    return result


# ---- XDMF ---------------------------------------------------------------------------------

def check_xdmf_structure(c, xdmf, h5_path, snapshots):
    """Every HDF reference resolves, relative to the XDMF, to a dataset of the stated shape."""
    import h5py
    try:
        root = ET.parse(xdmf).getroot()
    except ET.ParseError as e:
        c.fail(f"{xdmf} is not well-formed XML: {e}")
        return
    c.expect(root.tag == "Xdmf" and root.get("Version") == "3.0", f"{xdmf}: root is not <Xdmf Version=\"3.0\">")
    temporal = root.findall("./Domain/Grid[@CollectionType='Temporal']")
    if not c.expect(len(temporal) == 1, f"{xdmf}: expected one temporal collection"):
        return
    steps = temporal[0].findall("./Grid")
    c.expect(len(steps) == len(snapshots), f"{xdmf}: {len(steps)} time steps for {len(snapshots)} snapshots")
    base = os.path.dirname(os.path.abspath(xdmf))
    files = {}
    try:
        for item in root.iter("DataItem"):
            if item.get("Format") != "HDF":
                continue
            name, _, dataset = item.text.strip().partition(":")
            if not c.expect(os.path.basename(name) == name, f"{xdmf}: reference {item.text!r} is not by basename"):
                continue
            if name not in files:
                files[name] = h5py.File(os.path.join(base, name), "r")
            f = files[name]
            if not c.expect(dataset in f, f"{xdmf}: {item.text.strip()} does not exist"):
                continue
            dims = tuple(int(v) for v in item.get("Dimensions").split())
            c.expect(f[dataset].shape == dims, f"{xdmf}: {dataset} has shape {f[dataset].shape}, the XDMF says {dims}")
    finally:
        for f in files.values():
            f.close()
    c.expect(os.path.basename(h5_path) in files or not snapshots,
             f"{xdmf} does not refer to {os.path.basename(h5_path)}")
    for step, s in zip(steps, snapshots):
        t = step.find("./Time")
        if c.expect(t is not None, f"{xdmf}: time step without <Time>") and "time" in s:
            c.expect(float(t.get("Value")) == s["time"], f"{xdmf}: Time {t.get('Value')} but snapshot time {s['time']}")
        particles = step.find("./Grid[@Name='particles']")
        if s["n"] and c.expect(particles is not None, f"{xdmf}: time step without a particles grid"):
            topo = particles.find("./Topology")
            c.expect(topo.get("TopologyType") == "Mixed" and int(topo.get("NumberOfElements")) == s["n"],
                     f"{xdmf}: particles topology is not Mixed with {s['n']} elements")
            geometry = "XYZ" if "solid" in s or "solid_failed" in s else "XY"
            c.expect(particles.find("./Geometry").get("GeometryType") == geometry,
                     f"{xdmf}: geometry is not {geometry}")


def check_xdmf_with_vtk(c, xdmf, snapshots):
    """Reads the XDMF with every VTK XDMF reader there is, in a child process; returns the
    reader classes that were used."""
    # Polyhedron cells are XDMF 3: the XDMF 2 reader (vtkXdmfReader) has no such cell type.
    solid = any("solid" in s or "solid_failed" in s for s in snapshots)
    command = [sys.executable, os.path.abspath(__file__), "--vtk-read", os.path.abspath(xdmf)]
    if solid:
        command += ["--vtk-reader", "vtkXdmf3Reader"]
    child = subprocess.run(command, capture_output=True, text=True, timeout=600)
    if child.returncode != 0:
        c.fail(f"{xdmf}: the VTK read failed (exit {child.returncode}): {child.stderr.strip()[-2000:]}")
        return []
    report = json.loads(child.stdout)
    if not report["readers"]:
        c.fail(f"{xdmf}: no VTK XDMF reader could be imported ({'; '.join(report['missing'])}); install Debian's "
               "python3-paraview (python3-vtk9 is built without Xdmf), or pass --no-vtk")
        return []
    by_time = {s["time"]: s for s in snapshots}
    for reader, result in report["readers"].items():
        where = f"{xdmf} ({reader})"
        if "error" in result:
            c.fail(f"{where}: {result['error']}")
            continue
        c.expect(sorted(result["times"]) == sorted(by_time),
                 f"{where}: time steps {result['times']} but snapshot times {sorted(by_time)}")
        for step in result["steps"]:
            s = by_time.get(step["time"])
            if s is None:
                continue
            check_vtk_step(c, f"{where} t = {step['time']} s", step, s)
    return list(report["readers"])


def check_vtk_step(c, where, step, s):
    particles = [blk for blk in step["blocks"] if blk["name"].startswith("particles")]
    boundaries = [blk for blk in step["blocks"] if blk["name"].startswith("boundaries")]
    if s["b"]:
        c.expect(len(boundaries) == 1 and boundaries[0]["cells"] == s["b"],
                 f"{where}: boundaries block missing or not of {s['b']} cells")
    if s["n"] == 0:  # a snapshot without particles has no particles grid
        return
    if not c.expect(len(particles) == 1, f"{where}: {len(particles)} particle blocks"):
        return
    p = particles[0]
    c.expect(p["cells"] == s["n"], f"{where}: {p['cells']} cells, snapshot has {s['n']} particles")
    if "solid_failed" in s:
        return
    if "solid" in s:
        check_vtk_solid(c, where, p, s)
        return
    c.expect(p["points"] == s["m"], f"{where}: {p['points']} points, snapshot has {s['m']} vertices")
    c.expect(set(p["cell_types"]) <= {VTK_POLYGON},
             f"{where}: cell types {p['cell_types']}, expected polygons ({VTK_POLYGON})")
    if "cell_sizes" in s:
        c.expect(p["cell_sizes"] == s["cell_sizes"], f"{where}: cell vertex counts differ from vertex_offset")
    for name in XDMF_CELL_ARRAYS:
        c.expect(name in p["cell_arrays"], f"{where}: no cell array {name}")
    arrays = p["cell_arrays"]
    if "velocity" in arrays:
        c.expect(arrays["velocity"]["components"] == 3 and arrays["velocity"]["tuples"] == s["n"],
                 f"{where}: velocity has {arrays['velocity']['components']} components "
                 f"x {arrays['velocity']['tuples']}")
        if "velocity_sum" in s:
            close = all(math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9)
                        for a, b in zip(arrays["velocity"]["sum"], s["velocity_sum"]))
            c.expect(close,
                     f"{where}: velocity sums {arrays['velocity']['sum']} differ from the .h5's {s['velocity_sum']}")
    for name in ("generation", "mean_stress", "id", "angular_velocity"):
        if name in arrays and name + "_sum" in s:
            c.expect(math.isclose(arrays[name]["sum"][0], s[name + "_sum"], rel_tol=1e-9, abs_tol=1e-9),
                     f"{where}: {name} sums to {arrays[name]['sum'][0]}, the .h5 to {s[name + '_sum']}")
    if "bounds" in s:
        c.expect(all(math.isclose(a, b, abs_tol=1e-12) for a, b in zip(p["bounds"][:4], s["bounds"])),
                 f"{where}: bounds {p['bounds'][:4]} differ from the vertices' {s['bounds']}")
    field = p["field_arrays"].get("shear_displacement")
    c.expect(field is not None and math.isclose(field[0], s.get("shear_displacement", math.nan), abs_tol=1e-15),
             f"{where}: field shear_displacement {field} differs from the snapshot's {s.get('shear_displacement')}")


def check_vtk_solid(c, where, p, s):
    """Polyhedron mode: one VTK polyhedron per particle with the solid's corners, faces, volume
    and vector arrays."""
    solid = s["solid"]
    close = lambda a, b: all(math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-9) for x, y in zip(a, b))
    c.expect(p["points"] == solid["m"], f"{where}: {p['points']} points, the solid has {solid['m']} corners")
    c.expect(set(p["cell_types"]) == {VTK_POLYHEDRON},
             f"{where}: cell types {p['cell_types']}, expected polyhedra ({VTK_POLYHEDRON})")
    c.expect(p.get("cell_faces") == solid["faces"], f"{where}: face counts per cell differ from face_offset")
    c.expect(math.isclose(p.get("volume_sum", math.nan), solid["volume_sum"], rel_tol=1e-9),
             f"{where}: VTK's cell volumes sum to {p.get('volume_sum')} m^3, the faces in the .h5 to "
             f"{solid['volume_sum']} m^3")
    c.expect(close(p["bounds"], solid["bounds"]), f"{where}: bounds {p['bounds']} differ from the corners' "
             f"{solid['bounds']}")
    arrays = p["cell_arrays"]
    for name in XDMF_CELL_ARRAYS + ("angular_velocity", "id"):
        c.expect(name in arrays, f"{where}: no cell array {name}")
    for name in ("velocity", "angular_velocity"):
        if name in arrays:
            c.expect(arrays[name]["components"] == 3 and close(arrays[name]["sum"], solid[name + "_sum"]),
                     f"{where}: {name} sums to {arrays[name]['sum']}, the solid's to {solid[name + '_sum']}")
    for name in ("generation", "mean_stress", "id"):
        if name in arrays and name + "_sum" in s:
            c.expect(math.isclose(arrays[name]["sum"][0], s[name + "_sum"], rel_tol=1e-9, abs_tol=1e-9),
                     f"{where}: {name} sums to {arrays[name]['sum'][0]}, the .h5 to {s[name + '_sum']}")


# ---- The VTK side (child process) ---------------------------------------------------------

def _vtk_readers():
    readers, missing = {}, []
    for module, name in (("vtkmodules.vtkIOXdmf2", "vtkXdmfReader"), ("vtkmodules.vtkIOXdmf3", "vtkXdmf3Reader")):
        try:
            readers[name] = getattr(__import__(module, fromlist=[name]), name)
        except (ImportError, AttributeError) as e:
            missing.append(f"{module}.{name}: {e}")
    return readers, missing


def _describe_block(name, grid):
    from vtkmodules.util.numpy_support import vtk_to_numpy
    import numpy as np
    block = {"name": name, "class": grid.GetClassName(), "cells": grid.GetNumberOfCells(),
             "points": grid.GetNumberOfPoints(), "bounds": list(grid.GetBounds()),
             "cell_arrays": {}, "field_arrays": {}}
    types = set()
    sizes = []
    for k in range(grid.GetNumberOfCells()):
        types.add(grid.GetCellType(k))
        sizes.append(grid.GetCell(k).GetNumberOfPoints())
    block["cell_types"] = sorted(types)
    block["cell_sizes"] = sizes
    if types == {42}:  # polyhedra: their face counts and VTK's own volumes
        from vtkmodules.vtkFiltersVerdict import vtkCellSizeFilter
        block["cell_faces"] = [grid.GetCell(k).GetNumberOfFaces() for k in range(grid.GetNumberOfCells())]
        sizer = vtkCellSizeFilter()
        sizer.SetInputData(grid)
        sizer.Update()
        volume = sizer.GetOutput().GetCellData().GetArray("Volume")
        block["volume_sum"] = float(vtk_to_numpy(volume).sum()) if volume is not None else None
    cd = grid.GetCellData()
    for k in range(cd.GetNumberOfArrays()):
        a = cd.GetArray(k)
        values = vtk_to_numpy(a).reshape(a.GetNumberOfTuples(), a.GetNumberOfComponents()).astype(np.float64)
        block["cell_arrays"][a.GetName()] = {"components": a.GetNumberOfComponents(),
                                             "tuples": a.GetNumberOfTuples(), "sum": values.sum(axis=0).tolist()}
    fd = grid.GetFieldData()
    for k in range(fd.GetNumberOfArrays()):
        a = fd.GetArray(k)
        if a is not None:
            block["field_arrays"][a.GetName()] = vtk_to_numpy(a).astype(np.float64).ravel().tolist()
    return block


def _leaves(data, name=""):
    """The datasets of a (possibly nested) multiblock with their block names."""
    if data is None:
        return []
    if data.IsA("vtkMultiBlockDataSet"):
        out = []
        for b in range(data.GetNumberOfBlocks()):
            meta = data.GetMetaData(b)
            child = meta.Get(data.NAME()) if meta is not None and meta.Has(data.NAME()) else f"block{b}"
            out += _leaves(data.GetBlock(b), child)
        return out
    return [(name, data)]


def vtk_read(xdmf, only=None):
    from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline as SDDP
    readers, missing = _vtk_readers()
    if only:
        readers = {name: cls for name, cls in readers.items() if name in only}
    report = {"readers": {}, "missing": missing}
    for name, cls in readers.items():
        reader = cls()
        reader.SetFileName(xdmf)
        reader.UpdateInformation()
        info = reader.GetOutputInformation(0)
        times = list(info.Get(SDDP.TIME_STEPS())) if info.Has(SDDP.TIME_STEPS()) else []
        result = {"times": times, "steps": []}
        if not times:
            result["error"] = "the reader reports no time steps"
        for t in times:
            reader.UpdateTimeStep(t)
            output = reader.GetOutputDataObject(0)
            result["steps"].append({"time": t, "blocks": [_describe_block(n, g) for n, g in _leaves(output)]})
        report["readers"][name] = result
    json.dump(report, sys.stdout)


# ---- Command line -------------------------------------------------------------------------

def main(argv=None):
    parser = argparse.ArgumentParser(description="Check a rubble run or packing HDF5 file (and its XDMF).")
    parser.add_argument("file", nargs="?", help="run or packing .h5")
    parser.add_argument("--xdmf", help="the run's XDMF (default: FILE with .xdmf)")
    parser.add_argument("--no-vtk", action="store_true", help="skip reading the XDMF with VTK")
    parser.add_argument("--vtk-read", metavar="XDMF", help=argparse.SUPPRESS)
    parser.add_argument("--vtk-reader", action="append", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.vtk_read:
        vtk_read(args.vtk_read, args.vtk_reader)
        return 0
    if not args.file:
        parser.error("a file is required")
    import h5py
    try:
        with h5py.File(args.file, "r") as f:
            kind = f["meta"].attrs.get("format") if "meta" in f else None
        if kind == "rubble-packing":
            meta = check_packing_file(args.file)
            print(f"OK: {args.file}: packing of {meta['particle_rows']} particles, porosity {meta.get('porosity')}")
        else:
            r = check_run_file(args.file, args.xdmf, vtk=not args.no_vtk)
            print(f"OK: {args.file}: {r['samples']} samples, {r['breakage_count']} breakage events, "
                  f"{len(r['snapshots'])} snapshots; XDMF read by {', '.join(r['xdmf_readers']) or 'no VTK reader'}")
    except (CheckError, OSError) as e:
        print(f"FAILED:\n{e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
