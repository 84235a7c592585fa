"""Are a replica's successive discharges independent? Lag-1 rank correlation of the grains discharged.

    python bench/studies/serial_correlation.py STUDY... [--out TABLE.csv]

Every interval of the analysis (var ln ⟨m⟩ = 1/d, the bootstrap over discharges) treats the
discharges of a point as independent draws. In the twin they are not independent by construction:
a replica runs them one after another in one bed, and a release moves only the grains below
``release_height_d`` to the top, so the packing above carries over from one discharge to the next.
This measures what carries over. For each kept point of the STUDY directories (``keep.py``'s
``bench/studies/results/<name>``) it pairs each usable discharge with the next one of its replica
and gives Spearman's ρ of the grains (ranks: the sizes are exponential; a flow cut at 400 τ enters
as its lower bound). The points are pooled by Fisher's z weighted by pairs − 3, with Cochran's Q
on whether they share one ρ. An AR(1) correlation ρ widens the standard error of a mean by
√((1+ρ)/(1−ρ)); the script prints that factor at the pooled ρ's upper 95 % bound, the most the
data allow (docs/decisions/0037).
"""

import argparse
import csv
import sys
from pathlib import Path

import numpy as np
from scipy import stats

from hopperlab.analysis.stats import usable_discharges
from hopperlab.errors import InputError
from hopperlab.rundir.discharges import read_discharges
from hopperlab.sim.sweep import point_replicas

Z95 = float(stats.norm.ppf(0.975))


def lag_pairs(replicas):
    """(n, 2) array of the grains of each usable discharge and the next one of the same replica,
    in the order they ran (``index``); a replica's last discharge starts no pair."""
    pairs = []
    for rep in replicas:
        g = usable_discharges(read_discharges(rep).sort_values("index"))["grains"].to_numpy(float)
        pairs.extend(zip(g[:-1], g[1:]))
    return np.array(pairs, float).reshape(-1, 2)


def rank_correlation(pairs):
    """Spearman's ρ of the pairs and how many there are; ρ None below 4 pairs."""
    if len(pairs) < 4:
        return None, len(pairs)
    return float(stats.spearmanr(pairs[:, 0], pairs[:, 1])[0]), len(pairs)


def pooled(rows):
    """Fisher-pooled ρ over ``rows`` of (ρ, pairs), those with ρ and more than 3 pairs: ρ, its 95 %
    interval, z against 0, the pairs and points pooled, and Cochran's Q with its p (k − 1 degrees of
    freedom): a small p says the points do not share one ρ, and the pooled one hides that."""
    rows = [(r, n) for r, n in rows if r is not None and n > 3]
    w = np.array([n - 3 for _, n in rows], float)
    zbar = float(np.sum(w * np.arctanh([r for r, _ in rows])) / w.sum())
    half = Z95 / np.sqrt(w.sum())
    # Cochran's Q: do the points' correlations differ more than their noise (one ρ for all)?
    q = float(np.sum(w * (np.arctanh([r for r, _ in rows]) - zbar) ** 2))
    return {"rho": float(np.tanh(zbar)), "low": float(np.tanh(zbar - half)), "high": float(np.tanh(zbar + half)),
            "z": zbar * float(np.sqrt(w.sum())), "pairs": int(sum(n for _, n in rows)), "points": len(rows),
            "q": q, "q_p": float(stats.chi2.sf(q, len(rows) - 1)) if len(rows) > 1 else None}


def inflation(rho):
    """The factor an AR(1) correlation ``rho`` puts on the standard error of a mean (1 at ρ <= 0)."""
    rho = max(0.0, rho)
    return float(np.sqrt((1 + rho) / (1 - rho)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("studies", nargs="+", type=Path, help="kept studies (bench/studies/results/<name>)")
    ap.add_argument("--out", type=Path, help="also write the per-point table as CSV")
    args = ap.parse_args(argv)
    table = []
    for study in args.studies:
        points = sorted(p for p in (study / "points").glob("p*") if p.is_dir())
        if not points:
            print(f"serial_correlation: {study}: no kept points", file=sys.stderr)
            return 2
        for point in points:
            try:
                rho, n = rank_correlation(lag_pairs(point_replicas(point)))
            except InputError as exc:
                print(f"serial_correlation: {exc}", file=sys.stderr)
                return 2
            table.append({"study": study.name, "point": point.name, "pairs": n,
                          "rho": "" if rho is None else f"{rho:+.3f}",
                          "p": "" if rho is None else f"{2 * stats.norm.sf(abs(np.arctanh(rho)) * np.sqrt(n - 3)):.3f}"})
            table[-1]["_rho"] = rho
    print("study,point,pairs,lag-1 Spearman rho,two-sided p")
    for r in table:
        print(f"{r['study']},{r['point']},{r['pairs']},{r['rho']},{r['p']}")
    p = pooled([(r["_rho"], r["pairs"]) for r in table])
    print(f"\npooled over {p['points']} points, {p['pairs']} pairs: rho = {p['rho']:+.3f} (95 % {p['low']:+.3f} to "
          f"{p['high']:+.3f}), z = {p['z']:.2f}; one rho for all points: Cochran's Q = {p['q']:.1f} on "
          f"{p['points'] - 1} degrees of freedom, p = {p['q_p']:.2f}; at the upper bound an AR(1) correlation would widen a mean's "
          f"standard error by {inflation(p['high']):.2f}x")
    if args.out:
        with open(args.out, "w", newline="") as f:
            w = csv.DictWriter(f, ["study", "point", "pairs", "rho", "p"], extrasaction="ignore")
            w.writeheader()
            w.writerows(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
