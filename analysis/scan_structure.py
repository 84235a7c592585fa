"""Where a scan's clogs form, point by point: the paper's Fig. 5(c) and its claim as numbers.

The paper: with the sphere below h_pk the grains clog on the obstacle, above it at the outlet,
and at h_pk both. Each twin scan point reduced by
:func:`hopperlab.analysis.clog_structure.analyze_clog_structure` (``<run>/analysis/``: the φ(r, z)
grid, ``clogs.csv`` with every clog's arch height, side and obstacle load, one example clog) is
read back here, without the raw snapshots:

* :func:`structure_table` -- per point: h, the sphere–wall gap s, clogs, the mean share of the
  grains' weight the obstacle carries (95 % t-interval over clogs), the share of clogs whose arch
  touches the obstacle and the share above its equator (Wilson intervals).
* :func:`fig5c_points` -- the points just below, nearest to and just above h_pk.
* :func:`plot_fig5c`, :func:`plot_obstacle_load`, :func:`plot_mass_distributions` -- the figures;
  :func:`structure_section` puts them into one report section.

Lengths in grain diameters d.
"""

import math
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from hopperlab.analysis.geometry import gap
from hopperlab.analysis.stats import (censored_histogram, exponential_mean, interval_text, level_percent, share,
                                     usable_discharges, weibull_shape)
from hopperlab.errors import InputError
from hopperlab.rundir.structure import read_structure

__all__ = ["structure_table", "fig5c_points", "plot_fig5c", "plot_obstacle_load",
           "plot_mass_distributions", "structure_section", "STRUCTURE_COLUMNS"]

#: Columns of :func:`structure_table`.
STRUCTURE_COLUMNS = ["run", "obstacle_height_d", "s_d", "n_clogs", "obstacle_load", "obstacle_load_low",
                     "obstacle_load_high", "arch_on_obstacle", "arch_on_obstacle_low", "arch_on_obstacle_high",
                     "above", "above_low", "above_high", "mean_h_clog_d"]


def _mean_ci(values, confidence):
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return math.nan, math.nan, math.nan
    if len(v) == 1:
        return float(v[0]), math.nan, math.nan
    half = stats.t.ppf(0.5 + confidence / 2, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v))
    return float(v.mean()), float(v.mean() - half), float(v.mean() + half)


def structure_table(structures, confidence=0.95):
    """One row per scan point (see :data:`STRUCTURE_COLUMNS`), sorted by obstacle height.

    Parameters
    ----------
    structures : sequence of dict
        From :func:`read_structure`; points without obstacle are left out.
    """
    rows = []
    for st in structures:
        geo, clogs = st["geometry"], st["clogs"]
        if geo.get("obstacle", "none") == "none":
            continue
        h = float(geo["obstacle_height_d"])
        load = _mean_ci(clogs["obstacle_load"], confidence)
        on = share(int(clogs["touches_obstacle"].astype(bool).sum()), len(clogs), confidence)
        above = share(int((clogs["relative"] == "above").sum()), len(clogs), confidence)
        rows.append({"run": st["run"], "obstacle_height_d": h,
                     "s_d": float(gap(geo["obstacle"], h, geo["outlet_d"], geo["obstacle_diameter_d"])),
                     "n_clogs": len(clogs), "obstacle_load": load[0], "obstacle_load_low": load[1],
                     "obstacle_load_high": load[2], "arch_on_obstacle": on.value, "arch_on_obstacle_low": on.ci_low,
                     "arch_on_obstacle_high": on.ci_high, "above": above.value, "above_low": above.ci_low,
                     "above_high": above.ci_high, "mean_h_clog_d": float(np.nanmean(clogs["h_clog_d"]))
                     if np.isfinite(clogs["h_clog_d"]).any() else math.nan})
    return pd.DataFrame(rows, columns=STRUCTURE_COLUMNS).sort_values("obstacle_height_d", ignore_index=True)


def fig5c_points(heights_d, h_pk_d):
    """Indices of the points for Fig. 5(c): the highest below h_pk, the nearest to it, the lowest
    above it (fewer when the scan does not reach past h_pk on one side; nearest first if they
    coincide). ``heights_d`` need not be sorted."""
    h = np.asarray(heights_d, float)
    if len(h) == 0 or not math.isfinite(h_pk_d):
        return []
    at = int(np.argmin(np.abs(h - h_pk_d)))
    below = [i for i in np.argsort(h) if h[i] < h[at]]
    above = [i for i in np.argsort(h) if h[i] > h[at]]
    return ([int(below[-1])] if below else []) + [at] + ([int(above[0])] if above else [])


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_fig5c(structures, labels, out_png):
    """Fig. 5(c): per chosen point, φ(r, z) of its clogged states (top) and one clog (bottom)."""
    from hopperlab.analysis.clog_structure import draw_hopper

    plt = _pyplot()
    n = len(structures)
    fig, axes = plt.subplots(2, n, figsize=(3.6 * n, 7.5), squeeze=False, layout="constrained")
    for col, (st, label) in enumerate(zip(structures, labels)):
        geo, r_edges, z_edges, phi = st["geometry"], st["r_edges"], st["z_edges"], st["phi"]
        ax = axes[0, col]
        full_r = np.concatenate([-r_edges[::-1], r_edges[1:]])
        mesh = ax.pcolormesh(full_r, z_edges, np.concatenate([phi[::-1], phi], axis=0).T, cmap="viridis",
                             vmin=0, vmax=0.7)
        draw_hopper(ax, geo, z_edges[-1], plt)
        ax.set_aspect("equal")
        ax.set_title(f"{label}\n{st['n_clogs']} clogs", fontsize=9)
        ax.set_xlabel("r / d")
        if col == 0:
            ax.set_ylabel("z / d")
        ex = st["example"]
        ax2 = axes[1, col]
        for x, z, rad, obst in zip(ex.get("x_d", []), ex.get("z_d", []), ex.get("radius_d", []),
                                   ex.get("on_obstacle", [])):
            if -1 < z < z_edges[-1]:
                ax2.add_patch(plt.Circle((x, z), rad, color="tab:red" if obst else "0.6", alpha=0.8, lw=0))
        for a in (ax, ax2):
            a.set_xlim(full_r[0], full_r[-1])
        draw_hopper(ax2, geo, z_edges[-1], plt, colour="k")
        ax2.set_ylim(-1, z_edges[-1])
        ax2.set_aspect("equal")
        ax2.set_title("one clog, |y| < d/2 (red: on the obstacle)", fontsize=8)
        ax2.set_xlabel("x / d")
    fig.colorbar(mesh, ax=axes[0].tolist(), label="packing fraction", shrink=0.8)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def plot_obstacle_load(table, h_pk_d, out_png, resolved=True):
    """The obstacle's share of the weight and the share of arches on it, against h (with their CIs);
    h_pk as a red line when the peak is ``resolved``, else the highest point's h in grey, so named."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    h = table["obstacle_height_d"].to_numpy(float)
    levels = np.unique(h)
    step = float(np.min(np.diff(levels))) if len(levels) > 1 else 1.0
    for k, (col, fmt, label) in enumerate((("obstacle_load", "o-", "weight carried by the obstacle"),
                                           ("arch_on_obstacle", "s--", "clogs with an arch grain on the obstacle"),
                                           ("above", "^:", "arch above the sphere's equator"))):
        v = table[col].to_numpy(float)
        err = np.array([v - table[f"{col}_low"].to_numpy(float), table[f"{col}_high"].to_numpy(float) - v])
        # side by side by a tenth of the spacing: two shares of 0 of n would hide each other's bar
        ax.errorbar(h + (k - 1) * 0.1 * step, v, yerr=np.nan_to_num(err), fmt=fmt, ms=4, capsize=2, label=label)
    if h_pk_d is not None and math.isfinite(h_pk_d):
        if resolved:
            ax.axvline(h_pk_d, color="r", lw=1, ls="--", label=f"$h_{{pk}}$ = {h_pk_d:.2f} d")
        else:  # Fig. 2 draws no h_pk for an unresolved peak; neither may this figure
            ax.axvline(h_pk_d, color="0.5", lw=1, ls=":", label=f"highest point, h = {h_pk_d:.2f} d (peak not resolved)")
    ax.set_ylim(-0.02, 1.05)
    ax.set_xlabel("h / d")
    ax.set_ylabel("share")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)
    plt.close(fig)


def _normalised_masses(table, m_inf):
    t = usable_discharges(table)
    ok = np.isfinite(t["grains"].to_numpy(float))
    return t["grains"].to_numpy(float)[ok] / m_inf, t["clogged"].to_numpy(bool)[ok]


def plot_mass_distributions(samples, out_png):
    """P(m/m∞) of several points on a log scale, each with its exponential (the censored MLE).

    The points are :func:`~hopperlab.analysis.stats.censored_histogram`'s: a flow still running
    when it was cut counts as at risk, not as a clog of its size.

    Parameters
    ----------
    samples : dict
        label -> (values m/m∞, clogged flags).

    Returns
    -------
    dict
        label -> {``n``, ``censored`` (flows still running when cut), ``mean``, ``weibull_k``
        [value, low, high], ``exponential``: whether k = 1 lies in the interval (None when too few clogs)}.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    checks = {}
    for (label, (v, clogged)), colour in zip(samples.items(), ("k", "tab:red", "tab:blue", "tab:green")):
        mean = exponential_mean(v, clogged)
        k = weibull_shape(v, clogged)
        # an open end of the profile interval (None) does not exclude k = 1 on that side
        inside = k.value is not None and (k.ci_low is None or k.ci_low <= 1.0) and (k.ci_high is None or 1.0 <= k.ci_high)
        checks[label] = {"n": int(len(v)), "censored": int(np.sum(~np.asarray(clogged, bool))), "mean": mean.value,
                         "weibull_k": [k.value, k.ci_low, k.ci_high], "exponential": None if k.value is None else inside}
        if len(v) < 2 or not mean.value:
            continue
        # each sample its own bins (about √n, 4-15) over its own range, and its exponential drawn
        # over that range only: a small sample on shared bins reads flat, a steep line past its
        # data squashes the others
        top = float(np.max(v))
        edges = np.linspace(0, top, int(np.clip(round(math.sqrt(len(v))), 4, 15)) + 1)
        hist = censored_histogram(v, clogged, edges)
        centres = 0.5 * (edges[1:] + edges[:-1])
        kk = interval_text(k.value, k.ci_low, k.ci_high, ".2f")
        cut = int(np.sum(~np.asarray(clogged, bool)))
        flowing = f" ({cut} still flowing when cut)" if cut else ""
        ax.semilogy(centres[hist > 0], hist[hist > 0], "o", color=colour, ms=4,
                    label=f"{label}: n = {len(v)}{flowing},\nWeibull k = {kk}")
        xx = np.linspace(0, top, 100)
        ax.semilogy(xx, np.exp(-xx / mean.value) / mean.value, "-", color=colour, lw=1)
    ax.set_xlabel("m / m$_\\infty$")
    ax.set_ylabel("P(m / m$_\\infty$)")
    # below the axes: inside, the long labels covered the tail the figure is about
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    fig.savefig(out_png, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return checks


def structure_section(runs, reference, h_pk_d, out_dir, *, resolved=True, confidence=0.95):
    """The report section of issue 12: Fig. 5(c), the obstacle's load against h, P(m/m∞).

    Parameters
    ----------
    runs : sequence of :class:`hopperlab.rundir.discharges.Run`
        The scan points with an obstacle, each reduced (``analysis/`` beside it).
    reference : Run
        The point without obstacle (m∞).
    h_pk_d : float
        The located peak [d] (from :func:`hopperlab.analysis.scan.peak_table`).
    resolved : bool
        Whether the peak is resolved; the text says so when it is not.
    out_dir : path-like
        Where the PNGs and ``structure.csv`` go.

    Returns
    -------
    (Section, DataFrame)
    """
    from hopperlab.analysis.report import Section

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    structures = [read_structure(r.path) for r in runs]
    table = structure_table(structures, confidence)
    if table.empty:
        raise InputError("no scan point with an obstacle has a reduced clog structure")
    table.to_csv(out / "structure.csv", index=False)
    by_run = {st["run"]: st for st in structures}
    picks = fig5c_points(table["obstacle_height_d"], h_pk_d)
    names = ["h < h_pk", "h ≈ h_pk", "h > h_pk"] if len(picks) == 3 else [""] * len(picks)
    chosen = [table.iloc[i] for i in picks]
    labels = [f"{n} : h = {row['obstacle_height_d']:.2f} d, s = {row['s_d']:.2f} d".strip(" :")
              for n, row in zip(names, chosen)]
    figures = []
    if chosen:
        plot_fig5c([by_run[row["run"]] for row in chosen], labels, out / "fig5c.png")
        figures.append((out / "fig5c.png", "Fig. 5(c): packing fraction of the clogged states (top, averaged over "
                        "the point's clogs) and one clog's grains in the plane y = 0 (bottom).", "structure.csv"))
    plot_obstacle_load(table, h_pk_d, out / "obstacle_load.png", resolved)
    figures.append((out / "obstacle_load.png", "Share of the grains' weight carried by the obstacle, share of "
                    "clogs whose arch touches it and share with the arch above its equator, against h "
                    f"({level_percent(confidence)} % intervals).", "structure.csv"))
    m_inf = exponential_mean(*_normalised_masses(reference.discharges, 1.0)).value
    notes = []
    if m_inf:
        far = int(np.argmax(np.abs(table["obstacle_height_d"].to_numpy(float) - h_pk_d))) if picks else None
        at, away = ("at h_pk", "far from h_pk") if resolved else ("at the highest point", "far from it")
        pick_rows = {at: picks[len(picks) // 2] if picks else None, away: far}
        samples = {"reference": _normalised_masses(reference.discharges, m_inf)}
        run_by_path = {str(r.path): r for r in runs}
        for name, i in pick_rows.items():
            if i is None:
                continue
            row = table.iloc[i]
            samples[f"{name} (h = {row['obstacle_height_d']:.2f} d)"] = _normalised_masses(
                run_by_path[row["run"]].discharges, m_inf)
        checks = plot_mass_distributions(samples, out / "mass_distributions.png")
        figures.append((out / "mass_distributions.png", "P(m/m∞) at the peak, far from it and without obstacle, "
                        "each with its exponential (lines); the Weibull shape k = 1 is the exponential law.",
                        "structure.csv"))
        for label, c in checks.items():
            k = c["weibull_k"]
            verdict = ("too few clogs to test" if c["exponential"] is None else
                       "exponential (k = 1 inside the 95 % interval)" if c["exponential"] else
                       "not exponential (k = 1 outside the 95 % interval)")
            ks = "" if k[0] is None else f", k = {interval_text(*k, '.2f')}"
            cut = f" ({c['censored']} still flowing when cut, counted as at risk)" if c["censored"] else ""
            notes.append(f"P(m/m∞) {label}: n = {c['n']}{cut}{ks}: {verdict}.")
    for row in chosen:
        notes.append(f"h = {row['obstacle_height_d']:.2f} d (s = {row['s_d']:.2f} d), {row['n_clogs']} clogs: the "
                     f"obstacle carries {100 * row['obstacle_load']:.0f} % of the weight; the arch touches it in "
                     f"{100 * row['arch_on_obstacle']:.0f} % [{100 * row['arch_on_obstacle_low']:.0f}, "
                     f"{100 * row['arch_on_obstacle_high']:.0f}] of the clogs.")
    text = ("Where the clogs form, from each point's clog snapshots (reduced: φ(r, z) grid, per-clog arch "
            "height, side and obstacle load). The paper: on the obstacle below h_pk, at the outlet above it, "
            "both at h_pk.")
    if not resolved:
        text += " The peak is not resolved at these counts: the three columns of Fig. 5(c) are chosen around " \
                "the best estimate of h_pk and say nothing more precise than it."
    return Section("Where the twin's clogs form (Fig. 5c)", text, figures=figures, notes=notes), table
