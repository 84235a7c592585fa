"""Hammer driver and virtual hammer over real ptys; the shared firmware transcript in Python."""

import threading
import time
from pathlib import Path

import pytest
import serial

import hopperlab
from hopperlab.acquisition.hammer import (
    BoardClock, Hammer, HammerBusy, HammerCooldown, HammerDisconnected, HammerError, HammerProtocolError,
    HammerRangeError, HammerReset, HammerTimeout,
)
from hopperlab.acquisition.virtual.hammer import VirtualHammer
from hopperlab.errors import DeviceError

from helpers import replay_transcript

TRANSCRIPT = Path(hopperlab.__file__).parent / "acquisition" / "firmware" / "transcripts" / "hammer.txt"


def _read_reply(ser, deadline_s=3.0):
    buf = b""
    end = time.monotonic() + deadline_s
    while not buf.endswith(b"\n") and time.monotonic() < end:
        buf += ser.read(1)
    return buf.decode("ascii", "replace").rstrip("\r\n") if buf.endswith(b"\n") else None


def test_virtual_hammer_replays_the_firmware_transcript():
    """The same file the host-compiled C++ core replays (test_acquisition_firmware.py)."""
    now = {"us": 0}
    with VirtualHammer(pulse_max_ms=100, min_gap_ms=1000, boot_delay_s=0.0, clock_us=lambda: now["us"]) as vh:
        with serial.Serial(vh.port, 115200, timeout=0.05) as ser:
            def advance(arg, where):
                now["us"] += int(arg)

            def coil(arg, where):
                time.sleep(0.01)  # let the serving thread poll the new time
                assert vh.coil_on == (arg == "coil on"), where
                return True

            checks = replay_transcript(TRANSCRIPT, ser, _read_reply, {"+": advance, "=": coil})
            assert checks == 37
            ser.timeout = 0.2
            assert ser.read(100) == b"", "reply left unconsumed"


def test_fire_maps_board_time_to_host_time():
    fired = []
    with VirtualHammer(on_fire=lambda *a: fired.append(a), min_gap_ms=20, boot_delay_s=0.3) as vh:
        with Hammer(vh.port, ready_timeout=2.5, timeout=1.0) as hammer:
            assert vh.opens == 1  # READY awaited across the reset: no second open, no lost PING
            assert (hammer.pulse_max_ms, hammer.min_gap_ms, hammer.fires) == (100, 20, 0)
            strikes = []
            for pulse in (5, 30, 100):
                time.sleep(0.03)
                strikes.append(hammer.fire(pulse))
                assert hammer.clock.uncertainty_s < 0.5
                s, (seq, p, t_fire) = strikes[-1], fired[-1]
                assert (s.seq, s.pulse_ms) == (seq, p) == (len(strikes), pulse)
                assert s.board_off_us - s.board_on_us >= pulse * 1000
                assert s.host_sent <= s.host_on < s.host_off
                # The virtual board's micros() is exact, so the mapping error is bounded
                # by the clock's own uncertainty (the bracket of send and receive times).
                assert abs(s.host_on - t_fire) <= s.clock_uncertainty_s + 1e-4
                assert abs((s.host_off - s.host_on) - (s.board_off_us - s.board_on_us) * 1e-6) < 1e-6
            assert hammer.status().fires == 3
    assert vh.coil_history[-1][1] is False
    on_times = [t for t, on in vh.coil_history if on]
    off_times = [t for t, on in vh.coil_history if not on]
    assert len(on_times) == 3 and len(off_times) >= 3


def test_strikes_across_the_micros_wrap():
    with VirtualHammer(min_gap_ms=10, boot_delay_s=0.0, micros0=(1 << 32) - 150_000) as vh:
        with Hammer(vh.port, ready_timeout=1.0) as hammer:
            strikes = []
            for _ in range(4):
                strikes.append(hammer.fire(20))
                time.sleep(0.06)
    on = [s.board_on_us for s in strikes]
    assert on[0] > (1 << 31) and on[-1] < (1 << 31), "the board clock wrapped during the test"
    hosts = [s.host_on for s in strikes]
    assert hosts == sorted(hosts)
    for s in strikes:
        # Board stamps are raw micros(), so a pulse that straddles the wrap has its length
        # modulo 2**32. On the host clock the same length comes back up to the mapping's
        # rounding (a few ps short of 20 ms is possible), so it is compared with the board's
        # count rather than with 0.020 exactly.
        board_us = (s.board_off_us - s.board_on_us) % (1 << 32)
        assert 20_000 <= board_us < 500_000
        assert abs((s.host_off - s.host_on) - board_us * 1e-6) < 1e-6


def test_board_clock_fits_rate_offset_and_unwraps():
    # Known truth: board runs 0.1 % fast and started 2**32 - 5 s before host t=1000 s.
    rate, t0, clock = 1 / 1.001, 1000.0, BoardClock(rate_baseline_s=30.0)

    def board_raw(host):
        return int(round((host - t0) * 1.001 * 1e6 + (1 << 32) - 5_000_000)) % (1 << 32)

    for k in range(40):
        host = t0 + 20.0 * k
        latency = 0.002 + 0.001 * (k % 3)
        clock.observe(board_raw(host), host - 0.0005, host + latency)
    h = t0 + 20.0 * 39 + 7.0
    est = clock.to_host(board_raw(h), h)
    assert abs(est - h) < 0.003
    assert abs(clock.rate - rate) < 1e-5


def test_cooldown_busy_nak_and_range():
    with VirtualHammer(min_gap_ms=1000, pulse_max_ms=50, boot_delay_s=0.0) as vh:
        with Hammer(vh.port) as hammer:
            hammer.fire(10)
            with pytest.raises(HammerCooldown) as exc:
                hammer.fire(10)
            assert 0 < exc.value.ms_left <= 1000
            vh.inject("busy")
            with pytest.raises(HammerBusy):
                hammer.fire(10)
            vh.inject("cooldown", ms_left=321)
            with pytest.raises(HammerCooldown) as exc:
                hammer.fire(10)
            assert exc.value.ms_left == 321
            vh.inject("nak")
            with pytest.raises(HammerProtocolError, match="ERR SYNTAX"):
                hammer.fire(10)
            with pytest.raises(HammerRangeError, match="outside 1..50"):
                hammer.fire(51)
            with pytest.raises(HammerRangeError):
                hammer.fire(2.5)
            assert vh.fires == 1  # none of the refused commands fired
            assert issubclass(HammerCooldown, DeviceError) and issubclass(HammerTimeout, HammerError)


def test_no_ack_says_whether_the_board_fired():
    with VirtualHammer(min_gap_ms=10, boot_delay_s=0.0) as vh:
        with Hammer(vh.port, timeout=1.0) as hammer:
            vh.inject("ignore")
            with pytest.raises(HammerTimeout) as exc:
                hammer.fire(10)
            assert exc.value.fired is False and vh.fires == 0
            vh.inject("drop_reply")
            with pytest.raises(HammerTimeout) as exc:
                hammer.fire(10)
            assert exc.value.fired is True and exc.value.seq == 1 == vh.fires
            vh.inject("garbage")
            with pytest.raises(HammerTimeout) as exc:
                hammer.fire(10)
            assert exc.value.fired is False
            time.sleep(0.02)
            assert hammer.fire(10).seq == 2  # the link is usable again


def test_board_reset_by_the_coil_inrush():
    with VirtualHammer(min_gap_ms=10, boot_delay_s=0.05) as vh:
        with Hammer(vh.port) as hammer:
            vh.inject("brownout")
            with pytest.raises(HammerReset, match="during pulse 1") as exc:
                hammer.fire(50)
            assert exc.value.fired is True and exc.value.seq == 1
            assert vh.coil_on is False and hammer.resets == 1
            assert hammer.fire(10).seq == 1  # counters restarted with the board


def test_port_vanishes_between_strikes_and_comes_back():
    with VirtualHammer(min_gap_ms=10, boot_delay_s=0.05) as vh:
        with Hammer(vh.port, reconnect_timeout=5.0) as hammer:
            assert hammer.fire(10).seq == 1
            vh.unplug()
            time.sleep(0.1)  # the kernel hangs the slave up asynchronously; a strike is ~20 s later anyway
            threading.Timer(0.3, vh.replug).start()
            strike = hammer.fire(10)  # the write fails, the driver reopens by path and fires
            assert strike.seq == 1  # the board was power-cycled
            assert hammer.resets == 1 and vh.opens == 2
            assert strike.host_sent <= strike.host_on < strike.host_off


def test_port_vanishes_mid_strike():
    box = {}

    def pull_cable(seq, pulse_ms, host_time):
        box["vh"].unplug()  # the cable is pulled as the coil energises
        threading.Timer(0.2, box["vh"].replug).start()

    with VirtualHammer(on_fire=pull_cable, min_gap_ms=10, boot_delay_s=0.0) as vh:
        box["vh"] = vh
        with Hammer(vh.port, reconnect_timeout=5.0) as hammer:
            with pytest.raises(HammerDisconnected) as exc:
                hammer.fire(50)
            assert exc.value.reconnected is True and exc.value.fired is None
            assert vh.coil_on is False  # power lost: the coil is off
            vh.on_fire = None
            assert hammer.fire(10).seq == 1


def test_port_that_never_comes_back():
    with VirtualHammer(boot_delay_s=0.0) as vh:
        with Hammer(vh.port, reconnect_timeout=0.4) as hammer:
            vh.unplug()
            time.sleep(0.1)
            with pytest.raises(HammerDisconnected, match="did not come back") as exc:
                hammer.fire(10)
            assert exc.value.reconnected is False


def test_open_survives_a_bootloader_slower_than_ready_timeout():
    with VirtualHammer(boot_delay_s=0.4, min_gap_ms=10) as vh:
        # The PING sent after 0.1 s is eaten by the booting board; READY arrives, PING again.
        with Hammer(vh.port, ready_timeout=0.1, timeout=1.0) as hammer:
            assert hammer.fire(10).seq == 1


def test_open_errors():
    with VirtualHammer(boot_delay_s=1.0) as vh:
        # READY comes after the driver gave up waiting, so its PING is eaten by the bootloader.
        with pytest.raises(HammerTimeout, match="no reply to 'PING'"):
            Hammer(vh.port, ready_timeout=0.1, timeout=0.2).open()
    with pytest.raises(HammerDisconnected, match="cannot open"):
        Hammer("/nonexistent/ttyACM9").open()
    with VirtualHammer(boot_delay_s=0.0) as vh:
        with Hammer(vh.port):
            # A second program on the same port is refused instead of stealing replies.
            with pytest.raises(HammerDisconnected, match="exclusively lock"):
                Hammer(vh.port).open()
