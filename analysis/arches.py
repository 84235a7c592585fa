"""Arch heights from imaging-rig runs: ⟨h_clog⟩ against h (paper Fig. 5b) and p(h_clog) per h.

Reads what ``hopperlab rig hclog RUN`` leaves in a rig run directory: ``rig.json`` (its
geometry) and ``hclog_by_height.csv`` / ``p_hclog_by_height.csv`` / ``hclog_images.csv``, through their owner
:mod:`hopperlab.rundir.rigtables`, so this module needs nothing from the acquisition package.

Where the arch forms (:func:`arch_zones`): the supplement finds p(h_clog) bimodal below h_pk,
arches either at the outlet (h_clog ≈ 0) or at the rod tip (h_clog ≈ tip height), and only at
the outlet above h_pk. Per height we give the share of arches within :data:`ZONE_D` of the
outlet plane and of the tip, and a test of two modes against one
(:func:`hopperlab.analysis.stats.bimodality_test`).
"""

from pathlib import Path

import numpy as np
import pandas as pd

from hopperlab.analysis import figures
from hopperlab.analysis.stats import BIMODALITY_BOOT, bimodality_test
from hopperlab.rundir.meta import read_rig_json
from hopperlab.rundir.rigtables import read_hclog_tables

__all__ = ["ZONE_D", "RESOLUTION_D", "load_arch_run", "arch_zones", "plot_arch_heights", "plot_arch_distributions"]

#: An arch lower than this above the orifice plane is "at the outlet"; one this close to the
#: rod tip's height is "at the tip" [d].
ZONE_D = 0.75
#: Resolution of an arch height [d]: the smallest spread of a mode in the bimodality test.
RESOLUTION_D = 0.1

def load_arch_run(path):
    """One rig run's per-height arch statistics.

    Returns
    -------
    dict
        ``path``, ``geometry`` (from rig.json), ``heights`` (DataFrame of hclog_by_height.csv),
        ``histograms`` (DataFrame of p_hclog_by_height.csv, or None), ``images`` (DataFrame of
        hclog_images.csv, or None); read by :mod:`hopperlab.rundir.meta` and
        :mod:`hopperlab.rundir.rigtables`.
    """
    path = Path(path)
    meta = read_rig_json(path / "rig.json")
    tables = read_hclog_tables(path)
    return {"path": str(path), "geometry": meta["geometry"], **tables}


def arch_zones(arch_run, zone_d=ZONE_D, *, n_boot=BIMODALITY_BOOT, seed=0, confidence=0.95):
    """Per obstacle height: share of arches at the outlet and at the tip, and a bimodality test.

    Parameters
    ----------
    arch_run : dict from :func:`load_arch_run` (needs its ``images``)
    zone_d : float
        Half-width of the two zones [d]: at the outlet h_clog < zone_d; at the tip
        |h_clog − tip height| < zone_d (tip height as imaged, h + δh) and not at the outlet.
    n_boot, seed : int
        Of :func:`hopperlab.analysis.stats.bimodality_test` (modes no narrower than :data:`RESOLUTION_D`).

    Returns
    -------
    pandas.DataFrame
        ``obstacle_height_d``, ``tip_height_d``, ``n``, ``share_outlet``, ``share_tip``,
        ``share_between`` (neither), ``zones_overlap`` (tip closer than 2·zone_d to the outlet:
        the zones cannot be told apart), ``lr``, ``p_bimodal``, ``mode_low_d``, ``mode_high_d``,
        ``bimodal`` (p below 1 − confidence; None when too few arches were measured to test);
        empty without per-image heights.
    """
    cols = ["obstacle_height_d", "tip_height_d", "n", "share_outlet", "share_tip", "share_between", "zones_overlap",
            "lr", "p_bimodal", "mode_low_d", "mode_high_d", "bimodal"]
    images = arch_run.get("images")
    if images is None or not len(images):
        return pd.DataFrame(columns=cols)
    ok = images[np.isfinite(pd.to_numeric(images["h_clog_d"], errors="coerce"))]
    rows = []
    for h, df in ok.groupby("obstacle_height_d", sort=True):
        x = df["h_clog_d"].to_numpy(float)
        tip = df["tip_height_d"].to_numpy(float)
        outlet = x < zone_d
        at_tip = (np.abs(x - tip) < zone_d) & ~outlet
        test = bimodality_test(x, RESOLUTION_D, n_boot=n_boot, seed=seed)
        rows.append({"obstacle_height_d": float(h), "tip_height_d": float(tip.mean()), "n": int(x.size),
                     "share_outlet": float(outlet.mean()), "share_tip": float(at_tip.mean()),
                     "share_between": float(1 - outlet.mean() - at_tip.mean()),
                     "zones_overlap": bool(tip.mean() < 2 * zone_d), "lr": test["lr"], "p_bimodal": test["p"],
                     "mode_low_d": None if test["modes"] is None else test["modes"][0],
                     "mode_high_d": None if test["modes"] is None else test["modes"][1],
                     "bimodal": None if test["p"] is None else bool(test["p"] < 1 - confidence)})
    return pd.DataFrame(rows, columns=cols)


def plot_arch_heights(arch_runs, peaks, out_png):
    """Fig. 5b: ⟨h_clog⟩ against the obstacle height h, one series per rod diameter.

    The experiment's h_pk of the same diameter (from ``peaks``), when known, is drawn as a
    dashed vertical line: the paper finds the arch dropping to the orifice as h crosses it.
    """
    plt = figures._pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for run in arch_runs:
        D = run["geometry"]["obstacle_diameter_d"]
        df = run["heights"].sort_values("obstacle_height_d")
        mean = df["mean_h_clog_d"].to_numpy(float)
        lo = mean - df["ci_low_d"].to_numpy(float)
        hi = df["ci_high_d"].to_numpy(float) - mean
        line = ax.errorbar(df["obstacle_height_d"], mean, yerr=np.vstack([np.nan_to_num(lo), np.nan_to_num(hi)]),
                           fmt="o-", capsize=2, label=f"D = {D:g} d")
        if peaks is not None and len(peaks):
            pk = peaks[(peaks["kind_family"] == "experiment") & (peaks["quantity"] == "mass")
                       & np.isclose(peaks["obstacle_diameter_d"].astype(float), D)]
            if len(pk):
                ax.axvline(pk["h_pk_d"].iloc[0], color=line[0].get_color(), ls="--", lw=1)
    ax.set_xlabel("h / d")
    ax.set_ylabel("⟨$h_{clog}$⟩ / d")
    ax.legend(fontsize=8)
    figures._save(fig, out_png)


def plot_arch_distributions(arch_run, out_png):
    """The supplement's arch-height figure: p(h_clog) for each obstacle height of one rig run."""
    plt = figures._pyplot()
    hists = arch_run["histograms"]
    heights = sorted(hists["obstacle_height_d"].unique())
    fig, axes = plt.subplots(1, len(heights), figsize=(3.2 * len(heights), 3), squeeze=False, sharey=True)
    for ax, h in zip(axes[0], heights):
        b = hists[hists["obstacle_height_d"] == h]
        ax.bar(b["h_center_d"], b["p_per_d"], width=(b["h_high_d"] - b["h_low_d"]).to_numpy(float), color="0.4")
        ax.set_title(f"h = {h:g} d", fontsize=9)
        ax.set_xlabel("$h_{clog}$ / d")
    axes[0][0].set_ylabel("p($h_{clog}$)")
    fig.suptitle(f"D = {arch_run['geometry']['obstacle_diameter_d']:g} d", fontsize=9)
    figures._save(fig, out_png)
