"""Driver of the solenoid hammer board (firmware protocol in DESIGN §5).

>>> with Hammer("/dev/ttyACM0") as hammer:          # doctest: +SKIP
...     strike = hammer.fire(30)
...     strike.host_on, strike.host_off - strike.host_on
(10423.118204, 0.030004)

Opening the port resets the Arduino (DTR); :meth:`Hammer.open` waits for the READY
banner (or ``ready_timeout``) and PINGs.  The board's ``micros()`` (32-bit, wrapping
every 71.6 min, with its resonator's rate error) is mapped to host
``time.monotonic()`` by :class:`BoardClock` from the send/receive times that bracket
every timestamped reply.
"""

import collections
import logging
import re
from dataclasses import dataclass

from hopperlab.acquisition.seriallink import BoardDriver, LinkLost
from hopperlab.errors import DeviceError

__all__ = [
    "Hammer", "Strike", "HammerStatus", "BoardClock",
    "HammerError", "HammerTimeout", "HammerCooldown", "HammerBusy", "HammerRangeError",
    "HammerProtocolError", "HammerReset", "HammerDisconnected", "PULSE_MAX_MS", "MIN_GAP_MS",
]

log = logging.getLogger(__name__)

BANNER = "hopperlab-hammer 1"
#: The firmware's longest pulse [ms] and shortest gap between strikes [ms] (HAMMER_PULSE_MAX_MS and
#: the default min_gap_ms of acquisition/firmware/hammer; tests/test_one_home.py checks they agree).
PULSE_MAX_MS = 100
MIN_GAP_MS = 1000
_WRAP = 1 << 32


class HammerError(DeviceError):
    """Base of the hammer's errors."""


class HammerTimeout(HammerError):
    """No ACK (or no DONE) within the timeout.

    Attributes
    ----------
    fired : bool or None
        Whether the board counted a pulse (from a STATUS query after the timeout);
        None when that could not be established.
    seq : int or None
        The board's sequence number of that pulse when ``fired``.
    host_sent : float or None
        ``time.monotonic()`` when the FIRE line was written.
    """

    def __init__(self, message, *, fired=None, seq=None, host_sent=None):
        super().__init__(message)
        self.fired = fired
        self.seq = seq
        self.host_sent = host_sent


class HammerCooldown(HammerError):
    """The board refused: the last pulse ended less than ``min_gap_ms`` ago."""

    def __init__(self, message, ms_left):
        super().__init__(message)
        self.ms_left = ms_left


class HammerBusy(HammerError):
    """The board refused: a pulse is on."""


class HammerRangeError(HammerError):
    """Pulse width outside 1..pulse_max_ms (refused by the driver or the board)."""


class HammerProtocolError(HammerError):
    """A reply that is not in the protocol (ERR SYNTAX, a wrong banner, nonsense)."""


class HammerReset(HammerTimeout):
    """The board rebooted (READY banner) while a command was pending: its reply never comes.

    A coil whose inrush sags the board's supply does this.  ``fired`` is True when the
    pulse had been acknowledged (``seq`` then is its number), None when unknown.
    """


class HammerDisconnected(HammerError):
    """The port vanished during a command.

    ``reconnected`` tells whether it came back (the board then rebooted);
    ``fired`` is None: whether the pulse happened cannot be known.
    """

    def __init__(self, message, *, reconnected, host_sent=None):
        super().__init__(message)
        self.reconnected = reconnected
        self.fired = None
        self.host_sent = host_sent


@dataclass(frozen=True)
class Strike:
    """One hammer pulse.

    ``seq`` is the board's counter (restarts at 1 after a board reset); ``board_*_us``
    are raw board ``micros()``; ``host_on``/``host_off`` are the same instants in host
    ``time.monotonic()`` seconds; ``host_sent`` is when the FIRE line was written;
    ``clock_uncertainty_s`` bounds the error of the board-to-host mapping, seconds.
    """

    seq: int
    pulse_ms: int
    board_on_us: int
    board_off_us: int
    host_on: float
    host_off: float
    host_sent: float
    clock_uncertainty_s: float = float("inf")


@dataclass(frozen=True)
class HammerStatus:
    fires: int
    pulse_max_ms: int
    min_gap_ms: int
    uptime_us: int
    host_time: float


class BoardClock:
    """Map the board's wrapping ``micros()`` to host ``time.monotonic()``.

    Each observation says that board time ``b`` happened within the host interval
    ``[lo, hi]`` (the FIRE write and the reply's arrival).  The rate is fitted over
    the long baseline once the board has run ``rate_baseline_s``; the offset is the
    middle of the intersection of the recent intervals (their midpoints' median if
    they do not intersect).
    """

    def __init__(self, *, window=16, rate_baseline_s=30.0):
        self.window = window
        self.rate_baseline_s = rate_baseline_s
        self.reset()

    def reset(self):
        """Forget everything (the board rebooted)."""
        self._points = collections.deque(maxlen=256)  # (board_s unwrapped, lo, hi)
        self._last = None  # (unwrapped board us, host time)
        self._rate = 1.0
        self._offset = None
        self._uncertainty = float("inf")

    def unwrap(self, board_us, host_time):
        """Unwrapped board time (int us) of a raw 32-bit value seen at ``host_time``."""
        if self._last is None:
            return int(board_us)
        last_us, last_host = self._last
        expected = last_us + (host_time - last_host) * 1e6 / self._rate
        k = round((expected - board_us) / _WRAP)
        return int(board_us) + k * _WRAP

    def observe(self, board_us, lo, hi):
        """Board instant ``board_us`` (raw) happened between host times ``lo`` and ``hi``."""
        full = self.unwrap(board_us, hi)
        self._last = (full, hi)
        self._points.append((full * 1e-6, lo, hi))
        self._fit()
        return full

    def _fit(self):
        pts = list(self._points)
        span = pts[-1][0] - pts[0][0]
        if span >= self.rate_baseline_s and len(pts) >= 3:
            b = [p[0] for p in pts]
            h = [p[2] for p in pts]
            mb, mh = sum(b) / len(b), sum(h) / len(h)
            den = sum((x - mb) ** 2 for x in b)
            self._rate = sum((x - mb) * (y - mh) for x, y in zip(b, h)) / den
        recent = pts[-self.window:]
        lows = [lo - self._rate * b for b, lo, hi in recent if lo is not None]
        highs = [hi - self._rate * b for b, lo, hi in recent]
        lo_off = max(lows) if lows else min(highs)
        hi_off = min(highs)
        if lo_off <= hi_off:
            self._offset = 0.5 * (lo_off + hi_off)
            self._uncertainty = 0.5 * (hi_off - lo_off)
        else:
            mids = sorted(0.5 * ((lo if lo is not None else hi) + hi) - self._rate * b for b, lo, hi in recent)
            self._offset = mids[len(mids) // 2]
            self._uncertainty = max(lo_off - hi_off, mids[-1] - mids[0])

    @property
    def ready(self):
        return self._offset is not None

    @property
    def rate(self):
        """Host seconds per board second."""
        return self._rate

    @property
    def uncertainty_s(self):
        """Bound on the mapping error, seconds (half the width of the consistent offsets)."""
        return self._uncertainty

    def to_host(self, board_us, host_hint):
        """Host time of raw board time ``board_us`` seen around host time ``host_hint``."""
        if self._offset is None:
            raise HammerError("board clock not synchronised yet (no timestamped reply seen)")
        return self._offset + self._rate * self.unwrap(board_us, host_hint) * 1e-6


_PONG = re.compile(r"^PONG (.*)$")
_OK = re.compile(r"^OK FIRE (\d+) (\d+)$")
_DONE = re.compile(r"^DONE (\d+) (\d+)$")
_STATUS = re.compile(r"^STATUS fires=(\d+) pulse_max_ms=(\d+) min_gap_ms=(\d+) uptime_us=(\d+)$")
_ERR = re.compile(r"^ERR (SYNTAX|RANGE|COOLDOWN|BUSY)\b ?(.*)$")


class Hammer(BoardDriver):
    """The hammer board on a serial port.

    Parameters
    ----------
    port : str
        Serial device path (a stable one such as ``/dev/serial/by-id/...``).
    baudrate : int
        115200 for the hopperlab firmware.
    ready_timeout : float
        Seconds to wait for the READY banner after opening (the Uno's bootloader
        takes about 1.6 s after the DTR reset).
    timeout : float
        Seconds to wait for any reply (DONE: pulse width plus this).
    reconnect_timeout : float
        Seconds to keep trying to reopen a vanished port (exponential back-off).
    **serial_settings
        More :class:`serial.Serial` keyword arguments.
    """

    label = "hammer"
    banner = BANNER
    error = HammerError
    disconnected = HammerDisconnected

    def __init__(self, port, *, baudrate=115200, ready_timeout=2.5, timeout=1.0, reconnect_timeout=10.0,
                 **serial_settings):
        super().__init__(port, baudrate=baudrate, ready_timeout=ready_timeout, timeout=timeout,
                         reconnect_timeout=reconnect_timeout, serial_settings=serial_settings)
        self.clock = BoardClock()
        self.pulse_max_ms = None
        self.min_gap_ms = None
        self.fires = None  # the board's counter as last seen
        #: ``(seq, board_on_us, host_on_s)`` of a pulse acknowledged (OK FIRE) whose DONE has not been
        #: read yet, else None: what an interrupted :meth:`fire` (Ctrl-C) leaves for its caller to record.
        self.in_flight = None
        # self.resets: board reboots seen: reconnects, and READY while a command was pending

    # -- connection (open/close/context manager and _reconnect from BoardDriver) ----
    def _on_open(self):
        """Wait for READY (or ``ready_timeout``), PING, read STATUS."""
        self._handshake()

    def _handshake(self):
        try:
            self._wait_ready()
            self.clock.reset()
            try:
                self._ping(self._transact)
            except HammerReset:
                # A slow bootloader: READY came after we gave up waiting and ate the PING.
                self._ping(self._transact)
            self._status(self._transact)
        except LinkLost as exc:
            raise HammerDisconnected(f"hammer: {exc}", reconnected=False) from exc

    # -- commands ------------------------------------------------------------------
    def _transact(self, command, pattern):
        """Send ``command``, return (match, host_sent, host_recv) of the first reply matching."""
        host_sent = self.link.write_line(command)
        deadline = host_sent + self.timeout
        while True:
            line, t = self.link.read_line(deadline)
            if line is None:
                raise HammerTimeout(f"hammer {self.port}: no reply to {command!r} within {self.timeout:g} s",
                                    host_sent=host_sent)
            m = pattern.match(line)
            if m:
                return m, host_sent, t
            self._unexpected(command, line)

    def _unexpected(self, command, line):
        if self._is_ready(line):
            self.clock.reset()
            self.resets += 1
            self.fires = 0  # a fresh board
            raise HammerReset(f"hammer {self.port}: board rebooted while waiting for the reply to {command!r}")
        err = _ERR.match(line)
        if err:
            raise HammerProtocolError(f"hammer {self.port}: {command!r} answered {line!r}")
        # A stale DONE of an earlier pulse or line noise: skip it.
        log.warning("hammer %s: unexpected reply %r to %r, ignored", self.port, line, command)

    def _idempotent(self, command, pattern):
        return self._retried(self._transact, command, pattern)

    def ping(self):
        """PING; return the banner (``hopperlab-hammer 1``)."""
        return self._ping(self._idempotent)

    def status(self):
        """STATUS -> :class:`HammerStatus`; also a clock observation."""
        return self._status(self._idempotent)

    # The handshake sends with _transact (no reconnect inside a reconnect), users with _idempotent.
    def _ping(self, send):
        m, _, _ = send("PING", _PONG)
        if m.group(1) != BANNER:
            raise HammerProtocolError(f"hammer {self.port}: PONG {m.group(1)!r}, expected {BANNER!r}")
        return m.group(1)

    def _status(self, send):
        m, sent, recv = send("STATUS", _STATUS)
        fires, pmax, gap, up = (int(g) for g in m.groups())
        self.clock.observe(up, sent, recv)
        self.pulse_max_ms, self.min_gap_ms, self.fires = pmax, gap, fires
        return HammerStatus(fires, pmax, gap, up, recv)

    def fire(self, pulse_ms):
        """Energise the coil for ``pulse_ms`` milliseconds; return the :class:`Strike`.

        Raises
        ------
        HammerRangeError, HammerCooldown, HammerBusy
            The pulse was refused (nothing happened).
        HammerTimeout
            No ACK or no DONE; ``exc.fired`` says whether the board counted it.
        HammerDisconnected, HammerReset
            The port vanished or the board rebooted: whether it fired is unknown.
        """
        if isinstance(pulse_ms, bool) or int(pulse_ms) != pulse_ms:
            raise HammerRangeError(f"hammer: pulse_ms must be an integer, got {pulse_ms!r}")
        pulse_ms = int(pulse_ms)
        if not 1 <= pulse_ms <= (self.pulse_max_ms or PULSE_MAX_MS):
            raise HammerRangeError(f"hammer: pulse_ms={pulse_ms} outside 1..{self.pulse_max_ms or PULSE_MAX_MS}")
        command = f"FIRE {pulse_ms}"
        self.in_flight = None
        try:
            self.link.discard_input()
            host_sent = self.link.write_line(command)
        except LinkLost as exc:
            # Nothing went out (the board is unpowered while unplugged): reconnect and fire.
            host_sent = self._resend(exc, self.link.write_line, command)
        try:
            return self._await_strike(command, pulse_ms, host_sent)
        except LinkLost as exc:
            ok, why = self._reconnect()
            raise HammerDisconnected(
                f"hammer {self.port}: port lost during {command!r}"
                + ("; reconnected (board rebooted), pulse outcome unknown" if ok else f"; {why}"),
                reconnected=ok, host_sent=host_sent) from exc

    def _await_strike(self, command, pulse_ms, host_sent):
        deadline = host_sent + self.timeout
        while True:
            line, recv_on = self.link.read_line(deadline)
            if line is None:
                fired, seq = self._check_fired()
                raise HammerTimeout(
                    f"hammer {self.port}: no ACK to {command!r} within {self.timeout:g} s"
                    f" (board {'did' if fired else 'did not' if fired is False else 'may have'} fire)",
                    fired=fired, seq=seq, host_sent=host_sent)
            m = _OK.match(line)
            if m:
                break
            err = _ERR.match(line)
            if err:
                kind, text = err.groups()
                msg = f"hammer {self.port}: {command!r} refused: {line!r}"
                if kind == "COOLDOWN":
                    raise HammerCooldown(msg, int(text) if text.isdigit() else None)
                if kind == "BUSY":
                    raise HammerBusy(msg)
                if kind == "RANGE":
                    raise HammerRangeError(msg)
                raise HammerProtocolError(msg)
            self._unexpected(command, line)
        seq, on_us = int(m.group(1)), int(m.group(2))
        self.fires = seq
        self.clock.observe(on_us, host_sent, recv_on)
        self.in_flight = (seq, on_us, self.clock.to_host(on_us, recv_on))
        deadline = recv_on + pulse_ms / 1000.0 + self.timeout
        while True:
            line, recv_off = self.link.read_line(deadline)
            if line is None:
                raise HammerTimeout(f"hammer {self.port}: FIRE {seq} acknowledged but no DONE within "
                                    f"{pulse_ms / 1000.0 + self.timeout:g} s", fired=True, seq=seq,
                                    host_sent=host_sent)
            m = _DONE.match(line)
            if m and int(m.group(1)) == seq:
                break
            try:
                self._unexpected(command, line)
            except HammerReset as exc:
                raise HammerReset(f"hammer {self.port}: board rebooted during pulse {seq} (supply brown-out?)",
                                  fired=True, seq=seq, host_sent=host_sent) from exc
        off_us = int(m.group(2))
        self.clock.observe(off_us, None, recv_off)
        self.in_flight = None
        return Strike(seq, pulse_ms, on_us, off_us, self.clock.to_host(on_us, recv_on),
                      self.clock.to_host(off_us, recv_off), host_sent, self.clock.uncertainty_s)

    def _check_fired(self):
        """After a missing ACK: did the board count a pulse?  (True/False/None, seq)."""
        before = self.fires
        try:
            st = self.status()
        except (HammerError, LinkLost) as exc:
            log.warning("hammer %s: STATUS after missing ACK failed: %s", self.port, exc)
            return None, None
        if before is None:
            return None, None
        return (st.fires > before), (st.fires if st.fires > before else None)
