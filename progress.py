"""Progress of long work on stderr: a tqdm bar on a terminal, plain lines everywhere else.

A bar redrawn with carriage returns is unreadable in a log file, a CI job or a pipe, and
tqdm draws nothing at all there when asked to guess (``disable=None``). So every long loop
of hopperlab asks :func:`progress` for its progress object:

- on a terminal it is a tqdm bar (what tqdm does best);
- otherwise it prints one line such as
  ``hopperlab: virtual bench 3/7 runs (43%), elapsed 1:02, ETA 1:23``
  (the unit named once, plural unless the count is one)
  at least every ``interval_s`` seconds (10, or ``$HOPPERLAB_PROGRESS_S``; a heartbeat thread
  prints it even when no step finished meanwhile, so a single long step still shows life), and
  a last line when it ends if it printed any (work shorter than ``interval_s`` stays silent:
  logs and piped output of quick commands are not cluttered).

Both objects take the tqdm calls the loops make: ``update(n)``, ``set_postfix(**kw)``,
``close()``, ``n``, and work as context managers; :func:`track` wraps an iterable.
tqdm is imported only when a bar is drawn, so ``import hopperlab`` stays light.
"""

import math
import os
import sys
import threading
import time

__all__ = ["progress", "track", "PlainProgress", "format_duration", "INTERVAL_S", "INTERVAL_ENV",
           "default_interval_s"]

INTERVAL_S = 10.0  # longest silence of a plain progress line, seconds
#: The environment variable that sets another longest silence, seconds (a week-long cluster job's
#: log may want 300; a test of a seconds-long command 0.5).
INTERVAL_ENV = "HOPPERLAB_PROGRESS_S"


def default_interval_s():
    """The longest silence of plain progress lines: ``$HOPPERLAB_PROGRESS_S`` if set, else
    :data:`INTERVAL_S` [s]. A value that is not a positive number is one line, exit 2."""
    text = os.environ.get(INTERVAL_ENV, "").strip()
    if not text:
        return INTERVAL_S
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        from hopperlab.errors import InputError

        raise InputError(f"{INTERVAL_ENV}={text!r}: not a positive number of seconds")
    return value


def format_duration(seconds):
    """``seconds`` as ``m:ss`` (or ``h:mm:ss``); ``?`` when unknown (None, negative, not finite)."""
    if seconds is None or not seconds >= 0 or seconds == float("inf"):
        return "?"
    s = int(round(seconds))
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def _count(n, unit_scale):
    if not unit_scale:
        return f"{int(n)}" if float(n).is_integer() else f"{n:g}"
    for factor, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(n) >= factor:
            return f"{n / factor:.1f}{suffix}"
    return f"{n:g}"


class _Null:
    """The progress object when progress is switched off."""

    n = 0

    def update(self, n=1):
        self.n += n

    def set_postfix(self, **kw):
        pass

    def write(self, message):
        """A message line on stderr (tqdm's ``write``: not mixed into a bar)."""
        print(message, file=sys.stderr, flush=True)

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class PlainProgress:
    """Progress as plain lines on a stream that is not a terminal.

    Parameters
    ----------
    total : int or float, optional
        Amount of work (None: unknown, no percentage or ETA).
    desc : str
        What is being done ("virtual bench", "strikes").
    unit : str
        Name of one step, singular ("run", "frame"; the lines add an "s").
    initial : int or float
        Work already done before this call (a resumed run); the rate and ETA use only the
        work done since.
    unit_scale : bool
        Write large counts as 1.2k, 3.4M.
    file : text stream
        Where the lines go (default ``sys.stderr``).
    interval_s : float, optional
        A line at least this often, seconds (``update`` prints at most this often too; default
        :func:`default_interval_s`).
    heartbeat : bool
        Print from a background thread when no update came for ``interval_s``.
    clock : callable
        Monotonic clock in seconds (a test passes its own).
    """

    def __init__(self, total=None, *, desc="", unit="it", initial=0, unit_scale=False, file=None,
                 interval_s=None, heartbeat=True, clock=time.monotonic):
        self.total = total
        self.desc = desc
        self.unit = unit
        self.n = self.initial = initial
        self.unit_scale = unit_scale
        self.file = file if file is not None else sys.stderr
        self.interval_s = float(interval_s) if interval_s is not None else default_interval_s()
        self.clock = clock
        self.postfix = ""
        self.t0 = self._last = clock()
        self._lock = threading.Lock()
        self._closed = False
        self.lines = 0  # lines printed so far
        self._stop = threading.Event()
        self._thread = None
        if heartbeat:
            self._thread = threading.Thread(target=self._beat, name="progress-heartbeat", daemon=True)
            self._thread.start()

    # -- what a line says ---------------------------------------------------------------
    def eta_s(self):
        """Seconds left at the rate since the start; None while unknown."""
        if self.total is None:
            return None
        done, elapsed = self.n - self.initial, self.clock() - self.t0
        if done <= 0 or elapsed <= 0:
            return None
        return max(0.0, (self.total - self.n) * elapsed / done)

    def line(self):
        """The current progress line (without newline)."""
        count = _count(self.n, self.unit_scale)
        if self.total is not None:
            count += f"/{_count(self.total, self.unit_scale)}"
        plural = self.unit if self.unit.endswith("s") or (self.total or self.n) == 1 else self.unit + "s"
        text = f"hopperlab: {self.desc + ' ' if self.desc else ''}{count} {plural}"
        if self.total:
            text += f" ({100.0 * self.n / self.total:.0f}%)"
        text += f", elapsed {format_duration(self.clock() - self.t0)}"
        if self.total is not None:
            text += f", ETA {format_duration(self.eta_s())}"
        if self.postfix:
            text += f", {self.postfix}"
        return text

    def _print(self):
        self._last = self.clock()
        self.lines += 1
        try:
            print(self.line(), file=self.file, flush=True)
        except ValueError:  # the stream was closed under us (interpreter exit)
            pass

    # -- the tqdm calls the loops make --------------------------------------------------
    def update(self, n=1):
        with self._lock:
            self.n += n
            if not self._closed and self.clock() - self._last >= self.interval_s:
                self._print()

    def set_postfix(self, **kw):
        with self._lock:
            self.postfix = ", ".join(f"{k}={v}" for k, v in kw.items())

    def write(self, message):
        """A message line on the progress stream between the progress lines (tqdm's ``write``)."""
        with self._lock:
            print(message, file=self.file, flush=True)

    def tick(self):
        """Print a line if none was printed for ``interval_s`` (what the heartbeat calls)."""
        with self._lock:
            if not self._closed and self.clock() - self._last >= self.interval_s:
                self._print()

    def close(self):
        """Stop the heartbeat; print the final line if any line was printed before."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        with self._lock:
            if not self._closed:
                self._closed = True
                if self.lines:
                    self._print()

    def _beat(self):
        while not self._stop.wait(min(1.0, self.interval_s / 4)):
            self.tick()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _is_tty(stream):
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


def progress(total=None, *, desc="", unit="it", initial=0, enabled=True, unit_scale=False, leave=True,
             file=None, interval_s=None, heartbeat=True, **tqdm_kwargs):
    """The progress object of one long loop: a tqdm bar on a terminal, else a :class:`PlainProgress`.

    Parameters
    ----------
    total, desc, unit, initial, unit_scale
        As tqdm's.
    enabled : bool
        False gives an object that shows nothing (a ``--quiet`` run, a worker process).
    leave : bool
        Keep the finished bar on the terminal (plain lines always stay).
    file : text stream
        Default ``sys.stderr`` (looked up at call time, so a redirected stderr is honoured).
    interval_s : float, optional
        Longest silence of the plain lines, seconds (default :func:`default_interval_s`).
    heartbeat : bool
        Plain lines also while no step finishes (a background thread); False: only on updates.
    **tqdm_kwargs
        More tqdm options for the bar (``dynamic_ncols``...); ignored by the plain lines.
    """
    if not enabled:
        return _Null()
    file = file if file is not None else sys.stderr
    if _is_tty(file):
        from tqdm import tqdm

        return tqdm(total=total, desc=desc or None, unit=unit, initial=initial, unit_scale=unit_scale, leave=leave,
                    file=file, **tqdm_kwargs)
    return PlainProgress(total, desc=desc, unit=unit, initial=initial, unit_scale=unit_scale, file=file,
                         interval_s=interval_s, heartbeat=heartbeat)


def track(iterable, total=None, **kwargs):
    """Iterate over ``iterable`` with :func:`progress` (``total`` from ``len()`` when it has one).

    For loops of short items: the plain lines come on updates only (no heartbeat thread, which
    would outlive a loop left by an exception for as long as its traceback holds the generator).
    """
    if total is None and hasattr(iterable, "__len__"):
        total = len(iterable)
    with progress(total, heartbeat=False, **kwargs) as bar:
        for item in iterable:
            yield item
            bar.update(1)
