"""Subcommand ``hopperlab imaging hclog`` (DESIGN §4)."""

import sys

from hopperlab.imaging.distribution import BIN_WIDTH_D, bin_width_d_option
from hopperlab.output import add_force_option

__all__ = ["register"]


def register(sub):
    from hopperlab.cli import add_group

    h = add_group(sub, "imaging", help="side-view images of clogs -> arch height h_clog").add_parser(
        "hclog", help="arch height h_clog of each image and p(h_clog)",
        description="Per image: gray, 5x5 mean, threshold, fill holes, largest component, rays from the "
                    "calibration origin, rho_clog where <I(rho, theta)>_theta crosses 0.5, "
                    "h_clog = rho_clog - rho_orifice. A bad image gets an error entry; exit 2 only if "
                    "no image could be measured.")
    h.add_argument("inputs", nargs="+", metavar="IMG_OR_DIR", help="image files, directories or glob patterns")
    h.add_argument("--calibration", required=True, metavar="FILE", help="calibration JSON or TOML")
    h.add_argument("--format", choices=("csv", "json"), default="csv")
    h.add_argument("-o", "--output", metavar="FILE", help="write the result here instead of stdout")
    h.add_argument("--threshold", type=float, metavar="FRACTION",
                   help="fixed threshold as a fraction of full scale (default: Otsu)")
    h.add_argument("--invert", action="store_true", help="the packing is darker than the background")
    h.add_argument("--n-theta", type=int, default=181, help="number of rays (default 181)")
    h.add_argument("--rho-step-px", type=float, default=1.0, help="sample spacing along a ray [px] (default 1)")
    h.add_argument("--debug-dir", metavar="DIR", help="write the analysis panels of each image there")
    h.add_argument("--hist-csv", metavar="FILE", help="write the histogram p(h_clog) as CSV")
    h.add_argument("--hist-png", metavar="FILE", help="plot p(h_clog) to a PNG")
    h.add_argument("--bin-width-d", type=bin_width_d_option, default=BIN_WIDTH_D, help="histogram bin width [d] (default %(default)s)")
    h.add_argument("--group-by-dir", action="store_true",
                   help="one p(h_clog) per image directory (e.g. one per obstacle height), overlaid in the PNG")
    add_force_option(h)
    h.set_defaults(func=_hclog)


def _hclog(args):
    from hopperlab.errors import InputError
    from hopperlab.fileio import check_output_dir, check_outputs
    from hopperlab.imaging.batch import expand_inputs, hclog_batch
    from hopperlab.imaging.distribution import plot_histogram, write_histogram_csv
    from hopperlab.imaging.hclog import RESULT_KEYS
    from hopperlab.output import emit, json_text, records_csv

    images_in = [path for path, problem in expand_inputs(args.inputs) if problem is None]
    check_outputs([args.output, args.hist_csv, args.hist_png], inputs=[*images_in, args.calibration], force=args.force)
    if args.debug_dir:
        check_output_dir(args.debug_dir, inputs=[args.calibration], force=args.force)
    doc = hclog_batch(args.inputs, args.calibration, threshold=args.threshold, invert=args.invert,
                    n_theta=args.n_theta, rho_step_px=args.rho_step_px, debug_dir=args.debug_dir,
                    bin_width_d=args.bin_width_d, group_by_dir=args.group_by_dir, progress=True)
    images = doc["images"]
    failed = [r for r in images if r["error"] is not None]
    if doc["n_measured"] == 0:  # before any output is written; one line, not one per image
        raise InputError(f"no image could be measured ({len(images)} input(s) failed; first: "
                         f"{failed[0]['file']}: {failed[0]['error']})")
    emit(json_text(doc) if args.format == "json" else records_csv(images, RESULT_KEYS), args.output)
    histograms = doc.get("histograms", doc["histogram"])
    if args.hist_csv:
        write_histogram_csv(args.hist_csv, histograms)
    if args.hist_png:
        plot_histogram(args.hist_png, histograms)
    for r in failed:
        print(f"hopperlab: warning: {r['file']}: {r['error']} (left out)", file=sys.stderr)
    return 0
