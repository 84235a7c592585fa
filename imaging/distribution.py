"""The distribution p(h_clog) of arch heights over a set of images (Supplement's arch-height figure)."""

import argparse
import csv
import io

import numpy as np

from hopperlab.errors import InputError
from hopperlab.fileio import atomic_write
from hopperlab.rundir.rigtables import HIST_COLUMNS

__all__ = ["BIN_WIDTH_D", "MIN_BIN_WIDTH_D", "MAX_BIN_WIDTH_D", "MAX_HIST_BINS", "check_bin_width_d",
           "bin_width_d_option", "hclog_histogram", "write_histogram_csv", "plot_histogram"]

#: Default bin width of p(h_clog) [d] (``imaging hclog``, ``rig hclog``).
BIN_WIDTH_D = 0.5
#: Bounds of the bin width [d]. A hundredth of a grain is finer than any side view resolves (the
#: samples' 20 px/d make a pixel 0.05 d); a bin of ten grains already holds every arch of a hopper
#: outlet (p(h_clog) spans 0 to ~6 d, Supplement's arch-height figure), so a wider one is one bar.
MIN_BIN_WIDTH_D = 0.01
MAX_BIN_WIDTH_D = 10.0
#: Most bins one p(h_clog) may have (100 d of arch heights at the finest width): beyond it the
#: table and its plot only cost memory and time.
MAX_HIST_BINS = 10_000


def check_bin_width_d(bin_width_d, name="bin_width_d"):
    """``bin_width_d`` as a float, or an :class:`InputError` naming ``name`` and the value.

    Raises
    ------
    InputError
        Not in [:data:`MIN_BIN_WIDTH_D`, :data:`MAX_BIN_WIDTH_D`] (NaN and inf included).
    """
    problem = _bin_width_problem(bin_width_d)
    if problem:
        raise InputError(f"{name} {problem}")
    return float(bin_width_d)


def _bin_width_problem(bin_width_d, shown=None):
    try:
        ok = MIN_BIN_WIDTH_D <= bin_width_d <= MAX_BIN_WIDTH_D
    except TypeError:
        ok = False
    if ok:
        return None
    return (f"must be a bin width in [{MIN_BIN_WIDTH_D:g}, {MAX_BIN_WIDTH_D:g}] grain diameters, "
            f"got {repr(bin_width_d) if shown is None else shown}")


def bin_width_d_option(text):
    """argparse ``type`` of ``--bin-width-d``: a float within the bounds of :func:`check_bin_width_d`."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a bin width in grain diameters, got {text!r}") from None
    problem = _bin_width_problem(value, shown=text)
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return value


def hclog_histogram(h_clog_d, bin_width_d=BIN_WIDTH_D):
    """Histogram of arch heights normalised to a probability density.

    Parameters
    ----------
    h_clog_d : array_like
        Arch heights [d]; NaN (failed images) are left out.
    bin_width_d : float
        Bin width [d], within the bounds of :func:`check_bin_width_d`; bins are aligned on multiples of it.

    Returns
    -------
    dict
        ``bin_width_d``, ``n``, ``mean_d``, ``median_d``, ``std_d`` and ``bins``: a list of
        rows with the keys of :data:`~hopperlab.rundir.rigtables.HIST_COLUMNS` (``p_per_d`` sums to 1 / ``bin_width_d``).

    Raises
    ------
    InputError
        A bin width out of bounds, or heights spanning more than :data:`MAX_HIST_BINS` bins of it.
    """
    bin_width_d = check_bin_width_d(bin_width_d)
    h = np.asarray(h_clog_d, dtype=float)
    h = h[np.isfinite(h)]
    out = {"bin_width_d": float(bin_width_d), "n": int(h.size), "mean_d": None, "median_d": None,
           "std_d": None, "bins": []}
    if h.size == 0:
        return out
    first, last = np.floor(h.min() / bin_width_d), np.floor(h.max() / bin_width_d)
    # a bin index beyond 2**53 is not an exact float, and np.arange refuses one beyond int64
    if not (abs(first) < 2.0 ** 53 and abs(last) < 2.0 ** 53 and last - first < MAX_HIST_BINS):
        raise InputError(f"bin_width_d {bin_width_d!r}: arch heights from {h.min():g} to {h.max():g} d cannot be "
                         f"binned in at most {MAX_HIST_BINS} bins of that width")
    lo = int(first)
    hi = max(int(last) + 1, lo + 1)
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
