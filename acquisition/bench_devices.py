"""How the bench procedure opens its devices: the real drivers on the ports of ``bench.toml``.

:func:`~hopperlab.acquisition.runner.run_bench` is given a :class:`BenchDevices` (this one
for the lab, :class:`~hopperlab.acquisition.virtual_bench.VirtualBench` for
``--simulate``) and knows the devices only through it, so the procedure never reads a
port name or builds a driver itself.
"""

import sys

from hopperlab.errors import DeviceError

__all__ = ["BenchDevices", "CLOCK_EVERY_S"]

CLOCK_EVERY_S = 0.5
"""Longest time between two (host time, audio frame) pairs of the microphone, seconds."""


class BenchDevices:
    """How the runner opens the devices; subclassed by the virtual bench.

    ``open_hammer()``, ``open_balance()`` return opened driver objects (context managers);
    ``open_microphone(audio_dir, resume, clock_sink)`` returns a started
    :class:`~hopperlab.acquisition.microphone.Microphone`;
    ``operator(message)`` blocks until the operator has refilled the hopper.
    """

    def __init__(self, config):
        self.config = config

    def open_hammer(self):
        from hopperlab.acquisition.hammer import Hammer

        c = self.config.hammer
        if not c["port"]:
            raise DeviceError(f"{self.config.source}: [hammer] port: required for a bench run")
        return Hammer(c["port"], baudrate=c["baudrate"], ready_timeout=c["ready_timeout_s"],
                      timeout=c["reply_timeout_s"], reconnect_timeout=self.config.retry["reopen_timeout_s"]).open()

    def open_balance(self):
        from hopperlab.acquisition.balance import Balance

        c = self.config.balance
        if not c["port"]:
            raise DeviceError(f"{self.config.source}: [balance] port: required for a bench run")
        serial = {k: c[k] for k in ("baudrate", "bytesize", "parity", "stopbits") if c[k] is not None}
        return Balance(c["port"], protocol=c["protocol"], probe=False,
                       reconnect_timeout=self.config.retry["reopen_timeout_s"], **serial).open()

    def open_microphone(self, audio_dir, resume, clock_sink):
        from hopperlab.acquisition.microphone import Microphone

        c = self.config.microphone
        return Microphone(c["device"], c["samplerate"], c["channels"], c["blocksize"], out_dir=audio_dir,
                          segment_s=c["segment_s"], resume=resume, clock_sink=clock_sink,
                          clock_every_s=CLOCK_EVERY_S).start()

    def operator(self, message):
        print(f"\n{message}\nPress Enter to resume.", file=sys.stderr, flush=True)
        try:
            input()
        except EOFError:
            raise DeviceError("refill needed but no operator input (stdin closed); the run is saved, "
                              "continue it with --resume") from None

    def close(self):
        """Called once at the end of the run (virtual devices stop here)."""
