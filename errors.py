"""User-facing errors: caught once in :func:`hopperlab.cli.main`, printed as one line, exit 2.

Raise a subclass of :class:`HopperlabError` whenever the cause is the user's input
(a file, a config value, a device that is unplugged); let genuine bugs raise anything else.
A long job asked to stop by SIGTERM sees :class:`Terminated` (a ``KeyboardInterrupt``, so it is
handled as Ctrl-C), raised by :class:`StopOnSigterm`.
"""

import signal
import threading

__all__ = ["HopperlabError", "InputError", "ConfigError", "DeviceError", "Terminated", "StopOnSigterm"]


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


class StopOnSigterm:
    """While active (in the main thread): SIGTERM raises :class:`Terminated` once, until :meth:`ignore`.

    What makes ``kill PID`` stop a long job the way Ctrl-C does: the acquisition sessions and
    the twin's sweeps use it around their work.
    """

    def __enter__(self):
        self._armed = True
        self._installed = False
        if threading.current_thread() is threading.main_thread():
            old = signal.getsignal(signal.SIGTERM)
            if old is not signal.SIG_IGN:
                self._old = signal.SIG_DFL if old is None else old
                signal.signal(signal.SIGTERM, self._handler)
                self._installed = True
        return self

    def _handler(self, signum, frame):
        if self._armed:
            self._armed = False
            raise Terminated("SIGTERM")

    def ignore(self):
        """From now on SIGTERM is swallowed: the clean-up runs to its end."""
        self._armed = False

    def __exit__(self, *exc):
        if self._installed:
            signal.signal(signal.SIGTERM, self._old)
