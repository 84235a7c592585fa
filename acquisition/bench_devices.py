"""How the bench procedure opens its devices: the real drivers on the ports of ``bench.toml``.

:func:`~hopperlab.acquisition.runner.run_bench` is given a :class:`BenchDevices` (this one
for the lab, :class:`~hopperlab.acquisition.virtual_bench.VirtualBench` for
``--simulate``) and knows the devices only through it, so the procedure never reads a
port name or builds a driver itself. With ``[microphone] device = "virtual"`` the hammer and the
balance are the lab's, on their ports, and the microphone is the virtual hopper's sound
(:class:`~hopperlab.acquisition.virtual_audio.VirtualAudio`): the runner reports every strike it
writes (:meth:`BenchDevices.strike_fired`) and the sound gets that strike's ring and flow.
"""

import sys

from hopperlab.errors import DeviceError

__all__ = ["BenchDevices", "CLOCK_EVERY_S"]

CLOCK_EVERY_S = 0.5
"""Longest time between two (host time, audio frame) pairs of the microphone, seconds."""


class BenchDevices:
    """How the runner opens the devices; subclassed by the virtual bench.

    ``open_hammer()``, ``open_balance()`` return opened driver objects (context managers);
    ``open_microphone(audio_dir, resume, clock_sink, session)`` returns a started
    :class:`~hopperlab.acquisition.microphone.Microphone`;
    ``strike_fired(row)`` hears of each strike the runner has written;
    ``operator(message)`` blocks until the operator has refilled the hopper.
    """

    def __init__(self, config):
        self.config = config
        self.virtual_audio = None  # the VirtualAudio of [microphone] device = "virtual"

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

    def open_microphone(self, audio_dir, resume, clock_sink, session=0):
        from hopperlab.rundir.meta import VIRTUAL_MICROPHONE
        from hopperlab.acquisition.microphone import Microphone

        c = self.config.microphone
        device = c["device"]
        if device == VIRTUAL_MICROPHONE:
            from hopperlab.acquisition.virtual_audio import VirtualAudio

            self.virtual_audio = VirtualAudio.from_config(self.config, run_dir=audio_dir.parent, session=session)
            device = self.virtual_audio.microphone
        return Microphone(device, c["samplerate"], c["channels"], c["blocksize"], out_dir=audio_dir,
                          segment_s=c["segment_s"], resume=resume, clock_sink=clock_sink,
                          clock_every_s=CLOCK_EVERY_S).start()

    def strike_fired(self, row):
        """The ``hammer.csv`` row of a strike just written: a virtual microphone gives it its sound."""
        if self.virtual_audio is not None:
            self.virtual_audio.on_strike(row)

    def operator(self, message):
        print(f"\n{message}\nPress Enter to resume.", file=sys.stderr, flush=True)
        try:
            input()
        except EOFError:
            raise DeviceError("refill needed but no operator input (stdin closed); the run is saved, "
                              "continue it with --resume") from None

    def close(self):
        """Called once at the end of the session (virtual devices stop here, a virtual microphone's
        truth is written)."""
        if self.virtual_audio is not None:
            self.virtual_audio.close()
