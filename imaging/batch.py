"""Measure h_clog over many image files; a bad image becomes an error entry, the batch goes on."""

import glob
from pathlib import Path

from hopperlab.errors import InputError
from hopperlab.imaging.distribution import BIN_WIDTH_D, check_bin_width_d
from hopperlab.imaging.hclog import MEAN_FILTER_PX, RESULT_KEYS, measure_hclog_stages, read_image, to_gray

__all__ = ["IMAGE_SUFFIXES", "MAX_N_THETA", "MIN_RHO_STEP_PX", "expand_inputs", "measure_files", "error_entry",
           "hclog_batch"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
#: Bounds of the ray sampling: more rays than 0.05 degree apart, or samples closer than a tenth of
#: a pixel, add nothing (the profiles are bilinear) and only cost memory (rays x samples floats).
MAX_N_THETA = 3601
MIN_RHO_STEP_PX = 0.1


def error_entry(file, message):
    """A per-image result carrying only ``file`` and ``error``."""
    entry = dict.fromkeys(RESULT_KEYS)
    entry.update(file=str(file), error=message)
    return entry


def expand_inputs(items):
    """Turn files, directories and glob patterns into a list of image paths.

    Directories contribute their image files (by suffix, sorted, not recursive).

    Returns
    -------
    list of (str, str or None)
        Each path with None, or an input that gave no image with the reason.
    """
    out = []
    for item in items:
        item = str(item)
        p = Path(item)
        if p.is_dir():
            found = sorted(str(f) for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
            out.extend([(f, None) for f in found] or [(item, "directory holds no PNG/JPEG/TIFF image")])
        elif p.exists():
            out.append((item, None))
        elif glob.has_magic(item):
            found = sorted(f for f in glob.glob(item) if Path(f).is_file())
            out.extend([(f, None) for f in found] or [(item, "pattern matches no file")])
        else:
            out.append((item, "no such file"))
    return out


def measure_files(items, calibration, *, debug_dir=None, progress=False, **options):
    """Measure every image given by ``items`` (see :func:`expand_inputs`).

    Parameters
    ----------
    items : iterable of path-like or str
    calibration : Calibration
    debug_dir : path-like, optional
        Write the debug panels of each image there as ``<stem>_hclog.png`` (also for an
        image that failed after its rays were sampled, e.g. "no packing found").
    progress : bool
        Show progress on stderr (:func:`hopperlab.progress.progress`).
    **options
        Passed to :func:`hopperlab.imaging.hclog.measure_hclog_stages`.

    Returns
    -------
    list of dict
        One entry per image with the keys of ``RESULT_KEYS``; failed images have
        ``error`` set and the measurements None.
    """
    from hopperlab.progress import track

    results = []
    for path, problem in track(expand_inputs(items), desc="hclog", unit="img", enabled=progress):
        if problem is not None:
            results.append(error_entry(path, problem))
            continue
        try:
            result, stages = measure_hclog_stages(to_gray(read_image(path)), calibration, **options)
            result["file"] = path
        except InputError as exc:
            result, stages = error_entry(path, str(exc)), getattr(exc, "stages", None)
            result["threshold"] = getattr(exc, "threshold", None)
        results.append(result)
        if debug_dir is not None and stages is not None:
            from hopperlab.imaging.debug import plot_debug_panels

            plot_debug_panels(Path(debug_dir) / f"{Path(path).stem}_hclog.png", result, stages, calibration,
                              title=Path(path).name)
    return results


def hclog_batch(inputs, calibration_path, *, threshold=None, invert=False, n_theta=181, rho_step_px=1.0,
                debug_dir=None, bin_width_d=BIN_WIDTH_D, group_by_dir=False, progress=False):
    """Measure all ``inputs``; return the JSON-ready document (``params``, ``images``, ``histogram``).

    What ``hopperlab imaging hclog`` prints and the rig reduction (:mod:`hopperlab.imaging.rig_run`)
    summarises: :func:`measure_files` with the calibration loaded and the options checked, and
    p(h_clog) over the images measured.

    With ``group_by_dir`` the images also get a ``group`` (their directory) and the document
    ``histograms``, one histogram per group (with its ``group``).

    Raises
    ------
    InputError, ConfigError
        Bad calibration or option values.
    """
    from hopperlab.imaging.calibration import load_calibration
    from hopperlab.imaging.distribution import hclog_histogram

    if threshold is not None and not 0 < threshold < 1:
        raise InputError(f"--threshold must be a fraction of full scale in (0, 1), got {threshold!r}")
    if not 2 <= n_theta <= MAX_N_THETA:
        raise InputError(f"--n-theta must be in 2..{MAX_N_THETA}, got {n_theta}")
    if not rho_step_px >= MIN_RHO_STEP_PX:
        raise InputError(f"--rho-step-px must be >= {MIN_RHO_STEP_PX} px (finer adds nothing to bilinear "
                         f"sampling and only costs memory), got {rho_step_px}")
    check_bin_width_d(bin_width_d, "--bin-width-d")
    calibration = load_calibration(calibration_path)
    images = measure_files(inputs, calibration, debug_dir=debug_dir, progress=progress, threshold=threshold,
                           invert=invert, n_theta=n_theta, rho_step_px=rho_step_px)
    histogram = hclog_histogram([r["h_clog_d"] for r in images if r["error"] is None], bin_width_d)
    extra = {}
    if group_by_dir:
        for r in images:
            r["group"] = str(Path(r["file"]).parent)
        groups = dict.fromkeys(r["group"] for r in images)
        extra["histograms"] = [{"group": g, **hclog_histogram(
            [r["h_clog_d"] for r in images if r["group"] == g and r["error"] is None], bin_width_d)} for g in groups]
    params = {"inputs": [str(i) for i in inputs], "calibration_file": str(calibration_path),
              "calibration": calibration.to_dict(), "threshold": threshold if threshold is not None else "otsu",
              "invert": invert, "n_theta": n_theta, "rho_step_px": rho_step_px, "bin_width_d": bin_width_d,
              "group_by_dir": group_by_dir, "mean_filter_px": MEAN_FILTER_PX}
    n_ok = sum(r["error"] is None for r in images)
    return {"params": params, "n_images": len(images), "n_measured": n_ok, "images": images,
            "histogram": histogram, **extra}
