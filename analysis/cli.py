"""Subcommands ``summarize`` and ``compare`` (DESIGN §4)."""

import sys

__all__ = ["register"]


def register(sub):
    from hopperlab.output import add_force_option

    p = sub.add_parser("summarize", help="per-run <m>, <tau> with CIs, Q, exponential check",
                       description="Statistics of each run directory's discharges.csv.")
    p.add_argument("runs", nargs="+", metavar="RUN", help="run directories")
    p.add_argument("--format", choices=("table", "json"), default="table")
    p.add_argument("--confidence", type=float, default=0.95, help="confidence level of intervals (default 0.95)")
    p.set_defaults(func=_summarize)

    p = sub.add_parser("compare", help="normalised scan, h_pk and the paper's figures",
                       description="Normalise runs by a reference (no obstacle) along a parameter; write "
                                   "scan.csv, peaks.csv, scan.json and PNG figures into --out.")
    p.add_argument("runs", nargs="+", metavar="RUN")
    p.add_argument("--reference", action="append", default=[], metavar="RUN",
                   help="run without obstacle (repeat: one per group). Each run is normalised by the reference that "
                        "agrees with it in everything but the obstacle; runs without obstacle among RUN are "
                        "candidates too. With --reference a run that none matches uses the closest given one, "
                        "with a warning; without, it is an error")
    p.add_argument("--by", default="obstacle_height_d", help="scan parameter (default obstacle_height_d)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--bootstrap", type=int, default=300, help="bootstrap resamples for h_pk (default 300)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--confidence", type=float, default=0.95, help="level of every interval (default 0.95)")
    p.add_argument("--arches", action="append", default=[], metavar="RIG_RUN",
                   help="imaging-rig run reduced by 'hopperlab rig hclog' (repeat): adds Fig. 5b")
    p.add_argument("--beverloo", metavar="LOG",
                   help="saved output of 'python bench/sim.py beverloo': adds the twin's Beverloo figure")
    add_force_option(p)
    p.set_defaults(func=_compare)


def _check_confidence(level):
    from hopperlab.errors import InputError

    if not 0 < level < 1:
        raise InputError(f"--confidence must be between 0 and 1, got {level}")


def _summarize(args):
    from hopperlab.analysis.compare import format_summary_table, summarize_runs, summary_json

    _check_confidence(args.confidence)
    summaries = summarize_runs(args.runs, args.confidence)
    if args.format == "json":
        sys.stdout.write(summary_json(summaries, args.confidence) + "\n")
    else:
        sys.stdout.write(format_summary_table(summaries, args.confidence))
    return 0


def _compare(args):
    from hopperlab.analysis.compare import compare_runs
    from hopperlab.analysis.scan import MAX_BOOTSTRAP, MIN_BOOTSTRAP, describe_peak
    from hopperlab.errors import InputError

    from hopperlab.fileio import check_output_dir

    if args.bootstrap < MIN_BOOTSTRAP:
        raise InputError(f"--bootstrap must be >= {MIN_BOOTSTRAP} (h_pk's error and whether a peak is resolved "
                         f"come from the resamples), got {args.bootstrap}")
    if args.bootstrap > MAX_BOOTSTRAP:
        raise InputError(f"--bootstrap must be <= {MAX_BOOTSTRAP} (more resamples change h_pk's error by less "
                         f"than 0.2 % and only cost time), got {args.bootstrap}")
    if args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    _check_confidence(args.confidence)
    check_output_dir(args.out, inputs=[*args.runs, *args.reference, *args.arches, args.beverloo], force=args.force)
    result = compare_runs(args.runs, args.reference, args.by, args.out, n_boot=args.bootstrap, seed=args.seed,
                          arch_paths=args.arches, beverloo_log=args.beverloo, confidence=args.confidence)
    peaks = result["peaks"]
    for _, p in peaks.iterrows():
        print(f"{p['group']} {p['quantity']}: {describe_peak(p)}", file=sys.stderr)
    print(f"wrote {result['report']} ({len(result['figures'])} figures)", file=sys.stderr)
    return 0
