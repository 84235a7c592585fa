"""The twin's configuration file (TOML): validated, defaulted, echoed whole into ``run.json``.

Unit system
-----------
LAMMPS runs in ``units lj`` with the *reduced* units of the grain:

* length: the grain diameter ``d`` (so d = 1, as in the paper);
* mass: the mass ``m`` of a grain of diameter ``d`` (``rmass = (d_i/d)**3``);
* time: ``tau = sqrt(d / g)`` (so gravity is 1).

The paper's contact law (Methods, "Simulation") is
``F = sqrt(d delta / 4) [k_n delta n - m_eff gamma_n v_n - k_t Δs_t - m_eff gamma_t v_t]``
with the prefactor ``sqrt(d delta / 4)`` dimensionless (δ in units of d, d = 1) and the constants
given in SI: k_n = 7e4 N/m, k_t = 9e4 N/m, gamma_n = 8e5 1/s, gamma_t = gamma_n / 2,
dt = 3.2e-6 s. This is LAMMPS's ``granular`` model ``hertz`` + ``damping viscoelastic`` +
``tangential mindlin`` (``sqrt(delta R_eff)`` with ``R_eff = d/4`` for two grains; identical to the
classic ``gran/hertz/history``), used for the walls too (:func:`hopperlab.sim.deck.contact_model`).
With the grain's diameter and density from the config they map
to reduced units as

* ``k_red = k_SI * d / (m g)``          (force per unit overlap, in m g / d),
* ``gamma_red = gamma_SI * tau``        (in 1 / tau),
* ``dt_red = dt_SI / tau``.

For glass grains of d = 2.5 mm, 2500 kg/m³ (the bench's grains, the default):
m g / d = 0.0803 N/m, tau = 15.96 ms, so k_n = 8.7e5 m g/d, k_t = 1.12e6 m g/d,
gamma_n = 1.28e4 / tau and dt = 2.0e-4 tau. ``limit_damping`` is set on every surface so the
viscous term never turns a separating contact cohesive.

``contacts.preset`` names the preset whose constants are used unchanged; a config that overrides
any of them is recorded as ``custom`` with every constant (so run.json never claims a preset it
did not use).

Every output is converted back to physical units (seconds, grams) with the same d, density, g.

Geometry and grain
------------------
``[geometry]`` and ``[grain]`` are the tables every config shares (:mod:`hopperlab.analysis.geometry`
holds their only defaults and checks); the twin adds ``geometry.cylinder_radius_d`` (6) and
``grain.count`` (10000), and defaults ``geometry.outlet_d`` to 3. The cone is the paper's (half-angle
:data:`~hopperlab.analysis.geometry.CONE_HALF_ANGLE_DEG`): the deck builds no other. The old table
name ``[grains]`` is read with a warning; the validated config keeps the section as ``grains``
(``run.json``'s ``config`` echo, read by :mod:`hopperlab.analysis.scan`).

Protocol keys (times in tau, speeds in sqrt(g d), lengths in d)
-------------------------------------------------------------
``discharges``          genuine discharges to simulate (the start-up one comes on top)
``max_sim_time_s``,     optional limits; the discharge in progress is then written censored
``max_wall_time_s``
``release_height_d``    a release moves every grain below it to the top (default clears the obstacle;
                        a sweep sets one for all its points, see :mod:`hopperlab.sim.sweep`)
``check_interval_tau``  LAMMPS runs this long between the loop's checks (0.05)
``clog_quiet_tau``      a clog needs no grain in the outlet (z < 0) for this long (0.5) ...
``clog_speed``          ... and every grain below the release height slower than this (0.02);
                        looser thresholds (0.1, 0.2) were seen to declare pauses that flowed again
``clog_patience_tau``   ... or no grain in the outlet for this long (20), whatever still moves: a
                        grain can roll round the cone wall for tens of tau (the law has no rolling
                        resistance) without touching the arch. Shorter is wrong: an arch grain can
                        take ~10 tau to roll over the outlet's rim and out (seen at 5 tau)
``settle_tau``          the closed bed settles at least this long before opening (3)
``checkpoint_every``    LAMMPS restart + loop state every this many discharges (1)
``snapshots``           write a snapshot at every clog (true)
``seed``                random seed (lattice jitter, re-insertion places)
"""

import math
from copy import deepcopy

from hopperlab.analysis.geometry import Geometry, Grain, deprecated_layout, grains_below
from hopperlab.errors import ConfigError
from hopperlab.fileio import load_toml

__all__ = ["DEFAULTS", "PRESETS", "PRESET_KEYS", "CUSTOM", "G_M_S2", "load_twin_config", "validate_config",
           "check_geometry_maxima", "default_release_height", "reduced_units", "REPLICA_KEYS", "sampled_config"]

G_M_S2 = 9.80665

#: Contact presets in the paper's SI units (see module docstring for the mapping).
PRESETS = {
    "paper": {"kn_N_m": 7.0e4, "kt_N_m": 9.0e4, "gamma_n_per_s": 8.0e5, "gamma_t_per_s": 4.0e5,
              "timestep_s": 3.2e-6},
}
#: The contact constants a preset sets (SI).
PRESET_KEYS = tuple(PRESETS["paper"])
#: ``contacts.preset`` of a config whose constants are not one preset's, unchanged: run.json
#: then names no preset, and every constant is in the config.
CUSTOM = "custom"

DEFAULTS = {
    "geometry": {
        "outlet_d": 3.0,
        "cylinder_radius_d": 6.0,
        "obstacle": "none",
        "obstacle_diameter_d": None,
        "obstacle_height_d": None,
    },
    "grains": {"count": 10000, **Grain().as_dict()},
    "contacts": {
        "preset": "paper",
        "mu": 0.5,
        "mu_wall": 0.5,
        "mu_obstacle": 0.5,
        # Overrides of the preset (SI, like the paper); None = take the preset's value.
        "kn_N_m": None,
        "kt_N_m": None,
        "gamma_n_per_s": None,
        "gamma_t_per_s": None,
        "timestep_s": None,
    },
    "protocol": {
        "discharges": 100,
        "max_sim_time_s": None,
        "max_wall_time_s": None,
        "seed": 1,
        "release_height_d": None,
        "check_interval_tau": 0.05,
        "clog_quiet_tau": 0.5,
        "clog_speed": 0.02,
        "clog_patience_tau": 20.0,
        "max_flow_tau": None,
        "settle_tau": 3.0,
        "checkpoint_every": 1,
        "snapshots": True,
    },
}

#: The ``[protocol]`` keys in which replicas of one configuration may differ and still draw from one
#: distribution of discharges: the seed, how many discharges and how long a run may take, how often
#: it checkpoints, and whether it writes snapshots (which leave the trajectory alone). Every other key
#: changes what a discharge samples, so runs that differ in it are never one sample.
REPLICA_KEYS = ("seed", "discharges", "max_sim_time_s", "max_wall_time_s", "checkpoint_every", "snapshots")

_CHOICES = {("contacts", "preset"): (*PRESETS, CUSTOM)}
_STRINGS = set()
# Checked by hopperlab.analysis.geometry (Geometry, Grain), not here.
_SHARED = {("geometry", k) for k in DEFAULTS["geometry"]} | {("grains", k) for k in DEFAULTS["grains"] if k != "count"}
#: The table names of the old layout, read with a warning: old -> new.
_OLD_SECTIONS = {"grains": "grain"}
_INTS = {("grains", "count"), ("protocol", "discharges"), ("protocol", "seed"), ("protocol", "checkpoint_every")}
_BOOLS = {("protocol", "snapshots")}
# (section, key): (minimum, inclusive?) for positive/ranged numbers.
_RANGES = {
    ("grains", "count"): (1, True),
    ("contacts", "mu"): (0.0, True),
    ("contacts", "mu_wall"): (0.0, True),
    ("contacts", "mu_obstacle"): (0.0, True),
    ("contacts", "kn_N_m"): (0.0, False),
    ("contacts", "kt_N_m"): (0.0, True),
    ("contacts", "gamma_n_per_s"): (0.0, True),
    ("contacts", "gamma_t_per_s"): (0.0, True),
    ("contacts", "timestep_s"): (0.0, False),
    ("protocol", "discharges"): (1, True),
    ("protocol", "max_sim_time_s"): (0.0, False),
    ("protocol", "max_wall_time_s"): (0.0, False),
    ("protocol", "seed"): (1, True),
    ("protocol", "release_height_d"): (0.0, False),
    ("protocol", "check_interval_tau"): (0.0, False),
    ("protocol", "clog_quiet_tau"): (0.0, False),
    ("protocol", "clog_speed"): (0.0, False),
    ("protocol", "clog_patience_tau"): (0.0, False),
    ("protocol", "max_flow_tau"): (0.0, False),
    ("protocol", "settle_tau"): (0.0, True),
    ("protocol", "checkpoint_every"): (1, True),
}
# (section, key): (maximum, why): values that parse but no run of this twin can use.
_MAXIMA = {
    ("grains", "count"): (2_000_000, "beyond any hopper the twin is made for"),
    ("geometry", "cylinder_radius_d"): (100.0, "the paper's hoppers are 6-8 d; wider ones do not fit in memory"),
    ("geometry", "outlet_d"): (50.0, "an outlet this wide never clogs"),
    ("contacts", "timestep_s"): (1e-3, "far beyond any stable step for grain contacts"),
}


def load_twin_config(path):
    """Read a TOML config file and return the validated, fully defaulted config dict.

    Raises
    ------
    ConfigError
        One line naming the file and the offending key (or the TOML line of a syntax error).
    """
    raw = load_toml(path, error=ConfigError)
    if not raw:  # an empty (or comments-only) file would silently be the 10^4-grain paper default
        raise ConfigError(f"{path}: no settings (an empty config?); give at least [geometry] outlet_d")
    return validate_config(raw, where=str(path))


def validate_config(raw, where="config", source=None):
    """Check a config mapping against the schema and fill in defaults.

    Unknown sections or keys are errors (a typo must not silently fall back to a default).
    ``where`` names the config in errors; ``source`` (default ``where``) is the file an old layout
    is said once for (a sweep validates every point of its file).
    """
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a table of sections")
    cfg = deepcopy(DEFAULTS)
    given = {}  # section (as the config names it: "grain" or the old "grains") -> its keys given
    for name, values in raw.items():
        section = "grains" if name in ("grain", "grains") else name
        if section not in DEFAULTS:
            raise ConfigError(f"{where}: unknown section [{name}] "
                              f"(expected one of {', '.join(_public_sections())})")
        if not isinstance(values, dict):
            raise ConfigError(f"{where}: [{name}] must be a table")
        if name in _OLD_SECTIONS:
            deprecated_layout(source or where, f"[{name}]", f"[{_OLD_SECTIONS[name]}]")
        for key, value in values.items():
            if key not in DEFAULTS[section]:
                raise ConfigError(f"{where}: unknown key {name}.{key}")
            if key in given.get(section, {}):
                raise ConfigError(f"{where}: {name}.{key} is given in both [grain] and [grains]: keep [grain]")
            given.setdefault(section, {})[key] = name
            cfg[section][key] = value if (section, key) in _SHARED else _check_value(name, key, value, where)
    _check_shared(cfg, given, where)
    _check_consistency(cfg, where)
    return cfg


def _public_sections():
    return ["grain" if s == "grains" else s for s in DEFAULTS]


def _check_shared(cfg, given, where):
    """Check the geometry and grain through their one definition (:mod:`hopperlab.analysis.geometry`)."""
    geo = Geometry.from_table(cfg["geometry"], where, keys=tuple(DEFAULTS["geometry"]))
    cfg["geometry"].update({k: getattr(geo, k) for k in DEFAULTS["geometry"]})
    check_geometry_maxima(cfg["geometry"], where)
    names = given.get("grains", {})
    section = next(iter(names.values()), "grain")
    grain = Grain.from_table({k: v for k, v in cfg["grains"].items() if k != "count"}, where, section=section)
    cfg["grains"].update(grain.as_dict())
    # diameters are uniform in [1 - p, 1 + p] d (sim/hopper.py): the smallest must pass
    geo.require_passage(where, smallest_grain_d=1.0 - grain.polydispersity)


def check_geometry_maxima(geometry, where, error=ConfigError):
    """Refuse a (checked) geometry beyond what the twin can run (``_MAXIMA``): a config's, or a
    snapshot's, whose cylinder sizes the analyses' maps.

    Raises
    ------
    error
        ``<where>: geometry.<key> must be <= <maximum> (<why>), got <value>``.
    """
    for (section, key), (high, why) in _MAXIMA.items():
        if section == "geometry" and geometry.get(key) is not None and geometry[key] > high:
            raise error(f"{where}: geometry.{key} must be <= {high:g} ({why}), got {geometry[key]!r}")


def _check_value(section, key, value, where):
    name = f"{section}.{key}"
    section = "grains" if section == "grain" else section
    if (section, key) in _CHOICES:
        choices = _CHOICES[(section, key)]
        if value not in choices:
            raise ConfigError(f"{where}: {name} must be one of {', '.join(choices)}, got {value!r}")
        return value
    if (section, key) in _STRINGS:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: {name} must be a string, got {value!r}")
        return value
    if (section, key) in _BOOLS:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: {name} must be true or false, got {value!r}")
        return value
    if (section, key) in _INTS:
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError(f"{where}: {name} must be an integer, got {value!r}")
    elif not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ConfigError(f"{where}: {name} must be a finite number, got {value!r}")
    low, inclusive = _RANGES.get((section, key), (None, None))
    if low is not None and (value < low or (value == low and not inclusive)):
        raise ConfigError(f"{where}: {name} must be {'>=' if inclusive else '>'} {low}, got {value!r}")
    high, why = _MAXIMA.get((section, key), (None, None))
    if high is not None and value > high:
        raise ConfigError(f"{where}: {name} must be <= {high:g} ({why}), got {value!r}")
    return value if (section, key) in _INTS else float(value)


def _check_consistency(cfg, where):
    geo = cfg["geometry"]  # checked by _check_shared
    if geo["obstacle"] != "none":
        a, big_r = geo["outlet_d"], geo["cylinder_radius_d"]
        z_cone = math.sqrt(3.0) * (big_r - a / 2)
        sphere = geo["obstacle"] == "sphere"
        top = geo["obstacle_height_d"] + (geo["obstacle_diameter_d"] / 2 if sphere else 0.0)
        margin = 1.0 if sphere else 0.0  # a rod's tip only needs to be in the cone
        if top + margin > z_cone:
            # The paper's obstacle sits in the cone: its gap to the wall, s(h), is measured to the cone.
            what = "the sphere (top at {:g} d) must stay a grain below" if sphere else "the rod's tip (at {:g} d) must be below"
            raise ConfigError(f"{where}: {what.format(top)} the cone's junction "
                              f"with the cylinder at z = {z_cone:.3g} d: raise geometry.cylinder_radius_d to at least "
                              f"{a / 2 + (top + margin) / math.sqrt(3.0):.3g}")
    if cfg["protocol"]["clog_patience_tau"] < cfg["protocol"]["clog_quiet_tau"]:
        raise ConfigError(f"{where}: protocol.clog_patience_tau must be >= protocol.clog_quiet_tau")
    _resolve_preset(cfg["contacts"], where)
    proto = cfg["protocol"]
    if proto["release_height_d"] is None:
        proto["release_height_d"] = default_release_height(geo)
    elif geo["obstacle"] == "sphere" and proto["release_height_d"] < geo["obstacle_height_d"] + geo["obstacle_diameter_d"] / 2 + 1:
        raise ConfigError(f"{where}: protocol.release_height_d must clear the sphere "
                          f"(>= obstacle_height_d + obstacle_diameter_d/2 + 1)")
    elif geo["obstacle"] == "rod" and proto["release_height_d"] < geo["obstacle_height_d"] + 1:
        raise ConfigError(f"{where}: protocol.release_height_d must be >= obstacle_height_d + 1 with a rod")
    _check_bed_fills_release_zone(cfg, where)


def _check_bed_fills_release_zone(cfg, where):
    """Refuse a bed that does not reach above the release height.

    A release takes every grain below ``release_height_d`` back to the top (the paper's protocol);
    a bed that ends below that height is moved whole at every release, and its "discharges" are
    counts of a few grains falling through an empty hopper, not clogs. The zone's capacity is the
    hopper's volume below the release height at :data:`~hopperlab.analysis.geometry.BED_PACKING`.
    """
    geo, n = cfg["geometry"], cfg["grains"]["count"]
    height = cfg["protocol"]["release_height_d"]
    held = grains_below(height, geo["outlet_d"], geo["cylinder_radius_d"])
    if n < held:
        raise ConfigError(f"{where}: grain.count = {n} does not fill the hopper above protocol.release_height_d = "
                          f"{height:g} d (about {held:.0f} grains fill it up to there, and every release would "
                          f"move the whole bed): give grain.count >= {math.ceil(held)}, several times that for "
                          "a bed a release barely stirs")


def _resolve_preset(contacts, where):
    """Fill the contact constants from the preset and name what was used: the preset's name only
    when its values are used unchanged, ``custom`` otherwise (every constant is then in the config)."""
    if contacts["preset"] == CUSTOM:
        missing = [k for k in PRESET_KEYS if contacts[k] is None]
        if missing:
            raise ConfigError(f"{where}: contacts.preset = 'custom' needs contacts.{missing[0]} "
                              f"(and every one of {', '.join(PRESET_KEYS)})")
        return
    preset = PRESETS[contacts["preset"]]
    overridden = [k for k in PRESET_KEYS if contacts[k] is not None and contacts[k] != preset[k]]
    for key in PRESET_KEYS:
        if contacts[key] is None:
            contacts[key] = preset[key]
    if overridden:
        contacts["preset"] = CUSTOM


def sampled_config(cfg):
    """``cfg`` (a validated config, as run.json echoes it) without its :data:`REPLICA_KEYS`: what two
    runs must share for their discharges to be pooled as one sample."""
    out = {section: dict(values) for section, values in cfg.items()}
    for key in REPLICA_KEYS:
        out.get("protocol", {}).pop(key, None)
    return out


def default_release_height(geometry):
    """Height above the outlet below which a release removes every grain [d].

    Clears the arch zone: 2 d above the outlet's cone section of radius a/2 + 2 without an
    obstacle, and 2 d above the obstacle's top (sphere) or tip (rod) with one, so no arch is left
    standing in the gap between obstacle and wall.
    """
    a = geometry["outlet_d"]
    base = max(3.0, a)
    if geometry["obstacle"] == "sphere":
        return max(base, geometry["obstacle_height_d"] + geometry["obstacle_diameter_d"] / 2 + 2.0)
    if geometry["obstacle"] == "rod":
        return max(base, geometry["obstacle_height_d"] + 3.0)
    return base


def reduced_units(cfg):
    """Map the config's physical values to the reduced units LAMMPS runs in.

    Returns
    -------
    dict
        ``tau_s`` (time unit [s]), ``grain_mass_g`` (mass of a grain of diameter d [g]),
        ``kn``, ``kt`` [m g / d], ``gamma_n``, ``gamma_t`` [1/tau], ``dt`` [tau].
    """
    d_m = cfg["grains"]["diameter_mm"] * 1e-3
    mass_kg = cfg["grains"]["density_kg_m3"] * math.pi / 6 * d_m**3
    tau_s = math.sqrt(d_m / G_M_S2)
    force_per_len = mass_kg * G_M_S2 / d_m
    c = cfg["contacts"]
    return {
        "tau_s": tau_s,
        "grain_mass_g": mass_kg * 1e3,
        "kn": c["kn_N_m"] / force_per_len,
        "kt": c["kt_N_m"] / force_per_len,
        "gamma_n": c["gamma_n_per_s"] * tau_s,
        "gamma_t": c["gamma_t_per_s"] * tau_s,
        "dt": c["timestep_s"] / tau_s,
    }
