"""Where the h_pk scan stands (docs/decisions/0024's "The scan so far"): a look at a running sweep.

    python bench/studies/scan_so_far.py SCAN_OUT

One row per point of ``hpk_scan.toml`` that has discharges: h and the sphere–wall gap s [d], the
discharges written (a running replica's last, cut discharge counts as censored) against the target,
the clogs, ⟨m⟩ in grains with its 95 % interval (censored-exponential MLE) and m/m∞ with its
nominal 95 % interval (var ln ratio = 1/d_eff + 1/d_eff,∞, as in ``convergence.py``), then the
CPU-hours spent and the stage's discharges. These are progress, not the scan's result: h_pk, its
error and whether a peak is resolved come from ``hopperlab compare`` on the finished stage
(decision 0026), which is not read at every look.
"""

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from convergence import Z95, _targets, arm_table  # noqa: E402  (a sibling script, not a package)

from hopperlab.analysis.geometry import gap  # noqa: E402
from hopperlab.analysis.scan import log_ratio_interval  # noqa: E402

REFERENCE = "reference"


def scan_rows(out):
    """Per point with discharges: its arm row (``convergence.arm_table``) plus ``h``, ``s`` and m/m∞."""
    from hopperlab.rundir.meta import read_run_json

    arms = arm_table(out)
    ref = arms.get(REFERENCE)
    rows = []
    for name, arm in arms.items():
        point = next((Path(out) / "points").glob(f"p*_{name}"))
        geo = read_run_json(next(r for r in sorted(point.glob("r[0-9]*")) if (r / "run.json").exists()))["geometry"]
        h = geo.get("obstacle_height_d")
        row = dict(arm, h=h, s=float(gap("sphere", h, geo["outlet_d"], geo["obstacle_diameter_d"])) if h else None,
                   norm=None, norm_low=None, norm_high=None)
        if h and ref and ref["d_eff"] > 0 and arm["d_eff"] > 0:
            se = float(np.sqrt(1 / arm["d_eff"] + 1 / ref["d_eff"]))
            row["norm"], row["norm_low"], row["norm_high"] = log_ratio_interval(
                np.log(arm["m"] / ref["m"]), se, Z95)
        rows.append(row)
    return sorted(rows, key=lambda r: (r["h"] is not None, r["h"] or 0))


def main(argv):
    (out,) = argv
    rows = scan_rows(out)
    print("point,h [d],s [d],discharges,target,clogs,<m> [grains],95% CI,m/m_inf,95% CI")
    for r in rows:
        h = "-" if r["h"] is None else f"{r['h']:g}"
        s = "-" if r["s"] is None else f"{r['s']:.2f}"
        m = "-,-" if r["m"] is None else f"{r['m']:.0f},{r['m_low']:.0f}-{r['m_high']:.0f}"
        norm = "-,-" if r["norm"] is None else f"{r['norm']:.2f},{r['norm_low']:.2f}-{r['norm_high']:.2f}"
        print(f"{r['arm']},{h},{s},{r['discharges']},{r['target']},{r['clogs']},{m},{norm}")
    targets = _targets(out)
    done, cpu = sum(r["discharges"] for r in rows), sum(r["cpu_h"] for r in rows)
    print(f"\nstage: {done} of {sum(targets.values())} discharges, {cpu:.2f} CPU-hours; "
          f"points without a discharge yet: {len(targets) - len(rows)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
