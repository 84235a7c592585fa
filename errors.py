"""User-facing errors: caught once in :func:`hopperlab.cli.main`, printed as one line, exit 2.

Raise a subclass of :class:`HopperlabError` whenever the cause is the user's input
(a file, a config value, a device that is unplugged); let genuine bugs raise anything else.
"""

__all__ = ["HopperlabError", "InputError", "ConfigError", "DeviceError"]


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
