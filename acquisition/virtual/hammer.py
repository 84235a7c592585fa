"""Virtual solenoid hammer: the firmware protocol of DESIGN §5 served on a pty.

:class:`HammerProtocol` mirrors ``firmware/hammer/hammer_core.cpp`` line for line
(both replay ``firmware/transcripts/hammer.txt``); :class:`VirtualHammer` serves it
on a pseudo-terminal with the Arduino's habits: it reboots (coil off, counters
cleared, banner after ``boot_delay_s``) whenever the host opens the port, and its
``micros()`` is a 32-bit counter that wraps.
"""

import collections
import time

from hopperlab.acquisition.hammer import MIN_GAP_MS, PULSE_MAX_MS
from hopperlab.acquisition.virtual.board import WRAP as _WRAP
from hopperlab.acquisition.virtual.board import VirtualBoard

__all__ = ["HammerProtocol", "VirtualHammer", "HAMMER_FAULTS"]

PROTOCOL_VERSION = 1
LINE_MAX = 40

# Faults a test can queue with VirtualHammer.inject(); each one consumes one FIRE.
HAMMER_FAULTS = {
    "ignore": "the FIRE line is lost on the wire: no pulse, no reply",
    "drop_reply": "the coil fires but its OK and DONE replies are lost",
    "busy": "the board answers ERR BUSY without firing",
    "cooldown": "the board answers ERR COOLDOWN <ms_left> without firing",
    "nak": "the board received a garbled line and answers ERR SYNTAX",
    "garbage": "line noise comes back instead of a reply; no pulse",
    "brownout": "the coil's inrush resets the board just after OK FIRE: no DONE, READY instead",
}


class HammerProtocol:
    """The hammer firmware's protocol state machine (host mirror of ``hammer::Core``).

    Parameters
    ----------
    reply : callable(str)
        Receives each reply line, without terminator.
    coil : callable(bool), optional
        Receives every coil switch.
    pulse_max_ms, min_gap_ms : int
        Longest pulse accepted and shortest gap after a pulse, milliseconds.
    """

    def __init__(self, reply, coil=None, pulse_max_ms=PULSE_MAX_MS, min_gap_ms=MIN_GAP_MS):
        self.reply = reply
        self.coil = coil or (lambda on: None)
        self.pulse_max_ms = int(pulse_max_ms)
        self.min_gap_ms = int(min_gap_ms)
        self.on = False
        self.fires = 0
        self._t_on = 0
        self._pulse_us = 0
        self._cooling = False
        self._t_off = 0

    def boot(self, now_us):
        self.coil(False)
        self.on = False
        self.fires = 0
        self._cooling = False
        self.reply(f"READY hopperlab-hammer {PROTOCOL_VERSION}")

    def poll(self, now_us):
        """End the pulse when its time is up (``now_us`` is the 32-bit board clock)."""
        if self.on and (now_us - self._t_on) % _WRAP >= self._pulse_us:
            self.coil(False)
            self.on = False
            self._cooling = True
            self._t_off = now_us
            self.reply(f"DONE {self.fires} {now_us}")
        if self._cooling and (now_us - self._t_off) % _WRAP >= self.min_gap_ms * 1000:
            self._cooling = False

    def feed_line(self, raw, now_us):
        """One received line (bytes, terminator removed); returns the accepted pulse in ms or None."""
        self.poll(now_us)
        if len(raw) > LINE_MAX:
            self.reply("ERR SYNTAX line too long")
            return None
        line = "".join(chr(b) if 0x20 <= b < 0x7F else "?" for b in raw.rstrip(b"\r")).rstrip(" ")
        if not line:
            return None
        if line == "PING":
            self.reply(f"PONG hopperlab-hammer {PROTOCOL_VERSION}")
        elif line == "STATUS":
            self.reply(
                f"STATUS fires={self.fires} pulse_max_ms={self.pulse_max_ms} "
                f"min_gap_ms={self.min_gap_ms} uptime_us={now_us}"
            )
        elif line.startswith("FIRE "):
            arg = line[5:]
            if not (arg.isdigit() and arg.isascii() and len(arg) <= 9):
                self.reply(f"ERR SYNTAX {line}")
                return None
            return self._fire(int(arg), now_us)
        else:
            self.reply(f"ERR SYNTAX {line}")
        return None

    def _fire(self, pulse_ms, now_us):
        if self.on:
            self.reply("ERR BUSY")
            return None
        if not 1 <= pulse_ms <= self.pulse_max_ms:
            self.reply(f"ERR RANGE pulse_ms={pulse_ms} allowed=1..{self.pulse_max_ms}")
            return None
        if self._cooling:
            left_us = self.min_gap_ms * 1000 - (now_us - self._t_off) % _WRAP
            self.reply(f"ERR COOLDOWN {(left_us + 999) // 1000}")
            return None
        self.fires += 1
        self.on = True
        self._t_on = now_us
        self._pulse_us = pulse_ms * 1000
        self.coil(True)
        self.reply(f"OK FIRE {self.fires} {now_us}")
        return pulse_ms


class VirtualHammer(VirtualBoard):
    """The hammer board on a pseudo-terminal.

    Parameters
    ----------
    on_fire : callable(seq, pulse_ms, host_time), optional
        Called (in the serving thread) when the coil is energised; ``host_time`` is
        ``time.monotonic()`` at that moment.  The virtual hopper plugs in here.
    pulse_max_ms, min_gap_ms : int
        Firmware limits (DESIGN §5 defaults 100 and 1000).
    boot_delay_s : float
        Time from the host opening the port to the READY banner (the bootloader's
        wait on a real Uno is about 1.6 s).
    clock_us : callable() -> int, optional
        Board clock in microseconds (taken modulo 2**32).  Default: time since the
        last boot, scaled by ``1 + drift`` and started at ``micros0``.
    micros0 : int
        Board clock at boot (set near 2**32 to exercise the wrap).
    drift : float
        Relative rate error of the board's oscillator (a ceramic resonator is ~1e-3).
    """

    def __init__(self, on_fire=None, pulse_max_ms=PULSE_MAX_MS, min_gap_ms=MIN_GAP_MS, boot_delay_s=0.05, *,
                 clock_us=None, micros0=0, drift=0.0):
        self.on_fire = on_fire
        self._faults = collections.deque()
        self._mute_seq = None  # seq whose replies are being dropped
        self._brownout = False
        self.coil_on = False
        self.coil_history = []  # (host_time, on) of every switch
        self.protocol = HammerProtocol(self._reply, self._coil, pulse_max_ms, min_gap_ms)
        super().__init__("hammer", boot_delay_s, clock_us=clock_us, micros0=micros0, drift=drift)

    # -- test controls -----------------------------------------------------
    def inject(self, fault, count=1, *, ms_left=500):
        """Queue ``count`` faults applied to the next FIRE commands (see HAMMER_FAULTS)."""
        if fault not in HAMMER_FAULTS:
            raise ValueError(f"unknown hammer fault {fault!r}; known: {', '.join(HAMMER_FAULTS)}")
        with self.lock:
            self._faults.extend([(fault, ms_left)] * count)

    @property
    def fires(self):
        return self.protocol.fires

    # -- protocol plumbing ---------------------------------------------------
    def _reply(self, line):
        if self._mute_seq is not None and (line.startswith("OK FIRE ") or line.startswith("DONE ")):
            if line.split()[-2] == str(self._mute_seq):
                if line.startswith("DONE "):
                    self._mute_seq = None
                return
        self.send(line)

    def _coil(self, on):
        self.coil_on = on
        self.coil_history.append((time.monotonic(), on))

    # -- serving hooks (reset on open, power lost on unplug: VirtualBoard) ------
    def _power_off(self):
        # The Uno's pins float on a reset or power loss (gate pull-down: coil off).
        if self.coil_on:
            self._coil(False)
        self.protocol.on = False
        self._mute_seq = None
        super()._power_off()

    def on_line(self, raw):
        if self.booting:
            return  # the bootloader swallows what arrives during reset
        if raw.startswith(b"FIRE") and self._faults:
            fault, ms_left = self._faults.popleft()
            refusal = {"ignore": b"", "busy": b"ERR BUSY\r\n", "cooldown": f"ERR COOLDOWN {ms_left}\r\n".encode(),
                       "nak": b"ERR SYNTAX F?RE\r\n", "garbage": b"\x00\xfe#%!\xff\r\n"}.get(fault)
            if refusal is not None:  # answered (or lost) without firing
                if refusal:
                    self.send_raw(refusal)
                return
            if fault == "drop_reply":
                self._mute_seq = self.protocol.fires + 1
            self._brownout = fault == "brownout"
        now = self.micros()
        host_time = time.monotonic()
        pulse = self.protocol.feed_line(raw, now)
        if pulse is not None and self.on_fire is not None:
            self.on_fire(self.protocol.fires, pulse, host_time)
        if self._brownout and pulse is not None:
            self._brownout = False
            self._reset()  # coil off, banner after boot_delay_s
