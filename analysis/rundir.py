"""The run directory: ``run.json`` (metadata) + ``discharges.csv`` (one row per discharge).

DESIGN §3. Bench and twin write the same core, so one analysis reads both.

``discharges.csv`` columns, in order:

============  ======================================================================
index         integer, unique, increasing: the discharge number within the run
start_s       float, time of the release (strike) that started the flow [s]
duration_s    float >= 0, flow duration τ [s] (empty if unknown)
mass_g        float, mass discharged m [g] (empty if unknown)
grains        float >= 0, number of grains discharged (exact in simulation)
clogged       true/false: false = flow still running when cut (right-censored)
source        free text: "audio+balance", "sim", "virtual-bench", ...
============  ======================================================================

Optional columns understood here: ``excluded`` (true = kept in the table but left out
of the statistics, e.g. the start-up artefact of a simulation) and ``note``. Any other
extra column is kept and ignored.
"""

import csv
import json
import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd

from hopperlab import __version__
from hopperlab.analysis.geometry import CONE_HALF_ANGLE_DEG, GEOMETRY_KEYS, GRAIN_KEYS, Geometry, Grain
from hopperlab.errors import InputError
from hopperlab.fileio import AppendCSV, atomic_write, atomic_write_json, read_text

__all__ = [
    "DISCHARGE_COLUMNS",
    "OPTIONAL_COLUMNS",
    "RUN_KINDS",
    "Run",
    "new_run_meta",
    "read_run_json",
    "write_run_json",
    "read_discharges",
    "write_discharges",
    "DischargeWriter",
    "load_run",
    "run_param",
]

DISCHARGE_COLUMNS = ["index", "start_s", "duration_s", "mass_g", "grains", "clogged", "source"]
OPTIONAL_COLUMNS = ["excluded", "note"]
RUN_KINDS = ("bench", "virtual-bench", "sim")

_TRUE = {"true", "1", "yes", "t", "y"}
_FALSE = {"false", "0", "no", "f", "n"}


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


def _validate_meta(meta, where):
    if not isinstance(meta, dict):
        raise InputError(f"{where}: expected a JSON object")
    kind = meta.get("kind")
    if kind not in RUN_KINDS:
        raise InputError(f"{where}: 'kind' must be one of {', '.join(RUN_KINDS)}, got {kind!r}")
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
    path = Path(path)
    if path.is_dir():
        path = path / "run.json"
    if not path.exists():
        raise InputError(f"{path}: no such file")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    _validate_meta(meta, str(path))
    return meta


def _parse_bool(text, where):
    t = text.strip().lower()
    if t in _TRUE:
        return True
    if t in _FALSE:
        return False
    raise InputError(f"{where}: expected true/false, got {text!r}")


def _parse_float(text, where, *, required, minimum=None):
    t = text.strip()
    if t == "" or t.lower() in ("nan", "null", "none"):
        if required:
            raise InputError(f"{where}: value required")
        return math.nan
    try:
        value = float(t)
    except ValueError:
        raise InputError(f"{where}: expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise InputError(f"{where}: expected a finite number, got {text!r}")
    if minimum is not None and value < minimum:
        raise InputError(f"{where}: must be >= {minimum}, got {value!r}")
    return value


def read_discharges(path):
    """Read and validate ``discharges.csv``.

    Returns
    -------
    pandas.DataFrame
        The DESIGN columns with dtypes index:int, floats (NaN where empty), clogged:bool,
        source:str, plus ``excluded`` (bool, default False) and any extra columns as text.

    Raises
    ------
    InputError
        Naming the file, the line and the column of the first bad value.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "discharges.csv"
    lines = read_text(path, "a text CSV file").splitlines()
    if not lines or not lines[0].strip():
        raise InputError(f"{path}: empty file (expected header {','.join(DISCHARGE_COLUMNS)})")
    reader = csv.reader(lines)
    header = [h.strip() for h in next(reader)]
    missing = [c for c in DISCHARGE_COLUMNS if c not in header]
    if missing:
        raise InputError(f"{path}: line 1: missing column(s) {', '.join(missing)}")
    if len(set(header)) != len(header):
        raise InputError(f"{path}: line 1: duplicate column names")
    col = {name: i for i, name in enumerate(header)}
    rows = []
    seen = set()
    for lineno, fields in enumerate(reader, start=2):
        if not fields or all(not f.strip() for f in fields):
            continue
        if len(fields) != len(header):
            raise InputError(f"{path}: line {lineno}: expected {len(header)} fields, got {len(fields)}")

        def where(name):
            return f"{path}: line {lineno}, column {name}"

        idx_text = fields[col["index"]].strip()
        try:
            idx = int(idx_text)
        except ValueError:
            raise InputError(f"{where('index')}: expected an integer, got {idx_text!r}") from None
        if idx in seen:
            raise InputError(f"{where('index')}: duplicate index {idx}")
        seen.add(idx)
        row = {
            "index": idx,
            "start_s": _parse_float(fields[col["start_s"]], where("start_s"), required=False),
            "duration_s": _parse_float(fields[col["duration_s"]], where("duration_s"), required=False, minimum=0.0),
            "mass_g": _parse_float(fields[col["mass_g"]], where("mass_g"), required=False),
            "grains": _parse_float(fields[col["grains"]], where("grains"), required=False, minimum=0.0),
            "clogged": _parse_bool(fields[col["clogged"]], where("clogged")),
            "source": fields[col["source"]].strip(),
        }
        row["excluded"] = (
            _parse_bool(fields[col["excluded"]], where("excluded"))
            if "excluded" in col and fields[col["excluded"]].strip()
            else False
        )
        for name in header:
            if name not in row:
                row[name] = fields[col[name]]
        rows.append(row)
    columns = DISCHARGE_COLUMNS + ["excluded"] + [h for h in header if h not in DISCHARGE_COLUMNS and h != "excluded"]
    df = pd.DataFrame(rows, columns=columns)
    df = df.astype({"index": "int64", "start_s": float, "duration_s": float, "mass_g": float,
                    "grains": float, "clogged": bool, "excluded": bool})
    return df.sort_values("index").reset_index(drop=True)


def _row_values(row, columns):
    out = []
    for c in columns:
        v = row.get(c)
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            out.append("")
        elif isinstance(v, (bool, np.bool_)):
            out.append("true" if v else "false")
        elif c in ("index", "grains") and isinstance(v, (float, np.floating)) and float(v).is_integer():
            out.append(str(int(v)))  # counts stay integers (pandas reads a column with gaps as float)
        elif isinstance(v, (float, np.floating)):
            out.append(repr(float(v)))
        else:
            out.append(str(v))
    return out


def write_discharges(run_dir, table):
    """Write a whole discharge table atomically (temp + rename).

    ``table`` is a DataFrame or a list of dicts with at least the DESIGN columns;
    extra columns are written after them.
    """
    df = pd.DataFrame(table)
    missing = [c for c in DISCHARGE_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"discharge table lacks column(s) {missing}")
    columns = DISCHARGE_COLUMNS + [c for c in df.columns if c not in DISCHARGE_COLUMNS]
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for row in df.to_dict("records"):
        w.writerow(_row_values(row, columns))
    atomic_write(Path(run_dir) / "discharges.csv", buf.getvalue())


class DischargeWriter:
    """Append discharges to ``discharges.csv`` one row at a time, flushed (for live runs).

    Resuming: opening an existing table continues it; :attr:`next_index` is one past
    the last complete row, so numbering carries on with nothing lost or duplicated.
    """

    def __init__(self, run_dir, extra_columns=("excluded", "note")):
        self.path = Path(run_dir) / "discharges.csv"
        self.columns = DISCHARGE_COLUMNS + [c for c in extra_columns if c not in DISCHARGE_COLUMNS]
        self.next_index = 0
        if self.path.exists() and self.path.stat().st_size > 0:
            self._log = AppendCSV(self.path, self.columns)  # repairs a torn last line first
            existing = read_discharges(self.path)
            if len(existing):
                self.next_index = int(existing["index"].max()) + 1
        else:
            self._log = AppendCSV(self.path, self.columns)

    def write(self, **row):
        """Append one discharge; ``index`` defaults to :attr:`next_index`. Returns the index."""
        row.setdefault("index", self.next_index)
        self._log._write_line(_row_values(row, self.columns))
        self.next_index = int(row["index"]) + 1
        return row["index"]

    def close(self):
        self._log.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@dataclass
class Run:
    """One run directory loaded: its metadata and its discharge table."""

    path: Path
    meta: dict
    discharges: pd.DataFrame = field(repr=False)

    @property
    def name(self):
        return self.path.name

    @property
    def geometry(self):
        return self.meta["geometry"]

    def param(self, key):
        return run_param(self.meta, key)


def load_run(path):
    """Load a run directory (``run.json`` + ``discharges.csv``) into a :class:`Run`."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such run directory")
    if not path.is_dir():
        raise InputError(f"{path}: not a run directory (expected a folder with run.json and discharges.csv)")
    meta = read_run_json(path / "run.json")
    return Run(path=path, meta=meta, discharges=read_discharges(path / "discharges.csv"))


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
