"""The numbers of the shipped twin scan as the report computes them: what docs/twin.md quotes.

    python data_samples/twin/scan_numbers.py [SCAN]        # default data_samples/twin/scan

One row per point (h and the gap s [d], usable discharges, clogs, ⟨m⟩/m∞ and ⟨τ⟩/τ∞ with their 95 %
intervals), then the report's peak lines and its line on whether each point's replicas agree. Everything comes from the functions ``hopperlab compare``
runs, with its defaults (300 bootstrap resamples, seed 0, 95 %), on the shipped tables: the points
normalised by the scan's one run without obstacle. ``bench/studies/refresh_docs.py`` re-captures
this into docs/twin.md, and a test fails while the block there is stale, so the numbers the docs
quote are the tables'.
"""

import sys
from pathlib import Path

from hopperlab.analysis.compare import peak_notes, replica_notes
from hopperlab.analysis.scan import peak_table, scan_table
from hopperlab.errors import InputError
from hopperlab.rundir.discharges import load_run

HERE = Path(__file__).resolve().parent


def scan_numbers(scan):
    """The lines :mod:`scan_numbers` prints for the shipped scan directory ``scan``."""
    if not Path(scan).is_dir():
        raise InputError(f"{scan}: no such scan directory")
    runs = [load_run(p) for p in sorted(Path(scan).iterdir()) if (p / "run.json").is_file()]
    refs = [r for r in runs if r.geometry["obstacle"] == "none"]
    points = [r for r in runs if r not in refs]
    if len(refs) != 1 or not points:
        raise InputError(f"{scan}: a shipped scan has one run without obstacle and points with one")
    table = scan_table(points, refs, "obstacle_height_d", explicit=refs)
    lines = ["h [d],s [d],discharges,clogs,m/m_inf,95% CI,tau/tau_inf,95% CI"]
    for r in table.to_dict("records"):
        lines.append(f"{r['obstacle_height_d']:g},{r['s_d']:.2f},{r['n']},{r['n_clogged']},{r['m_norm']:.2f},"
                     f"{r['m_norm_low']:.2f}-{r['m_norm_high']:.2f},{r['tau_norm']:.2f},"
                     f"{r['tau_norm_low']:.2f}-{r['tau_norm_high']:.2f}")
    peaks = peak_table(points, refs, "obstacle_height_d", n_boot=300, seed=0, explicit=refs)
    return lines + [""] + peak_notes(peaks) + replica_notes(table, "obstacle_height_d")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    scan = Path(argv[0]) if argv else HERE / "scan"
    try:
        lines = scan_numbers(scan)
    except InputError as exc:
        print(f"scan_numbers: {exc}", file=sys.stderr)
        return 2
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
