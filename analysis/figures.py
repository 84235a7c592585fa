"""Figures in the style of the paper (matplotlib, Agg backend, PNG).

- :func:`plot_scan`: Fig. 2 — ⟨τ⟩/τ∞ and ⟨m⟩/m∞ against h with h_pk marked, insets
  P(m/m∞) and P(τ/τ∞) on a log scale.
- :func:`plot_flow_rate`: Supplement — Q/Q∞ against h.
- :func:`plot_peak_enhancement`: Fig. 3 — m_pk/m∞ and τ_pk/τ∞ against D.
- :func:`plot_peaks`: Fig. 4 — h_pk and s_pk against D.
- :func:`plot_h_model`: Supplement — simulated h_pk against the 2D model's h_model (printed and
  re-derived).
"""

import numpy as np

from hopperlab.analysis.stats import censored_histogram, usable_discharges

__all__ = ["plot_scan", "plot_flow_rate", "plot_peaks", "plot_peak_enhancement", "plot_h_model"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out_png):
    """Lay out, write as PNG and free one figure (every figure of the report goes through here)."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def _err(df, name):
    v = df[name].to_numpy(float)
    lo = df[f"{name}_low"].to_numpy(float)
    hi = df[f"{name}_high"].to_numpy(float)
    return v, np.vstack([v - lo, hi - v])


def _normalised_samples(runs, col, base):
    """The runs' values of ``col`` over ``base`` and their ``clogged`` flags (a cut flow is censored)."""
    vals, clogged = [], []
    for run in runs:
        t = usable_discharges(run.discharges)
        v = t[col].to_numpy(float)
        ok = np.isfinite(v)
        vals.append(v[ok] / base)
        clogged.append(t["clogged"].to_numpy(bool)[ok])
    if not vals:
        return np.array([]), np.array([], bool)
    return np.concatenate(vals), np.concatenate(clogged)


def plot_scan(scan, peaks, runs_by_path, by, out_png, title=None):
    """Fig. 2 of the paper for every group of a scan (one row of two panels per group).

    Parameters
    ----------
    scan : DataFrame from :func:`hopperlab.analysis.scan.scan_table`
    peaks : DataFrame from :func:`hopperlab.analysis.scan.peak_table`
    runs_by_path : dict str -> Run, to draw the inset distributions
    by : str, the scanned parameter
    out_png : path
    """
    plt = _pyplot()
    groups = [g for g in scan.groupby("group", sort=False) if g[1]["obstacle"].iloc[0] != "none"]
    n = max(len(groups), 1)
    fig, axes = plt.subplots(n, 2, figsize=(10, 3.6 * n), squeeze=False)
    for row, (label, df) in enumerate(groups):
        df = df.sort_values(by)
        for col, (name, q, sym, column) in enumerate((("tau_norm", "duration", "τ", "duration_s"),
                                                     ("m_norm", "mass", "m", "mass_g"))):
            ax = axes[row, col]
            v, err = _err(df, name)
            ax.errorbar(df[by], v, yerr=err, fmt="o-", color="k", ms=4, capsize=2)
            rejected = df[f"exponential_rejected_{q}"].to_numpy(bool) if f"exponential_rejected_{q}" in df else None
            if rejected is not None and rejected.any():
                ax.plot(df[by].to_numpy(float)[rejected], v[rejected], "s", mfc="none", mec="tab:blue", ms=9,
                        label=f"P({sym}) not exponential")
            ax.axhline(1.0, color="0.6", lw=0.8, ls="--")
            top = np.nanmax(v + np.nan_to_num(err[1])) if np.isfinite(v).any() else 1.0
            ax.set_ylim(0, 1.75 * top)  # headroom for the inset and the legend
            pk = peaks[(peaks["quantity"] == q) & (peaks["group"] == label)] if len(peaks) else peaks
            if len(pk):
                p = pk.iloc[0]
                if p.get("resolved", True):
                    xerr = p["h_pk_se"] if p["h_pk_se"] == p["h_pk_se"] else None
                    ax.errorbar([p["h_pk_d"]], [p["peak_norm"]], xerr=xerr, fmt="o", color="red", ms=7,
                                label=f"$h_{{pk}}$ = {p['h_pk_d']:.2f} d")
                else:
                    ax.plot([], [], " ", label="plateau / not resolved at these counts")
                if p.get("second_resolved", False):
                    ax.plot([p["second_h_d"]], [p["second_norm"]], "^", color="darkorange", ms=8,
                            label=f"2nd max {p['second_h_d']:.2f} d (z = {p['second_z']:.1f})")
            if ax.get_legend_handles_labels()[0]:
                ax.legend(loc="upper left", fontsize=8)
            ax.set_xlabel("h / d")
            ax.set_ylabel(f"⟨{sym}⟩ / {sym}$_\\infty$")
            ax.set_title(label, fontsize=9)
            if by == "obstacle_height_d":
                _gap_axis(ax, df.iloc[0])
            ref_path = df["reference"].iloc[0]
            ref = runs_by_path.get(ref_path)
            members = [runs_by_path[p] for p in df["run"] if p in runs_by_path]
            if ref is not None and members:
                base = df["mean_mass_g" if q == "mass" else "mean_duration_s"].iloc[0] / df[name].iloc[0] \
                    if df[name].iloc[0] else None
                if base:
                    samples, clogged = _normalised_samples(members, column, base)
                    positive = samples > 0
                    samples, clogged = samples[positive], clogged[positive]
                    if samples.size > 5:
                        ins = ax.inset_axes([0.64, 0.6, 0.33, 0.36])
                        # a flow cut while still running is at risk, not a clog of its size
                        edges = np.linspace(0.0, float(samples.max()), 21)
                        hist = censored_histogram(samples, clogged, edges)
                        centers = 0.5 * (edges[1:] + edges[:-1])
                        ins.semilogy(centers[hist > 0], hist[hist > 0], "o", ms=2, color="k")
                        ins.set_xlabel(f"{sym}/{sym}$_\\infty$", fontsize=7)
                        ins.set_ylabel(f"P({sym}/{sym}$_\\infty$)", fontsize=7)
                        ins.tick_params(labelsize=6)
                        ins.yaxis.set_minor_formatter(plt.NullFormatter())
    if title:
        fig.suptitle(title)
    _save(fig, out_png)


def _gap_axis(ax, row):
    """The obstacle–wall gap s [d] on the top axis of a panel drawn against h (the paper's second
    reading of Fig. 2); nothing for a point without a rod or sphere."""
    from hopperlab.analysis.geometry import gap, height_from_gap

    obstacle, a, D = row.get("obstacle"), row.get("outlet_d"), row.get("obstacle_diameter_d")
    if obstacle not in ("rod", "sphere") or a is None or D is None or a != a or D != D:
        return
    top = ax.secondary_xaxis("top", functions=(lambda h: np.asarray(gap(obstacle, h, a, D), float),
                                               lambda s: np.asarray(height_from_gap(obstacle, s, a, D), float)))
    top.set_xlabel("s / d (gap to the wall)", fontsize=8)
    top.tick_params(labelsize=7)


def plot_flow_rate(scan, by, out_png):
    """Supplement figure: Q/Q∞ against h, one series per group."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for label, df in scan[scan["obstacle"] != "none"].groupby("group", sort=False):
        df = df.sort_values(by)
        ax.errorbar(df[by], df["q_norm"].astype(float), yerr=df["q_norm_se"].astype(float), fmt="o-", ms=4,
                    capsize=2, label=label)
    ax.axhline(1.0, color="0.6", lw=0.8, ls="--")
    ax.set_xlabel("h / d")
    ax.set_ylabel("Q / Q$_\\infty$")
    ax.legend(fontsize=7)
    _save(fig, out_png)


def _series(peaks):
    """(label, marker, rows) per family and rod material or μ, rows sorted by D."""
    for (fam, material, mu), df in peaks.groupby(["kind_family", "material", "mu"], dropna=False, sort=True):
        label = fam + (f", {material}" if isinstance(material, str) else "") + \
            (f", μ={mu:g}" if isinstance(mu, (int, float)) and mu == mu else "")
        yield label, ("o" if fam == "experiment" else "D"), df.sort_values("obstacle_diameter_d")


def _resolved(df):
    return df["resolved"].astype(bool).to_numpy() if "resolved" in df else np.ones(len(df), bool)


def _points(ax, x, y, yerr, marker, label, resolved):
    """Series with error bars; points whose peak is not resolved drawn open."""
    line = ax.errorbar(x, y, yerr=yerr, fmt=marker + "-", capsize=2, label=label, mfc="none")
    x, y = np.asarray(x, float), np.asarray(y, float)
    ax.plot(x[resolved], y[resolved], marker, color=line[0].get_color(), ls="none")


def plot_peaks(peaks, out_png, quantity="mass"):
    """Fig. 4 of the paper: h_pk and s_pk against obstacle diameter D, per family and material/μ.

    Filled symbols: resolved peaks; open: the scan has no resolved peak (see
    :func:`hopperlab.analysis.scan.peak_resolution`), so its h_pk is only the highest point.
    """
    plt = _pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.8))
    for label, marker, df in _series(peaks[peaks["quantity"] == quantity]):
        ok = _resolved(df)
        _points(a1, df["obstacle_diameter_d"], df["h_pk_d"], df["h_pk_se"].astype(float), marker, label, ok)
        if "s_pk_d" in df:
            _points(a2, df["obstacle_diameter_d"], df["s_pk_d"], df["s_pk_se"].astype(float), marker, label, ok)
    a1.set_xlabel("D / d")
    a1.set_ylabel("$h_{pk}$ / d")
    a2.set_xlabel("D / d")
    a2.set_ylabel("$s_{pk}$ / d")
    a1.legend(fontsize=7)
    _save(fig, out_png)


def plot_peak_enhancement(peaks, out_png):
    """Fig. 3 of the paper: τ_pk/τ∞ and m_pk/m∞ against D; one row per family (experiment: panels
    a, b; simulation: c, d), one series per rod material or μ; open symbols: peak not resolved."""
    plt = _pyplot()
    families = [f for f in ("experiment", "simulation") if (peaks["kind_family"] == f).any()]
    fig, axes = plt.subplots(len(families), 2, figsize=(9, 3.8 * len(families)), squeeze=False)
    for row, fam in enumerate(families):
        for ax, (q, sym) in zip(axes[row], (("duration", "τ"), ("mass", "m"))):
            p = peaks[(peaks["quantity"] == q) & (peaks["kind_family"] == fam)]
            for label, marker, df in _series(p):
                _points(ax, df["obstacle_diameter_d"], df["peak_norm"], df["peak_norm_se"].astype(float), marker,
                        label, _resolved(df))
            ax.axhline(1.0, color="0.6", lw=0.8, ls="--")
            ax.set_xlabel("D / d")
            ax.set_ylabel(f"{sym}$_{{pk}}$ / {sym}$_\\infty$")
            ax.set_title(fam, fontsize=9)
            ax.legend(fontsize=7)
    _save(fig, out_png)


def plot_h_model(table, out_png):
    """Supplement: simulated h_pk against the 2D model, as printed and re-derived; dotted h_pk = h_model.

    Parameters
    ----------
    table : DataFrame
        One row per simulated group: ``obstacle_diameter_d``, ``h_pk_d``, ``h_pk_se``, ``resolved``,
        ``h_model_printed_d``, ``h_model_tangent_d``, ``t_d``.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 4.2))
    sizes = 30 + 40 * table["obstacle_diameter_d"].astype(float)
    ok = _resolved(table)
    for col, color, name in (("h_model_tangent_d", "k", "re-derived (tangent to L′)"),
                             ("h_model_printed_d", "tab:red", "as printed")):
        ax.errorbar(table[col], table["h_pk_d"], yerr=table["h_pk_se"].astype(float), fmt="none", ecolor=color,
                    capsize=2)
        if ok.any():
            ax.scatter(table[col][ok], table["h_pk_d"][ok], s=sizes[ok], c=color, zorder=3, label=name)
        if (~ok).any():
            ax.scatter(table[col][~ok], table["h_pk_d"][~ok], s=sizes[~ok], facecolors="none", edgecolors=color,
                       zorder=3, label=f"{name}, peak not resolved")
    values = np.concatenate([table[c].to_numpy(float) for c in ("h_pk_d", "h_model_printed_d", "h_model_tangent_d")])
    lo = float(min(np.nanmin(values), 0.5)) - 0.5 if len(table) else 0.0
    hi = float(max(np.nanmax(values), 3.0)) + 0.5 if len(table) else 4.0
    ax.plot([lo, hi], [lo, hi], "k:", lw=1)
    ts = sorted(set(table["t_d"].round(3))) if len(table) else []
    ax.set_xlabel("$h_{model}$ / d  (t = " + ", ".join(f"{t:g}" for t in ts) + " d)")
    ax.set_ylabel("$h_{pk}$ / d  (simulation)")
    ax.legend(fontsize=7)
    _save(fig, out_png)
