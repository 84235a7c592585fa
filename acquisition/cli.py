"""``hopperlab bench ...`` (DESIGN §4, docs/decisions/0018): parse, then call plain functions.

``bench init`` and ``bench check`` are defined in :mod:`hopperlab.acquisition.setupcli`.
"""

import sys
from datetime import datetime
from pathlib import Path

__all__ = ["register", "acquire", "analyze", "run_dir_arg", "add_run_options"]


def acquire(config_path, out=None, *, simulate=False, resume=False, progress=True, echo=None):
    """Run the bench (or the virtual bench) from a ``bench.toml``; returns the run directory."""
    from hopperlab.acquisition.config import load_bench_config

    config = load_bench_config(config_path)
    out = run_dir_arg(out, resume, lambda: Path(f"run-{datetime.now().strftime('%Y%m%d-%H%M%S')}"))
    if simulate:
        from hopperlab.acquisition.virtual_bench import run_virtual_bench

        return run_virtual_bench(config, out, resume=resume, progress=progress, echo=echo).run_dir
    from hopperlab.acquisition.runner import run_bench

    return run_bench(config, out, resume=resume, progress=progress, echo=echo)


def run_dir_arg(out, resume, default):
    """The run directory of an acquire command: ``out``, or ``default()`` for a new run.

    Raises
    ------
    InputError
        ``resume`` without ``out``: there is no run to continue.
    """
    from hopperlab.errors import InputError

    if out:
        return out
    if resume:
        raise InputError("--resume needs --out RUN (the run directory to continue)")
    return default()


def analyze(run_dir, *, progress=False, **detect_kwargs):
    """Analyse a bench run directory; returns the summary dict (see :func:`reduce_bench_run`)."""
    from hopperlab.audio.bench_run import reduce_bench_run

    return reduce_bench_run(run_dir, progress=progress, **detect_kwargs)


def _detect_options(args):
    from hopperlab.audio.options import DETECTION_OPTIONS

    return {"channel": args.channel, **{name: getattr(args, name) for name in DETECTION_OPTIONS}}


def _echo(msg):
    print(f"acquire: {msg}", file=sys.stderr, flush=True)


def _acquire_main(args):
    live = None
    quiet = args.quiet
    if args.live or args.live_png:
        from hopperlab.audio.live import start_live

        out = run_dir_arg(args.out, args.resume, lambda: Path(f"run-{datetime.now().strftime('%Y%m%d-%H%M%S')}"))
        args.out, live = out, start_live(out, table=args.live, png=args.live_png)
        quiet = quiet or live.view_kwargs["table"]  # the table shows the strikes and the log's faults
    try:
        run_dir = acquire(args.config, args.out, simulate=args.simulate, resume=args.resume,
                          progress=not quiet, echo=None if quiet else _echo)
    finally:
        if live is not None:
            live.stop()
    print(run_dir)
    return 0


def _watch_main(args):
    from hopperlab.audio.live import check_png, format_table, watch
    from hopperlab.output import json_text

    check_png(args.run, args.png)
    if not args.interval > 0:
        from hopperlab.errors import InputError

        raise InputError(f"--interval must be > 0 s, got {args.interval:g}")
    run = watch(args.run, png=args.png, once=args.once, interval_s=args.interval)
    if args.format == "json":
        sys.stdout.write(json_text(run.summary()))
    elif args.once:
        sys.stdout.write("\n".join(format_table(run, rows=None)) + "\n")
    return 0


def _analyze_main(args):
    from hopperlab.audio.bench_run import reduce_bench_runs, format_report, summary_json

    from hopperlab.fileio import check_output_dir

    options = _detect_options(args)
    if args.out is not None:  # without --out, a run's own discharges.csv and analysis.json are replaced
        check_output_dir(args.out, inputs=args.runs, force=args.force)
    if len(args.runs) == 1 and not args.all and args.out is None:
        summary = analyze(args.runs[0], progress=not args.quiet, **options)
        if args.format == "json":
            sys.stdout.write(summary_json(summary) + "\n")
        else:
            sys.stdout.write(format_report(summary))
        return 0
    summaries = reduce_bench_runs(args.runs, recursive=args.all, out=args.out, progress=not args.quiet, **options)
    if args.format == "json":
        doc = {"params": {"runs": args.runs, "all": args.all, "out": args.out, "options": options},
               "runs": summaries}
        sys.stdout.write(summary_json(doc) + "\n")
    else:
        for summary in summaries:
            sys.stdout.write(f"== {summary['params']['run']} -> {summary['out']}\n{format_report(summary)}")
    return 0


def add_run_options(p, *, config_metavar, out_default, simulate_help):
    """The options every acquisition command shares: ``--config``, ``--out``, ``--simulate``, ``--resume``."""
    p.add_argument("--config", required=True, metavar=config_metavar, help="configuration (TOML)")
    p.add_argument("--out", metavar="RUN", help=f"run directory (default {out_default})")
    p.add_argument("--simulate", action="store_true", help=simulate_help)
    p.add_argument("--resume", action="store_true", help="continue the run in --out where it stopped")


def register(sub):
    """Add ``hopperlab bench init|check|acquire|watch|analyze`` and the old names of four of them."""
    from hopperlab.acquisition import setupcli
    from hopperlab.cli import add_alias, add_group

    bench = add_group(sub, "bench", help="the bench: find and check its devices, run it, reduce a run")
    init, check = setupcli.register(bench)
    p = acquire = bench.add_parser(
        "acquire", help="run the bench: hammer strikes, pre-strike balance reads, audio",
        description="Fire the hammer every strike period, read the balance just before each strike, record "
                    "the microphone all along; write the run directory as it goes (DESIGN §3).")
    add_run_options(p, config_metavar="BENCH.toml", out_default="run-YYYYmmdd-HHMMSS",
                    simulate_help="run on the virtual bench (virtual devices on pseudo-terminals + hopper model)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no log echo")
    p.add_argument("--live", action="store_true",
                   help="live table on stderr (strike, τ, m, balance check, faults, next refill, warnings); "
                        "one line per strike when stderr is not a terminal")
    p.add_argument("--live-png", metavar="FILE",
                   help="live figure of m and τ per strike, replaced atomically at every strike")
    p.set_defaults(func=_acquire_main)

    p = bench.add_parser(
        "watch", help="follow a bench run from a second terminal: the live table and figure",
        description="Read a run directory as hopperlab bench acquire writes it (never the devices) and show "
                    "per strike τ (audio), m (balance), the balance check, faults, the next refill and warnings "
                    "(microphone hears nothing, balance drifting); until the session ends.")
    p.add_argument("run", metavar="RUN", help="the run directory")
    p.add_argument("--png", metavar="FILE", help="live figure of m and τ per strike, replaced atomically at every strike")
    p.add_argument("--once", action="store_true", help="read the run once, print the table on stdout and exit")
    p.add_argument("--format", choices=("text", "json"), default="text",
                   help="json: the state per strike on stdout at the end")
    p.add_argument("--interval", type=float, default=1.0, metavar="S", help="seconds between polls (default 1)")
    p.set_defaults(func=_watch_main)

    p = analyze = bench.add_parser(
        "analyze", help="raw bench data -> discharges.csv (+ summary)",
        description="Join strikes, audio flow durations and balance increments into discharges.csv; "
                    "check the audio/serial clock alignment on the strike transients.")
    p.add_argument("runs", nargs="+", metavar="RUN", help="run directory written by hopperlab bench acquire "
                                                         "(several: reprocess them all with the same settings)")
    p.add_argument("--all", action="store_true",
                   help="RUN is a directory of runs: reprocess every run below it (run.json + hammer.csv)")
    p.add_argument("--out", metavar="DIR",
                   help="write each run's discharges.csv and analysis.json (with a copy of its run.json) under DIR "
                        "instead of into the run; raw files are only read either way")
    p.add_argument("--format", choices=("text", "json"), default="text", help="summary format (stdout)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    from hopperlab.audio.bench_run import ATTACH_SPACING
    from hopperlab.audio.options import add_detection_options

    add_detection_options(p, attach_default=None,
                          attach_help="a flow starting this long [s] after a strike belongs to it (default 1, "
                                      f"capped at {ATTACH_SPACING:g} x the shortest strike spacing)")
    from hopperlab.output import add_force_option

    add_force_option(p)
    p.set_defaults(func=_analyze_main)

    for old, parser in (("init-bench", init), ("check", check), ("acquire", acquire), ("analyze", analyze)):
        add_alias(sub, old, parser)
