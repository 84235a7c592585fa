"""``discharges.csv``: one row per discharge (DESIGN §3), and :func:`load_run` (it with ``run.json``).

Bench and twin write the same core, so one analysis reads both.

Columns, in order:

============  ======================================================================
index         integer, unique, increasing: the discharge number within the run
start_s       float, time of the release (strike) that started the flow [s]
duration_s    float >= 0, flow duration τ [s] (empty if unknown)
mass_g        float, mass discharged m [g] (empty if unknown)
grains        float >= 0, number of grains discharged (exact in simulation)
clogged       true/false: false = flow still running when cut (right-censored)
source        free text: "audio+balance", "sim", "virtual-bench", ...
============  ======================================================================

Optional columns understood here (:data:`OPTIONAL_COLUMNS`): ``excluded`` (true = kept in the
table but left out of the statistics, e.g. the start-up artefact of a simulation) and ``note``.
The twin adds ``start_tau`` and ``duration_tau`` (the same times in sqrt(d/g),
:data:`SIM_EXTRA_COLUMNS`). Any other extra column is kept and ignored.

Written whole and atomically by a reduction (:func:`write_discharges`), or row by row, flushed,
by a live run (:class:`DischargeWriter`: the twin); a torn last line left by a crash is cut off
before appending again.
"""

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from hopperlab.errors import InputError
from hopperlab.fileio import AppendCSV, atomic_write, csv_rows, file_of, read_text
from hopperlab.rundir.benchlogs import MAX_READING_G
from hopperlab.rundir.meta import read_run_json, run_param

__all__ = [
    "DISCHARGE_COLUMNS",
    "OPTIONAL_COLUMNS",
    "SIM_EXTRA_COLUMNS",
    "Run",
    "read_discharges",
    "write_discharges",
    "DischargeWriter",
    "load_run",
]

DISCHARGE_COLUMNS = ["index", "start_s", "duration_s", "mass_g", "grains", "clogged", "source"]
OPTIONAL_COLUMNS = ["excluded", "note"]
#: The twin's columns after the DESIGN ones: the optional two and its times in sqrt(d/g).
SIM_EXTRA_COLUMNS = [*OPTIONAL_COLUMNS, "start_tau", "duration_tau"]

_TRUE = {"true", "1", "yes", "t", "y"}
_FALSE = {"false", "0", "no", "f", "n"}


def _parse_bool(text, where):
    t = text.strip().lower()
    if t in _TRUE:
        return True
    if t in _FALSE:
        return False
    raise InputError(f"{where}: expected true/false, got {text!r}")


#: Bounds of a discharge that can be real: a mass may be slightly negative (balance noise on an
#: empty discharge, kept for honesty) but not by more than this [g], and weighs at most the largest
#: balance reading (:data:`~hopperlab.rundir.benchlogs.MAX_READING_G`); no discharge lasts longer
#: than this [s] (eleven days).
MIN_MASS_G = -1.0
MAX_DURATION_S = 1e6
#: ... and holds at most this many grains (100 kg of 0.1 mg grains)
MAX_GRAINS = 1e12


def _parse_float(text, where, *, required, minimum=None, maximum=None):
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
    if maximum is not None and value > maximum:
        raise InputError(f"{where}: must be <= {maximum:g}, got {value!r}")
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
    path = file_of(path, "discharges.csv")
    lines = read_text(path, "a text CSV file").splitlines()
    if not lines or not lines[0].strip():
        raise InputError(f"{path}: empty file (expected header {','.join(DISCHARGE_COLUMNS)})")
    reader = iter(csv_rows(lines, path))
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
            "duration_s": _parse_float(fields[col["duration_s"]], where("duration_s"), required=False, minimum=0.0,
                                       maximum=MAX_DURATION_S),
            "mass_g": _parse_float(fields[col["mass_g"]], where("mass_g"), required=False, minimum=MIN_MASS_G,
                                   maximum=MAX_READING_G),
            "grains": _parse_float(fields[col["grains"]], where("grains"), required=False, minimum=0.0,
                                   maximum=MAX_GRAINS),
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

    def __init__(self, run_dir, extra_columns=OPTIONAL_COLUMNS):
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
