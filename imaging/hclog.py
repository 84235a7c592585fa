"""Arch height h_clog of a clog from one side-view image (Supplement, "Image analysis").

gray -> 5x5 mean filter -> threshold (Otsu, or a fixed fraction of full scale,
optionally inverted) -> fill interior holes -> largest connected component ->
rays from the origin over θ -> ⟨I(ρ, θ)⟩_θ -> ρ_clog where it first rises through
0.5 (linear interpolation) -> h_clog = ρ_clog - ρ_orifice.

ρ_orifice comes from the calibration (distance from the origin to the orifice plane
along the vertical axis) or, when the calibration has no orifice, from the knee of
the profile (a flat line and a rising line fitted jointly). The rise starts where
the outermost rays (angle θ_outer) reach the orifice plane, so the knee radius times
cos θ_outer is the axial distance. Packing resting on the rim of the outlet starts
slightly above the plane, so the knee estimate tends to sit a little high.
"""

import contextlib
import math
import os
import sys

from typing import NamedTuple

import numpy as np

from hopperlab.errors import InputError
from hopperlab.imaging.rays import ray_grid, sample_rays

__all__ = [
    "MIN_HCLOG_D",
    "MIN_PACKED_ABOVE",
    "RESULT_KEYS",
    "read_image",
    "to_gray",
    "binarize",
    "packing_mask",
    "interface_crossing",
    "profile_knee",
    "measure_hclog",
    "measure_hclog_mask",
    "measure_hclog_stages",
]

RESULT_KEYS = ["file", "h_clog_d", "h_clog_px", "rho_clog_px", "rho_orifice_px", "threshold",
               "rho_orifice_source", "error"]

MEAN_FILTER_PX = 5
#: The lowest arch height an image can show [d]: the arch rests on the orifice's rim, its grains at
#: most half a grain below the orifice plane; an edge found lower is not a clog.
MIN_HCLOG_D = -0.5
#: The least mean ray intensity ⟨I(ρ, θ)⟩ beyond ρ_clog of a clog: above its arch the hopper is packed
#: (the samples and the virtual rig: 0.99), while the "edge" found in an image of noise has a sponge of
#: noise beyond it (uniform or Gaussian noise, 640x480: at most 0.53).
MIN_PACKED_ABOVE = 0.75


class Stages(NamedTuple):
    """Intermediate images of one analysis (for the debug panels)."""

    gray: np.ndarray
    binary: np.ndarray
    mask: np.ndarray
    grid: object
    samples: np.ndarray
    profile: np.ndarray


def read_image(path):
    """Decode an image file (PNG, JPEG, TIFF; 8- or 16-bit; gray or colour).

    Returns
    -------
    ndarray, shape (M, N) or (M, N, C), uint8 or uint16

    Raises
    ------
    InputError
        If the file is missing or cannot be decoded.
    """
    import cv2

    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise InputError(f"cannot read image ({exc.strerror or exc})") from None
    with _native_stderr() as said:
        try:
            image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        except cv2.error:
            image = None
    if image is None:
        why = said[0].splitlines()[0].strip() if said and said[0].strip() else ""
        raise InputError("not a readable PNG/JPEG/TIFF image" + (f" ({why})" if why else ""))
    return image


@contextlib.contextmanager
def _native_stderr():
    """Capture what C libraries (libpng, libjpeg) print on file descriptor 2 during the block, so a
    damaged image gives one error line that quotes them instead of their lines on the terminal.
    Yields a list that holds the captured text afterwards."""
    import tempfile

    said = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield said
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            said.append(tmp.read().decode("utf-8", "replace"))


def to_gray(image):
    """Gray version of ``image`` (OpenCV channel order BGR/BGRA for colour), same dtype.

    Parameters
    ----------
    image : ndarray, shape (M, N[, C]), uint8 or uint16
    """
    import cv2

    image = np.asarray(image)
    if image.dtype not in (np.uint8, np.uint16):
        raise InputError(f"unsupported pixel type {image.dtype} (expected 8- or 16-bit)")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] in (3, 4):
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    raise InputError(f"unsupported image shape {image.shape} (expected gray, BGR or BGRA)")


def _otsu(hist):
    """Otsu threshold (last background level) of a histogram.

    Levels between two occupied ones tie; the middle of the tied run is taken, so a
    two-level image is cut half-way between its levels.
    """
    p = hist / hist.sum()
    levels = np.arange(p.size, dtype=np.float64)
    omega = np.cumsum(p)
    mu = np.cumsum(p * levels)
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mu[-1] * omega - mu) ** 2 / (omega * (1.0 - omega))
    between[~np.isfinite(between)] = -1.0
    best = np.flatnonzero(between >= between.max() * (1.0 - 1e-9))
    gaps = np.flatnonzero(np.diff(best) > 1)
    last = best[gaps[0]] if gaps.size else best[-1]  # end of the first run of tied levels
    return int((best[0] + last) // 2)


def binarize(gray, threshold=None, *, invert=False):
    """5x5 mean filter then threshold.

    Parameters
    ----------
    gray : ndarray, shape (M, N), uint8 or uint16
    threshold : float or None
        Fraction of the pixel type's full scale (255 or 65535), 0 < threshold < 1;
        None: Otsu's threshold.
    invert : bool
        True when the packing is darker than the background.

    Returns
    -------
    binary : ndarray, shape (M, N), uint8
        255 on the packing side of the threshold, 0 elsewhere.
    threshold : float
        The threshold used, as a fraction of full scale.

    Raises
    ------
    InputError
        On a blank image (no contrast to threshold).
    """
    import cv2

    full = 255 if gray.dtype == np.uint8 else 65535
    smooth = cv2.blur(gray, (MEAN_FILTER_PX, MEAN_FILTER_PX))
    hist = cv2.calcHist([smooth], [0], None, [full + 1], [0, full + 1]).ravel()
    cdf = np.cumsum(hist) / hist.sum()
    # 10- or 12-bit cameras fill only part of a 16-bit range: judge contrast on the bits in use.
    in_use = max(256, 1 << int(np.flatnonzero(hist)[-1]).bit_length())
    spread = (np.searchsorted(cdf, 0.995) - np.searchsorted(cdf, 0.005)) / in_use
    if spread < 0.02:
        raise InputError(f"blank image (intensity spread {spread:.1%} of the range in use)")
    if threshold is None:
        level = _otsu(hist)
    else:
        if not 0 < threshold < 1:
            raise ValueError(f"threshold must be a fraction of full scale in (0, 1), got {threshold!r}")
        level = threshold * full
    binary = cv2.compare(smooth, float(level), cv2.CMP_LE if invert else cv2.CMP_GT)
    return binary, level / full


def packing_mask(binary):
    """Fill the interior holes of ``binary`` and keep its largest 8-connected component.

    Parameters
    ----------
    binary : ndarray, shape (M, N), uint8 (0 / nonzero)

    Returns
    -------
    ndarray, shape (M, N), uint8
        255 on the packing, 0 elsewhere (all zero if ``binary`` is empty).
    """
    import cv2

    padded = cv2.copyMakeBorder(binary, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    # Background connected to the border (through the padding) is not a hole.
    cv2.floodFill(padded, None, (0, 0), 128)
    filled = cv2.compare(padded[1:-1, 1:-1], 128, cv2.CMP_NE)
    try:  # 16-bit labels are faster; OpenCV refuses (rather than wraps) past 65535 components
        n, labels = cv2.connectedComponentsWithAlgorithm(filled, 8, cv2.CV_16U, cv2.CCL_SPAGHETTI)
    except cv2.error:
        n, labels = cv2.connectedComponentsWithAlgorithm(filled, 8, cv2.CV_32S, cv2.CCL_SPAGHETTI)
    if n < 2:
        return filled
    if labels.dtype == np.uint16:
        # Candidate from a 1-in-16 sample; accepted only if it holds at least half of all
        # foreground pixels (then no other component can be larger), else count exactly.
        sample = np.ascontiguousarray(labels[::4, ::4])
        counts = cv2.calcHist([sample], [0], None, [n], [0, n]).ravel()
        candidate = 1 + int(np.argmax(counts[1:]))
        mask = cv2.compare(labels, candidate, cv2.CMP_EQ)
        if 2 * cv2.countNonZero(mask) >= cv2.countNonZero(filled):
            return mask
    areas = np.bincount(labels.ravel(), minlength=n)
    return cv2.compare(labels, 1 + int(np.argmax(areas[1:])), cv2.CMP_EQ)


def interface_crossing(rho_px, profile, level=0.5):
    """ρ where ``profile`` first rises through ``level``, linearly interpolated.

    Returns
    -------
    float

    Raises
    ------
    InputError
        If the profile never reaches ``level``, or starts above it.
    """
    above = np.flatnonzero(profile >= level)
    if above.size == 0:
        raise InputError(f"no packing found along the rays (mean ray intensity peaks at {profile.max():.2f} < {level}"
                         f" over rho {rho_px[0]:.0f}..{rho_px[-1]:.0f} px)")
    i = int(above[0])
    if i == 0:
        raise InputError("packing covers the rays from their first sample: the interface is below the visible"
                         " rays (check origin_px / theta_deg / roi)")
    p0, p1 = profile[i - 1], profile[i]
    return float(rho_px[i - 1] + (level - p0) / (p1 - p0) * (rho_px[i] - rho_px[i - 1]))


def profile_knee(rho_px, profile, stop_px):
    """Onset of the rise of ``profile`` before ``stop_px``: best flat-then-linear (hinge) fit.

    Fits ``y = c`` for ρ < k and ``y = c + s (ρ - k)`` for ρ >= k to the samples with
    ρ <= ``stop_px`` and returns the k [px] with the least squared error.
    """
    sel = rho_px <= stop_px
    x, y = rho_px[sel].astype(np.float64), profile[sel].astype(np.float64)
    if x.size < 4:
        raise InputError("cannot locate the orifice plane: the profile rises within 3 samples of the first ray"
                         " sample (give orifice_center_px in the calibration)")

    def suffix(a):
        return np.cumsum(a[::-1])[::-1]

    n_all, sy, syy = x.size, y.sum(), (y * y).sum()
    cnt, r1, r2 = suffix(np.ones_like(x)), suffix(x), suffix(x * x)
    ry, rxy = suffix(y), suffix(x * y)
    k = x[1:-2]
    cnt, r1, r2, ry, rxy = (a[1:-2] for a in (cnt, r1, r2, ry, rxy))
    su = r1 - k * cnt
    suu = r2 - 2 * k * r1 + k * k * cnt
    suy = rxy - k * ry
    det = n_all * suu - su * su
    c = (suu * sy - su * suy) / det
    s = (n_all * suy - su * sy) / det
    sse = syy - c * sy - s * suy
    return float(k[int(np.argmin(sse))])


def measure_hclog_stages(gray, calibration, *, threshold=None, invert=False, n_theta=181, rho_step_px=1.0,
                         binary=None):
    """Run the whole pipeline on a gray image; return (result dict, :class:`Stages`).

    ``binary`` (a 0/255 mask) skips the filter and the threshold: the method on a given mask.
    """
    calibration.check_image(gray.shape)
    grid = ray_grid(calibration, gray.shape, int(n_theta), float(rho_step_px))
    x0, y0, w, h = grid.region
    gray = gray[y0:y0 + h, x0:x0 + w]
    if binary is None:
        binary, thr = binarize(gray, threshold, invert=invert)
    else:
        binary, thr = binary[y0:y0 + h, x0:x0 + w], None
    mask = packing_mask(binary)
    samples = sample_rays(mask, grid)
    profile = samples.mean(axis=1) / 255.0
    stages = Stages(gray, binary, mask, grid, samples, profile)
    try:
        rho_clog = interface_crossing(grid.rho_px, profile)
        rho_orifice = calibration.rho_orifice_px
        source = "calibration"
        if rho_orifice is None:
            # The rise starts where the outermost rays cross the orifice plane, at
            # rho_orifice / cos(theta_outer) from the origin.
            outer = math.radians(max(abs(t) for t in calibration.theta_deg))
            rho_orifice = profile_knee(grid.rho_px, profile, rho_clog) * math.cos(outer)
            source = "knee"
    except InputError as exc:
        exc.stages, exc.threshold = stages, thr  # for the debug panels of a failed image
        raise
    h_px = rho_clog - rho_orifice
    if h_px / calibration.px_per_d < MIN_HCLOG_D:
        exc = InputError(f"the packing's edge lies {-h_px / calibration.px_per_d:.2f} d below the orifice plane: "
                         "not a clog (an image of noise, or a calibration that does not fit this image)")
        exc.stages, exc.threshold = stages, thr
        raise exc
    packed = float(profile[grid.rho_px >= rho_clog].mean())
    if packed < MIN_PACKED_ABOVE:
        exc = InputError(f"no packing above the edge at {h_px / calibration.px_per_d:.2f} d (mean ray intensity "
                         f"beyond it {packed:.2f} < {MIN_PACKED_ABOVE}): not a clog (an image of noise?)")
        exc.stages, exc.threshold = stages, thr
        raise exc
    result = {
        "file": None,
        "h_clog_d": h_px / calibration.px_per_d,
        "h_clog_px": h_px,
        "rho_clog_px": rho_clog,
        "rho_orifice_px": float(rho_orifice),
        "threshold": thr,
        "rho_orifice_source": source,
        "error": None,
    }
    return result, stages


def measure_hclog(image, calibration, **options):
    """Arch height of the clog in one side-view image.

    Parameters
    ----------
    image : ndarray, shape (M, N[, C]), uint8 or uint16
        Decoded image (colour in OpenCV BGR order).
    calibration : Calibration
    **options
        ``threshold`` (fraction of full scale, default Otsu), ``invert`` (bool),
        ``n_theta`` (number of rays, default 181), ``rho_step_px`` (default 1).

    Returns
    -------
    dict
        ``file`` (None), ``h_clog_d`` [d], ``h_clog_px``, ``rho_clog_px``,
        ``rho_orifice_px`` [px], ``threshold`` (fraction of full scale),
        ``rho_orifice_source`` ("calibration" or "knee"), ``error`` (None).

    Raises
    ------
    InputError
        Blank image, calibration outside the image, no packing found.
    """
    return measure_hclog_stages(to_gray(image), calibration, **options)[0]


def measure_hclog_mask(mask, calibration, **options):
    """The same method applied to a given binary packing mask (no filter, no threshold).

    Parameters
    ----------
    mask : ndarray, shape (M, N), bool or uint8 (nonzero = packing)
    """
    mask = np.asarray(mask)
    binary = np.where(mask != 0, 255, 0).astype(np.uint8)
    return measure_hclog_stages(binary, calibration, binary=binary, **options)[0]
