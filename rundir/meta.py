"""Run metadata: ``run.json`` (bench, virtual bench, twin) and ``rig.json`` (imaging rig).

``run.json`` (DESIGN §3) is one JSON object::

    {"kind": "bench" | "virtual-bench" | "sim", "hopperlab_version", "created_utc",
     "geometry": {"outlet_d", "cone_half_angle_deg", "obstacle", "obstacle_diameter_d",
                  "obstacle_height_d", ...},
     "grain": {"diameter_mm", "density_kg_m3", "material", ...},
     ...kind-specific sections (config, bench, devices, sessions, status...)}

A bench run (kinds ``bench``, ``virtual-bench``) also says where its sound came from,
``"audio_source"``: ``"microphone"`` (a sound card), ``"virtual"`` (synthesized by the virtual
hopper: the virtual bench, or ``[microphone] device = "virtual"`` beside the real hammer and
balance; not a measurement) or ``"none"`` (a balance-only run); :func:`audio_source` reads it
(and tells it from the config for a run written before the key existed).

Lengths in grain diameters carry ``_d``. The geometry and grain keys are checked by their one
definition, :class:`~hopperlab.analysis.geometry.Geometry` and
:class:`~hopperlab.analysis.geometry.Grain`. It is written whole and atomically (temp + rename)
each time it changes, so a reader never sees half of it.

``rig.json`` is the imaging rig's counterpart (kind ``imaging-rig`` or ``virtual-imaging-rig``):
the same ``geometry`` and ``grain`` objects (the rig scans the height, so it has no
``obstacle_height_d``), ``config`` (the validated rig.toml), ``devices``, ``calibration_file``,
``sessions``, ``status``, ``updated_utc``. The rig writes it atomically as it goes.
"""

from datetime import datetime, timezone
from pathlib import Path

from hopperlab import __version__
from hopperlab.analysis.geometry import CONE_HALF_ANGLE_DEG, GEOMETRY_KEYS, GRAIN_KEYS, Geometry, Grain
from hopperlab.errors import InputError
from hopperlab.fileio import atomic_write_json, file_of, read_json_object

__all__ = ["RUN_KINDS", "RIG_KINDS", "AUDIO_SOURCES", "new_run_meta", "write_run_json", "read_run_json", "read_rig_json",
           "run_param", "NO_MICROPHONE", "VIRTUAL_MICROPHONE", "audio_source", "virtual_audio_note", "virtual_audio_runs"]

RUN_KINDS = ("bench", "virtual-bench", "sim")
#: ``run.json`` ``audio_source`` of a bench run (module docstring)
AUDIO_SOURCES = ("microphone", "virtual", "none")
#: ``[microphone] device`` (in ``run.json``'s config) of a balance-only run: no audio is recorded, the
#: masses are all it measures.
NO_MICROPHONE = "none"
#: ``[microphone] device`` of a run whose sound is synthesized (the virtual hopper's) while the hammer and
#: the balance are real: it tests the serial devices end to end; its τ are not measurements.
VIRTUAL_MICROPHONE = "virtual"
RIG_KINDS = ("imaging-rig", "virtual-imaging-rig")


def new_run_meta(kind, geometry, grain, **extra):
    """Build the ``run.json`` dictionary of DESIGN §3.

    Parameters
    ----------
    kind : {"bench", "virtual-bench", "sim"}
    geometry : dict
        ``outlet_d``, ``obstacle`` ("none"|"rod"|"sphere"), ``obstacle_diameter_d``,
        ``obstacle_height_d``; ``cone_half_angle_deg`` defaults to
        :data:`~hopperlab.analysis.geometry.CONE_HALF_ANGLE_DEG`. Checked by
        :class:`~hopperlab.analysis.geometry.Geometry` (as is ``grain`` by ``Grain``).
    grain : dict
        ``diameter_mm``, ``density_kg_m3``, ``material``.
    **extra
        Kind-specific sections (``config``, ``devices``, ...), stored as given.
    """
    geometry = {"cone_half_angle_deg": CONE_HALF_ANGLE_DEG, **geometry}
    meta = {
        "kind": kind,
        "hopperlab_version": __version__,
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "geometry": geometry,
        "grain": dict(grain),
    }
    meta.update(extra)
    _validate_meta(meta, "run.json")
    return meta


def audio_source(meta):
    """Where a run's sound came from: ``"microphone"``, ``"virtual"``, ``"none"`` (module docstring),
    or None for a run without sound (the twin). The run's ``audio_source`` if it has one, else
    its config's ``[microphone] device`` and its kind."""
    if meta.get("audio_source") is not None:
        return meta["audio_source"]
    kind = meta.get("kind")
    if kind not in ("bench", "virtual-bench"):
        return None
    device = ((meta.get("config") or {}).get("microphone") or {}).get("device")
    if device == NO_MICROPHONE:
        return "none"
    return "virtual" if kind == "virtual-bench" or device == VIRTUAL_MICROPHONE else "microphone"


def virtual_audio_note(meta):
    """The one line that marks a lab run whose sound was synthesized (``[microphone] device =
    "virtual"``), or None: its τ must never be taken for a measurement. (A virtual-bench run is
    marked by its kind: every device of it was virtual.)"""
    if meta.get("kind") != "bench" or audio_source(meta) != "virtual":
        return None
    return ('virtual audio ([microphone] device = "virtual"): the sound is the virtual hopper\'s, synthesized '
            "around the real strikes; τ and the clock check are not measurements, the masses are the real "
            "balance's (the model's truth: virtual_truth.csv)")


def virtual_audio_runs(names):
    """The one line of a table over runs (``summarize``, ``compare``) naming those whose sound was
    virtual (:func:`virtual_audio_note`)."""
    return (f"virtual audio ([microphone] device = \"virtual\") in {', '.join(names)}: <tau> there is the virtual "
            "hopper's synthetic sound, not a measurement; <m> is the real balance's")


def _validate_meta(meta, where):
    if not isinstance(meta, dict):
        raise InputError(f"{where}: expected a JSON object")
    kind = meta.get("kind")
    if kind not in RUN_KINDS:
        raise InputError(f"{where}: 'kind' must be one of {', '.join(RUN_KINDS)}, got {kind!r}")
    if meta.get("audio_source", AUDIO_SOURCES[0]) not in AUDIO_SOURCES:
        raise InputError(f"{where}: 'audio_source' must be one of {', '.join(AUDIO_SOURCES)}, "
                         f"got {meta['audio_source']!r}")
    geo = meta.get("geometry")
    if not isinstance(geo, dict):
        raise InputError(f"{where}: missing 'geometry' object")
    # The shared keys are checked by their one definition; other keys are kept as they are.
    Geometry.from_table({k: geo[k] for k in GEOMETRY_KEYS if k in geo}, where, error=InputError)
    grain = meta.get("grain")
    if not isinstance(grain, dict):
        raise InputError(f"{where}: missing 'grain' object")
    Grain.from_table({k: grain[k] for k in GRAIN_KEYS if k in grain}, where, error=InputError)


def write_run_json(run_dir, meta):
    """Validate and write ``run.json`` atomically."""
    _validate_meta(meta, str(Path(run_dir) / "run.json"))
    atomic_write_json(Path(run_dir) / "run.json", meta)


def read_run_json(path):
    """Read and validate ``run.json`` (``path`` is the file or its run directory)."""
    path = file_of(path, "run.json")
    meta = read_json_object(path)
    _validate_meta(meta, str(path))
    return meta


def run_param(meta, key):
    """Look up a parameter by name in ``run.json``: top level, then geometry, grain, any section.

    A dotted key (``config.mu``) addresses a nested value directly. Returns None if absent.
    """
    if "." in key:
        node = meta
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                return None
            node = node[part]
        return node
    if key in meta and not isinstance(meta[key], dict):
        return meta[key]
    for section in ("geometry", "grain"):
        if key in meta.get(section, {}):
            return meta[section][key]
    for value in meta.values():
        if isinstance(value, dict) and key in value and not isinstance(value[key], dict):
            return value[key]
    return None


def read_rig_json(path):
    """Read ``rig.json`` (``path`` is the file or its rig run directory).

    Raises
    ------
    InputError
        No such file, not JSON, or no ``geometry`` object with ``obstacle_diameter_d`` (what the
        arch analysis needs to label a run).
    """
    path = file_of(path, "rig.json")
    meta = read_json_object(path, noun="file (not an imaging-rig run?)")
    geometry = meta.get("geometry")
    if not isinstance(geometry, dict) or "obstacle_diameter_d" not in geometry:
        raise InputError(f"{path}: missing geometry.obstacle_diameter_d")
    return meta
