"""Ship a finished ``hopperlab sim sweep`` as ``data_samples/twin/scan`` (what ``make demo`` and the report read).

Only what the analysis reads is shipped: each point's merged ``run.json`` + ``discharges.csv``
and, when the sweep took snapshots, its pooled clog structure (``analysis/``: φ(r, z), clogs.csv,
the clogs' cross-sections; no PNG, the report draws its own). The replicas' checkpoints, raw
snapshots and LAMMPS logs stay behind. With them go the sweep's ``index.csv``, its sweep file
(``sweep.toml``, the record of what ran) and ``provenance.json``: the study's record as
``bench/studies/keep.py`` kept it (every invocation's command, commit, wall and CPU time), which
must agree with the sweep shipped (replicas, discharges, CPU-hours) -- keep the sweep first.

    hopperlab sim sweep bench/studies/hpk_scan.toml --out STUDY --workers 2     # over sessions
    python bench/studies/keep.py STUDY hpk_scan --command "hopperlab sim sweep ..." --wall-s S
    python data_samples/twin/ship_scan.py STUDY bench/studies/results/hpk_scan --force
"""

import argparse
import csv
import json
import shlex
import shutil
import sys
from pathlib import Path

from hopperlab.analysis.clog_structure import analyze_clog_structure
from hopperlab.rundir.discharges import read_discharges
from hopperlab.rundir.meta import read_run_json, write_run_json
from hopperlab.rundir.structure import has_structure
from hopperlab.sim.run import counted_discharges

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


def sweep_file_of(provenance):
    """The sweep file the study's invocations ran (one for all of them), as a path from the repository."""
    files = {shlex.split(inv["command"])[3] for inv in provenance["invocations"]}
    if len(files) != 1:
        raise SystemExit(f"the study's invocations ran {len(files)} sweep files ({', '.join(sorted(files))}); ship one")
    return files.pop()


def ship(sweep_out, kept, dest, force=False):
    """Copy the complete sweep ``sweep_out`` into ``dest`` with the provenance kept in ``kept``."""
    sweep_out, kept, dest = Path(sweep_out), Path(kept), Path(dest)
    rows = list(csv.DictReader((sweep_out / "index.csv").read_text().splitlines()))
    if not rows or any(r["state"] != "complete" for r in rows):
        raise SystemExit(f"{sweep_out}: the sweep is not complete")
    provenance = json.loads((kept / "provenance.json").read_text())
    discharges = sum(counted_discharges(read_discharges(sweep_out / r["dir"])) for r in rows)
    cpu_h = sum(read_run_json(sweep_out / r["dir"])["performance"]["cpu_seconds"] for r in rows) / 3600
    if (provenance["replicas"], provenance["discharges"]) != (len(rows), discharges) or \
            abs(provenance["cpu_hours"] - cpu_h) > 1e-3:
        raise SystemExit(f"{kept}/provenance.json records {provenance['replicas']} replicas, "
                         f"{provenance['discharges']} discharges, {provenance['cpu_hours']} CPU-hours; {sweep_out} "
                         f"holds {len(rows)}, {discharges}, {cpu_h:.3f}: keep.py the sweep as it is now, then ship it")
    sweep_file = sweep_file_of(provenance)
    if dest.exists():
        if not force:
            raise SystemExit(f"{dest} exists: --force replaces it")
        shutil.rmtree(dest)
    points = sorted({r["point"] for r in rows})
    for point in points:
        merged = sweep_out / "points" / point / "merged"
        (dest / point).mkdir(parents=True)
        meta = read_run_json(merged)
        meta["merged_from"] = [f"points/{point}/{Path(p).name}" for p in meta.get("merged_from", [])]
        write_run_json(dest / point, meta)
        shutil.copy(merged / "discharges.csv", dest / point / "discharges.csv")
        if has_structure(merged):  # the sweep took snapshots
            summary = analyze_clog_structure(merged, out_dir=dest / point / "analysis", figures=False)["summary"]
            print(f"{point}: clog structure of {summary['n_clogs']} clogs", file=sys.stderr)
    shutil.copy(sweep_out / "index.csv", dest / "index.csv")
    shutil.copy(REPO / sweep_file, dest / "sweep.toml")
    shipped = {**provenance, "sweep_file": sweep_file, "points": len(points)}
    (dest / "provenance.json").write_text(json.dumps(shipped, indent=2) + "\n")
    return shipped


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep_out", type=Path, help="the sweep's --out, complete")
    ap.add_argument("kept", type=Path, help="bench/studies/results/<name>: where keep.py kept it")
    ap.add_argument("--dest", type=Path, default=HERE / "scan", help="default data_samples/twin/scan")
    ap.add_argument("--force", action="store_true", help="replace an existing --dest")
    args = ap.parse_args(argv)
    shipped = ship(args.sweep_out, args.kept, args.dest, force=args.force)
    print(json.dumps({k: v for k, v in shipped.items() if k != "invocations"}))


if __name__ == "__main__":
    main()
