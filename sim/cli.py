"""``hopperlab sim run|sweep|analyze`` (the LAMMPS twin's commands)."""

import json
import sys
from pathlib import Path

from hopperlab.errors import InputError
from hopperlab.output import add_force_option
from hopperlab.sim.sweep import DEFAULT_EXECUTOR, EXECUTORS

__all__ = ["register", "cmd_run", "cmd_sweep", "cmd_analyze"]


def register(subparsers):
    """Add ``sim`` with its ``run``, ``sweep`` and ``analyze`` subcommands."""
    from hopperlab.cli import add_group

    sub = add_group(subparsers, "sim", help="LAMMPS hopper twin: run it, sweep it, analyse its clog snapshots")
    run = sub.add_parser("run", help="simulate clog/release cycles into a run directory")
    run.add_argument("config", metavar="CONFIG.toml", help="twin configuration (see docs/twin.md)")
    run.add_argument("--out", required=True, metavar="RUN", help="run directory to write")
    run.add_argument("--resume", action="store_true", help="continue the run in RUN from its last checkpoint")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.set_defaults(func=cmd_run)
    sw = sub.add_parser("sweep", help="run a sweep of twin configurations on local, dask or MPI workers",
                        description="Run (or continue) every replica of a sweep file; complete replicas are "
                                    "skipped, partial ones resumed. Writes DIR/index.csv and merged runs per point.")
    sw.add_argument("sweep", metavar="SWEEP.toml")
    sw.add_argument("--out", required=True, metavar="DIR")
    sw.add_argument("--executor", choices=EXECUTORS, default=None,
                    help=f"engine (default: the sweep file's [executor] kind, else {DEFAULT_EXECUTOR})")
    sw.add_argument("--workers", type=int, default=None, help="local processes or LocalCluster workers")
    sw.add_argument("--scheduler", metavar="ADDR", help="address of a running dask scheduler (tcp://host:port)")
    sw.add_argument("--no-progress", action="store_true")
    sw.add_argument("--wall-time", type=float, metavar="SECONDS", default=None,
                    help="stop every replica, checkpointed, this long from now (continue with the same command)")
    sw.add_argument("--points", metavar="NAME[,NAME...]", default=None,
                    help="run (with --dry-run: plan) only these points (as in index.csv, with or without the pNNN_ prefix); the "
                         "others are left as they are")
    sw.add_argument("--dry-run", action="store_true",
                    help="print the plan (points, replicas, estimated CPU-hours and wall time, Slurm jobs and "
                         "their script) and exit without running or submitting anything")
    sw.set_defaults(func=cmd_sweep)
    an = sub.add_parser("analyze", help="clog structure from snapshots: rho(r,z), clog location, wall layers")
    an.add_argument("run", metavar="RUN", help="run directory written by 'sim run', or a sweep point's merged run "
                    "(SWEEP/points/<point>/merged: its replicas pooled)")
    an.add_argument("--out", metavar="DIR", help="where to write figures and clog_structure.json (default RUN/analysis)")
    an.add_argument("--format", choices=("json", "csv"), default="json", help="stdout format (default json)")
    add_force_option(an)
    an.set_defaults(func=cmd_analyze)


def cmd_run(args):
    from hopperlab.sim.run import run_sim

    from hopperlab.sim.ranks import launched_rank

    result = run_sim(args.config, args.out, resume=args.resume, progress=not args.no_progress)
    code = (143 if result["terminated"] else 130) if result["interrupted"] else 0
    if launched_rank() != 0:  # under mpirun, rank 0 speaks for the run
        return code
    if not result["built"]:
        why = ("terminated (SIGTERM)" if result["terminated"] else "interrupted" if result["interrupted"]
               else "stopped by protocol.max_wall_time_s")
        print(json.dumps({"run": str(args.out), "discharges_written": 0, "cut": False, "built": False}))
        print(f"hopperlab: {why} while building the bed, before the first discharge: nothing to keep; the same "
              "command (without --resume) starts afresh", file=sys.stderr)
        return code or 1
    perf = result["performance"]
    print(json.dumps({"run": str(args.out), "discharges_written": result["discharges"], "cut": result["cut"],
                      "steps": perf["steps"], "share_by_phase": perf["share_by_phase"]}))
    if result["interrupted"]:
        why = "terminated (SIGTERM)" if result["terminated"] else "interrupted"
        print(f"hopperlab: {why}; everything is saved, continue with --resume", file=sys.stderr)
    return code


def cmd_sweep(args):
    from pathlib import Path

    from hopperlab.sim.sweep import executor_options, format_plan, load_sweep, plan_sweep, run_sweep

    if args.wall_time is not None and not args.wall_time > 0:
        raise InputError(f"--wall-time must be a positive number of seconds, got {args.wall_time!r}")
    sweep = load_sweep(args.sweep)
    points = None if args.points is None else [p.strip() for p in args.points.split(",") if p.strip()]
    if args.dry_run:
        opts = executor_options(sweep, args.executor, args.workers, args.scheduler)
        out = Path(args.out) if Path(args.out).is_dir() else None
        print(format_plan(plan_sweep(sweep, out, executor=opts["executor"], workers=opts["workers"], points=points)))
        return 0
    if points is not None:
        from hopperlab.sim.sweep import expand_sweep, select_points

        select_points(expand_sweep(sweep), points)  # a wrong name is refused before anything is written
    try:
        index = run_sweep(sweep, args.out, executor=args.executor, workers=args.workers, scheduler=args.scheduler,
                          progress=not args.no_progress, wall_time_s=args.wall_time, points=points)
    except KeyboardInterrupt as exc:  # run_sweep has stopped its replicas, checkpointed, first
        from hopperlab.errors import Terminated

        why = "terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted"
        print(f"hopperlab: sweep {why}; every replica it ran is checkpointed (see {args.out}/index.csv): "
              "run the same command again to continue", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    done = sum(r["state"] == "complete" for r in index)
    cpu = sum(r.get("cpu_s") or 0.0 for r in index)
    print(json.dumps({"out": str(args.out), "replicas": len(index), "complete": done, "cpu_s": round(cpu, 1),
                      "release_height_d": sweep["release_height_d"],
                      "index": f"{args.out}/index.csv"}))
    if done < len(index):
        print(f"hopperlab: {len(index) - done} of {len(index)} replicas not complete (see {args.out}/index.csv); "
              "run the same command again to continue them", file=sys.stderr)
    return 0 if done == len(index) else 1


def cmd_analyze(args):
    from hopperlab.analysis.clog_structure import analyze_clog_structure
    from hopperlab.fileio import check_output_dir

    if args.out is not None:  # RUN/analysis, the default, is this command's own: replaced on a re-run
        check_output_dir(args.out, inputs=[Path(args.run) / "snapshots"], force=args.force)
    result = analyze_clog_structure(args.run, out_dir=args.out)
    if args.format == "json":
        print(json.dumps(result["summary"], indent=2))
    else:
        result["clogs"].to_csv(sys.stdout, index=False)
    return 0
