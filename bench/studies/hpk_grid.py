"""What the scan's grid leaves on h_pk: seeded scans of peaks placed anywhere between two heights,
read by the analysis the real scan gets (:func:`hopperlab.analysis.scan.scan_peak`).

    python bench/studies/hpk_grid.py [--scans 200] [--boot 200] [--seed 1]

``hpk_power.py`` measures its truths with the peak on a height of the grid, so the parabola's
vertex can only err by noise. Here each scan draws the peak's centre c uniformly over the cell of
h = 3.2 d (3.05–3.35 d, the heights every 0.3 d): ⟨m⟩/m∞ is a baseline (0.2 at h = 2 d, 0.45 at
2.6 d, 1.05 from 2.9 d on) plus a Gaussian bump of height 1.15 and width σ, and every discharge is
exponential, cut at ``hpk_power.CAP_GRAINS`` as the twin's flows are cut at 400 τ. The counts are
the h_pk scan's as shipped: 60 a height, 120 at the four heights stage 2 raised, 180 at 3.2 d and
188 at the reference with their pools. It prints per σ how often the peak reads resolved, the
median |h_pk − c|, and how often |h_pk − c| is within one and two of each error: the bootstrap's
standard deviation alone, and the reported error (the bootstrap's and the grid's W/√12 in
quadrature, :func:`hopperlab.analysis.scan.grid_uncertainty`), and how often c lies in the
bootstrap's 16–84 % range. An honest one-σ error holds c in about 68 % of scans (58 % for a
position uniform over the cell, the limit of a peak much narrower than the grid).
"""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hpk_power import CAP_GRAINS, HEIGHTS, M_INF, draw, read  # noqa: E402  (a sibling script)

#: Discharges at each of HEIGHTS and at the reference, pools included: the shipped h_pk scan's.
COUNTS = np.array([60, 120, 120, 180, 120, 120, 60, 60, 60, 60, 60, 60])
N_REF = 188
#: The cell the peak's centre is drawn over [d]: h = 3.2 d's, between the midpoints to its neighbours.
CELL = (3.05, 3.35)
#: Widths σ of the bump [d]: narrower than the 0.3 d spacing, about it, wider.
SIGMAS = (0.08, 0.25, 0.5)
BUMP = 1.15


def truth(c, sigma):
    """⟨m⟩/m∞ at HEIGHTS for a bump of width ``sigma`` [d] centred at ``c`` [d] on the baseline."""
    base = np.where(HEIGHTS < 2.3, 0.2, np.where(HEIGHTS < 2.8, 0.45, 1.05))
    return base + BUMP * np.exp(-0.5 * ((HEIGHTS - c) / sigma) ** 2)


def simulate(sigma, scans, n_boot, rng):
    """``scans`` drawn scans: per scan (error h_pk − c, bootstrap se, reported se, in 16–84 %, resolved)."""
    rows = []
    for _ in range(scans):
        c = rng.uniform(*CELL)
        points = [draw(rng, M_INF * f, n, CAP_GRAINS) for f, n in zip(truth(c, sigma), COUNTS)]
        peak = read(HEIGHTS, points, draw(rng, M_INF, N_REF, CAP_GRAINS), rng, n_boot)
        inside = peak["h_pk_low"] is not None and peak["h_pk_low"] <= c <= peak["h_pk_high"]
        rows.append((peak["h_pk_d"] - c, peak["h_pk_boot_se"], peak["h_pk_se"], inside, peak["resolved"]))
    return rows


def summarise(rows):
    err = np.abs([r[0] for r in rows])
    boot, reported = (np.array([np.nan if r[k] is None else r[k] for r in rows]) for k in (1, 2))
    return {"resolved": np.mean([r[4] for r in rows]), "median_error_d": float(np.median(err)),
            "boot_1": np.mean(err <= boot), "boot_2": np.mean(err <= 2 * boot),
            "reported_1": np.mean(err <= reported), "reported_2": np.mean(err <= 2 * reported),
            "range_16_84": np.mean([r[3] for r in rows]), "median_boot_se": float(np.nanmedian(boot)),
            "median_reported_se": float(np.nanmedian(reported))}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scans", type=int, default=200)
    p.add_argument("--boot", type=int, default=200)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    print("sigma [d],P(resolved),median |h_pk - c| [d],median bootstrap se [d],within 1 / 2 bootstrap se,"
          "median reported se [d],within 1 / 2 reported se,c in the 16-84 % range")
    out = {}
    for sigma in SIGMAS:
        r = out[sigma] = summarise(simulate(sigma, args.scans, args.boot, rng))
        print(f"{sigma:g},{r['resolved']:.2f},{r['median_error_d']:.3f},{r['median_boot_se']:.3f},"
              f"{r['boot_1']:.2f} / {r['boot_2']:.2f},{r['median_reported_se']:.3f},"
              f"{r['reported_1']:.2f} / {r['reported_2']:.2f},{r['range_16_84']:.2f}", flush=True)
        print(f"hpk_grid: sigma = {sigma:g} d done", file=sys.stderr, flush=True)
    return out


if __name__ == "__main__":
    main()
