"""The distribution p(h_clog) of arch heights over a set of images (Supplement's arch-height figure)."""

import csv
import io
import math

import numpy as np

from hopperlab.fileio import atomic_write
from hopperlab.rundir.rigtables import HIST_COLUMNS

__all__ = ["BIN_WIDTH_D", "hclog_histogram", "write_histogram_csv", "plot_histogram"]

#: Default bin width of p(h_clog) [d] (``imaging hclog``, ``rig hclog``).
BIN_WIDTH_D = 0.5


def hclog_histogram(h_clog_d, bin_width_d=BIN_WIDTH_D):
    """Histogram of arch heights normalised to a probability density.

    Parameters
    ----------
    h_clog_d : array_like
        Arch heights [d]; NaN (failed images) are left out.
    bin_width_d : float
        Bin width [d]; bins are aligned on multiples of it.

    Returns
    -------
    dict
        ``bin_width_d``, ``n``, ``mean_d``, ``median_d``, ``std_d`` and ``bins``: a list of
        rows with the keys of :data:`~hopperlab.rundir.rigtables.HIST_COLUMNS` (``p_per_d`` sums to 1 / ``bin_width_d``).
    """
    if not bin_width_d > 0:
        raise ValueError(f"bin_width_d must be > 0, got {bin_width_d!r}")
    h = np.asarray(h_clog_d, dtype=float)
    h = h[np.isfinite(h)]
    out = {"bin_width_d": float(bin_width_d), "n": int(h.size), "mean_d": None, "median_d": None,
           "std_d": None, "bins": []}
    if h.size == 0:
        return out
    lo = math.floor(h.min() / bin_width_d)
    hi = max(math.floor(h.max() / bin_width_d) + 1, lo + 1)
    edges = bin_width_d * np.arange(lo, hi + 1)
    counts = np.zeros(edges.size - 1, dtype=int)
    idx = np.clip(np.floor(h / bin_width_d).astype(int) - lo, 0, counts.size - 1)
    np.add.at(counts, idx, 1)
    density = counts / (h.size * bin_width_d)
    out.update(mean_d=float(h.mean()), median_d=float(np.median(h)),
               std_d=float(h.std(ddof=1)) if h.size > 1 else None)
    out["bins"] = [{"h_low_d": float(a), "h_high_d": float(b), "h_center_d": float(0.5 * (a + b)),
                    "count": int(c), "p_per_d": float(p)}
                   for a, b, c, p in zip(edges[:-1], edges[1:], counts, density)]
    return out


def write_histogram_csv(path, histograms):
    """Write histograms of :func:`hclog_histogram` as CSV, atomically.

    ``histograms`` is one histogram, or a list of histograms each with a ``group`` name
    (then a first column ``group`` tells them apart).
    """
    grouped = isinstance(histograms, list)
    items = [(h["group"], h) for h in histograms] if grouped else [(None, histograms)]
    buf = io.StringIO()
    w = csv.DictWriter(buf, (["group"] if grouped else []) + HIST_COLUMNS, lineterminator="\n")
    w.writeheader()
    for group, hist in items:
        for row in hist["bins"]:
            row = {k: repr(v) if isinstance(v, float) else v for k, v in row.items()}
            w.writerow({"group": group, **row} if grouped else row)
    atomic_write(path, buf.getvalue())


def plot_histogram(path, histograms, title=None):
    """Plot p(h_clog) to a PNG file (atomically): bars for one histogram, steps for a list of groups."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grouped = isinstance(histograms, list)
    fig, ax = plt.subplots(figsize=(5, 3.6), dpi=120)
    if grouped:
        for hist in histograms:
            if hist["bins"]:
                edges = [b["h_low_d"] for b in hist["bins"]] + [hist["bins"][-1]["h_high_d"]]
                ax.stairs([b["p_per_d"] for b in hist["bins"]], edges, lw=1.5, label=f"{hist['group']} (n = {hist['n']})")
        ax.legend(frameon=False, fontsize=7)
    else:
        hist = histograms
        if hist["bins"]:
            ax.bar([b["h_center_d"] for b in hist["bins"]], [b["p_per_d"] for b in hist["bins"]],
                   width=hist["bin_width_d"], color="#4c72b0", edgecolor="white")
        if hist["mean_d"] is not None:
            ax.axvline(hist["mean_d"], color="k", ls="--", lw=1, label=f"mean {hist['mean_d']:.2f} d")
            ax.legend(frameon=False)
    ax.set_xlabel(r"$h_{clog}$ [d]")
    ax.set_ylabel(r"$p(h_{clog})$ [1/d]")
    ax.set_title(title or ("arch height by directory" if grouped else f"arch height, n = {histograms['n']}"))
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write(path, buf.getvalue())
