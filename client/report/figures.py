"""The figures of `rubble report` (docs/client.md), drawn from the CSVs it wrote.

  figures.py DIR       reads DIR/*.csv, writes every figure as DIR/NAME.png and DIR/NAME.svg
  figures.py --check   exit status 0 when matplotlib can be imported, 3 (and a message) when not

Every number drawn is a cell of those CSVs; the fitted curves are evaluated from the fit
parameters they hold. A figure whose data the campaign does not have is skipped with a note on
stderr. Nothing is printed on stdout: `rubble report` lists the files it moved into place.
Needs Debian's python3-matplotlib (Agg backend, no display).
"""
import csv
import math
import os
import re
import sys

# The file names and what they hold are documented in docs/client.md ("rubble report").
QUANTITIES = (("mean_shear_resistance", r"$\bar{\tau}_R$"), ("max_shear_strength", r"$\tau_R^m$"))


def note(message):
    print(f"figures.py: note: {message}", file=sys.stderr)


def number(text):
    """A CSV cell as a float ("inf" included); None for an empty cell."""
    return float(text) if text not in ("", None) else None


def read(dir_, name):
    path = os.path.join(dir_, name)
    if not os.path.exists(path):
        return []
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def file_stem(text):
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "all"


def short_key(key):
    """The key without its leading group name ("strength: particles.size=large" -> the rest)."""
    head, sep, rest = key.partition(": ")
    return rest if sep else key


def by(rows, *fields):
    """Rows grouped by the values of `fields`, in order of first appearance."""
    out = {}
    for r in rows:
        out.setdefault(tuple(r[f] for f in fields) if len(fields) > 1 else r[fields[0]], []).append(r)
    return out


def data_limits(ax, values, pad=0.12):
    """y limits from the points (fitted curves far outside them are clipped, not scaled to)."""
    values = [v for v in values if math.isfinite(v)]
    if not values:
        return
    lo, hi = min(values), max(values)
    span = hi - lo if hi > lo else max(abs(hi), 1.0)
    ax.set_ylim(lo - pad * span, hi + pad * span)


def mean_sd(values):
    n = len(values)
    m = sum(values) / n
    sd = math.sqrt(sum((v - m) ** 2 for v in values) / (n - 1)) if n > 1 else 0.0
    return m, sd


class Figures:
    def __init__(self, dir_, plt):
        self.dir = dir_
        self.plt = plt
        self.written = []

    def save(self, fig, stem):
        for ext in ("png", "svg"):
            path = os.path.join(self.dir, f"{stem}.{ext}")
            # No date in the SVG: the same data give the same file.
            fig.savefig(path, dpi=130, metadata={"Date": None} if ext == "svg" else None)
            self.written.append(path)
        self.plt.close(fig)

    # ---- S–δ records ------------------------------------------------------------------------
    def records(self):
        rows = read(self.dir, "shear_force_records.csv")
        if not rows:
            note("no S–δ records (none fetched, or --no-records): shear_force_records_* skipped")
            return
        for size, size_rows in by(rows, "size").items():
            panels = by(size_rows, "panel")
            order = [p for p in ("no_breakage", "breakage") if p in panels]
            fig, axes = self.plt.subplots(1, len(order), figsize=(5.5 * len(order), 4.2), sharey=True, squeeze=False)
            first = size_rows[0]
            fig.suptitle(f"S–δ records: {size} blocks, L = {float(first['box_length_m']):g} m, "
                         f"P = {float(first['pressure_Pa']) / 1e3:g} kPa")
            for ax, panel in zip(axes[0], order):
                prow = panels[panel]
                c = float(prow[0]["cohesion_Pa"])
                ax.set_title("without breakage (c = ∞)" if panel == "no_breakage"
                             else f"with breakage (c = {c / 1e3:g} kPa)")
                for (run, seed), rrows in by(prow, "run_id", "packing_seed").items():
                    ax.plot([float(r["shear_displacement_m"]) for r in rrows],
                            [float(r["shear_force_N"]) for r in rrows], lw=1.0, label=f"packing seed {seed}")
                ax.set_xlabel("shear displacement δ (m)")
                ax.grid(alpha=0.3)
                ax.legend(fontsize=8)
            axes[0][0].set_ylabel("shear force S (N)")
            fig.tight_layout()
            self.save(fig, f"shear_force_records_{file_stem(size)}")

    # ---- cumulative breakage against δ --------------------------------------------------------
    def cumulative_breakage(self):
        rows = read(self.dir, "cumulative_breakage.csv")
        if not rows:
            note("no cumulative breakage (no configuration with breakage succeeded, none fetched, or --no-records): "
                 "cumulative_breakage_* skipped")
            return
        for (group, size), grows in by(rows, "group", "size").items():
            panels = by(grows, "pressure_Pa")
            order = sorted(panels, key=float)
            fig, axes = self.plt.subplots(1, len(order), figsize=(max(7.5, 5.2 * len(order)), 4.6), sharey=True,
                                         squeeze=False)
            fig.suptitle(f"{group}, {size} blocks: cumulative breakage events against δ\n"
                         "(mean over packings ± sd; markers at δ = 0: the events before shearing)")
            for ax, pressure in zip(axes[0], order):
                prow = panels[pressure]
                lengths = {r["box_length_m"] for r in prow}
                title = f"P = {float(pressure) / 1e3:g} kPa"
                if len(lengths) == 1:
                    title += f", L = {float(next(iter(lengths))):g} m"
                ax.set_title(title)
                # A curve is labelled by what varies between the curves of its panel (L, c); a lone
                # curve by its c; curves that differ in neither (the material set's cases) by their
                # configuration's name without the set's.
                curves = by(prow, "configuration")
                varying = [f for f in ("box_length_m", "cohesion_Pa") if len({r[f] for r in prow}) > 1]
                if len(curves) == 1:
                    varying = ["cohesion_Pa"]
                for k, (name, crow) in enumerate(curves.items()):
                    color = f"C{k % 10}"
                    parts = []
                    if "box_length_m" in varying:
                        parts.append(f"L = {float(crow[0]['box_length_m']):g} m")
                    if "cohesion_Pa" in varying:
                        parts.append(f"c = {float(crow[0]['cohesion_Pa']) / 1e3:g} kPa")
                    label = ", ".join(parts) if parts else (name[len(group) + 1:] if name.startswith(group + "/")
                                                            else name)
                    xs = [float(r["shear_displacement_m"]) for r in crow]
                    ms = [float(r["breakage_count_mean"]) for r in crow]
                    sds = [float(r["breakage_count_sd"]) for r in crow]
                    runs = max(int(r["runs"]) for r in crow)
                    ax.plot(xs, ms, "-", color=color, lw=1.3, label=f"{label} (n = {runs})")
                    ax.fill_between(xs, [m - e for m, e in zip(ms, sds)], [m + e for m, e in zip(ms, sds)],
                                    color=color, alpha=0.15, lw=0)
                    for r in crow:
                        if r["sample"] == "0":
                            ax.errorbar([0.0], [float(r["breakage_count_mean"])], yerr=[float(r["breakage_count_sd"])],
                                        fmt="o", color=color, ms=5, capsize=3, clip_on=False, zorder=3)
                ax.plot([], [], "o", color="0.4", label="δ = 0: before shearing")
                ax.set_xlim(left=0)
                ax.set_xlabel("shear displacement δ (m)")
                ax.grid(alpha=0.3)
                ax.legend(fontsize=7)
            # Shared by the panels: set once every panel's data is in; counts, so whole ticks and
            # room for one event when nothing broke.
            axes[0][0].set_ylim(0, max(1.0, axes[0][0].get_ylim()[1]))
            axes[0][0].yaxis.set_major_locator(self.plt.MaxNLocator(integer=True))
            axes[0][0].set_ylabel("cumulative breakage events")
            fig.tight_layout()
            self.save(fig, f"cumulative_breakage_{file_stem(group)}_{file_stem(size)}")

    # ---- S̄ and Sᵐ per configuration ----------------------------------------------------------
    def shear_force(self):
        configurations = [c for c in read(self.dir, "configurations.csv") if int(c["succeeded"]) > 0]
        runs = by(read(self.dir, "runs.csv"), "configuration")
        if not configurations:
            note("no succeeded shear run: shear_force_* skipped")
            return
        for group, cfgs in by(configurations, "group").items():
            n = len(cfgs)
            fig, axes = self.plt.subplots(2, 1, figsize=(max(6.0, 0.35 * n + 2.5), 7.5), sharex=True)
            fig.suptitle(f"{group}: " + r"$\bar{S}$ and $S^m$" + " per configuration (points: packings; bars: mean ± sd)")
            for ax, (column, label) in zip(axes, (("mean_shear_force", r"mean shear force $\bar{S}$ (N)"),
                                                   ("max_shear_force", r"maximum shear force $S^m$ (N)"))):
                for i, c in enumerate(cfgs):
                    ys = [float(r[f"{column}_N"]) for r in runs.get(c["configuration"], [])]
                    ax.plot([i] * len(ys), ys, "o", ms=4, color="0.55", mfc="none")
                    ax.errorbar([i], [float(c[f"{column}_mean_N"])], yerr=[float(c[f"{column}_sd_N"])], fmt="s",
                                color="k", ms=5, capsize=4)
                ax.set_ylabel(label)
                ax.grid(alpha=0.3)
            names = [c["configuration"] for c in cfgs]
            names = [x[len(group) + 1:] if x.startswith(group + "/") else x for x in names]
            axes[1].set_xticks(range(n))
            axes[1].set_xticklabels(names, rotation=90, fontsize=7)
            axes[1].set_xlim(-0.6, n - 0.4)
            fig.tight_layout()
            self.save(fig, f"shear_force_{file_stem(group)}")

    # ---- strength effect ----------------------------------------------------------------------
    def strength_effect(self):
        fits = read(self.dir, "strength_effect.csv")
        if not fits:
            note("no strength-effect fit (needs c = ∞ and >= 2 finite cohesions in one group): "
                 "strength_effect and strength_effect_normalised skipped")
            return
        points = by(read(self.dir, "strength_effect_points.csv"), "key", "quantity")
        for normalised in (False, True):
            fig, axes = self.plt.subplots(1, 2, figsize=(12, 4.8))
            fig.suptitle("values normalised by the no-breakage value a (c = ∞), both sizes" if normalised else
                         r"effect of particle strength: $y(c) = a - (a - b)\,e^{-c/c_0}$")
            for ax, (quantity, symbol) in zip(axes, QUANTITIES):
                rows = [f for f in fits if f["quantity"] == quantity]
                finite = [float(p["cohesion_Pa"]) for f in rows for p in points.get((f["key"], quantity), [])
                          if math.isfinite(float(p["cohesion_Pa"]))]
                c_max = max(finite) if finite else 1.0
                x_inf = 1.15 * c_max / 1e3  # where c = ∞ is drawn, kPa
                drawn = []
                for k, f in enumerate(rows):
                    color = f"C{k % 10}"
                    marker = "o" if f["size"] != "small" else "^"
                    a, b, c0 = float(f["a_Pa"]), float(f["b_Pa"]), float(f["c0_Pa"])
                    scale = a if normalised else 1e3
                    pts = points.get((f["key"], quantity), [])
                    column = "normalised" if normalised else "value_Pa"
                    xs = [float(p["cohesion_Pa"]) / 1e3 if math.isfinite(float(p["cohesion_Pa"])) else x_inf
                          for p in pts]
                    ys = [float(p[column]) / (1.0 if normalised else 1e3) for p in pts]
                    drawn += ys + [a / scale]
                    ax.plot(xs, ys, marker, color=color, mfc="none", ms=5, alpha=0.7)
                    for cc, group_pts in by(pts, "cohesion_Pa").items():
                        m, sd = mean_sd([float(p[column]) / (1.0 if normalised else 1e3) for p in group_pts])
                        x = float(cc) / 1e3 if math.isfinite(float(cc)) else x_inf
                        ax.errorbar([x], [m], yerr=[sd], fmt=marker, color=color, ms=6, capsize=3)
                    ax.axhline(a / scale, color=color, ls=":", lw=0.8)
                    if f["converged"] != "true":  # no curve: the solver's numbers mean nothing
                        ax.plot([], [], marker, color=color, label=f"{short_key(f['key'])} (fit did not converge)")
                        continue
                    grid = [c_max * 1.05 * i / 200 for i in range(201)]
                    unit = "" if normalised else " kPa"
                    ax.plot([g / 1e3 for g in grid], [(a - (a - b) * math.exp(-g / c0)) / scale for g in grid], "-",
                            color=color, lw=1.2,
                            label=f"{short_key(f['key'])} (b = {b / scale:.3g}{unit}, c0 = {c0 / 1e3:.3g} kPa)")
                ticks = [t for t in ax.get_xticks() if 0 <= t <= c_max * 1.05 / 1e3]
                ax.set_xticks(ticks + [x_inf])
                ax.set_xticklabels([f"{t:g}" for t in ticks] + ["∞"])
                ax.set_xlim(0, x_inf * 1.05)
                data_limits(ax, drawn)
                ax.set_xlabel("internal cohesion c (kPa)")
                ax.set_ylabel(f"{symbol} / a" if normalised else f"{symbol} (kPa)")
                ax.set_title(quantity.replace("_", " "))
                ax.grid(alpha=0.3)
                ax.legend(fontsize=7)
            fig.tight_layout()
            self.save(fig, "strength_effect_normalised" if normalised else "strength_effect")

    # ---- Mohr–Coulomb -------------------------------------------------------------------------
    def mohr_coulomb(self):
        fits = read(self.dir, "mohr_coulomb.csv")
        if not fits:
            note("no Mohr–Coulomb fit (needs >= 2 pressures and >= 3 runs in one group): mohr_coulomb_* skipped")
            return
        points = by(read(self.dir, "mohr_coulomb_points.csv"), "key", "quantity")
        for group, gfits in by(fits, "group").items():
            fig, axes = self.plt.subplots(1, 2, figsize=(12, 4.8))
            fig.suptitle(f"{group}: " + r"$\tau$ against $P$, Mohr–Coulomb lines $\tau = c_R + P \tan\varphi_R$")
            for ax, (quantity, symbol) in zip(axes, QUANTITIES):
                rows = [f for f in gfits if f["quantity"] == quantity]
                p_max = max([float(p["pressure_Pa"]) for f in rows for p in points.get((f["key"], quantity), [])],
                            default=1.0)
                for k, f in enumerate(rows):
                    color = f"C{k % 10}"
                    pts = points.get((f["key"], quantity), [])
                    ax.plot([float(p["pressure_Pa"]) / 1e3 for p in pts], [float(p["shear_stress_Pa"]) / 1e3 for p in pts],
                            "o", color=color, mfc="none", ms=5)
                    c, phi = float(f["cohesion_Pa"]), float(f["friction_angle_deg"])
                    ps = [0.0, 1.1 * p_max]
                    ax.plot([p / 1e3 for p in ps], [(c + p * math.tan(math.radians(phi))) / 1e3 for p in ps], "-",
                            color=color, lw=1.2,
                            label=f"{short_key(f['key'])}: " + r"$c_R$" + f" = {c / 1e3:.2f} kPa, " + r"$\varphi_R$"
                            + f" = {phi:.1f}°")
                ax.set_xlim(0, 1.1 * p_max / 1e3)
                ax.set_xlabel("confining pressure P (kPa)")
                ax.set_ylabel(f"{symbol} (kPa)")
                ax.set_title(quantity.replace("_", " "))
                ax.grid(alpha=0.3)
                ax.legend(fontsize=7)
            fig.tight_layout()
            self.save(fig, f"mohr_coulomb_{file_stem(group)}")

    # ---- box length ---------------------------------------------------------------------------
    def box_length(self):
        fits = read(self.dir, "box_length_effect.csv")
        if not fits:
            note("no box-length study (needs Mohr–Coulomb fits at >= 2 box lengths in one group): "
                 "box_length_effect skipped")
            return
        points = by(read(self.dir, "box_length_effect_points.csv"), "key", "quantity")
        fig, axes = self.plt.subplots(2, 2, figsize=(12, 8.5), sharex=True)
        fig.suptitle(r"effect of box length, $x = L / w$: $c_R(x) = a - (a - b)\,e^{-kx}$, $\varphi_R(x)$ a line")
        for col, (quantity, symbol) in enumerate(QUANTITIES):
            rows = [f for f in fits if f["quantity"] == quantity]
            ax_c, ax_phi = axes[0][col], axes[1][col]
            drawn_c, drawn_phi = [], []
            for k, f in enumerate(rows):
                color = f"C{k % 10}"
                pts = points.get((f["key"], quantity), [])
                xs = [float(p["x"]) for p in pts]
                for p in pts:
                    c, c_se = float(p["cohesion_Pa"]) / 1e3, float(p["cohesion_se_Pa"]) / 1e3
                    phi, phi_se = float(p["friction_angle_deg"]), float(p["friction_angle_se_deg"])
                    drawn_c += [c - c_se, c + c_se]
                    drawn_phi += [phi - phi_se, phi + phi_se]
                ax_c.errorbar(xs, [float(p["cohesion_Pa"]) / 1e3 for p in pts],
                              yerr=[float(p["cohesion_se_Pa"]) / 1e3 for p in pts], fmt="o", color=color, capsize=3,
                              label=short_key(f["key"]))
                ax_phi.errorbar(xs, [float(p["friction_angle_deg"]) for p in pts],
                                yerr=[float(p["friction_angle_se_deg"]) for p in pts], fmt="o", color=color, capsize=3,
                                label=short_key(f["key"]))
                grid = [max(xs) * 1.05 * i / 200 for i in range(201)]
                if number(f["a_Pa"]) is not None and f["converged"] == "true":
                    a, b, kk = float(f["a_Pa"]), float(f["b_Pa"]), float(f["k"])
                    ax_c.plot(grid, [(a - (a - b) * math.exp(-kk * x)) / 1e3 for x in grid], "-", color=color,
                              lw=1.2, label=f"fit: a = {a / 1e3:.3g} kPa, b = {b / 1e3:.3g} kPa, k = {kk:.3g}")
                elif number(f["a_Pa"]) is not None:
                    ax_c.plot([], [], "-", color=color, label="exponential fit did not converge")
                if number(f["friction_intercept_deg"]) is not None:
                    i0, s = float(f["friction_intercept_deg"]), float(f["friction_slope_deg"])
                    ax_phi.plot([0, grid[-1]], [i0, i0 + s * grid[-1]], "-", color=color, lw=1.2,
                                label=f"fit: {i0:.3g}° {'+' if s >= 0 else '−'} {abs(s):.3g}° x")
            ax_c.set_title(f"from {symbol} ({quantity.replace('_', ' ')})")
            ax_c.set_ylabel(r"rubble cohesion $c_R$ (kPa)")
            ax_phi.set_ylabel(r"friction angle $\varphi_R$ (°)")
            ax_phi.set_xlabel(r"$x = L / w$")
            ax_phi.set_xlim(left=0)
            data_limits(ax_c, drawn_c)
            data_limits(ax_phi, drawn_phi)
            for ax in (ax_c, ax_phi):
                ax.grid(alpha=0.3)
                ax.legend(fontsize=7)
        fig.tight_layout()
        self.save(fig, "box_length_effect")


def main(argv):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except Exception as e:  # ImportError, or a broken installation (RuntimeError)
        print(f"figures.py: matplotlib cannot be used: {e}", file=sys.stderr)
        return 3
    if argv == ["--check"]:
        return 0
    if len(argv) != 1 or not os.path.isdir(argv[0]):
        print("usage: figures.py DIR | --check", file=sys.stderr)
        return 2
    plt.rcParams.update({"svg.hashsalt": "rubble-report", "font.size": 9})
    f = Figures(argv[0], plt)
    for draw in (f.records, f.cumulative_breakage, f.shear_force, f.strength_effect, f.mohr_coulomb, f.box_length):
        draw()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
