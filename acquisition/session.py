"""The acquisition session engine: what the bench and the imaging rig procedures share.

A procedure (the bench's strike schedule in :mod:`hopperlab.acquisition.runner`, the rig's
height scan in :mod:`hopperlab.acquisition.rig`) is a subclass of :class:`Session`. The
engine owns the run directory's life; the procedure owns its devices, its tables and its
steps. What the engine guarantees, the same for both:

- **The run directory.** A new run refuses a directory that already holds one (unless the
  procedure finds it a failed start that recorded nothing, :meth:`Session.replace_empty_start`); a resume
  needs the run's metadata file, refuses a run of the other kind (virtual vs. hardware)
  and a run that is complete with nothing left of its plan.
- **The metadata file** (``run.json`` / ``rig.json``): ``sessions`` counts the sessions;
  ``status`` is ``running`` while one runs, then ``complete``, ``interrupted`` (Ctrl-C or
  SIGTERM: devices closed, files saved) or ``stopped`` (an error; its message in
  ``stop_reason``). After ``kill -9`` it still says ``running`` and ``resume`` continues.
- **log.txt**: one timestamped line per event, flushed and fsynced, the drivers' warnings
  (``hopperlab.acquisition.*`` loggers) included.
- **The tables** (:meth:`Session.table`): append-only CSVs, every row flushed and fsynced
  when written, so a crash at any moment leaves every completed row on disk.
- **Progress** on stderr: units done of units planned, resumed runs counting from what
  is on disk.

A procedure sets the class attributes (``meta_file``, ``holds``, ...) and implements the
hooks, called in this order: :meth:`~Session.read_meta` (resume) or
:meth:`~Session.new_meta`, :meth:`~Session.check_resume`, :meth:`~Session.plan`,
:meth:`~Session.open_files`, then in :meth:`~Session.run`: :meth:`~Session.open_devices`,
:meth:`~Session.procedure`, and always :meth:`~Session.close_devices`.
"""

import abc
import logging
import math
import os
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

from hopperlab.errors import ConfigError, InputError, StopOnSigterm, Terminated
from hopperlab.fileio import AppendCSV, check_dir_writable

__all__ = ["Session", "Log", "DriverLog"]

DRIVER_LOGGER = "hopperlab.acquisition"
"""The logger whose warnings (drivers' reconnects, garbage lines...) go into ``log.txt``."""


class Log:
    """``log.txt``: one UTC-stamped line per event, flushed and fsynced (rare lines).

    Parameters
    ----------
    path : path-like
        Opened for appending (a resumed run continues its log).
    echo : callable, optional
        Also receives every message (e.g. printed to stderr).
    stamp_host_time : bool
        Write the host's monotonic time (``t=<s>``, the clock of the run's tables) after
        the UTC stamp; the bench's crash markers are found by it.
    """

    def __init__(self, path, echo=None, *, stamp_host_time=True):
        self._fh = open(path, "a", encoding="utf-8")
        self._echo = echo
        self._stamp_host_time = stamp_host_time
        self._lock = threading.Lock()

    def __call__(self, msg, *, host_time=None, echo=True):
        """Write ``msg``; ``host_time`` [s, monotonic] dates it (default now); ``echo=False``: log only."""
        line = datetime.now(timezone.utc).isoformat(timespec="milliseconds")
        if self._stamp_host_time:
            line += f" t={time.monotonic() if host_time is None else host_time:.6f}"
        with self._lock:
            self._fh.write(f"{line} {msg}\n")
            self._fh.flush()
            os.fsync(self._fh.fileno())
        if echo and self._echo is not None:
            self._echo(msg)

    def close(self):
        self._fh.close()


class DriverLog(logging.Handler):
    """Copies the drivers' warnings (garbage lines, reconnects...) into ``log.txt``.

    A warning seen before (a balance answering the same garbage to every request) is counted,
    not written again: it is written the first time, again with its count at 10, 100, 1000...
    repeats, and :meth:`close_counts` writes the final count of each repeated one.
    """

    MAX_COUNTED = 200
    """Distinct warnings counted (beyond, new ones are written every time)."""

    def __init__(self, log):
        super().__init__(logging.WARNING)
        self._log = log
        self._seen = {}

    def emit(self, record):
        msg = f"{record.name.rsplit('.', 1)[-1]}: {record.getMessage()}"
        if msg not in self._seen and len(self._seen) >= self.MAX_COUNTED:
            self._log(msg, echo=False)
            return
        n = self._seen[msg] = self._seen.get(msg, 0) + 1
        if n == 1:
            self._log(msg, echo=False)
        elif math.log10(n).is_integer():
            self._log(f"{msg} (seen {n} times so far; repeats are counted, not written)", echo=False)

    def close_counts(self):
        """Write how often each repeated warning was seen in all."""
        for msg, n in self._seen.items():
            if n > 1:
                self._log(f"{msg} (seen {n} times in all)", echo=False)
        self._seen.clear()


class Session(abc.ABC):
    """One acquisition session (a fresh run, or a ``resume`` of one) over a run directory.

    Constructing it checks the directory and reads or creates the metadata, works out the
    plan and opens the tables and the log; :meth:`run` then opens the devices, runs the
    procedure and closes everything whatever happens.

    Parameters
    ----------
    run_dir : path-like
        Created if needed; must not hold a run unless ``resume``.
    kind : str
        The metadata's ``kind`` (``"bench"``, ``"virtual-bench"``, ``"imaging-rig"``,
        ``"virtual-imaging-rig"``); a resume must be of the same kind.
    resume : bool
        Continue the run in ``run_dir``.
    progress : bool
        Progress on stderr (:func:`hopperlab.progress.progress`).
    echo : callable, optional
        Also receives every log message.

    Raises
    ------
    InputError
        A run is there and ``resume`` is false; nothing to resume; the run is complete.
    ConfigError
        The run to resume is of another kind (or, per procedure, another plan).
    """

    meta_file = "run.json"
    """The run's metadata file (JSON), written atomically."""
    holds = ("run.json",)
    """Files whose presence means the directory holds a run."""
    subdirs = ()
    """Sub-directories created with the run directory."""
    label = "run"
    """What the directory holds, in messages."""
    unit = ("unit", "units")
    """One step of the plan, singular and plural (progress, messages)."""
    first_session = 0
    """The number of a run's first session (the tables' ``session`` column)."""
    stamp_host_time = True
    """``log.txt`` lines carry the host's monotonic time (:class:`Log`)."""

    def __init__(self, run_dir, kind, *, resume=False, progress=False, echo=None):
        d = self.dir = Path(run_dir)
        self.kind = kind
        self.resume = resume
        self.progress = progress
        self._tables = []
        if resume and not (d / self.meta_file).exists():
            raise InputError(f"{d}: nothing to resume (no {self.meta_file})")
        self._replaced = None
        if not resume and any((d / name).exists() for name in self.holds):
            self._replaced = self.replace_empty_start()
            if self._replaced is None:
                raise InputError(f"{d}: already holds a {self.label}; use --resume to continue it or choose another --out")
        elif not resume and d.is_dir() and any(d.iterdir()):
            # Files of something else (a day's notes, another tool's output): a run is not mixed into them.
            raise InputError(f"{d}: holds other files and no {self.label}; a new {self.label} goes into a new or "
                             "empty directory (choose another --out)")
        if resume:
            self.meta = self.read_meta()
            old = self.meta.get("kind")
            if old != kind:
                raise ConfigError(f"{d}: holds a {old} run; resume it "
                                  f"{'with' if str(old).startswith('virtual-') else 'without'} --simulate")
            self.check_resume(self.meta)
        else:
            self.meta = self.new_meta()
        was_complete = resume and self.meta.get("status") == "complete"
        previous = int(self.meta.get("sessions", 0))
        self.session = previous + self.first_session
        check_dir_writable(d)
        d.mkdir(parents=True, exist_ok=True)
        for sub in self.subdirs:
            (d / sub).mkdir(exist_ok=True)
        self.plan_done, self.plan_total = self.plan()
        if was_complete and self.plan_done >= self.plan_total:
            raise InputError(f"{d}: the run is complete ({self.plan_done} {self.unit[1]}); nothing to resume")
        self.meta["sessions"] = previous + 1
        self.meta["status"] = "running"
        self.write_meta()
        self.log = Log(d / "log.txt", echo, stamp_host_time=self.stamp_host_time)
        self.open_files()
        if self._replaced:
            self.log(self._replaced)
        self.log(f"session {self.session} {'resumed' if resume else 'started'}: {self.plan_done} of {self.plan_total} "
                 f"{self.unit[1]} done, kind={kind}")

    # -- hooks of a procedure ----------------------------------------------------------
    @abc.abstractmethod
    def read_meta(self):
        """The metadata of the run being resumed (a dict)."""

    @abc.abstractmethod
    def write_meta(self):
        """Write ``self.meta`` atomically to :attr:`meta_file`."""

    @abc.abstractmethod
    def new_meta(self):
        """The metadata of a new run (a dict with ``kind``)."""

    def replace_empty_start(self):
        """A new run where one is already: if the one there is a start that failed having recorded
        nothing, remove its files and return a line for the log saying so; else None (refused).

        The default refuses always; a procedure that can tell an empty start overrides it.
        """
        return None

    def check_resume(self, meta):
        """Refuse (ConfigError) a resume the run on disk cannot take; update ``meta`` for it."""

    @abc.abstractmethod
    def plan(self):
        """``(done, planned)``: units already on disk (0 for a new run) and units in the plan."""

    def open_files(self):
        """Open the procedure's tables (:meth:`table`); ``self.log`` is open."""

    def open_devices(self):
        """Open the devices (first step of :meth:`run`)."""

    @abc.abstractmethod
    def procedure(self, bar):
        """The steps of the plan; ``bar.update(1)`` after each unit."""

    def close_devices(self, status):
        """Close the devices; ``status`` is how the session ends (``complete``...)."""

    def summary(self):
        """One line for the log (and its echo) when the session ends, whatever the end; None: none."""
        return None

    # -- the engine ----------------------------------------------------------------------
    def table(self, name, columns):
        """An append-only CSV of the run directory (every row fsynced), closed when the session ends."""
        t = AppendCSV(self.dir / name, columns)
        self._tables.append(t)
        return t

    def run(self):
        """Open the devices, run the procedure, close everything; return the status (``"complete"``).

        Ctrl-C and SIGTERM end the session ``interrupted`` (KeyboardInterrupt re-raised);
        any error ends it ``stopped`` (the error re-raised); either way the devices are
        closed, the tables closed and the metadata written.
        """
        from hopperlab.progress import progress

        bar = progress(self.plan_total, initial=self.plan_done, desc=self.unit[1], unit=self.unit[0],
                       enabled=self.progress, leave=False)
        driver_log = DriverLog(self.log)
        drivers = logging.getLogger(DRIVER_LOGGER)
        drivers.addHandler(driver_log)
        status = "stopped"
        with StopOnSigterm() as sigterm:
            try:
                self.open_devices()
                self.procedure(bar)
                status = "complete"
                self.log("run complete")
            except KeyboardInterrupt as exc:
                status = "interrupted"
                who = "SIGTERM" if isinstance(exc, Terminated) else "the operator (Ctrl-C)"
                self.log(f"interrupted by {who}; devices closed, files saved; continue with --resume")
                raise
            except Exception as exc:
                self.meta["stop_reason"] = str(exc)
                self.log(f"run stopped: {exc}")
                raise
            finally:
                sigterm.ignore()
                bar.close()
                try:
                    self.close_devices(status)
                finally:
                    for t in self._tables:
                        t.close()
                    self.meta["status"] = status
                    self.write_meta()
                    line = self.summary()
                    if line:
                        self.log(line)
                    drivers.removeHandler(driver_log)
                    driver_log.close_counts()
                    self.log(f"session {self.session} ended: {status}")
                    self.log.close()
        return status
