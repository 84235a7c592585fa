"""What an h_pk scan design can resolve: seeded scans drawn from assumed ⟨m⟩/m∞ curves, read by
the analysis the real scan gets (:func:`hopperlab.analysis.scan.scan_peak`).

    python bench/studies/hpk_power.py [--scans 200] [--boot 200] [--seed 1] [--plot POWER.png]

Each *truth* is m(h)/m∞ at the heights of ``hpk_scan.toml`` (a = 3 d, sphere D = 2 d); each
*design* is the discharges per point (and at the reference) of one scan plan. For every truth and
design the script draws ``--scans`` scans, each discharge an exponential number of grains of mean
m∞·m(h)/m∞ (the twin's discharges are exponential, decision 0009, and rarely censored), and reads
each scan as ``hopperlab compare`` would: h_pk from the grid's maximum refined by a parabola, its
bootstrap over discharges (the reference's too), whether the peak is *resolved*
(:func:`hopperlab.analysis.scan.peak_resolution`), and the second maximum. It prints per truth and design:

- the cost in G atom-steps: per discharge 0.49 + 0.44·m/m∞ G at N = 1500, R = 6.5 d (the preset
  study's 0.93 G at the reference and 1.49 G at m/m∞ = 2.27, linear in the grains discharged);
- how often the peak is resolved;
- the median error of h_pk, and how often it is within 0.3 d (the issue's "locating h_pk to
  ±0.3 d");
- how often the 16–84 % range covers the true h_pk (68 % if it is honest), and its median width;
- how often a second maximum is called resolved;
- how often six 95 % intervals on the peak's height m_pk/m∞ cover the true one (the parabola
  vertex of the truth, which is what the read estimates): the bootstrap's percentiles, the "basic"
  bootstrap (2ŷ − q97.5, 2ŷ − q2.5, which subtracts the bootstrap's estimate of the bias a maximum
  of noisy points has), the nominal interval of the highest point alone, the hull of the last
  two (decision 0034 chose the report's from these), the basic interval formed on ln y and its hull
  with the highest point's (measured short on a plateau, 0034); and the two hulls' median widths.

A design may pool discharges run elsewhere (decision 0033): they enter the read, not the cost.

Stage 2 of a two-stage design raises the points within ±0.6 d of *that scan's* stage-1 maximum
(of the height nearest its vertex, :func:`stage2_window`), as decision 0024 plans it; its read uses
all discharges. The truths are assumptions, not
measurements. ``peak`` is shaped like the paper's Fig. 2(c): a sharp peak of 2.3 at s = 1.9 d and a
lower second one at s = 2.5 d. ``plateau`` has the onset and no peak; for it, "resolved" is a false
alarm. ``broad`` is a shallow peak of 1.6 at s = 2.2 d.
"""

import argparse
import sys

import numpy as np

from hopperlab.analysis.geometry import gap
from hopperlab.analysis.scan import basic_interval, highest_point_interval, locate_peak, scan_peak
from hopperlab.analysis.stats import effective_clogs, exponential_mean

#: Sphere heights of bench/studies/hpk_scan.toml [d] (its plugged point h = 2 d first).
HEIGHTS = np.array([2.0, 2.6, 2.9, 3.2, 3.5, 3.8, 4.1, 4.4, 4.7, 5.0, 5.6, 6.2])
#: Assumed m(h)/m∞ at HEIGHTS (gaps s = 1.30, 1.60, 1.75, 1.90, 2.05, 2.20, 2.35, 2.50, 2.65, 2.80, 3.10, 3.40 d).
TRUTHS = {
    "peak": [0.10, 1.20, 1.80, 2.30, 1.80, 1.50, 1.50, 1.65, 1.40, 1.30, 1.15, 1.05],
    "plateau": [0.10, 1.20, 1.40, 1.40, 1.40, 1.40, 1.40, 1.40, 1.40, 1.35, 1.25, 1.15],
    "broad": [0.10, 1.10, 1.25, 1.40, 1.52, 1.60, 1.52, 1.40, 1.28, 1.20, 1.10, 1.05],
}
#: The reference's ⟨m⟩ [grains] (the preset study's paper_ref at this size: 415).
M_INF = 415.0
#: Atom-steps of a discharge at N = 1500: G0 + G1·m/m∞ [G] (decision 0025's 0.93 G and 1.49 G).
G0, G1 = 0.49, 0.44
#: Stage 2's count at the points near stage 1's maximum: the issue's >= 120 within +-0.6 d of the peak.
STAGE2_DISCHARGES = 120
#: Designs: (discharges a height, at the reference, stage-2 discharges near the stage-1 maximum or 0[,
#: discharges pooled from elsewhere: {"reference" or a height [d]: count}[, a cap in grains: draw]]).
DESIGNS = {
    "stage 1 + 2 (0024)": (60, 152, STAGE2_DISCHARGES),
    "60 a height": (60, 152, 0),
    "120 a height": (120, 152, 0),
    "40 a height": (40, 100, 0),
    "30 a height": (30, 80, 0),
    "stage 1 + 2 pooled (0033)": (60, 68, STAGE2_DISCHARGES, {"reference": 120, 3.2: 120}),
}
#: A discharge cut at max_flow_tau = 400 tau holds about this many grains: the scan's 15 such, after
#: session 22, held 1360-1711, 1461 on average (decision 0024); the reference flows as fast.
CAP_GRAINS = 1450.0
#: Designs read after all others (their draws leave the table's other cells as they were): the
#: scan as it stood after session 22 (r0 done, 15 a height, 48 of its own at the reference), pooled.
#: Then the pooled plan with its flows cut at CAP_GRAINS (censored), as the twin's are at 400 tau.
LATE_DESIGNS = {"so far after session 22 (pooled)": (15, 48, 0, {"reference": 120, 3.2: 120}),
                "stage 1 + 2 pooled (0033) censored at 400 tau": (60, 68, STAGE2_DISCHARGES, {"reference": 120, 3.2: 120}, CAP_GRAINS)}
#: The intervals on m_pk/m∞ compared (:func:`peak_intervals`), in the table's order.
INTERVALS = ("percentile", "basic", "point", "hull", "log basic", "log hull")
#: Stage 2 raises the points this close to stage 1's maximum in h [d] (decision 0024).
STAGE2_WINDOW_D = 0.6


def stage2_window(hs, h_pk_d):
    """Which heights ``hs`` [d] stage 2 raises from a stage-1 peak at ``h_pk_d`` [d]: those within
    ±STAGE2_WINDOW_D of the height of ``hs`` nearest to it (decision 0024).

    Centred on the grid, not on the parabola's vertex, so that stage 2 moving the vertex by less
    than half a spacing leaves every point within ±STAGE2_WINDOW_D of the final peak raised; on the
    uniform part of the grid this is a superset of the vertex's own window (one point more when the
    vertex lies between heights).
    """
    hs = np.asarray(hs, float)
    centre = hs[np.argmin(np.abs(hs - h_pk_d))]
    return np.abs(hs - centre) <= STAGE2_WINDOW_D + 1e-9


def draw(rng, mean, n, cap=None):
    """``n`` discharges of an exponential size of mean ``mean`` grains: (values, observed). With
    ``cap`` [grains] a discharge that reaches it is cut there and censored, as the twin releases a
    flow still running at ``max_flow_tau``."""
    values = rng.exponential(mean, n)
    if cap is None:
        return values, np.ones(n, bool)
    return np.minimum(values, cap), values < cap


def read(hs, points, ref, rng, n_boot):
    """The analysis of one drawn scan (see :func:`hopperlab.analysis.scan.scan_peak`)."""
    base = exponential_mean(*ref).value
    ys = np.array([exponential_mean(*p).value / base for p in points])
    clogs = np.array([effective_clogs(v, obs) for v, obs in points], float)
    return scan_peak(hs, ys, clogs, ref, points, n_boot, rng)


def simulate(truth, design, scans, n_boot, rng):
    """``scans`` drawn scans of ``truth`` under ``design``: one dict per scan (peak, cost, counts,
    and whether each interval on m_pk/m∞ covers the truth's)."""
    f = np.asarray(truth, float)
    per, n_ref, stage2, *rest = design
    pooled = rest[0] if rest else {}
    cap = rest[1] if len(rest) > 1 else None
    extra = np.array([pooled.get(float(h), 0) for h in HEIGHTS])
    true_h = HEIGHTS[int(np.argmax(f))]
    true_y = locate_peak(HEIGHTS, f)[1]
    out = []
    for _ in range(scans):
        counts = np.full(len(HEIGHTS), per)
        points = [draw(rng, M_INF * fi, per + e, cap) for fi, e in zip(f, extra)]
        ref = draw(rng, M_INF, n_ref + pooled.get("reference", 0), cap)
        first_h = None
        if stage2:
            first_h = read(HEIGHTS, points, ref, rng, 2)["h_pk_d"]  # only its maximum is used
            near = stage2_window(HEIGHTS, first_h)
            for i in np.flatnonzero(near & (counts + extra < stage2)):
                more = draw(rng, M_INF * f[i], stage2 - counts[i] - extra[i], cap)
                points[i] = (np.concatenate([points[i][0], more[0]]), np.concatenate([points[i][1], more[1]]))
                counts[i] = stage2 - extra[i]
        peak = read(HEIGHTS, points, ref, rng, n_boot)
        intervals = peak_intervals(peak, points, ref)
        cost = float((counts * (G0 + G1 * f)).sum() + n_ref * (G0 + G1))
        covered = peak["h_pk_low"] is not None and peak["h_pk_low"] <= true_h <= peak["h_pk_high"]
        width = peak["h_pk_width_d"] if peak["h_pk_width_d"] is not None else np.inf
        out.append({"h_pk": peak["h_pk_d"], "error": abs(peak["h_pk_d"] - true_h), "resolved": peak["resolved"],
                    "covered": covered, "second": peak["second_resolved"], "cost_G": cost, "width": width,
                    "counts": counts, "first_h": first_h,
                    **{f"y_{k}": lo <= true_y <= hi for k, (lo, hi) in intervals.items()},
                    **{f"w_{k}": hi - lo for k, (lo, hi) in intervals.items()}})
    return out


def peak_intervals(peak, points, ref):
    """Six 95 % intervals on m_pk/m∞ of one read scan: ``percentile`` from its bootstrap heights,
    ``basic`` and ``point`` (the two parts of the report's interval: ``analysis.scan.basic_interval``
    and ``highest_point_interval``), ``hull``, the report's (``peak_interval``, read by ``scan_peak``),
    and ``log basic`` (the basic interval formed on ln y) with ``log hull``, its hull with ``point``."""
    y, boot = peak["peak_norm"], peak["boot_y"]
    base = exponential_mean(*ref).value
    ys = np.array([exponential_mean(*p).value / base for p in points])
    clogs = [effective_clogs(*p) for p in points]
    point = highest_point_interval(ys, clogs, effective_clogs(*ref))
    log_basic = basic_interval(y, boot, log=True)
    log_hull = point if log_basic is None else (min(log_basic[0], point[0]), max(log_basic[1], point[1]))
    return {"percentile": tuple(np.percentile(boot, [2.5, 97.5])), "basic": basic_interval(y, boot),
            "point": point, "hull": (peak["peak_norm_low"], peak["peak_norm_high"]),
            "log basic": log_basic or (np.nan, np.nan), "log hull": log_hull}


def summarise(rows):
    err = np.array([r["error"] for r in rows])
    return {"cost_G": float(np.mean([r["cost_G"] for r in rows])),
            "resolved": float(np.mean([r["resolved"] for r in rows])),
            "median_error_d": float(np.median(err)), "within_0.3": float(np.mean(err <= 0.3 + 1e-9)),
            "coverage_68": float(np.mean([r["covered"] for r in rows])),
            "second": float(np.mean([r["second"] for r in rows])),
            "median_width_d": float(np.median([r["width"] for r in rows])),
            **{k: float(np.mean([r[f"y_{k}"] for r in rows])) for k in INTERVALS},
            **{f"width {k}": float(np.median([r[f"w_{k}"] for r in rows])) for k in INTERVALS}}


def plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = gap("sphere", HEIGHTS, 3.0, 2.0)
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, f in TRUTHS.items():
        ax0.plot(s, f, "o-", label=name)
    ax0.axhline(1.0, color="0.6", lw=0.8)
    ax0.set_xlabel("gap s [d]")
    ax0.set_ylabel("assumed ⟨m⟩/m∞")
    ax0.legend(frameon=False)
    one_stage = sorted((d for d in DESIGNS if not DESIGNS[d][2]), key=lambda d: DESIGNS[d][0])
    two_stage = [d for d in DESIGNS if DESIGNS[d][2]]
    for k, truth in enumerate(TRUTHS):
        colour = f"C{k}"
        r = results[truth]
        cost = [r[d]["cost_G"] / 1000 for d in one_stage]
        ax1.plot(cost, [r[d]["resolved"] for d in one_stage], "o-", color=colour, label=f"{truth}: resolved")
        located = truth != "plateau"  # a plateau has no h_pk to be near
        if located:
            ax1.plot(cost, [r[d]["within_0.3"] for d in one_stage], "o--", color=colour, mfc="white",
                     label=f"{truth}: h_pk within 0.3 d")
        for d in two_stage:
            ax1.plot(r[d]["cost_G"] / 1000, r[d]["resolved"], "*", ms=13, color=colour)
            if located:
                ax1.plot(r[d]["cost_G"] / 1000, r[d]["within_0.3"], "*", ms=13, color=colour, mfc="white")
    for d in one_stage:
        ax1.annotate(DESIGNS[d][0], (results["peak"][d]["cost_G"] / 1000, 1.0), ha="center", va="bottom", fontsize=7)
    ax1.set_title("one stage: o (discharges a height above); two stages: * (0024; pooled, 0033, the cheaper)", fontsize=9)
    ax1.set_xlabel("cost of the scan [T atom-steps]")
    ax1.set_ylabel("share of seeded scans")
    ax1.set_ylim(-0.02, 1.08)
    ax1.legend(frameon=False, fontsize=7, loc="center right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scans", type=int, default=200)
    p.add_argument("--boot", type=int, default=200)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--plot")
    args = p.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    results = {}
    print("truth,design,G atom-steps,P(resolved),median |h_pk error| [d],P(within 0.3 d),"
          "16-84 % coverage,median 16-84 % width [d],P(second maximum resolved),"
          "m_pk 95 % coverage: " + ",".join(INTERVALS) + ",median width: hull,log hull")
    # the pooled designs after every other cell: the cells before them draw what they drew before
    # those were added (one generator for all, decision 0026's table)
    cells = [(truth, name) for late in (False, True) for truth in TRUTHS for name, d in DESIGNS.items()
             if (len(d) > 3) == late]
    cells += [(truth, name) for name in LATE_DESIGNS for truth in TRUTHS]
    for truth, name in cells:
        f, design = TRUTHS[truth], {**DESIGNS, **LATE_DESIGNS}[name]
        r = results.setdefault(truth, {})[name] = summarise(simulate(f, design, args.scans, args.boot, rng))
        print(f"{truth},{name},{r['cost_G']:.0f},{r['resolved']:.2f},{r['median_error_d']:.2f},{r['within_0.3']:.2f},"
              f"{r['coverage_68']:.2f},{r['median_width_d']:.2f},{r['second']:.2f}"
              + "".join(f",{r[k]:.2f}" for k in INTERVALS)
              + f",{r['width hull']:.2f},{r['width log hull']:.2f}", flush=True)
        print(f"hpk_power: {truth}, {name} done", file=sys.stderr, flush=True)
    if args.plot:
        plot(results, args.plot)
    return results


if __name__ == "__main__":
    main()
