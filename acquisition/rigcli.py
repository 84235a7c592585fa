"""``hopperlab rig acquire`` (the imaging rig) and ``hopperlab rig hclog`` (its reduction); docs/decisions/0018."""

import sys
from pathlib import Path

from hopperlab.imaging.distribution import BIN_WIDTH_D, bin_width_d_option
from hopperlab.output import add_force_option

__all__ = ["register"]


def register(sub):
    """Add ``hopperlab rig acquire|hclog`` and their old names ``acquire-images`` and ``rig-hclog``."""
    from hopperlab.acquisition.cli import add_run_options
    from hopperlab.cli import add_alias, add_group

    rig = add_group(sub, "rig", help="the imaging rig: images of clogs at each obstacle height, their h_clog")
    p = rig.add_parser(
        "acquire", help="stage + camera: images of clogs at each obstacle height",
        description="For each height in [run] heights_d: move the rod there, then images_per_height times: "
                    "lift it by delta_h_mm, rest rest_s, discard frames, take a lossless PNG, lower it. "
                    "Every image and row is on disk when taken; --resume continues an interrupted run.")
    add_run_options(p, config_metavar="RIG_TOML", out_default="rig_<UTC time>",
                    simulate_help="run on the virtual rig (virtual stage on a pty, rendered camera) instead of "
                                  "hardware")
    p.set_defaults(func=_acquire)

    r = rig.add_parser(
        "hclog", help="rig run -> h_clog per image, <h_clog> and p(h_clog) per height",
        description="Measure every image of a 'rig acquire' run with the run's calibration.json and write "
                    "hclog_images.csv, hclog_by_height.csv (<h_clog> with a t interval; Fig. 5b) and "
                    "p_hclog_by_height.csv into --out (default: the run directory).")
    r.add_argument("run", metavar="RUN")
    r.add_argument("--out", metavar="DIR", help="where to write the CSVs (default: RUN)")
    r.add_argument("--bin-width-d", type=bin_width_d_option, default=BIN_WIDTH_D, help="p(h_clog) bin width [d] (default %(default)s)")
    r.add_argument("--confidence", type=float, default=0.95, help="level of the <h_clog> interval (default 0.95)")
    r.add_argument("--format", choices=("csv", "json"), default="csv",
                   help="stdout: the per-height table as CSV, or the whole document as JSON")
    add_force_option(r)
    r.set_defaults(func=_rig_hclog)
    add_alias(sub, "acquire-images", p)
    add_alias(sub, "rig-hclog", r)


def _acquire(args):
    from datetime import datetime, timezone

    from hopperlab.acquisition.cli import run_dir_arg
    from hopperlab.acquisition.rig import acquire_images
    from hopperlab.acquisition.rigconfig import load_rig_config

    out = run_dir_arg(args.out, args.resume, lambda: f"rig_{datetime.now(timezone.utc).strftime('%Y%m%dT%H%M%SZ')}")
    cfg = load_rig_config(args.config)
    if args.simulate:
        from hopperlab.acquisition.virtual_rig import run_virtual_rig

        summary = run_virtual_rig(cfg, out, resume=args.resume, progress=True)
    else:
        summary = acquire_images(cfg, out, resume=args.resume, progress=True)
    print(f"{summary['run_dir']}: {summary['status']}, "
          f"{sum(summary['images'].values())} image(s) over {len(summary['images'])} height(s)")
    return 0


def _rig_hclog(args):
    from hopperlab.imaging.rig_run import rig_hclog
    from hopperlab.output import json_text, records_csv
    from hopperlab.rundir.rigtables import HCLOG_HEIGHT_COLUMNS, write_hclog_tables

    from hopperlab.fileio import check_output_dir

    if args.out is not None:  # RUN itself, the default, holds this command's own tables: replaced on a re-run
        check_output_dir(args.out, inputs=[Path(args.run) / "images"], force=args.force)
    doc = rig_hclog(args.run, bin_width_d=args.bin_width_d, confidence=args.confidence, progress=True)
    write_hclog_tables(doc, args.out or args.run)
    sys.stdout.write(json_text(doc) if args.format == "json" else records_csv(doc["heights"], HCLOG_HEIGHT_COLUMNS))
    for im in doc["images"]:
        if im["error"] is not None:
            print(f"hopperlab: {im['file']}: {im['error']}", file=sys.stderr)
    return 0
