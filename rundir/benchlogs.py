"""The bench's raw logs: ``hammer.csv``, ``balance.csv``, ``clock.csv``, ``virtual_truth.csv``, ``audio/``.

Written by the bench runner (:mod:`hopperlab.acquisition.runner`) as things happen: one row
appended and fsynced per event (:class:`~hopperlab.fileio.AppendCSV`), so a crash at any moment
leaves every completed row readable and at most a torn last line, which :func:`read_rows` skips
and the next append cuts off. Read by the bench reduction (:mod:`hopperlab.audio.bench_run`).

- ``hammer.csv`` (:data:`HAMMER_COLUMNS`): one row per strike fired. ``strike`` is the run's
  numbering (kept across ``--resume``), ``seq`` the board's counter (restarts with the board);
  times in host monotonic seconds (``host_time_s``, ``host_off_s``), ``audio_time_s`` on the
  audio timebase, ``board_on_us``/``board_off_us`` the board's own clock [µs]; ``status`` is
  ``ok``, ``retried``, ``unconfirmed`` or ``interrupted``.
- ``balance.csv`` (:data:`BALANCE_COLUMNS`): one row per balance read; ``strike`` is the strike
  the read precedes, ``purpose`` ``pre-strike``, ``resume``, ``refill`` or ``final``;
  ``mass_g`` empty when the read ``failed``; ``stable`` true/false; ``raw`` the balance's line.
- ``clock.csv`` (:data:`CLOCK_COLUMNS`): (host monotonic time, audio stream time, audio frame)
  pairs, at least every second; frames count from the first frame of the first segment.
- ``virtual_truth.csv`` (:data:`BENCH_TRUTH_COLUMNS`, :func:`append_truth`; virtual bench, and a
  bench run whose microphone is virtual): the hopper model's ground truth, one row per strike,
  numbered like ``hammer.csv`` (``mass_g`` empty when a real balance weighed the grains).
- ``audio/audio_NNNN.wav``: the recording in segments cut on exact frames (:func:`segment_path`,
  :func:`segment_paths`); their concatenation is the recording.

Every ``session`` column counts the acquisition sessions of the run (0, then one more per
``--resume``); ``note`` says what went wrong, if anything.
"""

import math
import re
from pathlib import Path

import numpy as np

from hopperlab.errors import InputError
from hopperlab.fileio import AppendCSV, csv_rows, read_text

__all__ = ["HAMMER_COLUMNS", "BALANCE_COLUMNS", "CLOCK_COLUMNS", "BENCH_TRUTH_COLUMNS", "BENCH_LOGS", "MAX_READING_G",
           "cell_float", "read_rows", "read_bench_log", "append_truth", "check_numbers", "BenchLogTail", "open_bench_log",
           "read_strike_times", "segment_path", "segment_paths"]

HAMMER_COLUMNS = ["seq", "host_time_s", "audio_time_s", "pulse_ms", "board_on_us", "board_off_us", "status",
                  "strike", "host_off_s", "session", "attempts", "note"]
BALANCE_COLUMNS = ["host_time_s", "audio_time_s", "mass_g", "stable", "purpose", "raw",
                   "strike", "unit", "status", "session", "note"]
CLOCK_COLUMNS = ["host_time_s", "stream_time_s", "frame", "session"]
BENCH_TRUTH_COLUMNS = ["strike", "session", "strike_host_s", "broke", "flowing", "flow_start_s", "flow_end_s",
                       "duration_s", "mass_g", "clogged"]
#: file name -> its columns, for every append-only CSV log of a bench run
BENCH_LOGS = {"hammer.csv": HAMMER_COLUMNS, "balance.csv": BALANCE_COLUMNS, "clock.csv": CLOCK_COLUMNS,
              "virtual_truth.csv": BENCH_TRUTH_COLUMNS}


def cell_float(text):
    """The number in one cell of a bench log; NaN when the cell is empty or holds no finite number.

    The logs leave a cell empty for what was not measured (a failed balance read, a strike
    without audio time), so a missing number is NaN rather than an error.

    Examples
    --------
    >>> cell_float("1.25"), cell_float(""), cell_float("inf")
    (1.25, nan, nan)
    """
    try:
        v = float(text)
    except (TypeError, ValueError):
        return math.nan
    return v if math.isfinite(v) else math.nan


def read_rows(path, columns=None):
    """Rows of an append-only CSV log as dicts of strings ([] if the file does not exist).

    A torn last line (a crash mid-write) is not a row and is skipped.

    Parameters
    ----------
    path : path-like
    columns : sequence of str, optional
        Columns the header must hold.

    Raises
    ------
    InputError
        The file is not UTF-8 text, or its header lacks one of ``columns``.
    """
    path = Path(path)
    if not path.exists():
        return []
    if path.is_dir():
        raise InputError(f"{path}: is a directory, not a text CSV file")
    try:
        with open(path, encoding="utf-8", newline="") as fh:  # newline="": a torn "\r" stays torn
            text = fh.read()
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text CSV file") from None
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]  # a torn last line is not a row
    if not text.strip():
        return []  # created, but the crash came before its header was complete
    lines = text.splitlines()
    header = csv_rows(lines[:1], path)[0]
    if columns is not None:
        missing = [c for c in columns if c not in header]
        if missing:
            raise InputError(f"{path}: line 1: missing column(s) {', '.join(missing)}")
    return csv_rows(lines, path, dicts=True)


#: The largest balance reading that can be real [g] (no lab balance for a hopper weighs 100 kg).
MAX_READING_G = 1e5
# file -> column -> (required, integer, (low, high) or None): the numbers the reduction uses
_NUMBERS = {
    "hammer.csv": {"host_time_s": (True, False, None), "strike": (True, True, (0, None)),
                   "session": (False, True, (0, None))},
    "balance.csv": {"host_time_s": (True, False, None), "strike": (True, True, (0, None)),
                    "session": (False, True, (0, None)), "mass_g": (False, False, (-MAX_READING_G, MAX_READING_G))},
    "clock.csv": {"host_time_s": (True, False, None), "stream_time_s": (True, False, None),
                  "frame": (True, True, (0, None)), "session": (False, True, (0, None))},
}


def _check_numbers(path, name, rows, first_line=2):
    check_numbers(path, _NUMBERS.get(name, {}), rows, first_line)


def check_numbers(path, spec, rows, first_line=2):
    """Refuse a row whose numbers are not numbers: ``spec`` maps a column to (required, integer,
    (low, high) or None); the one-line :class:`InputError` names the file, the line and the column."""
    for line, row in enumerate(rows, start=first_line):
        for col, (required, integer, bounds) in spec.items():
            text = (row.get(col) or "").strip()
            if not text:
                if required:
                    raise InputError(f"{path}: line {line}: {col} is empty")
                continue
            try:
                value = float(text)
            except ValueError:
                raise InputError(f"{path}: line {line}: {col} = {text!r} is not a number") from None
            if not math.isfinite(value) or (integer and not value.is_integer()):
                raise InputError(f"{path}: line {line}: {col} = {text!r} is not a finite "
                                 f"{'integer' if integer else 'number'}")
            low, high = bounds or (None, None)
            if (low is not None and value < low) or (high is not None and value > high):
                raise InputError(f"{path}: line {line}: {col} = {text} is out of range "
                                 f"[{'-inf' if low is None else f'{low:g}'}, {'inf' if high is None else f'{high:g}'}]")


def read_bench_log(run_dir, name):
    """The rows of one of the bench's logs (``name`` a key of :data:`BENCH_LOGS`), checked: the
    columns, and the numbers the reduction uses (finite; integers where counted; readings within
    ±:data:`MAX_READING_G`).

    Raises
    ------
    InputError
        The file is missing (not a bench run directory), undecodable, lacks a column, or holds a
        number that is not one (the message names the line and the column).
    """
    path = Path(run_dir) / name
    if not path.exists():
        raise InputError(f"{path}: no such file (not a bench run directory?)")
    rows = read_rows(path, BENCH_LOGS[name])
    _check_numbers(path, name, rows)
    return rows


class BenchLogTail:
    """Follows one of the bench's logs as it grows (the live view, :mod:`hopperlab.audio.live`).

    Each :meth:`read` returns the rows completed since the previous call, checked as
    :func:`read_bench_log` checks them, at a cost proportional to what was appended (a log of
    hours is not re-read every poll). A line still being written is left for the next call.

    Parameters
    ----------
    run_dir : path-like
    name : str
        A key of :data:`BENCH_LOGS`.
    """

    def __init__(self, run_dir, name):
        self.path = Path(run_dir) / name
        self.name = name
        self._offset = 0
        self._header = None
        self._line = 1  # lines consumed, the header included

    def read(self):
        """The rows appended since the last call (dicts of strings; [] while the file is missing).

        Raises
        ------
        InputError
            Undecodable text, a header without the log's columns, or a number that is not one.
        """
        if not self.path.exists():
            return []
        if self.path.is_dir():
            raise InputError(f"{self.path}: is a directory, not a text CSV file")
        if self.path.stat().st_size < self._offset:  # replaced by a shorter file: start again
            self._offset, self._header, self._line = 0, None, 1
        with open(self.path, "rb") as fh:
            fh.seek(self._offset)
            data = fh.read()
        end = data.rfind(b"\n") + 1
        if end == 0:
            return []
        try:
            lines = data[:end].decode("utf-8").splitlines()
        except UnicodeDecodeError:
            raise InputError(f"{self.path}: not a text CSV file") from None
        self._offset += end
        if self._header is None:
            if not lines[0].strip():
                return []
            self._header = csv_rows(lines[:1], self.path)[0]
            missing = [c for c in BENCH_LOGS[self.name] if c not in self._header]
            if missing:
                raise InputError(f"{self.path}: line 1: missing column(s) {', '.join(missing)}")
            lines = lines[1:]
        rows = csv_rows(lines, self.path, fieldnames=self._header)
        _check_numbers(self.path, self.name, rows, first_line=self._line + 1)
        self._line += len(lines)
        return rows


def open_bench_log(run_dir, name):
    """An :class:`~hopperlab.fileio.AppendCSV` on one of the bench's logs (continues an existing one)."""
    return AppendCSV(Path(run_dir) / name, BENCH_LOGS[name])


def append_truth(run_dir, truth, session, *, masses=True):
    """Append one session's hopper-model truth to ``virtual_truth.csv``, numbered like ``hammer.csv``.

    Parameters
    ----------
    run_dir : path-like
    truth : sequence of StrikeTruth
        :meth:`hopperlab.acquisition.virtual_hopper.HopperModel.ground_truth` (host times [s]).
    session : int
        The session they belong to; each is matched to that session's ``hammer.csv`` row of the
        same host time (within 50 ms; ``strike`` is empty when none is).
    masses : bool
        Write the model's discharged mass [g]; False when a real balance weighed the grains (the
        model decided only the sound), which leaves ``mass_g`` empty.
    """
    rows = [r for r in read_rows(Path(run_dir) / "hammer.csv") if r["session"] == str(session)]
    times = [(float(r["host_time_s"]), int(r["strike"])) for r in rows]
    with open_bench_log(run_dir, "virtual_truth.csv") as out:
        for t in truth:
            near = min(times, key=lambda x: abs(x[0] - t.strike_s), default=None)
            strike = near[1] if near is not None and abs(near[0] - t.strike_s) < 0.05 else None
            out.write({"strike": strike, "session": session, "strike_host_s": float(t.strike_s),
                       "broke": bool(t.broke), "flowing": bool(t.flowing), "flow_start_s": float(t.flow_start_s),
                       "flow_end_s": float(t.flow_end_s), "duration_s": float(t.duration_s),
                       "mass_g": float(t.mass_g) if masses else None, "clogged": bool(t.clogged)})


def read_strike_times(path):
    """Strike times on the audio timebase from a bench ``hammer.csv`` (DESIGN §3).

    Only ``audio_time_s`` (and ``status``, if there) is needed, so a hand-made table of strike times
    serves too (``hopperlab audio durations --strikes``).

    Rows with an empty ``audio_time_s`` (strike not placed on the audio clock) and rows whose
    ``status`` starts with ``ERR`` (the firmware refused: no strike) are skipped.

    Returns
    -------
    ndarray, float64
        Strike times [s], in file order (must be increasing).
    """
    path = Path(path)
    text = read_text(path, "a text CSV file")
    rows = iter(csv_rows(text.splitlines(), path))
    header = [h.strip() for h in next(rows, [])]
    if "audio_time_s" not in header:
        raise InputError(f"{path}: line 1: no 'audio_time_s' column (expected the bench's hammer.csv)")
    col = header.index("audio_time_s")
    status_col = header.index("status") if "status" in header else None
    times = []
    for lineno, fields in enumerate(rows, start=2):
        if not fields or all(not f.strip() for f in fields):
            continue
        if len(fields) != len(header):
            if lineno == len(text.splitlines()) and not text.endswith("\n"):
                break  # a torn last line left by a crash
            raise InputError(f"{path}: line {lineno}: expected {len(header)} fields, got {len(fields)}")
        if status_col is not None and fields[status_col].strip().upper().startswith("ERR"):
            continue
        value = fields[col].strip()
        if value == "":
            continue
        try:
            t = float(value)
        except ValueError:
            raise InputError(f"{path}: line {lineno}, column audio_time_s: expected a number, got {value!r}") from None
        if not math.isfinite(t) or t < 0:
            raise InputError(f"{path}: line {lineno}, column audio_time_s: expected a time >= 0, got {value!r}")
        if times and t <= times[-1]:
            raise InputError(f"{path}: line {lineno}, column audio_time_s: {t} is not after the previous strike {times[-1]}")
        times.append(t)
    return np.asarray(times, np.float64)


def segment_path(audio_dir, index, prefix="audio"):
    """The file of audio segment ``index``: ``<audio_dir>/<prefix>_<index:04d>.wav``."""
    return Path(audio_dir) / f"{prefix}_{int(index):04d}.wav"


def segment_paths(audio_dir, prefix="audio"):
    """The recording's WAV segments in ``audio_dir``, in order."""
    pat = re.compile(rf"^{re.escape(prefix)}_(\d{{4,}})\.wav$")
    found = [(int(m.group(1)), p) for p in Path(audio_dir).glob(f"{prefix}_*.wav") if (m := pat.match(p.name))]
    return [p for _, p in sorted(found)]
