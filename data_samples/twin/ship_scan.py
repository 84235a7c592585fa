"""Ship a finished ``hopperlab sim sweep`` as ``data_samples/twin/scan`` (what ``make demo`` and the report read).

Only what the analysis reads is shipped: each point's merged ``run.json`` + ``discharges.csv``
and, when the sweep took snapshots, its pooled clog structure (``analysis/``: φ(r, z), clogs.csv,
the clogs' cross-sections; no PNG, the report draws its own). The replicas' checkpoints, raw
snapshots and LAMMPS logs stay behind. With them go the sweep's ``index.csv``, its sweep file
(``sweep.toml``, the record of what ran) and ``provenance.json``: the study's record as
``bench/studies/keep.py`` kept it (every invocation's command, commit, wall and CPU time), which
must agree with the sweep shipped (replicas, discharges, CPU-hours) -- keep the sweep first.
With ``--pool FILE`` (:func:`hopperlab.sim.sweep.read_pool`) a point's table also pools the replicas
of a kept study's point of the same configuration (decision 0033; ``merge_runs`` refuses any that
are not one sample); ``provenance.json`` then says, per pooled point, where they came from, their
discharges, CPU-hours and the commits of that study. The clog structure stays the sweep's own.

    hopperlab sim sweep bench/studies/hpk_scan.toml --out STUDY --workers 2     # over sessions
    python bench/studies/keep.py STUDY hpk_scan --command "hopperlab sim sweep ..." --wall-s S
    python data_samples/twin/ship_scan.py STUDY bench/studies/results/hpk_scan \
        --pool bench/studies/pools/hpk_scan.toml --force
"""

import argparse
import csv
import json
import shlex
import shutil
import sys
from pathlib import Path

from hopperlab.analysis.merge import check_one_sample
from hopperlab.errors import InputError
from hopperlab.fileio import check_output_dir
from hopperlab.rundir.discharges import load_run, read_discharges
from hopperlab.rundir.meta import read_run_json
from hopperlab.sim.run import counted_discharges
from hopperlab.sim.sweep import merge_with_pool, point_replicas, read_pool

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


def sweep_file_of(provenance):
    """The sweep file the study's invocations ran (one for all of them), as a path from the repository.

    A recorded command is the shell command, then maybe a note in parentheses (``chunks.sh``'s
    "(nice -n 19, code at ...; session N's chunk)"), which is prose, not shell: only the command is split.
    """
    files = {shlex.split(inv["command"].split(" (", 1)[0])[3] for inv in provenance["invocations"]}
    if len(files) != 1:
        raise SystemExit(f"the study's invocations ran {len(files)} sweep files ({', '.join(sorted(files))}); ship one")
    return files.pop()


def _from_repo(path):
    path = Path(path).resolve()
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def pooled_record(replicas):
    """What provenance.json says of a point's pooled replicas: their kept point, how many, their
    discharges and CPU-hours, and the commits their study ran (its keep.py provenance)."""
    study = replicas[0].parents[2]
    try:
        invocations = json.loads((study / "provenance.json").read_text())["invocations"]
    except (OSError, ValueError, KeyError, TypeError):
        raise SystemExit(f"{study}: no keep.py provenance.json; pool only kept studies") from None
    commits = list(dict.fromkeys(inv["commit"] for inv in invocations))
    return {"from": _from_repo(replicas[0].parent), "replicas": len(replicas),
            "discharges": sum(counted_discharges(read_discharges(r)) for r in replicas),
            "cpu_hours": round(sum(read_run_json(r)["performance"]["cpu_seconds"] for r in replicas) / 3600, 3),
            "commits": commits}


def ship(sweep_out, kept, dest, force=False, pool=None):
    """Copy the complete sweep ``sweep_out`` into ``dest`` with the provenance kept in ``kept``;
    ``pool``: :func:`hopperlab.sim.sweep.read_pool`'s ``{point name: replica dirs}`` to pool."""
    sweep_out, kept, dest = Path(sweep_out), Path(kept), Path(dest)
    pool = pool or {}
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
    points = sorted({r["point"] for r in rows})
    by_name = {p.split("_", 1)[1]: p for p in points}
    unknown = sorted(set(pool) - set(by_name))
    if unknown:
        raise SystemExit(f"the pool names {unknown[0]!r}, not a point of {sweep_out}")
    for name, extra in pool.items():  # before anything is replaced
        try:
            check_one_sample([load_run(r) for r in point_replicas(sweep_out / "points" / by_name[name]) + extra])
        except InputError as exc:
            raise SystemExit(f"{by_name[name]} cannot pool {extra[0].parent}: {exc}") from None
    pooled = {by_name[name]: pooled_record(reps) for name, reps in pool.items()}
    try:  # --force replaces dest whole: never the sweep, its kept record or a pooled replica
        check_output_dir(dest, inputs=[sweep_out, kept, *(r for reps in pool.values() for r in reps)], force=True)
    except InputError as exc:
        raise SystemExit(str(exc)) from None
    if dest.exists():
        if not force:
            raise SystemExit(f"{dest} exists: --force replaces it")
        shutil.rmtree(dest)
    for point in points:
        try:
            _, summary = merge_with_pool(sweep_out / "points" / point, pool.get(point.split("_", 1)[1], []),
                                         dest / point, label=_from_repo)
        except InputError as exc:  # checked above but for lost snapshots: dest stays incomplete, so say it
            raise SystemExit(f"{exc}; {dest} is incomplete, ship again once this is mended") from None
        if summary is not None:  # the sweep took snapshots: its own clogs' structure
            print(f"{point}: clog structure of {summary['n_clogs']} clogs", file=sys.stderr)
    shutil.copy(sweep_out / "index.csv", dest / "index.csv")
    shutil.copy(REPO / sweep_file, dest / "sweep.toml")
    shipped = {**provenance, "sweep_file": sweep_file, "points": len(points)}
    if pooled:
        shipped["pooled"] = pooled
    (dest / "provenance.json").write_text(json.dumps(shipped, indent=2) + "\n")
    return shipped


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep_out", type=Path, help="the sweep's --out, complete")
    ap.add_argument("kept", type=Path, help="bench/studies/results/<name>: where keep.py kept it")
    ap.add_argument("--dest", type=Path, default=HERE / "scan", help="default data_samples/twin/scan")
    ap.add_argument("--force", action="store_true", help="replace an existing --dest")
    ap.add_argument("--pool", type=Path, help="a pool file (bench/studies/pools/hpk_scan.toml): kept arms to pool")
    args = ap.parse_args(argv)
    try:
        pool = read_pool(args.pool) if args.pool else None
    except InputError as exc:
        raise SystemExit(str(exc)) from None
    shipped = ship(args.sweep_out, args.kept, args.dest, force=args.force, pool=pool)
    print(json.dumps({k: v for k, v in shipped.items() if k != "invocations"}))


if __name__ == "__main__":
    main()
