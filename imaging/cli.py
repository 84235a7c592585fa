"""Subcommand ``hopperlab imaging hclog`` (DESIGN §4)."""

import sys

from hopperlab.imaging.distribution import BIN_WIDTH_D

__all__ = ["register", "run_hclog"]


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
    h.add_argument("--bin-width-d", type=float, default=BIN_WIDTH_D, help="histogram bin width [d] (default %(default)s)")
    h.add_argument("--group-by-dir", action="store_true",
                   help="one p(h_clog) per image directory (e.g. one per obstacle height), overlaid in the PNG")
    h.set_defaults(func=_hclog)


def run_hclog(inputs, calibration_path, *, threshold=None, invert=False, n_theta=181, rho_step_px=1.0,
              debug_dir=None, bin_width_d=BIN_WIDTH_D, group_by_dir=False, progress=False):
    """Measure all ``inputs``; return the JSON-ready document (``params``, ``images``, ``histogram``).

    With ``group_by_dir`` the images also get a ``group`` (their directory) and the document
    ``histograms``, one histogram per group (with its ``group``).

    Raises
    ------
    InputError, ConfigError
        Bad calibration or option values.
    """
    from hopperlab.errors import InputError
    from hopperlab.imaging.batch import measure_files
    from hopperlab.imaging.calibration import load_calibration
    from hopperlab.imaging.distribution import hclog_histogram

    if threshold is not None and not 0 < threshold < 1:
        raise InputError(f"--threshold must be a fraction of full scale in (0, 1), got {threshold!r}")
    if n_theta < 2:
        raise InputError(f"--n-theta must be >= 2, got {n_theta}")
    if not rho_step_px > 0:
        raise InputError(f"--rho-step-px must be > 0, got {rho_step_px}")
    if not bin_width_d > 0:
        raise InputError(f"--bin-width-d must be > 0, got {bin_width_d}")
    calibration = load_calibration(calibration_path)
    images = measure_files(inputs, calibration, debug_dir=debug_dir, progress=progress, threshold=threshold,
                           invert=invert, n_theta=n_theta, rho_step_px=rho_step_px)
    histogram = hclog_histogram([r["h_clog_d"] for r in images if r["error"] is None], bin_width_d)
    extra = {}
    if group_by_dir:
        from pathlib import Path

        for r in images:
            r["group"] = str(Path(r["file"]).parent)
        groups = dict.fromkeys(r["group"] for r in images)
        extra["histograms"] = [{"group": g, **hclog_histogram(
            [r["h_clog_d"] for r in images if r["group"] == g and r["error"] is None], bin_width_d)} for g in groups]
    params = {"inputs": [str(i) for i in inputs], "calibration_file": str(calibration_path),
              "calibration": calibration.to_dict(), "threshold": threshold if threshold is not None else "otsu",
              "invert": invert, "n_theta": n_theta, "rho_step_px": rho_step_px, "bin_width_d": bin_width_d,
              "group_by_dir": group_by_dir, "mean_filter_px": 5}
    n_ok = sum(r["error"] is None for r in images)
    return {"params": params, "n_images": len(images), "n_measured": n_ok, "images": images,
            "histogram": histogram, **extra}


def _hclog(args):
    from hopperlab.errors import InputError
    from hopperlab.imaging.distribution import plot_histogram, write_histogram_csv
    from hopperlab.imaging.hclog import RESULT_KEYS
    from hopperlab.output import emit, json_text, records_csv

    doc = run_hclog(args.inputs, args.calibration, threshold=args.threshold, invert=args.invert,
                    n_theta=args.n_theta, rho_step_px=args.rho_step_px, debug_dir=args.debug_dir,
                    bin_width_d=args.bin_width_d, group_by_dir=args.group_by_dir, progress=True)
    images = doc["images"]
    emit(json_text(doc) if args.format == "json" else records_csv(images, RESULT_KEYS), args.output)
    histograms = doc.get("histograms", doc["histogram"])
    if args.hist_csv:
        write_histogram_csv(args.hist_csv, histograms)
    if args.hist_png:
        plot_histogram(args.hist_png, histograms)
    failed = [r for r in images if r["error"] is not None]
    for r in failed:
        print(f"hopperlab: {r['file']}: {r['error']}", file=sys.stderr)
    if doc["n_measured"] == 0:
        raise InputError(f"no image could be measured ({len(images)} input(s) failed; first: "
                         f"{failed[0]['file']}: {failed[0]['error']})")
    return 0
