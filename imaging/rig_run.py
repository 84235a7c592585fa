"""An imaging-rig run -> h_clog per image, ⟨h_clog⟩ and p(h_clog) per obstacle height (paper Fig. 5b).

>>> doc = rig_hclog("runs/rig_D0.5")                       # doctest: +SKIP
>>> [(h["obstacle_height_d"], round(h["mean_h_clog_d"], 2)) for h in doc["heights"]]  # doctest: +SKIP
[(1.0, 1.41), (2.5, 2.2), (4.5, 0.31)]

The images are measured by :func:`hopperlab.imaging.batch.hclog_batch` (the same code as
``hopperlab imaging hclog``) with the run's ``calibration.json``; only rows of
``images.csv`` with status ``ok`` are used.  ⟨h_clog⟩ carries a Student-t confidence
interval over the images of its height. The rig's reduction lives here, beside the imaging method;
the tables it reads and writes are those of :mod:`hopperlab.rundir.rigtables`.
"""

import math
from pathlib import Path

from hopperlab.analysis.arches import ZONE_D
from hopperlab.errors import InputError
from hopperlab.imaging.distribution import BIN_WIDTH_D, check_bin_width_d

__all__ = ["rig_hclog"]


def _mean_ci(values, confidence):
    from scipy import stats

    n = len(values)
    if n == 0:
        return None, None, None, None
    mean = sum(values) / n
    if n == 1:
        return mean, None, None, None
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    half = stats.t.ppf(0.5 + confidence / 2, n - 1) * std / math.sqrt(n)
    return mean, mean - half, mean + half, std


def rig_hclog(run_dir, *, bin_width_d=BIN_WIDTH_D, confidence=0.95, orifice_cut_d=ZONE_D, progress=False, **options):
    """Measure every image of an imaging-rig run and summarise it per obstacle height.

    Parameters
    ----------
    run_dir : path-like
        Directory written by ``hopperlab rig acquire``.
    bin_width_d : float
        Bin width of p(h_clog) [d].
    confidence : float
        Level of the interval on ⟨h_clog⟩.
    orifice_cut_d : float
        ``p_at_orifice`` is the fraction of arches lower than this [d].
    progress : bool
    **options
        ``threshold``, ``invert``, ``n_theta``, ``rho_step_px`` of the pipeline.

    Returns
    -------
    dict
        ``params``, ``images`` (:data:`~hopperlab.rundir.rigtables.HCLOG_IMAGE_COLUMNS`), ``heights``
        (:data:`~hopperlab.rundir.rigtables.HCLOG_HEIGHT_COLUMNS`, one per height in the run's order;
        ``imaging_tip_height_d`` is where the tip was while imaged, h + δh), ``histograms``
        (:data:`~hopperlab.rundir.rigtables.PHIST_COLUMNS` rows); written by
        :func:`~hopperlab.rundir.rigtables.write_hclog_tables`.
    """
    from hopperlab.imaging.batch import hclog_batch
    from hopperlab.imaging.distribution import hclog_histogram
    from hopperlab.rundir.rigtables import read_image_rows

    run = Path(run_dir)
    if not 0 < confidence < 1:
        raise InputError(f"confidence must be in (0, 1), got {confidence!r}")
    check_bin_width_d(bin_width_d, "--bin-width-d")
    table = read_image_rows(run, need_header=True)
    rows = [r for r in table if r["status"] == "ok"]
    if not rows:
        raise InputError(f"{run / 'images.csv'}: no image taken (" + (
            f"{len(table)} row(s), none with status ok)" if table else "a header, no row)"))
    files = [str(run / r["file"]) for r in rows]
    doc = hclog_batch(files, run / "calibration.json", bin_width_d=bin_width_d, progress=progress, **options)
    images = []
    for r, m in zip(rows, doc["images"]):
        images.append({"file": r["file"], "obstacle_height_d": float(r["obstacle_height_d"]), "image": int(r["image"]),
                       "stage_um": float(r["stage_um"]), "tip_height_d": float(r["tip_height_d"]),
                       "h_clog_d": m["h_clog_d"], "error": m["error"]})
    if all(im["error"] is not None for im in images):
        raise InputError(f"{run}: no image could be measured (first: {images[0]['file']}: {images[0]['error']})")
    heights, hists = [], []
    for h in dict.fromkeys(im["obstacle_height_d"] for im in images):
        mine = [im for im in images if im["obstacle_height_d"] == h]
        values = [im["h_clog_d"] for im in mine if im["error"] is None]
        mean, lo, hi, std = _mean_ci(values, confidence)
        hist = hclog_histogram(values, bin_width_d)
        heights.append({"obstacle_height_d": h,
                        "imaging_tip_height_d": sum(im["tip_height_d"] for im in mine) / len(mine),
                        "n_images": len(mine), "n_measured": len(values),
                        "mean_h_clog_d": mean, "ci_low_d": lo, "ci_high_d": hi, "ci_level": confidence, "std_d": std,
                        "median_d": hist["median_d"],
                        "p_at_orifice": (sum(v < orifice_cut_d for v in values) / len(values)) if values else None})
        hists.extend({"obstacle_height_d": h, **b} for b in hist["bins"])
    params = {"run": str(run), "bin_width_d": bin_width_d, "confidence": confidence, "orifice_cut_d": orifice_cut_d,
              "pipeline": doc["params"]}
    return {"params": params, "images": images, "heights": heights, "histograms": hists}
