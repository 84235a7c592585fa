"""Beverloo check of the twin: flow rate W against the outlet a, W = C (a − k d)^{5/2}.

Two sources of (a, W):

- the log of ``python bench/sim.py beverloo`` (steady flow through outlets that do not clog),
  whose lines read ``beverloo: a = 4.0 d: W = 61.23 grains/tau`` (:func:`read_beverloo_log`);
- the twin's no-obstacle runs of a scan at several outlets: W = ⟨grains/τ⟩ over their
  discharges, converted to grains per τ = √(d/g) with each run's ``units.tau_s``
  (:func:`beverloo_from_runs`). That is the mean rate during discharges, start-up included.

The fit (:func:`beverloo_fit`) is the line W^{2/5} = C^{2/5} (a − k d): k = −intercept/slope,
with its standard error by first-order propagation of the line's covariance. Glass beads
give k in [1, 2].
"""

import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from hopperlab.analysis.stats import usable_discharges
from hopperlab.errors import InputError
from hopperlab.fileio import read_text

__all__ = ["read_beverloo_log", "beverloo_from_runs", "beverloo_fit", "plot_beverloo"]

_LINE = re.compile(r"beverloo: a = ([-+0-9.eE]+) d: W = ([-+0-9.eE]+) grains/tau")


def read_beverloo_log(path):
    """(a, W) pairs from the saved output of ``bench/sim.py beverloo``.

    Returns
    -------
    pandas.DataFrame
        ``outlet_d``, ``w_grains_per_tau``, ``w_se`` (None: the bench gives no error), ``source``.

    Raises
    ------
    InputError
        No ``beverloo: a = ... d: W = ... grains/tau`` line in the file.
    """
    path = Path(path)
    pairs = [(float(a), float(w)) for a, w in _LINE.findall(read_text(path, "a text log of bench/sim.py beverloo"))]
    if not pairs:
        raise InputError(f"{path}: no 'beverloo: a = ... d: W = ... grains/tau' line (the output of "
                         "'python bench/sim.py beverloo')")
    return pd.DataFrame([{"outlet_d": a, "w_grains_per_tau": w, "w_se": None, "source": str(path)} for a, w in pairs])


def beverloo_from_runs(runs):
    """(a, W) of the twin's runs without obstacle, one row per run.

    Returns
    -------
    pandas.DataFrame
        ``outlet_d``, ``w_grains_per_tau`` (mean of grains/τ over discharges with τ > 0),
        ``w_se`` (its standard error), ``source`` (the run); runs without ``units.tau_s`` are left out.
    """
    rows = []
    for run in runs:
        tau_s = (run.meta.get("units") or {}).get("tau_s")
        if run.meta["kind"] != "sim" or run.geometry.get("obstacle", "none") != "none" or not tau_s:
            continue
        t = usable_discharges(run.discharges)
        g, d = t["grains"].to_numpy(float), t["duration_s"].to_numpy(float)
        ok = np.isfinite(g) & np.isfinite(d) & (d > 0)
        if ok.sum() < 2:
            continue
        rate = g[ok] / (d[ok] / tau_s)
        rows.append({"outlet_d": float(run.geometry["outlet_d"]), "w_grains_per_tau": float(rate.mean()),
                     "w_se": float(rate.std(ddof=1) / math.sqrt(rate.size)), "source": str(run.path)})
    return pd.DataFrame(rows, columns=["outlet_d", "w_grains_per_tau", "w_se", "source"])


def beverloo_fit(outlet_d, w):
    """Fit W = C (a − k)^{5/2} as the line W^{2/5} = C^{2/5} (a − k).

    Parameters
    ----------
    outlet_d : array_like, shape (n,)
        Outlet diameters a [d], at least two distinct.
    w : array_like, shape (n,)
        Flow rates W > 0 (any unit; C carries it).

    Returns
    -------
    dict
        ``k_d``, ``k_se`` (None with two outlets), ``C``, ``max_rel_residual`` (of W^{2/5}), ``n``.

    Raises
    ------
    InputError
        A W that is not a number > 0, fewer than two distinct outlets, or W not growing with a.

    Examples
    --------
    >>> a = [4.0, 5.0, 6.0]
    >>> f = beverloo_fit(a, [2.0 * (x - 1.5) ** 2.5 for x in a])
    >>> round(f["k_d"], 6), round(f["C"], 6)
    (1.5, 2.0)
    """
    a = np.asarray(outlet_d, float)
    w_all = np.asarray(w, float)
    if not np.all(np.isfinite(w_all) & (w_all > 0)):
        raise InputError(f"the Beverloo fit needs flow rates W > 0, got W = {w_all.tolist()} (a = {a.tolist()})")
    y = w_all ** 0.4
    if np.unique(a).size < 2:
        raise InputError(f"the Beverloo fit needs at least two distinct outlets, got {sorted(set(a.tolist()))}")
    m, b = np.polyfit(a, y, 1)
    if not m > 0:
        raise InputError("the flow rate W does not grow with the outlet a: no Beverloo fit "
                         f"(a = {a.tolist()}, W = {np.asarray(w, float).tolist()})")
    k = -b / m
    k_se = None
    if a.size > 2:
        fit = stats.linregress(a, y)
        var_m, var_b = fit.stderr ** 2, fit.intercept_stderr ** 2
        cov_mb = -a.mean() * var_m
        k_se = float(math.sqrt(max(var_b / m**2 + b**2 * var_m / m**4 - 2 * b * cov_mb / m**3, 0.0)))
    resid = y - (m * a + b)
    return {"k_d": float(k), "k_se": k_se, "C": float(m**2.5), "max_rel_residual": float(np.max(np.abs(resid) / y)),
            "n": int(a.size)}


def plot_beverloo(table, fit, out_png):
    """W against a with the fitted Beverloo law (left) and W^{2/5} against a with its line (right)."""
    from hopperlab.analysis import figures

    plt = figures._pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.6))
    a = table["outlet_d"].to_numpy(float)
    w = table["w_grains_per_tau"].to_numpy(float)
    se = pd.to_numeric(table["w_se"], errors="coerce").to_numpy(float)
    grid = np.linspace(max(fit["k_d"], a.min() - 0.5), a.max() + 0.5, 100)
    a1.errorbar(a, w, yerr=np.nan_to_num(se), fmt="o", color="k", capsize=2, label="twin")
    a1.plot(grid, fit["C"] * (grid - fit["k_d"]) ** 2.5, "r-",
            label=f"C (a − k)$^{{5/2}}$, k = {fit['k_d']:.2f}" + (f" ± {fit['k_se']:.2f}" if fit["k_se"] is not None else "") + " d")
    a1.set_xlabel("a / d")
    a1.set_ylabel("W / (grains/τ)")
    a1.legend(fontsize=8)
    a2.plot(a, w**0.4, "o", color="k")
    a2.plot(grid, fit["C"] ** 0.4 * (grid - fit["k_d"]), "r-")
    a2.set_xlabel("a / d")
    a2.set_ylabel("W$^{2/5}$")
    figures._save(fig, out_png)
