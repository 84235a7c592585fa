"""Copy a finished ``hopperlab sim sweep`` into ``data_samples/twin/scan`` (the shipped scan was made from
``scan/sweep.toml``, kept there as its record).

Only what the analysis reads is shipped: each point's merged ``run.json`` + ``discharges.csv``
and, when the sweep took snapshots, its pooled clog structure (``analysis/``: φ(r, z), clogs.csv,
the clogs' cross-sections; no PNG: the report draws its own) -- the replicas' checkpoints, raw
snapshots and LAMMPS logs stay behind -- the sweep's ``index.csv``
and a ``provenance.json`` with the command, the CPU time and the code version.

    hopperlab sim sweep data_samples/twin/sweep.toml --out twin_sweep --workers 2
    python data_samples/twin/ship_scan.py twin_sweep --wall-s 1234 --commit $(git rev-parse HEAD)
"""

import argparse
import csv
import json
import shutil
from pathlib import Path

from hopperlab.analysis.clog_structure import analyze_clog_structure
from hopperlab.rundir.meta import read_run_json, write_run_json
from hopperlab.rundir.structure import has_structure

HERE = Path(__file__).resolve().parent


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep_out", type=Path)
    ap.add_argument("--wall-s", type=float, default=None, help="wall time of the sweep command [s]")
    ap.add_argument("--commit", default=None, help="code version the sweep ran")
    args = ap.parse_args(argv)
    rows = list(csv.DictReader(open(args.sweep_out / "index.csv")))
    if not rows or any(r["state"] != "complete" for r in rows):
        raise SystemExit(f"{args.sweep_out}: the sweep is not complete")
    dest = HERE / "scan"
    if dest.exists():
        shutil.rmtree(dest)
    for point in sorted({r["point"] for r in rows}):
        merged = args.sweep_out / "points" / point / "merged"
        (dest / point).mkdir(parents=True)
        meta = read_run_json(merged)
        meta["merged_from"] = [f"points/{point}/{Path(p).name}" for p in meta.get("merged_from", [])]
        write_run_json(dest / point, meta)
        shutil.copy(merged / "discharges.csv", dest / point / "discharges.csv")
        if has_structure(merged):  # the sweep took snapshots
            structure = analyze_clog_structure(merged, out_dir=dest / point / "analysis", figures=False)["summary"]
            print(f"{point}: clog structure of {structure['n_clogs']} clogs")
    shutil.copy(args.sweep_out / "index.csv", dest / "index.csv")
    cpu = sum(float(r["cpu_s"] or 0) for r in rows)
    provenance = {"command": "hopperlab sim sweep data_samples/twin/sweep.toml --out twin_sweep --workers 2",
                  "sweep_file": "data_samples/twin/sweep.toml", "replicas": len(rows),
                  "points": len({r["point"] for r in rows}), "cpu_s": round(cpu, 1),
                  "cpu_hours": round(cpu / 3600, 3), "wall_s": args.wall_s, "commit": args.commit}
    (dest / "provenance.json").write_text(json.dumps(provenance, indent=2) + "\n")
    print(json.dumps(provenance))


if __name__ == "__main__":
    main()
