"""The hopper and its grains: the one definition of both, and the geometry of the obstacle in the cone.

:class:`Geometry` and :class:`Grain` hold the only defaults and the only checks of the hopper
geometry and of the grain, for every config (bench ``bench.toml``, rig ``rig.toml``, twin
``twin.toml``) and for ``run.json`` (DESIGN §3). Every config writes them in the same two tables::

    [geometry]
    outlet_d = 3.2                  # outlet diameter a [d] (required)
    cone_half_angle_deg = 30        # from the vertical (the paper's hopper: 30°)
    obstacle = "rod"                # none | rod | sphere
    obstacle_diameter_d = 0.5       # required with an obstacle
    obstacle_height_d = 2.5         # required with an obstacle (the rig scans it: not given there)
    cylinder_radius_d = 5.0         # the twin's cylinder only

    [grain]
    diameter_mm = 2.5
    density_kg_m3 = 2500
    material = "glass"
    polydispersity = 0.0            # the twin's relative spread of diameters, in [0, 0.5)

The gap functions (DESIGN §6; paper Supplement "Geometric model"): all lengths are in grain
diameters (suffix ``_d``). The cone wall makes 60° with the horizontal (half-angle 30°); in the
(r, z) half-plane its line passes through the outlet edge (a/2, 0): z = √3 (r − a/2).
"""

import math
import sys
from dataclasses import dataclass, fields

import numpy as np

from hopperlab.errors import ConfigError

__all__ = [
    "CONE_HALF_ANGLE_DEG",
    "MAX_LENGTH_D",
    "PAPER_S_PK_D",
    "BED_PACKING",
    "wall_radius",
    "hopper_volume_d3",
    "grains_below",
    "OBSTACLES",
    "GEOMETRY_KEYS",
    "GRAIN_KEYS",
    "Geometry",
    "Grain",
    "GeometryError",
    "passage",
    "MIN_PASSAGE",
    "deprecated_layout",
    "gap_sphere",
    "gap_rod",
    "gap",
    "height_from_gap_sphere",
    "height_from_gap_rod",
    "height_from_gap",
    "h_model",
    "h_model_tangent",
]

_SQRT3 = math.sqrt(3.0)

#: Half-angle of the cone from the vertical [deg]: the paper's hopper (wall at 60° from horizontal).
CONE_HALF_ANGLE_DEG = 30.0
#: Volume fraction of a poured bed of equal spheres (between random loose, 0.55, and random close
#: packing, 0.64): what converts a volume of the hopper into a number of grains.
BED_PACKING = 0.6
#: The paper's s_pk = s(h_pk) [d], the obstacle–wall gap of the largest enhancement, and its
#: uncertainty (None: not given), by family of runs: its simulation (a sphere, a = 3 d) and its
#: experiment (rods; DESIGN §6). The report sets a scan's s_pk beside it; the virtual hopper puts its
#: peak at the experiment's.
PAPER_S_PK_D = {"simulation": (1.9, 0.15), "experiment": (2.4, None)}
#: The obstacles a hopper can hold (the bench and rig move a rod; the twin also has a sphere).
OBSTACLES = ("none", "rod", "sphere")
#: The keys of a ``[geometry]`` table, in ``run.json`` order.
GEOMETRY_KEYS = ("outlet_d", "cone_half_angle_deg", "obstacle", "obstacle_diameter_d", "obstacle_height_d",
                 "cylinder_radius_d")
#: The keys of a ``[grain]`` table.
GRAIN_KEYS = ("diameter_mm", "density_kg_m3", "material", "polydispersity")


class GeometryError(ConfigError):
    """A geometry or grain value out of range; ``key`` names it (``geometry.outlet_d``)."""

    def __init__(self, key, message):
        super().__init__(f"{key} {message}")
        self.key = key
        self.detail = message


_SAID = set()


def deprecated_layout(where, old, new):
    """Say once on stderr that ``where`` uses an old layout (``old``) that ``new`` replaces.

    A printed line, not a :mod:`warnings` warning: old configs keep working everywhere, also under
    ``-W error``; the line tells the user what to change. Said once per file and layout in a
    process (a sweep validates its base once per point).
    """
    if (where, old) in _SAID:
        return
    _SAID.add((where, old))
    print(f"hopperlab: warning: {where}: {old} is deprecated, use {new}", file=sys.stderr, flush=True)


#: The narrowest obstacle–wall opening a grain passes, in grain diameters: a little under 1, as
#: contacts overlap and real grains vary (the paper's scans start at s = 1.0 d, h rounded to 0.1 d).
MIN_PASSAGE = 0.9


#: Longest length a hopper's geometry may give [d]: 25 m of the paper's 2.5 mm grains. Beyond, the
#: value is a unit slip (millimetres or micrometres given as grain diameters), not a hopper.
MAX_LENGTH_D = 10_000.0


def _number(key, value, *, positive=True, below=None, why=""):
    """``value`` as a float, or :class:`GeometryError` naming ``key``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise GeometryError(key, f"must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise GeometryError(key, f"must be > 0, got {value!r}")
    if below is not None and value >= below:
        raise GeometryError(key, f"must be < {below:g}{why}, got {value!r}")
    return float(value)


def _length(key, value):
    return _number(key, value, below=MAX_LENGTH_D, why=" d (a length in grain diameters: a unit slip?)")


@dataclass(frozen=True)
class Geometry:
    """The hopper: cone, outlet, obstacle (and the twin's cylinder), lengths in grain diameters [d].

    The constructor checks every value (:class:`GeometryError`, a :class:`ConfigError`):
    lengths finite, > 0 and below :data:`MAX_LENGTH_D`, the half-angle in (0, 90), ``obstacle`` one of :data:`OBSTACLES`;
    with an obstacle its diameter is required (its height may be left None only where a config
    scans it, the imaging rig). The obstacle must not cut the hopper wall (:func:`passage` < 0);
    :meth:`require_passage` also refuses one that leaves less than a grain (for configs). With a
    cylinder, the outlet and the obstacle must leave at least one grain diameter to its wall.

    Examples
    --------
    >>> Geometry(3.2, "rod", 0.5, 2.5).as_dict()["cone_half_angle_deg"]
    30.0
    >>> try:
    ...     Geometry(3.0, "cube")
    ... except GeometryError as exc:
    ...     print(exc)
    geometry.obstacle must be one of none, rod, sphere, got 'cube'
    """

    outlet_d: float
    obstacle: str = "none"
    obstacle_diameter_d: float | None = None
    obstacle_height_d: float | None = None
    cone_half_angle_deg: float = CONE_HALF_ANGLE_DEG
    cylinder_radius_d: float | None = None

    def __post_init__(self):
        put = object.__setattr__
        if self.obstacle not in OBSTACLES:
            raise GeometryError("geometry.obstacle", f"must be one of {', '.join(OBSTACLES)}, got {self.obstacle!r}")
        put(self, "outlet_d", _length("geometry.outlet_d", self.outlet_d))
        put(self, "cone_half_angle_deg", _number("geometry.cone_half_angle_deg", self.cone_half_angle_deg, below=90))
        for key in ("obstacle_diameter_d", "obstacle_height_d", "cylinder_radius_d"):
            if getattr(self, key) is not None:
                put(self, key, _length(f"geometry.{key}", getattr(self, key)))
        if self.obstacle == "none":
            put(self, "obstacle_diameter_d", None)
            put(self, "obstacle_height_d", None)
        elif self.obstacle_diameter_d is None:
            raise GeometryError("geometry.obstacle_diameter_d", f"is required with obstacle = {self.obstacle!r}")
        if self.outlet_d <= 1.0:
            raise GeometryError("geometry.outlet_d", f"must exceed one grain diameter (1 d) for anything to flow, "
                                                     f"got {self.outlet_d!r}")
        if self.obstacle != "none" and self.obstacle_height_d is not None:
            s = passage(self.obstacle, self.obstacle_height_d, self.outlet_d, self.obstacle_diameter_d,
                        self.cone_half_angle_deg)
            if s < 0:  # not a hopper that can exist (a plugged one, 0 <= s < 1, can: require_passage)
                raise GeometryError("geometry.obstacle_diameter_d",
                                    f"= {self.obstacle_diameter_d:g}: the {self.obstacle} at h = "
                                    f"{self.obstacle_height_d:g} d cuts the hopper wall (passage {s:.2f} d)")
        big_r = self.cylinder_radius_d
        if big_r is not None:
            if self.outlet_d / 2 + 1.0 > big_r:
                raise GeometryError("geometry.cylinder_radius_d", f"must exceed outlet_d/2 + 1, got {big_r!r}")
            if self.obstacle != "none" and self.obstacle_diameter_d / 2 >= big_r - 1.0:
                raise GeometryError("geometry.obstacle_diameter_d", "leaves no room to the wall")

    @classmethod
    def from_table(cls, table, where="config", *, section="geometry", keys=GEOMETRY_KEYS,
                   need_height=True, defaults=None, required=(), error=ConfigError):
        """Parse a ``[geometry]`` table (or ``run.json``'s geometry object).

        Parameters
        ----------
        table : dict
            The table as read from TOML/JSON. A key outside ``keys`` is an error.
        where : str
            The file, for the message (``"bench.toml: geometry.outlet_d must be > 0, got -1"``).
        section : str
            The table's name in the messages (an old layout's ``metadata``).
        keys : tuple of str
            The keys this config accepts (the rig has no height, only the twin a cylinder).
        need_height : bool
            An obstacle needs its height (False where the height is scanned).
        defaults : dict, optional
            A config's own defaults for keys the type has none for (the twin's outlet and cylinder).
        required : tuple of str
            Keys this config must state although the type has a default (the bench's ``obstacle``:
            a config cut short must not turn a rod run into a reference run).
        error : type
            The exception raised (:class:`ConfigError`; ``InputError`` for a run.json).
        """
        if not isinstance(table, dict):
            raise error(f"{where}: [{section}] must be a table")
        unknown = sorted(set(table) - set(keys))
        if unknown:
            raise error(f"{where}: unknown key {section}.{unknown[0]} (known: {', '.join(keys)})")
        values = {**(defaults or {}), **{k: v for k, v in table.items() if v is not None}}
        for key in ("outlet_d", *required):
            if key not in values:
                raise error(f"{where}: {section}.{key}: required key missing")
        try:
            geometry = cls(**values)
        except GeometryError as exc:
            raise error(f"{where}: {section}.{exc.key.split('.', 1)[1]} {exc.detail}") from None
        if need_height and geometry.obstacle != "none" and geometry.obstacle_height_d is None:
            raise error(f"{where}: {section}.obstacle_height_d is required with obstacle = {geometry.obstacle!r}")
        return geometry

    def require_passage(self, where="config", *, smallest_grain_d=1.0, section="geometry", error=ConfigError):
        """Refuse an obstacle whose :func:`passage` to the wall is below :data:`MIN_PASSAGE` × the
        smallest grain: nothing could flow. Called where a run is configured, not where a recorded
        run is read (a plugged hopper can exist; it only never flows).

        Examples
        --------
        >>> try:
        ...     Geometry(2.5, "sphere", 2.0, 0.5).require_passage("twin.toml")
        ... except ConfigError as exc:
        ...     print(exc)
        twin.toml: geometry.obstacle_height_d = 0.5 leaves 0.35 d between the sphere and the wall, less than one grain: nothing can flow
        """
        if self.obstacle == "none" or self.obstacle_height_d is None:
            return self
        s = passage(self.obstacle, self.obstacle_height_d, self.outlet_d, self.obstacle_diameter_d,
                    self.cone_half_angle_deg)
        if s < MIN_PASSAGE * smallest_grain_d:
            raise error(f"{where}: {section}.obstacle_height_d = {self.obstacle_height_d:g} leaves {s:.2f} d between "
                        f"the {self.obstacle} and the wall, less than one grain: nothing can flow")
        return self

    def with_height(self, obstacle_height_d):
        """The same hopper with the obstacle at ``obstacle_height_d`` [d] (checked)."""
        return Geometry(**{**self._values(), "obstacle_height_d": obstacle_height_d})

    def _values(self):
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def as_dict(self):
        """The ``run.json`` geometry object (DESIGN §3): the keys that have a value."""
        return {k: v for k, v in ((k, getattr(self, k)) for k in GEOMETRY_KEYS) if v is not None}


@dataclass(frozen=True)
class Grain:
    """The grains: diameter [mm], density [kg/m³], material, relative spread of diameters.

    Examples
    --------
    >>> round(Grain().mass_g, 6)          # a 2.5 mm glass sphere: 2500 kg/m³ · π/6 · (2.5 mm)³
    0.020453
    """

    diameter_mm: float = 2.5
    density_kg_m3: float = 2500.0
    material: str = "glass"
    polydispersity: float = 0.0

    def __post_init__(self):
        put = object.__setattr__
        put(self, "diameter_mm", _number("grain.diameter_mm", self.diameter_mm))
        put(self, "density_kg_m3", _number("grain.density_kg_m3", self.density_kg_m3))
        if not isinstance(self.material, str):
            raise GeometryError("grain.material", f"must be a string, got {self.material!r}")
        put(self, "polydispersity", _number("grain.polydispersity", self.polydispersity, positive=False, below=0.5))
        if self.polydispersity < 0:
            raise GeometryError("grain.polydispersity", f"must be >= 0, got {self.polydispersity!r}")

    @classmethod
    def from_table(cls, table, where="config", *, section="grain", keys=GRAIN_KEYS, required=(),
                   error=ConfigError):
        """Parse a ``[grain]`` table; ``required`` keys have no default in this config (the rig's
        diameter, which converts stage positions). See :meth:`Geometry.from_table`."""
        if not isinstance(table, dict):
            raise error(f"{where}: [{section}] must be a table")
        unknown = sorted(set(table) - set(keys))
        if unknown:
            raise error(f"{where}: unknown key {section}.{unknown[0]} (known: {', '.join(keys)})")
        for key in required:
            if key not in table:
                raise error(f"{where}: {section}.{key}: required key missing")
        try:
            return cls(**{k: v for k, v in table.items() if v is not None})
        except GeometryError as exc:
            raise error(f"{where}: {section}.{exc.key.split('.', 1)[1]} {exc.detail}") from None

    @property
    def mass_g(self):
        """Mass of one grain of the nominal diameter [g] (a sphere)."""
        d_m = self.diameter_mm * 1e-3
        return self.density_kg_m3 * math.pi * d_m ** 3 / 6 * 1e3

    def as_dict(self):
        """The ``run.json`` grain object (DESIGN §3)."""
        return {k: getattr(self, k) for k in GRAIN_KEYS}


def _scalar(x):
    """A float for scalar input, the array otherwise."""
    return float(x) if np.ndim(x) == 0 else x


def gap_sphere(h_d, outlet_d, diameter_d):
    """Shortest distance s from a sphere's surface to the cone wall.

    Sphere of diameter D centred on the axis at height h above the outlet plane:
    s = (2h + √3 a − 2D)/4 (distance from (0, h) to the wall line minus D/2).

    Parameters
    ----------
    h_d : float or ndarray
        Height of the sphere centre above the outlet [d].
    outlet_d : float
        Outlet diameter a [d].
    diameter_d : float
        Obstacle diameter D [d].

    Examples
    --------
    >>> round(gap_sphere(2.47, 3.0, 2.0), 6)
    1.534038
    """
    return _scalar((2.0 * np.asarray(h_d, float) + _SQRT3 * outlet_d - 2.0 * diameter_d) / 4.0)


def gap_rod(h_d, outlet_d, diameter_d):
    """Shortest distance s from a rod's tip edge (D/2, h) to the cone wall.

    s = |2h − √3 (D − a)|/4 for a rod of diameter D whose tip is at height h.

    Examples
    --------
    >>> round(gap_rod(2.0, 3.2, 0.5), 6)
    2.169134
    """
    return _scalar(np.abs(2.0 * np.asarray(h_d, float) - _SQRT3 * (diameter_d - outlet_d)) / 4.0)


def gap(obstacle, h_d, outlet_d, diameter_d):
    """s(h) for ``obstacle`` in {"sphere", "rod"}."""
    if obstacle == "sphere":
        return gap_sphere(h_d, outlet_d, diameter_d)
    if obstacle == "rod":
        return gap_rod(h_d, outlet_d, diameter_d)
    raise ValueError(f"obstacle must be 'sphere' or 'rod' to compute a gap, got {obstacle!r}")


def passage(obstacle, h_d, outlet_d, diameter_d, half_angle_deg=CONE_HALF_ANGLE_DEG):
    """The narrowest opening between the obstacle and the hopper wall a grain must pass [d].

    Measured in the meridian plane to the wall as it is: the cone from the outlet's rim (a/2, 0)
    upward, not its extension below the outlet plane (so a sphere that dips into the outlet is
    measured to the rim, unlike :func:`gap_sphere`). A rod (r ≤ D/2, z ≥ h) is measured from its
    tip's edge, and to its side at the rim when it reaches through the outlet (h < 0); a rod wider
    than the hopper at its tip cuts the wall (a negative passage).

    Examples
    --------
    >>> round(passage("sphere", 3.2, 3.0, 2.0), 6) == round(gap_sphere(3.2, 3.0, 2.0), 6)
    True
    >>> round(passage("sphere", 0.5, 2.5, 2.0), 3)  # into the outlet: to the rim
    0.346
    """
    alpha = math.radians(half_angle_deg)
    up = np.array([math.sin(alpha), math.cos(alpha)])  # along the wall, away from the rim
    rim = np.array([outlet_d / 2, 0.0])

    def to_wall(point):
        v = np.asarray(point, float) - rim
        return float(np.linalg.norm(v - max(0.0, float(v @ up)) * up))

    if obstacle == "sphere":
        return to_wall((0.0, h_d)) - diameter_d / 2
    if obstacle == "rod":
        if h_d < 0:  # through the outlet: its side passes the rim
            return min(to_wall((diameter_d / 2, h_d)), outlet_d / 2 - diameter_d / 2)
        beyond = diameter_d / 2 - (outlet_d / 2 + h_d * math.tan(alpha))
        if beyond >= 0:  # wider than the hopper at its tip: it cuts the wall
            return -beyond * math.cos(alpha)
        return to_wall((diameter_d / 2, h_d))
    raise ValueError(f"obstacle must be 'sphere' or 'rod', got {obstacle!r}")


def height_from_gap_sphere(s_d, outlet_d, diameter_d):
    """Inverse of :func:`gap_sphere`: h = (4s − √3 a + 2D)/2."""
    return _scalar((4.0 * np.asarray(s_d, float) - _SQRT3 * outlet_d + 2.0 * diameter_d) / 2.0)


def height_from_gap_rod(s_d, outlet_d, diameter_d):
    """Inverse of :func:`gap_rod` on the physical branch (tip above the wall point):
    h = (4s + √3 (D − a))/2."""
    return _scalar((4.0 * np.asarray(s_d, float) + _SQRT3 * (diameter_d - outlet_d)) / 2.0)


def height_from_gap(obstacle, s_d, outlet_d, diameter_d):
    """h(s) for ``obstacle`` in {"sphere", "rod"}."""
    if obstacle == "sphere":
        return height_from_gap_sphere(s_d, outlet_d, diameter_d)
    if obstacle == "rod":
        return height_from_gap_rod(s_d, outlet_d, diameter_d)
    raise ValueError(f"obstacle must be 'sphere' or 'rod', got {obstacle!r}")


def h_model(diameter_d, outlet_d, t_d, theta_deg=60.0):
    """Optimal height of the supplement's 2D disc model, as printed (its Eqn. for h_model).

    h_model = (D/2 + 1)·sec θ − (a/2)·cot θ − t·cos θ·cosec² θ, with θ = 60° the wall angle
    from the horizontal and t the spacing of the wall layers [d]. Re-deriving the model from the
    supplement's own construction gives :func:`h_model_tangent` instead (docs/decisions/0011):
    the printed a- and t-terms do not follow from it.

    Examples
    --------
    >>> round(h_model(2.0, 3.0, 0.86), 4)
    2.5606
    """
    th = math.radians(theta_deg)
    return (diameter_d / 2.0 + 1.0) / math.cos(th) - (outlet_d / 2.0) / math.tan(th) - t_d * math.cos(th) / math.sin(th) ** 2


def h_model_tangent(diameter_d, outlet_d, t_d, theta_deg=60.0, *, reference="centre"):
    """Optimal obstacle height of the supplement's 2D construction, re-derived [d].

    In the meridian plane the wall is L: z = tan θ (r − a/2); the wall layer's outer envelope
    L' runs parallel to it at the distance t inside the hopper (the supplement's
    L': z = √3 r − (−2d + √3 a/2) is L lifted by 2 d, i.e. t = 2 d·cos 60° = 1 d). The layer of
    grains on the obstacle has its outer edge on a circle of radius D/2 + 1 about the obstacle's
    centre (0, h_c). At h_pk that circle touches L': the distance from (0, h_c) to L,
    h_c cos θ + (a/2) sin θ, equals D/2 + 1 + t, so

        h_c = (D/2 + 1 + t)·sec θ − (a/2)·tan θ,

    and the gap between obstacle and wall there is s = 1 + t, whatever D and a.

    Parameters
    ----------
    diameter_d, outlet_d : float
        Obstacle diameter D and outlet diameter a [d].
    t_d : float
        Distance between L and L' [d] (first wall layer: t = 1 d, the peak of P(t/d)).
    theta_deg : float
        Wall angle from the horizontal (60° for the paper's hopper).
    reference : {"centre", "bottom"}
        Height of the obstacle's centre (the twin's ``obstacle_height_d``) or of its lowest point
        (h_c − D/2).

    Examples
    --------
    >>> round(h_model_tangent(2.0, 3.0, 1.0), 4)      # 2·4 − 1.5·√3
    3.4019
    >>> round(gap_sphere(h_model_tangent(2.0, 3.0, 1.0), 3.0, 2.0), 6)
    2.0
    """
    if reference not in ("centre", "bottom"):
        raise ValueError(f"reference must be 'centre' or 'bottom', got {reference!r}")
    th = math.radians(theta_deg)
    h_c = (diameter_d / 2.0 + 1.0 + t_d) / math.cos(th) - (outlet_d / 2.0) * math.tan(th)
    return h_c if reference == "centre" else h_c - diameter_d / 2.0


def wall_radius(z, outlet_d, radius_d, half_angle_deg=CONE_HALF_ANGLE_DEG):
    """Radius of the hopper's inner wall at height ``z`` [d]: the cone (half-angle
    ``half_angle_deg``) from the outlet's a/2 at z = 0, capped by the cylinder's radius."""
    return np.minimum(outlet_d / 2 + np.asarray(z, dtype=float) * math.tan(math.radians(half_angle_deg)), radius_d)


def hopper_volume_d3(z, outlet_d, radius_d, half_angle_deg=CONE_HALF_ANGLE_DEG):
    """Inner volume of the hopper from the outlet (z = 0) up to height ``z`` [d³].

    The cone's frustum up to its junction with the cylinder, and the cylinder above it: the
    integral of π :func:`wall_radius`² over [0, z], in closed form. Heights below 0 give 0.

    Examples
    --------
    A 60° cone (half-angle 30°) from a = 3 d reaches R = 4.5 d at z = 3√3 d:

    >>> round(hopper_volume_d3(3 * math.sqrt(3), 3.0, 4.5), 4)  # π (4.5³ − 1.5³) / √3
    159.1609
    """
    z = max(0.0, float(z))
    r0 = outlet_d / 2
    slope = math.tan(math.radians(half_angle_deg))  # dr/dz along the cone wall
    z_junction = (radius_d - r0) / slope
    zc = min(z, z_junction)
    rc = r0 + zc * slope
    cone = math.pi * (rc**3 - r0**3) / (3.0 * slope)
    return cone + math.pi * radius_d**2 * max(0.0, z - z_junction)


def grains_below(z, outlet_d, radius_d, half_angle_deg=CONE_HALF_ANGLE_DEG):
    """Grains of diameter 1 d a bed at :data:`BED_PACKING` holds below height ``z`` [d] of the hopper."""
    return BED_PACKING * hopper_volume_d3(z, outlet_d, radius_d, half_angle_deg) / (math.pi / 6.0)
