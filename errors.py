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
           "handling_signals"]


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


@contextmanager
def handling_signals(handler, signums, *, keep_ignored=True):
    """While active: ``handler(signum, frame)`` handles each of ``signums``; the handlers before are back after.

    The one place that installs signal handlers, so every long job treats them alike: nothing is
    installed outside the main thread (Python allows handlers there only: a job run from a thread
    keeps the process's), and a signal the process was started ignoring (a shell's background job
    ignores Ctrl-C) stays ignored, as Python's own Ctrl-C handler leaves it, unless
    ``keep_ignored=False`` (a twin run inside a sweep's worker, which ignores Ctrl-C only between
    runs). Yields the signals it did install.
    """
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in signums:
            if not keep_ignored or signal.getsignal(sig) is not signal.SIG_IGN:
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
