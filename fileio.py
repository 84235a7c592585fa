"""Crash-safe file writing shared by every part that writes a run directory.

Two rules (DESIGN §3): a file is either written atomically (temp file in the same
directory, fsync, rename) or appended row by row with a flush after each row, so a
crash at any moment leaves every completed row readable and no partial file that
looks complete.
"""

import csv
import io
import json
import math
import os
from pathlib import Path

from hopperlab.errors import InputError

__all__ = ["atomic_write", "atomic_write_json", "check_outputs", "check_output_dir", "csv_rows", "json_safe", "AppendCSV", "read_text",
           "read_json_object", "parse_toml", "load_toml"]


def read_text(path, what="a text file", *, noun="file", error=InputError, encoding="utf-8"):
    """The whole text of a file, or a one-line error naming it.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file should be, for the error when it does not decode ("a text CSV file").
    noun : str
        What is missing, for the error when there is no such file ("config file").
    error : type
        The :class:`~hopperlab.errors.HopperlabError` subclass raised.
    encoding : str

    Raises
    ------
    error
        ``<path>: no such <noun>``, ``<path>: a directory, not <what>``, ``<path>: not <what>`` or
        ``<path>: cannot read (<reason>)``.
    """
    path = Path(path)
    if path.is_dir():
        raise error(f"{path}: a directory, not {what}")
    if not path.is_file():
        raise error(f"{path}: no such {noun}")
    try:
        return path.read_text(encoding=encoding)
    except UnicodeDecodeError:
        raise error(f"{path}: not {what}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror})") from None


def read_json_object(path, *, noun="file", error=InputError):
    """The JSON object (dict) a file holds, or a one-line error naming it.

    Raises
    ------
    error
        As :func:`read_text`, or ``<path>: not valid JSON (<where>)``, or ``<path>: expected a JSON object``.
    """
    text = read_text(path, "a UTF-8 JSON file", noun=noun, error=error)
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise error(f"{path}: expected a JSON object")
    return obj


def csv_rows(lines, path, *, dicts=False, fieldnames=None):
    """Every row of CSV ``lines`` (lists of fields, or dicts with ``dicts``/``fieldnames``, like
    ``csv.DictReader``); a line the csv module refuses (a field over its size limit, a NUL byte)
    is one :class:`InputError` naming the file and the line, not a traceback."""
    import csv

    reader = csv.DictReader(lines, fieldnames=fieldnames) if dicts or fieldnames else csv.reader(lines)
    try:
        return list(reader)
    except csv.Error as exc:
        raise InputError(f"{path}: line {reader.line_num}: not a CSV row ({exc})") from None


def parse_toml(text, source, error=InputError):
    """The tables of TOML ``text`` as a dict, or ``<source>: not valid TOML (<reason>)``."""
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{source}: not valid TOML ({exc})") from None


def load_toml(path, noun="config file", error=InputError):
    """The tables of a TOML file as a dict; a missing, undecodable or malformed file is one
    ``error`` line naming it (see :func:`read_text`)."""
    return parse_toml(read_text(path, "a UTF-8 text file", noun=noun, error=error), Path(path), error)


def atomic_write(path, data):
    """Write ``data`` (str or bytes) to ``path`` atomically: temp + fsync + rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    mode = "wb" if isinstance(data, (bytes, bytearray)) else "w"
    try:
        with open(tmp, mode, **({} if mode == "wb" else {"encoding": "utf-8", "newline": ""})) as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:  # a full disk, a signal: no temp debris, the old file (if any) intact
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def check_outputs(outputs, *, inputs=(), force=False):
    """Refuse, before any work is done, output files that cannot or must not be written.

    Parameters
    ----------
    outputs : iterable of path-like
        The files a command will write (None entries are skipped).
    inputs : iterable of path-like
        The files it reads: an output may never be one of them, ``force`` or not.
    force : bool
        Replace existing outputs (always atomically); without it an existing file is an error.

    Raises
    ------
    InputError
        One line naming the path: a directory where a file is expected, an input of the same
        command, the same file for two outputs, an existing file without ``force``, or a place no file can be created in (a
        missing or read-only directory, /proc): probed by creating and removing a temp file.
    """
    import tempfile

    ins = set()
    for p in inputs:
        if p is not None and Path(p).exists():
            ins.add(Path(p).resolve())
    seen = set()
    for out in outputs:
        if out is None or str(out) == "-":
            continue
        out = Path(out)
        key = out.resolve()
        if key in seen:
            raise InputError(f"{out}: given for two outputs; each output needs its own file")
        seen.add(key)
        if out.is_dir():
            raise InputError(f"{out}: is a directory; give a file name to write")
        if out.exists() and out.resolve() in ins:
            raise InputError(f"{out}: is also an input of this command; write the output elsewhere")
        if out.exists() and not force:
            raise InputError(f"{out}: exists; use --force to replace it")
        parent = out.parent
        if not parent.is_dir():
            raise InputError(f"{out}: cannot write: {parent} is not a directory")
        try:
            with tempfile.NamedTemporaryFile(dir=parent, prefix=f".{out.name}.probe"):
                pass
        except OSError as exc:
            raise InputError(f"{out}: cannot write there ({exc.strerror or exc})") from None


def check_output_dir(directory, *, inputs=(), force=False):
    """Refuse, before any work is done, an output directory that cannot or must not be written.

    ``directory`` may not exist yet (it is created later, with its parents). It must not be a
    file, nor one of ``inputs``, nor hold one; an existing directory that holds anything needs
    ``force`` (the command then replaces the files of its own names there, atomically, and leaves
    the rest). Raises :class:`~hopperlab.errors.InputError` with one line naming the path.
    """
    import tempfile

    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise InputError(f"{d}: is a file; give a directory to write into")
    resolved = d.resolve()
    for p in inputs:  # the output may not be an input, nor hold one (--force could replace it)
        if p is not None and Path(p).exists() and (resolved == Path(p).resolve() or resolved in Path(p).resolve().parents):
            raise InputError(f"{d}: is an input of this command (or holds one); write the output elsewhere")
    if d.is_dir() and any(d.iterdir()) and not force:
        raise InputError(f"{d}: holds files already; use --force to replace what this command writes there, "
                         "or give another directory")
    probe = d
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise InputError(f"{d}: cannot write: {probe} is not a directory")
    try:
        with tempfile.NamedTemporaryFile(dir=probe, prefix=".hopperlab.probe"):
            pass
    except OSError as exc:
        raise InputError(f"{d}: cannot write there ({exc.strerror or exc})") from None


def _fsync_dir(directory):
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def json_safe(obj):
    """Recursively turn numpy scalars/arrays into plain Python and NaN/inf into None."""
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [json_safe(v) for v in obj.tolist()]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def atomic_write_json(path, obj):
    """Write ``obj`` as indented JSON atomically (NaN written as null)."""
    atomic_write(path, json.dumps(json_safe(obj), indent=2, allow_nan=False) + "\n")


class AppendCSV:
    """Append-only CSV log: header written once, each row flushed (and fsynced) as it happens.

    Re-opening an existing file continues it (resume); its header must match ``columns``.
    A trailing partial line left by a crash is cut off before appending, so no row is
    ever glued to a torn one.

    Parameters
    ----------
    path : path-like
    columns : sequence of str
    fsync : bool
        fsync after every row (default True: rows are rare, losing one is not acceptable).
    """

    def __init__(self, path, columns, *, fsync=True):
        self.path = Path(path)
        self.columns = list(columns)
        self.fsync = fsync
        self.path.parent.mkdir(parents=True, exist_ok=True)
        new = not self.path.exists() or self.path.stat().st_size == 0
        if not new:
            self._repair_tail()
            with open(self.path, encoding="utf-8", newline="") as fh:
                header = next(csv.reader(fh), [])
            if header != self.columns:
                from hopperlab.errors import InputError

                raise InputError(f"{self.path}: header {header} does not match expected columns {self.columns}")
        self._fh = open(self.path, "a", encoding="utf-8", newline="")
        if new:
            self._write_line(self.columns)

    def _repair_tail(self):
        with open(self.path, "rb+") as fh:
            data = fh.read()
            if data and not data.endswith(b"\n"):
                cut = data.rfind(b"\n") + 1
                fh.truncate(cut)

    def _write_line(self, values):
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(values)
        self._fh.write(buf.getvalue())
        self._fh.flush()
        if self.fsync:
            os.fsync(self._fh.fileno())

    def write(self, row):
        """Append one row given as a mapping (missing keys written empty) and flush it."""
        unknown = set(row) - set(self.columns)
        if unknown:
            raise KeyError(f"unknown columns for {self.path.name}: {sorted(unknown)}")
        self._write_line(["" if row.get(c) is None else _fmt(row.get(c)) for c in self.columns])

    def close(self):
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _fmt(value):
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):  # numpy scalar -> Python
        value = value.item()
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return value
