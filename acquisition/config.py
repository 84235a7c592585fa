"""``bench.toml``: the bench runner's configuration, parsed and validated.

Every bad value raises :class:`hopperlab.errors.ConfigError` with one line naming the
file and the key (``bench.toml: [balance] protocol: must be one of ...``).

Sections (all keys are optional unless marked; defaults in brackets):

``[run]``
    ``strikes`` (required, int > 0), ``strike_period_s`` [20.0], ``pulse_ms`` [40],
    ``first_strike_delay_s`` [2.0], ``final_read_delay_s`` [= strike_period_s],
    ``audio_tail_s`` [1.0: recording kept after the final read].
``[hammer]``
    ``port`` (required unless simulating), ``baudrate`` [115200], ``ready_timeout_s`` [3.0],
    ``reply_timeout_s`` [1.0].
``[balance]``
    ``port`` (required unless simulating), ``protocol`` ("mt-sics"|"and"|"ohaus", required),
    ``baudrate``/``bytesize``/``parity``/``stopbits`` [the maker's defaults, see
    :data:`hopperlab.acquisition.balance.PROTOCOLS`], ``read_lead_s``
    [3.0: the pre-strike read starts this long before the strike], ``stable_timeout_s``
    [2.0: wait that long for a stable reading, then fall back to an immediate one marked
    unstable], ``resolution_g`` [0.01]; a balance that keeps failing stops the run (saved, to
    be continued with ``--resume``) when ``max_failed_in_row`` [5; 0 = never] readings in a row
    failed, or more than ``max_failed_share`` [0.2; 1 = never] of a session's readings (judged
    from :data:`FAILED_SHARE_MIN_READS` readings on).
``[microphone]``
    ``device`` [system default; a name or index as ``hopperlab bench devices`` lists them,
    ``"none"``: a balance-only run, no audio, or ``"virtual"``: the virtual hopper's synthetic sound
    beside the real hammer and balance (the ``[simulate]`` hopper model gives each real strike its
    ring and flow; never a measurement)], ``samplerate`` [44100], ``channels`` [1],
    ``blocksize`` [1024], ``segment_s`` [600: a new WAV segment every 10 min].
``[refill]``
    ``column_mass_g`` [0 = not tracked], ``refill_below_g`` [0], ``every_strikes`` [0 = never]:
    pause, prompt the operator, resume, when the column drops below ``refill_below_g``
    (tracked from the balance) or every ``every_strikes`` strikes.
``[retry]``
    ``attempts`` [5], ``backoff_s`` [0.5], ``backoff_max_s`` [8.0], ``reopen_timeout_s`` [30.0]
    (how long a vanished port is waited for before the run stops).
``[geometry]``, ``[grain]``
    the hopper and its grains, shared with ``rig.toml`` and the twin's config: see
    :mod:`hopperlab.analysis.geometry` (``outlet_d`` and ``obstacle`` required, ``"none"`` for a
    reference run, so that a config cut short cannot turn a rod run into one; an obstacle needs
    ``obstacle_diameter_d`` and ``obstacle_height_d``). The old layout (these keys in
    ``[metadata]``, the grain's as ``grain_diameter_mm`` ...) is still read, with a warning.
``[metadata]``
    ``rod_material``, ``clamping``, ``operator``, ``notes``.
``[simulate]``
    the virtual bench behind ``--simulate`` (its hopper model and seed are also the sound of
    ``[microphone] device = "virtual"``): ``seed`` [0], the time base (``strike_period_s``,
    ``pulse_ms``, ``stable_timeout_s``, ``read_lead_s`` override ``[run]``/``[balance]`` when
    simulating), the hopper model (see :class:`~hopperlab.acquisition.virtual_hopper.HopperModel`:
    ``p_break``, ``tau_inf_s``, ``peak_gain``, ``s_pk_d``, ``s_width_d``, ``h_plug_d``,
    ``flow_rate_g_per_s``, ``settle_s``, ``fall_s``, ``column_mass_g``), the audio
    (``samplerate``, ``blocksize`` [256], ``ring_decay_s``, ``clock_offset_s`` [0]; the model's and
    the sound's defaults are :data:`~hopperlab.acquisition.virtual_hopper.MODEL_DEFAULTS`) and
    ``[[simulate.faults]]`` tables (``device``, ``kind``, ``at_strike``, ``count``/``duration_s``),
    see :data:`FAULT_KINDS`.
"""

import math
from dataclasses import dataclass, replace
from pathlib import Path

from hopperlab.analysis.geometry import Geometry, Grain, deprecated_layout
from hopperlab.errors import ConfigError
from hopperlab.acquisition.hammer import PULSE_MAX_MS
from hopperlab.acquisition.virtual_hopper import MODEL_DEFAULTS
from hopperlab.audio.envelope import MIN_SAMPLE_RATE_HZ
from hopperlab import fileio
from hopperlab.rundir.meta import NO_MICROPHONE, VIRTUAL_MICROPHONE  # run.json records the device: its format's values

__all__ = [
    "BALANCE_RESOLUTION_G",
    "BALANCE_PROTOCOLS",
    "FAILED_SHARE_MIN_READS",
    "FAULT_KINDS",
    "BenchConfig",
    "Fault",
    "load_bench_config",
    "load_toml",
    "parse_config",
    "simulated",
]

BALANCE_PROTOCOLS = ("mt-sics", "and", "ohaus")
#: The readability of the balance [g] when the config does not give ``[balance] resolution_g``.
BALANCE_RESOLUTION_G = 0.01
#: ``[balance] max_failed_share`` is judged once a session has made this many readings (before, one
#: failure would be a large share; ``max_failed_in_row`` covers a balance dead from the start).
FAILED_SHARE_MIN_READS = 10
# Faults the virtual bench can inject: device -> kinds.
FAULT_KINDS = {
    "balance": ("silence", "garbage", "unstable", "error", "overload", "vanish"),
    "hammer": ("no-ack", "drop-reply", "cooldown", "busy", "nak", "garbage", "brownout", "vanish"),
}
# Old layout: geometry and grain keys in [metadata] (grain ones prefixed), read with a warning.
_OLD_GEOMETRY_KEYS = ("outlet_d", "obstacle", "obstacle_diameter_d", "obstacle_height_d", "cone_half_angle_deg")
_OLD_GRAIN_KEYS = {"grain_diameter_mm": "diameter_mm", "grain_density_kg_m3": "density_kg_m3",
                   "grain_material": "material"}
_BENCH_GEOMETRY_KEYS = _OLD_GEOMETRY_KEYS
_BENCH_GRAIN_KEYS = ("diameter_mm", "density_kg_m3", "material")


@dataclass(frozen=True)
class Fault:
    """One injected fault of the virtual bench, starting just before strike ``at_strike``.

    ``count`` replies are affected (silence, garbage, unstable, no-ack, cooldown, busy);
    a vanished port comes back after ``duration_s`` (never if ``duration_s`` < 0).
    """

    device: str
    kind: str
    at_strike: int
    count: int = 1
    duration_s: float = 1.0


@dataclass(frozen=True)
class BenchConfig:
    """A validated ``bench.toml``. Sections are plain dicts of checked values; the hopper and the
    grain are the shared types (``hopper``: :class:`~hopperlab.analysis.geometry.Geometry`,
    ``grains``: :class:`~hopperlab.analysis.geometry.Grain`), and ``geometry`` / ``grain`` their
    ``run.json`` objects."""

    run: dict
    hammer: dict
    balance: dict
    microphone: dict
    refill: dict
    retry: dict
    metadata: dict
    simulate: dict
    faults: tuple = ()
    source: str = "bench.toml"
    hopper: Geometry = None
    grains: Grain = None

    @property
    def geometry(self):
        """The ``run.json`` geometry section (DESIGN §3)."""
        return self.hopper.as_dict()

    @property
    def grain(self):
        """The ``run.json`` grain section (DESIGN §3)."""
        return {k: v for k, v in self.grains.as_dict().items() if k in _BENCH_GRAIN_KEYS}

    @property
    def grain_mass_g(self):
        """Mass of one grain [g] (sphere of the grain diameter and density)."""
        return self.grains.mass_g

    def as_dict(self):
        """Plain dict of every value used (stored in ``run.json`` as ``config``), in the new layout."""
        out = {name: dict(getattr(self, name)) for name in
               ("run", "hammer", "balance", "microphone", "refill", "retry", "metadata", "simulate")}
        out["geometry"] = self.geometry
        out["grain"] = self.grain
        out["simulate"]["faults"] = [f.__dict__.copy() for f in self.faults]
        return out

    def with_overrides(self, **sections):
        """A copy with some keys replaced, e.g. ``with_overrides(geometry={"obstacle_height_d": 3})``.

        The result is validated again, so a bad override raises :class:`ConfigError`.
        """
        raw = self.as_dict()
        for name, values in sections.items():
            if name == "faults":
                raw["simulate"]["faults"] = [v if isinstance(v, dict) else v.__dict__.copy() for v in values]
                continue
            if name not in raw:
                raise ConfigError(f"{self.source}: unknown section [{name}]")
            raw[name].update(values)
        return parse_config(raw, self.source)


class _Section:
    """Reads and checks the keys of one TOML table; unknown keys are an error."""

    def __init__(self, raw, name, source):
        self.name = name
        self.source = source
        value = raw.get(name, {})
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: [{name}] must be a table")
        # None stands for "not given" (a round trip through BenchConfig.as_dict).
        self.raw = {k: v for k, v in value.items() if v is not None}
        self.used = set()

    def fail(self, key, msg):
        raise ConfigError(f"{self.source}: [{self.name}] {key}: {msg}")

    def _get(self, key, required):
        """(True, value) if ``key`` is given, else (False, None); a missing required key fails."""
        self.used.add(key)
        if key not in self.raw:
            if required:
                self.fail(key, "required key missing")
            return False, None
        return True, self.raw[key]

    def number(self, key, default=None, *, minimum=None, positive=False, integer=False, required=False):
        given, v = self._get(key, required)
        if not given:
            return default
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(key, f"expected a number, got {v!r}")
        if integer and not (isinstance(v, int) or float(v).is_integer()):
            self.fail(key, f"expected an integer, got {v!r}")
        if not math.isfinite(v):
            self.fail(key, f"expected a finite number, got {v!r}")
        if positive and v <= 0:
            self.fail(key, f"must be > 0, got {v!r}")
        if minimum is not None and v < minimum:
            self.fail(key, f"must be >= {minimum}, got {v!r}")
        return int(v) if integer else float(v)

    def text(self, key, default=None, *, choices=None, required=False):
        given, v = self._get(key, required)
        if not given:
            return default
        if not isinstance(v, str):
            self.fail(key, f"expected a string, got {v!r}")
        if choices is not None and v not in choices:
            self.fail(key, f"must be one of {', '.join(choices)}, got {v!r}")
        return v

    def device(self, key):
        """A sounddevice device: name (str) or index (int), None for the default."""
        self.used.add(key)
        v = self.raw.get(key)
        if v is None or v == "":
            return None
        if isinstance(v, bool) or not isinstance(v, (int, str)):
            self.fail(key, f"expected a device name or index, got {v!r}")
        return v

    def done(self, extra_allowed=()):
        unknown = set(self.raw) - self.used - set(extra_allowed)
        if unknown:
            self.fail(sorted(unknown)[0], "unknown key")


def load_bench_config(path):
    """Read and validate a ``bench.toml`` file.

    Returns
    -------
    BenchConfig

    Raises
    ------
    ConfigError
        File missing, not TOML, or a key missing / of the wrong type / out of range.
    """
    return parse_config(load_toml(path), str(Path(path)))


def load_toml(path):
    """The tables of a TOML config file (``bench.toml``, ``rig.toml``) as a dict.

    Raises
    ------
    ConfigError
        File missing, not text, or not TOML.
    """
    return fileio.load_toml(path, error=ConfigError)


def parse_config(raw, source="bench.toml"):
    """Validate a config given as a dict (the parsed TOML); see the module docstring."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: expected a table of sections")
    known = {"run", "hammer", "balance", "microphone", "refill", "retry", "geometry", "grain", "metadata", "simulate"}
    for name in raw:
        if name not in known:
            raise ConfigError(f"{source}: unknown section [{name}]")

    s = _Section(raw, "run", source)
    run = {
        "strikes": s.number("strikes", required=True, integer=True, positive=True),
        "strike_period_s": s.number("strike_period_s", 20.0, positive=True),
        "pulse_ms": s.number("pulse_ms", 40, integer=True, positive=True),
        "first_strike_delay_s": s.number("first_strike_delay_s", 2.0, minimum=0),
        "audio_tail_s": s.number("audio_tail_s", 1.0, minimum=0),
    }
    if run["pulse_ms"] > PULSE_MAX_MS:
        s.fail("pulse_ms", f"{run['pulse_ms']} ms exceeds the hammer firmware's limit of {PULSE_MAX_MS} ms")
    run["final_read_delay_s"] = s.number("final_read_delay_s", run["strike_period_s"], minimum=0)
    s.done()

    s = _Section(raw, "hammer", source)
    hammer = {
        "port": s.text("port"),
        "baudrate": s.number("baudrate", 115200, integer=True, positive=True),
        "ready_timeout_s": s.number("ready_timeout_s", 3.0, positive=True),
        "reply_timeout_s": s.number("reply_timeout_s", 1.0, positive=True),
    }
    s.done()

    s = _Section(raw, "balance", source)
    protocol = s.text("protocol", required=True, choices=BALANCE_PROTOCOLS)
    balance = {  # serial settings left None take the maker's defaults (acquisition.balance.PROTOCOLS)
        "port": s.text("port"),
        "protocol": protocol,
        "baudrate": s.number("baudrate", None, integer=True, positive=True),
        "bytesize": s.number("bytesize", None, integer=True, positive=True),
        "parity": s.text("parity", None, choices=("N", "E", "O", "M", "S")),
        "stopbits": s.number("stopbits", None, positive=True),
        "read_lead_s": s.number("read_lead_s", 3.0, minimum=0),
        "stable_timeout_s": s.number("stable_timeout_s", 2.0, positive=True),
        "resolution_g": s.number("resolution_g", BALANCE_RESOLUTION_G, positive=True),
        "max_failed_in_row": s.number("max_failed_in_row", 5, integer=True, minimum=0),
        "max_failed_share": s.number("max_failed_share", 0.2, minimum=0),
    }
    if balance["max_failed_share"] > 1:
        s.fail("max_failed_share", f"must be a share in [0, 1], got {balance['max_failed_share']}")
    if balance["bytesize"] not in (None, 5, 6, 7, 8):
        s.fail("bytesize", f"must be 5, 6, 7 or 8, got {balance['bytesize']}")
    if balance["stopbits"] not in (None, 1, 1.5, 2):
        s.fail("stopbits", f"must be 1, 1.5 or 2, got {balance['stopbits']}")
    if balance["stable_timeout_s"] > balance["read_lead_s"] > 0:
        s.fail("stable_timeout_s", f"{balance['stable_timeout_s']} s is longer than read_lead_s "
                                   f"({balance['read_lead_s']} s): the read would overlap the strike")
    if balance["read_lead_s"] >= run["strike_period_s"]:
        s.fail("read_lead_s", f"{balance['read_lead_s']} s is not shorter than run.strike_period_s "
                              f"({run['strike_period_s']} s): the read would start before the previous strike")
    s.done()

    s = _Section(raw, "microphone", source)
    microphone = {
        "device": s.device("device"),
        "samplerate": s.number("samplerate", 44100, integer=True, minimum=MIN_SAMPLE_RATE_HZ),
        "channels": s.number("channels", 1, integer=True, positive=True),
        "blocksize": s.number("blocksize", 1024, integer=True, positive=True),
        "segment_s": s.number("segment_s", 600.0, positive=True),
    }
    if isinstance(microphone["device"], str) and microphone["device"].strip().lower() in (NO_MICROPHONE,
                                                                                         VIRTUAL_MICROPHONE):
        microphone["device"] = microphone["device"].strip().lower()
    s.done()

    s = _Section(raw, "refill", source)
    refill = {
        "column_mass_g": s.number("column_mass_g", 0.0, minimum=0),
        "refill_below_g": s.number("refill_below_g", 0.0, minimum=0),
        "every_strikes": s.number("every_strikes", 0, integer=True, minimum=0),
    }
    if refill["refill_below_g"] > 0 and refill["column_mass_g"] <= refill["refill_below_g"]:
        s.fail("refill_below_g", f"{refill['refill_below_g']} g needs column_mass_g above it, "
                                 f"got {refill['column_mass_g']} g")
    s.done()

    s = _Section(raw, "retry", source)
    retry = {
        "attempts": s.number("attempts", 5, integer=True, positive=True),
        "backoff_s": s.number("backoff_s", 0.5, minimum=0),
        "backoff_max_s": s.number("backoff_max_s", 8.0, minimum=0),
        "reopen_timeout_s": s.number("reopen_timeout_s", 30.0, minimum=0),
    }
    s.done()

    hopper, grains, raw_metadata = _geometry_and_grain(raw, source)
    s = _Section({"metadata": raw_metadata}, "metadata", source)
    metadata = {
        "rod_material": s.text("rod_material", ""),
        "clamping": s.text("clamping", "", choices=("", "suspended", "clamped", "hinged")),
        "operator": s.text("operator", ""),
        "notes": s.text("notes", ""),
    }
    s.done()

    s = _Section(raw, "simulate", source)
    simulate = {
        "seed": s.number("seed", 0, integer=True, minimum=0),
        "strike_period_s": s.number("strike_period_s", 0.7, positive=True),
        "pulse_ms": s.number("pulse_ms", 20, integer=True, positive=True),
        "first_strike_delay_s": s.number("first_strike_delay_s", 0.3, minimum=0),
        "read_lead_s": s.number("read_lead_s", 0.12, minimum=0),
        "stable_timeout_s": s.number("stable_timeout_s", 0.1, positive=True),
        "p_break": s.number("p_break", MODEL_DEFAULTS["p_break"], minimum=0),
        "tau_inf_s": s.number("tau_inf_s", MODEL_DEFAULTS["tau_inf_s"], positive=True),
        "peak_gain": s.number("peak_gain", MODEL_DEFAULTS["peak_gain"], minimum=0),
        "s_pk_d": s.number("s_pk_d", MODEL_DEFAULTS["s_pk_d"], positive=True),
        "s_width_d": s.number("s_width_d", MODEL_DEFAULTS["s_width_d"], positive=True),
        "h_plug_d": s.number("h_plug_d", MODEL_DEFAULTS["h_plug_d"], positive=True),
        "flow_rate_g_per_s": s.number("flow_rate_g_per_s", None, positive=True),
        "settle_s": s.number("settle_s", MODEL_DEFAULTS["settle_s"], minimum=0),
        "fall_s": s.number("fall_s", MODEL_DEFAULTS["fall_s"], minimum=0),
        "column_mass_g": s.number("column_mass_g", None, positive=True),
        "samplerate": s.number("samplerate", MODEL_DEFAULTS["samplerate"], integer=True, positive=True),
        "blocksize": s.number("blocksize", 256, integer=True, positive=True),
        "hammer_min_gap_ms": s.number("hammer_min_gap_ms", 100, integer=True, minimum=0),
        "clock_offset_s": s.number("clock_offset_s", 0.0),
        "ring_decay_s": s.number("ring_decay_s", MODEL_DEFAULTS["ring_decay_s"], positive=True),
        "operator_delay_s": s.number("operator_delay_s", 0.1, minimum=0),
    }
    if simulate["p_break"] > 1:
        s.fail("p_break", f"must be a probability in [0, 1], got {simulate['p_break']}")
    if simulate["stable_timeout_s"] > simulate["read_lead_s"] > 0:
        s.fail("stable_timeout_s", f"{simulate['stable_timeout_s']} s is longer than read_lead_s "
                                   f"({simulate['read_lead_s']} s)")
    faults = tuple(_parse_fault(f, i, source) for i, f in enumerate(s.raw.get("faults", [])))
    s.done(extra_allowed=("faults",))

    return BenchConfig(run=run, hammer=hammer, balance=balance, microphone=microphone, refill=refill,
                       retry=retry, metadata=metadata, simulate=simulate, faults=faults, source=source,
                       hopper=hopper, grains=grains)


def _geometry_and_grain(raw, source):
    """The hopper and grain of a bench config, and its ``[metadata]`` table without them.

    Reads the shared ``[geometry]`` / ``[grain]`` tables, or the old layout (the same keys in
    ``[metadata]``, the grain's prefixed ``grain_``) with a warning on stderr.
    """
    metadata = raw.get("metadata", {})
    if not isinstance(metadata, dict):
        raise ConfigError(f"{source}: [metadata] must be a table")
    metadata = {k: v for k, v in metadata.items() if v is not None}
    geometry, grain = raw.get("geometry", {}), raw.get("grain", {})
    old_geo = {k: metadata.pop(k) for k in _OLD_GEOMETRY_KEYS if k in metadata}
    old_grain = {new: metadata.pop(old) for old, new in _OLD_GRAIN_KEYS.items() if old in metadata}
    if old_geo or old_grain:
        if "geometry" in raw or "grain" in raw:
            raise ConfigError(f"{source}: [metadata] {next(iter({**old_geo, **old_grain}))}: "
                              "give the geometry and grain in [geometry] and [grain] only")
        deprecated_layout(source, "geometry and grain keys in [metadata]", "[geometry] and [grain] tables")
        geometry, grain = old_geo, old_grain
    hopper = Geometry.from_table(geometry, source, keys=_BENCH_GEOMETRY_KEYS, required=("obstacle",)).require_passage(source)
    grains = Grain.from_table(grain, source, keys=_BENCH_GRAIN_KEYS)
    return hopper, grains, metadata


def _parse_fault(raw, i, source):
    name = f"simulate.faults[{i}]"
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: [{name}] must be a table")
    s = _Section({name: raw}, name, source)
    device = s.text("device", required=True, choices=tuple(FAULT_KINDS))
    kind = s.text("kind", required=True, choices=FAULT_KINDS[device])
    fault = Fault(device=device, kind=kind,
                  at_strike=s.number("at_strike", required=True, integer=True, minimum=0),
                  count=s.number("count", 1, integer=True, positive=True),
                  duration_s=s.number("duration_s", 1.0))
    s.done()
    return fault


def simulated(config):
    """The config as the virtual bench runs it: ``[simulate]`` time base replaces the bench's.

    Ports are left to the virtual devices; the microphone rate and block size become the
    simulated ones (a low rate keeps the virtual bench light).
    """
    sim = config.simulate
    run = {**config.run, "strike_period_s": sim["strike_period_s"], "pulse_ms": sim["pulse_ms"],
           "first_strike_delay_s": sim["first_strike_delay_s"]}
    run["final_read_delay_s"] = min(config.run["final_read_delay_s"], sim["strike_period_s"])
    run["audio_tail_s"] = min(config.run["audio_tail_s"], 0.3)
    balance = {**config.balance, "read_lead_s": sim["read_lead_s"], "stable_timeout_s": sim["stable_timeout_s"]}
    device = NO_MICROPHONE if config.microphone["device"] == NO_MICROPHONE else None  # else the virtual one
    microphone = {**config.microphone, "device": device, "samplerate": sim["samplerate"],
                  "blocksize": sim["blocksize"]}
    hammer = {**config.hammer, "ready_timeout_s": min(config.hammer["ready_timeout_s"], 1.0)}
    retry = {**config.retry, "backoff_s": min(config.retry["backoff_s"], 0.05),
             "backoff_max_s": min(config.retry["backoff_max_s"], 0.2),
             "reopen_timeout_s": min(config.retry["reopen_timeout_s"], 3.0)}
    return replace(config, run=run, balance=balance, microphone=microphone, hammer=hammer, retry=retry)
