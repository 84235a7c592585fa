"""User-facing errors: caught once in :func:`hopperlab.cli.main`, printed as one line, exit 2.

Raise a subclass of :class:`HopperlabError` whenever the cause is the user's input
(a file, a config value, a device that is unplugged); let genuine bugs raise anything else.
A long job asked to stop by SIGTERM sees :class:`Terminated` (a ``KeyboardInterrupt``, so it is
handled as Ctrl-C), raised by :class:`StopOnSigterm`.
"""

import signal
import threading
from contextlib import ExitStack, contextmanager

__all__ = ["HopperlabError", "InputError", "ConfigError", "DeviceError", "Terminated", "StopOnSigterm",
           "handling_signals", "ignore_between_runs"]


class HopperlabError(Exception):
    """Base class of errors a user can fix; the message is one self-explaining line."""

    exit_code = 2


class InputError(HopperlabError):
    """A missing, empty, corrupt or out-of-range input file or value."""


class ConfigError(HopperlabError):
    """A malformed configuration file or a configuration value out of range."""


class DeviceError(HopperlabError):
    """A device that cannot be opened, does not answer, or answers nonsense."""


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill PID``, systemd, a batch scheduler) asked a long job to stop: handled as
    Ctrl-C (devices closed, files saved, run ``interrupted``), exit 143 (128 + SIGTERM)."""


#: Signals this process ignores only between runs (:func:`ignore_between_runs`), not since its start.
_IGNORED_BETWEEN_RUNS = set()


def ignore_between_runs(signums):
    """Ignore ``signums`` outside :func:`handling_signals` blocks, which still handle them.

    What a sweep's local worker does with Ctrl-C: between replicas a terminal's Ctrl-C would abort
    a bed's build with a ``KeyboardInterrupt`` the pool hands back as the replica's result, inside a
    replica the run's own handler checkpoints. A signal the process was started ignoring (the
    worker of a sweep started as a shell's background job) is not one of these: it stays ignored
    inside the blocks too, as in the sweep's own process.
    """
    for sig in signums:
        if signal.getsignal(sig) is not signal.SIG_IGN:
            _IGNORED_BETWEEN_RUNS.add(sig)
        signal.signal(sig, signal.SIG_IGN)


@contextmanager
def handling_signals(handler, signums):
    """While active: ``handler(signum, frame)`` handles each of ``signums``; the handlers before are back after.

    The one place that installs signal handlers, so every long job treats them alike: nothing is
    installed outside the main thread (Python allows handlers there only: a job run from a thread
    keeps the process's), and a signal the process was started ignoring (a shell's background job
    ignores Ctrl-C) stays ignored, as Python's own Ctrl-C handler leaves it; one ignored by
    :func:`ignore_between_runs` is handled. Yields the signals it did install.
    """
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in signums:
            if signal.getsignal(sig) is not signal.SIG_IGN or sig in _IGNORED_BETWEEN_RUNS:
                old[sig] = signal.signal(sig, handler)
    try:
        yield tuple(old)
    finally:
        for sig, previous in old.items():
            signal.signal(sig, signal.SIG_DFL if previous is None else previous)  # None: set outside Python


class StopOnSigterm:
    """While active (in the main thread): SIGTERM raises :class:`Terminated` once, until :meth:`ignore`.

    What makes ``kill PID`` stop a long job the way Ctrl-C does: the acquisition sessions and
    the twin's sweeps use it around their work (installed by :func:`handling_signals`).
    """

    def __enter__(self):
        self._armed = True
        self._stack = ExitStack()
        self._stack.enter_context(handling_signals(self._handler, (signal.SIGTERM,)))
        return self

    def _handler(self, signum, frame):
        if self._armed:
            self._armed = False
            raise Terminated("SIGTERM")

    def ignore(self):
        """From now on SIGTERM is swallowed: the clean-up runs to its end."""
        self._armed = False

    def __exit__(self, *exc):
        self._stack.close()
        return False
