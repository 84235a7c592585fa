"""Camera calibration of a side view of the hopper outlet (JSON or TOML file).

Keys (lengths in pixels carry ``_px``, in grain diameters ``_d``; image x to the
right, image y pointing down):

=====================  ==============================================================
px_per_d               pixels per grain diameter, or ``px_per_mm`` + ``diameter_mm``
orifice_center_px      [x, y] centre of the outlet opening (the orifice plane's centre)
orifice_diameter_d     outlet diameter a in grain diameters
cone_half_angle_deg    half-angle of the funnel from the vertical (default: the hopper's, 30)
origin_px              [x, y] ray origin (default: the cone's virtual apex below the
                       orifice, ``(a/2) / tan(half-angle)`` below its centre)
theta_deg              [min, max] ray angles from the upward vertical, positive to the
                       right (default ±(half-angle - 5))
roi                    optional [x, y, width, height]: only this part of the image is analysed
image_size_px          optional [width, height] of the images it was made on: an image of
                       another size is refused (its pixels would not be these)
notes                  optional free text, ignored
=====================  ==============================================================

``orifice_center_px`` may be left out when ``origin_px`` is given: the orifice
plane is then detected as the knee of the ray profile.
"""

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

from hopperlab.analysis.geometry import CONE_HALF_ANGLE_DEG
from hopperlab.errors import ConfigError
from hopperlab.fileio import parse_toml, read_text

__all__ = ["Calibration", "load_calibration", "calibration_from_dict"]

_KEYS = {
    "px_per_d", "px_per_mm", "diameter_mm", "orifice_center_px", "orifice_diameter_d",
    "cone_half_angle_deg", "origin_px", "theta_deg", "roi", "image_size_px", "notes",
}


@dataclass(frozen=True)
class Calibration:
    """Geometry of one camera view; see the module docstring for the meaning of each field.

    Attributes
    ----------
    px_per_d : float
        Image scale [px per grain diameter].
    origin_px : tuple of float
        Ray origin (x, y) [px].
    theta_deg : tuple of float
        Ray angle range (min, max) from the upward vertical [deg].
    orifice_center_px : tuple of float or None
        Centre of the orifice plane (x, y) [px]; None when it is to be detected.
    orifice_diameter_d : float or None
        Outlet diameter [d].
    cone_half_angle_deg : float
        Funnel half-angle from the vertical [deg].
    roi : tuple of int or None
        (x, y, width, height) [px] of the analysed part of the image.
    source : str
        Where the calibration came from (file name), for messages.
    """

    px_per_d: float
    origin_px: tuple
    theta_deg: tuple
    orifice_center_px: tuple = None
    orifice_diameter_d: float = None
    cone_half_angle_deg: float = CONE_HALF_ANGLE_DEG
    roi: tuple = None
    source: str = "<calibration>"
    image_size_px: tuple = None

    def check_image(self, shape, where="image"):
        """Refuse an image (numpy ``shape``) of another size than the calibration's own, when known."""
        from hopperlab.errors import InputError

        if self.image_size_px is not None and (shape[1], shape[0]) != tuple(self.image_size_px):
            raise InputError(f"{where}: {shape[1]}x{shape[0]} px, but the calibration {self.source} was made on "
                             f"{self.image_size_px[0]}x{self.image_size_px[1]} px images: its pixels are not these")

    @property
    def rho_orifice_px(self):
        """Distance [px] from the origin to the orifice plane along the vertical axis, or None."""
        if self.orifice_center_px is None:
            return None
        return self.origin_px[1] - self.orifice_center_px[1]

    def to_dict(self):
        """Plain dictionary (for the ``params`` of JSON outputs)."""
        d = asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


def load_calibration(path):
    """Read a calibration file (``.json`` or ``.toml``).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    Calibration

    Raises
    ------
    ConfigError
        Naming the file and the offending key.
    """
    path = Path(path)
    text = read_text(path, "a UTF-8 calibration file", noun="calibration file", error=ConfigError)
    if path.suffix.lower() == ".toml":
        data = parse_toml(text, path, ConfigError)
    else:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}: not valid JSON ({exc})") from None
    return calibration_from_dict(data, source=str(path))


def _number(data, key, where, *, positive=True):
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where}: '{key}' must be a number, got {value!r}")
    if positive and value <= 0:
        raise ConfigError(f"{where}: '{key}' must be > 0, got {value!r}")
    return float(value)


def _pair(data, key, where):
    value = data[key]
    if (not isinstance(value, (list, tuple)) or len(value) != 2
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in value)):
        raise ConfigError(f"{where}: '{key}' must be a pair of numbers [x, y], got {value!r}")
    return (float(value[0]), float(value[1]))


def calibration_from_dict(data, source="<calibration>"):
    """Build and validate a :class:`Calibration` from a mapping with the file's keys.

    Parameters
    ----------
    data : mapping
    source : str
        Name used in error messages.
    """
    where = source
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected an object/table of calibration keys")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))} (known: {', '.join(sorted(_KEYS))})")

    if "px_per_d" in data:
        if "px_per_mm" in data:
            raise ConfigError(f"{where}: give either 'px_per_d' or 'px_per_mm' + 'diameter_mm', not both")
        px_per_d = _number(data, "px_per_d", where)
    elif "px_per_mm" in data:
        if "diameter_mm" not in data:
            raise ConfigError(f"{where}: 'px_per_mm' needs the grain 'diameter_mm'")
        px_per_d = _number(data, "px_per_mm", where) * _number(data, "diameter_mm", where)
    else:
        raise ConfigError(f"{where}: missing 'px_per_d' (or 'px_per_mm' + 'diameter_mm')")

    half = _number(data, "cone_half_angle_deg", where) if "cone_half_angle_deg" in data else CONE_HALF_ANGLE_DEG
    if not half < 90:
        raise ConfigError(f"{where}: 'cone_half_angle_deg' must be in (0, 90), got {half!r}")

    orifice = _pair(data, "orifice_center_px", where) if "orifice_center_px" in data else None
    a_d = _number(data, "orifice_diameter_d", where) if "orifice_diameter_d" in data else None

    if "origin_px" in data:
        origin = _pair(data, "origin_px", where)
    elif orifice is not None and a_d is not None:
        apex_below_px = 0.5 * a_d * px_per_d / math.tan(math.radians(half))
        origin = (orifice[0], orifice[1] + apex_below_px)
    else:
        raise ConfigError(
            f"{where}: need 'origin_px', or 'orifice_center_px' + 'orifice_diameter_d' to place the cone apex")
    if orifice is not None and not origin[1] > orifice[1]:
        raise ConfigError(f"{where}: 'origin_px' {list(origin)} must lie below the orifice centre {list(orifice)}"
                          " (image y points down)")

    if "theta_deg" in data:
        theta = _pair(data, "theta_deg", where)
        if not theta[0] < theta[1]:
            raise ConfigError(f"{where}: 'theta_deg' must be [min, max] with min < max, got {list(theta)}")
        if max(abs(theta[0]), abs(theta[1])) >= 90:
            raise ConfigError(f"{where}: 'theta_deg' must stay within (-90, 90), got {list(theta)}")
    else:
        span = max(half - 5.0, 0.5 * half)
        theta = (-span, span)

    roi = None
    if "roi" in data:
        value = data["roi"]
        if (not isinstance(value, (list, tuple)) or len(value) != 4
                or any(isinstance(v, bool) or not isinstance(v, int) for v in value)
                or value[0] < 0 or value[1] < 0 or value[2] <= 0 or value[3] <= 0):
            raise ConfigError(f"{where}: 'roi' must be [x, y, width, height] in whole pixels (x, y >= 0,"
                              f" width, height > 0), got {value!r}")
        roi = tuple(value)

    size = None
    if "image_size_px" in data:
        value = data["image_size_px"]
        if (not isinstance(value, (list, tuple)) or len(value) != 2
                or any(isinstance(v, bool) or not isinstance(v, int) or v <= 0 for v in value)):
            raise ConfigError(f"{where}: 'image_size_px' must be [width, height] in whole pixels > 0, got {value!r}")
        size = tuple(value)

    return Calibration(px_per_d=px_per_d, origin_px=origin, theta_deg=theta, orifice_center_px=orifice,
                       orifice_diameter_d=a_d, cone_half_angle_deg=half, roi=roi, source=source, image_size_px=size)
