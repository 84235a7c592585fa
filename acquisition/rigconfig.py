"""``rig.toml``: the imaging rig's configuration (stage, camera, heights, cycle, run metadata).

Example (all lengths of the run in grain diameters ``_d``, of the stage in µm or mm)::

    [run]
    heights_d = [1.0, 2.5, 4.5]      # rod tip heights h above the orifice plane
    images_per_height = 150
    delta_h_mm = 1.0                 # each cycle lifts the rod by this, waits, images, lowers it
    speed_mm_s = 5.0
    rest_s = 20.0                    # τ_r >> <τ>: the flow has clogged when the image is taken
    home_speed_mm_s = 5.0
    max_consecutive_faults = 5       # a fault more in a row stops the run (saved, resumable)

    [geometry]                       # as in bench.toml (hopperlab.analysis.geometry), without the height
    outlet_d = 5.0
    obstacle = "rod"                 # the rig moves a rod (the default here)
    obstacle_diameter_d = 0.5

    [grain]
    diameter_mm = 2.5
    density_kg_m3 = 2500
    material = "glass"

    [stage]
    kind = "arduino"                 # or "zaber"
    port = "/dev/ttyACM0"
    zero_um = 20000                  # stage position (after homing) with the rod tip in the orifice plane
    up_sign = 1                      # +1: stage positions grow upwards; -1: downwards
    # zaber only: device = 1, axis = 1, microstep_um = 0.1905, baudrate = 115200

    [camera]
    source = 0                       # device index, /dev/video0, or a path OpenCV reads
    width = 1280
    height = 960
    exposure = -6                    # optional, backend units; left out: auto-exposure
    discard_frames = 3               # thrown away after each move
    calibration = "calibration.json" # relative to this file; copied into the run directory

    [simulate]                       # the virtual rig of --simulate (all optional)
    seed = 0
    h_pk_d = 3.0
"""

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from hopperlab.acquisition.config import load_toml
from hopperlab.analysis.geometry import Geometry, GeometryError, Grain
from hopperlab.errors import ConfigError

__all__ = ["RigConfig", "load_rig_config", "rig_config_from_dict"]

_SECTIONS = {
    "run": {"heights_d", "images_per_height", "delta_h_mm", "speed_mm_s", "rest_s", "home_speed_mm_s",
            "max_consecutive_faults"},
    "geometry": {"outlet_d", "obstacle", "obstacle_diameter_d", "cone_half_angle_deg"},
    "grain": {"diameter_mm", "density_kg_m3", "material"},  # the grain's polydispersity is the twin's
    "stage": {"kind", "port", "zero_um", "up_sign", "baudrate", "device", "axis", "microstep_um", "timeout_s",
              "reconnect_timeout_s"},
    "camera": {"source", "width", "height", "exposure", "discard_frames", "calibration", "read_retries"},
    "simulate": {"seed", "h_pk_d", "width_d", "sigma_tip_d", "h_orifice_d", "sigma_orifice_d", "tau_mean_s"},
}
_REQUIRED = {"run": {"heights_d", "images_per_height"}, "geometry": {"outlet_d", "obstacle_diameter_d"},
             "grain": {"diameter_mm"},
             "stage": {"zero_um"}}


@dataclass
class RigConfig:
    """A validated ``rig.toml``; each section is a dict with its defaults filled in."""

    run: dict
    geometry: dict
    grain: dict
    stage: dict
    camera: dict
    simulate: dict
    source: str = "<rig config>"
    base_dir: Path = field(default_factory=Path.cwd)

    def stage_position_um(self, h_d):
        """Stage position [µm] that puts the rod tip at height ``h_d`` [d] above the orifice."""
        return self.stage["zero_um"] + self.stage["up_sign"] * h_d * 1000.0 * self.grain["diameter_mm"]

    def tip_height_d(self, stage_um):
        """Rod tip height [d] above the orifice for a stage position [µm]."""
        return (stage_um - self.stage["zero_um"]) * self.stage["up_sign"] / (1000.0 * self.grain["diameter_mm"])

    def calibration_path(self):
        cal = self.camera.get("calibration")
        return None if cal is None else (self.base_dir / cal)

    def to_dict(self):
        return {"run": self.run, "geometry": self.geometry, "grain": self.grain, "stage": self.stage,
                "camera": self.camera, "simulate": self.simulate}


def load_rig_config(path):
    """Read and validate a ``rig.toml``; raise :class:`ConfigError` naming the file and key."""
    path = Path(path)
    return rig_config_from_dict(load_toml(path), source=str(path), base_dir=path.parent)


def _num(sec, key, where, *, default=None, positive=False, minimum=None, integer=False):
    if key not in sec:
        if default is None:
            raise ConfigError(f"{where}: missing key '{key}'")
        return default
    v = sec[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{where}: '{key}' must be a number, got {v!r}")
    if integer and int(v) != v:
        raise ConfigError(f"{where}: '{key}' must be a whole number, got {v!r}")
    if positive and not v > 0:
        raise ConfigError(f"{where}: '{key}' must be > 0, got {v!r}")
    if minimum is not None and v < minimum:
        raise ConfigError(f"{where}: '{key}' must be >= {minimum}, got {v!r}")
    return int(v) if integer else float(v)


def rig_config_from_dict(data, source="<rig config>", base_dir=None):
    """Validate a parsed ``rig.toml`` (see the module docstring for the keys)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a table of sections")
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise ConfigError(f"{source}: unknown section(s) {', '.join(map(repr, unknown))} "
                          f"(known: {', '.join(_SECTIONS)})")
    secs = {}
    for name, keys in _SECTIONS.items():
        sec = data.get(name, {})
        where = f"{source}: [{name}]"
        if not isinstance(sec, dict):
            raise ConfigError(f"{where} must be a table")
        bad = sorted(set(sec) - keys)
        if bad:
            raise ConfigError(f"{where}: unknown key(s) {', '.join(map(repr, bad))} (known: {', '.join(sorted(keys))})")
        missing = sorted(_REQUIRED.get(name, set()) - set(sec))
        if missing:
            raise ConfigError(f"{where}: missing key(s) {', '.join(map(repr, missing))}")
        secs[name] = dict(sec)

    w = f"{source}: [run]"
    r = secs["run"]
    heights = r["heights_d"]
    if (not isinstance(heights, list) or not heights
            or any(isinstance(h, bool) or not isinstance(h, (int, float)) or not math.isfinite(h) for h in heights)):
        raise ConfigError(f"{w}: 'heights_d' must be a non-empty list of numbers, got {heights!r}")
    if len(set(heights)) != len(heights):
        raise ConfigError(f"{w}: 'heights_d' lists a height twice: {heights!r}")
    run = {"heights_d": [float(h) for h in heights],
           "images_per_height": _num(r, "images_per_height", w, positive=True, integer=True),
           "delta_h_mm": _num(r, "delta_h_mm", w, default=1.0, positive=True),
           "speed_mm_s": _num(r, "speed_mm_s", w, default=5.0, positive=True),
           "rest_s": _num(r, "rest_s", w, default=20.0, minimum=0),
           "home_speed_mm_s": _num(r, "home_speed_mm_s", w, default=5.0, positive=True),
           "max_consecutive_faults": _num(r, "max_consecutive_faults", w, default=5, minimum=0, integer=True)}

    w = f"{source}: [geometry]"
    hopper = Geometry.from_table(secs["geometry"], source, keys=tuple(_SECTIONS["geometry"]), need_height=False,
                                 defaults={"obstacle": "rod"})
    if hopper.obstacle != "rod":
        raise ConfigError(f"{w}: 'obstacle' must be \"rod\" (the imaging rig moves a rod), got {hopper.obstacle!r}")
    geometry = hopper.as_dict()
    for h in run["heights_d"]:  # each scanned height a hopper that can exist (not a km above it, not in its wall)
        try:
            dataclasses.replace(hopper, obstacle_height_d=h)
        except GeometryError as exc:
            raise ConfigError(f"{source}: [run] heights_d: {h:g} d: {str(exc).replace('geometry.', '', 1)}") from None
    grain = {k: v for k, v in Grain.from_table(secs["grain"], source).as_dict().items() if k in _SECTIONS["grain"]}

    w = f"{source}: [stage]"
    s = secs["stage"]
    kind = s.get("kind", "arduino")
    if kind not in ("arduino", "zaber"):
        raise ConfigError(f"{w}: 'kind' must be \"arduino\" or \"zaber\", got {kind!r}")
    up = s.get("up_sign", 1)
    if up not in (1, -1) or isinstance(up, bool):
        raise ConfigError(f"{w}: 'up_sign' must be 1 or -1, got {up!r}")
    port = s.get("port")
    if port is not None and not isinstance(port, str):
        raise ConfigError(f"{w}: 'port' must be a device path string, got {port!r}")
    stage = {"kind": kind, "port": port, "zero_um": _num(s, "zero_um", w, minimum=0), "up_sign": int(up),
             "baudrate": _num(s, "baudrate", w, default=115200, positive=True, integer=True),
             "timeout_s": _num(s, "timeout_s", w, default=1.0, positive=True),
             "reconnect_timeout_s": _num(s, "reconnect_timeout_s", w, default=10.0, positive=True)}
    if kind == "zaber":
        stage.update(device=_num(s, "device", w, default=1, positive=True, integer=True),
                     axis=_num(s, "axis", w, default=1, positive=True, integer=True),
                     microstep_um=_num(s, "microstep_um", w, positive=True))

    w = f"{source}: [camera]"
    c = secs["camera"]
    src = c.get("source", 0)
    if isinstance(src, bool) or not isinstance(src, (int, str)):
        raise ConfigError(f"{w}: 'source' must be a device index or a path, got {src!r}")
    camera = {"source": src, "width": None, "height": None, "exposure": None,
              "discard_frames": _num(c, "discard_frames", w, default=3, minimum=0, integer=True),
              "read_retries": _num(c, "read_retries", w, default=3, minimum=0, integer=True),
              "calibration": c.get("calibration")}
    if ("width" in c) != ("height" in c):
        raise ConfigError(f"{w}: give both 'width' and 'height', or neither")
    if "width" in c:
        camera["width"] = _num(c, "width", w, positive=True, integer=True)
        camera["height"] = _num(c, "height", w, positive=True, integer=True)
    if "exposure" in c:
        camera["exposure"] = _num(c, "exposure", w)
    if camera["calibration"] is not None and not isinstance(camera["calibration"], str):
        raise ConfigError(f"{w}: 'calibration' must be a file name, got {camera['calibration']!r}")

    w = f"{source}: [simulate]"
    sm = secs["simulate"]
    simulate = {"seed": _num(sm, "seed", w, default=0, minimum=0, integer=True)}
    for key in ("h_pk_d", "width_d", "sigma_tip_d", "h_orifice_d", "sigma_orifice_d", "tau_mean_s"):
        if key in sm:
            simulate[key] = _num(sm, key, w, positive=True)

    cfg = RigConfig(run, geometry, grain, stage, camera, simulate, source=source,
                    base_dir=Path(base_dir) if base_dir is not None else Path.cwd())
    for h in run["heights_d"]:
        if cfg.stage_position_um(h) < 0 or cfg.stage_position_um(h) + stage["up_sign"] * run["delta_h_mm"] * 1000 < 0:
            raise ConfigError(f"{source}: [run] height {h:g} d puts the stage at a negative position "
                              f"(zero_um={stage['zero_um']:g}, up_sign={stage['up_sign']})")
    return cfg
