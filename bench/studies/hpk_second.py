"""Is a "resolved" second maximum evidence at the shipped scan's counts? Seeded scans with and
without one, read by the analysis the real scan gets (:func:`hopperlab.analysis.scan.scan_peak`).

    python bench/studies/hpk_second.py [--scans 2000] [--boot 10] [--seed 1]

Decision 0026 measured the second-maximum rule's false alarms on a plateau at its planned designs.
The scan as shipped has another shape and other counts: a peak one height wide at h = 3.2 d, and
60–188 discharges a point (``hpk_grid.COUNTS``). Each truth here is ``hpk_grid.truth`` with the
peak centred at 3.2 d, σ = 0.08 d, and after it:
- ``flat``: the baseline 1.05 from 2.9 d on, no second maximum. A "resolved" second maximum is a
  false alarm, which the rule's level (5 %, Bonferroni over its candidates) should bound.
- ``bump``: the same with a second bump of 0.55 at h = 4.1 d, width 0.3 d (1.6 at its top, as the
  scan reads). How often it is resolved is the rule's power there.
Every discharge is exponential and cut at ``hpk_power.CAP_GRAINS``, as the twin cuts its flows.
The second maximum is read from the points' means, not from the bootstrap: ``--boot`` only sets
how h_pk is resampled. Measured: docs/decisions/0026, "The second maximum at the shipped counts".
"""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hpk_grid import COUNTS, N_REF, truth  # noqa: E402  (sibling scripts)
from hpk_power import CAP_GRAINS, HEIGHTS, M_INF, draw, read  # noqa: E402

SECOND = {"flat": 0.0, "bump": 0.55}


def curve(second):
    """⟨m⟩/m∞ at HEIGHTS: the sharp peak at 3.2 d and a bump of height ``second`` at 4.1 d."""
    return truth(3.2, 0.08) + second * np.exp(-0.5 * ((HEIGHTS - 4.1) / 0.3) ** 2)


def share_resolved(f, scans, n_boot, rng):
    """How often a drawn scan of ``f`` reads a resolved second maximum, and how often at 4.1 d."""
    hits, at = 0, 0
    for _ in range(scans):
        points = [draw(rng, M_INF * fi, n, CAP_GRAINS) for fi, n in zip(f, COUNTS)]
        peak = read(HEIGHTS, points, draw(rng, M_INF, N_REF, CAP_GRAINS), rng, n_boot)
        if peak["second_resolved"]:
            hits += 1
            at += abs(peak["second_h_d"] - 4.1) < 1e-9
    return hits / scans, at / scans


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scans", type=int, default=2000)
    p.add_argument("--boot", type=int, default=10)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    print("truth,m/m_inf at 3.5 / 4.1 / 5.0 d,P(second maximum resolved),P(resolved at 4.1 d)")
    out = {}
    for name, second in SECOND.items():
        f = curve(second)
        out[name] = share_resolved(f, args.scans, args.boot, rng)
        print(f"{name},{f[4]:.2f} / {f[6]:.2f} / {f[9]:.2f},{out[name][0]:.3f},{out[name][1]:.3f}", flush=True)
        print(f"hpk_second: {name} done", file=sys.stderr, flush=True)
    return out


if __name__ == "__main__":
    main()
