"""Stage firmware (host core + Uno build), its Python mirror on a real pty, and the Arduino stage driver."""

import re
import shutil
import subprocess
import threading
import time
from pathlib import Path

import pytest
import serial

import hopperlab
from hopperlab.acquisition.stage import (
    ArduinoStage, StageDisconnected, StageLimitHit, StageNotHomed, StageRangeError, StageReset, StageTimeout,
)
from hopperlab.acquisition.virtual.stage import VirtualStage
from hopperlab.errors import DeviceError

from helpers import replay_transcript

FIRMWARE = Path(hopperlab.__file__).parent / "acquisition" / "firmware"
TRANSCRIPT = FIRMWARE / "transcripts" / "stage.txt"


def _make(target, build):
    return subprocess.run(["make", "-s", "-C", str(FIRMWARE), "-f", "stage.mk", target, f"BUILD={build}"],
                          capture_output=True, text=True, timeout=300)


def _n_checks():
    return sum(1 for line in TRANSCRIPT.read_text().splitlines() if line[:2] in ("< ", "= "))


def test_host_core_passes_shared_transcript(tmp_path):
    assert shutil.which("g++"), "g++ is needed to build the firmware core for the host"
    res = _make("check", tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"{_n_checks()} checks passed" in res.stdout
    # The runner must catch a wrong expectation, or passing would prove nothing.
    bad = tmp_path / "bad.txt"
    bad.write_text(TRANSCRIPT.read_text().replace("< ERR LIMIT MAX 88", "< ERR LIMIT MAX 89", 1))
    res = subprocess.run([str(tmp_path / "stage_transcript_runner"), str(bad)], capture_output=True, text=True)
    assert res.returncode == 1
    assert "expected 'ERR LIMIT MAX 89', got 'ERR LIMIT MAX 88'" in res.stderr


def test_sketch_builds_for_the_uno(tmp_path):
    for tool in ("avr-gcc", "avr-g++", "avr-objcopy", "avr-size"):
        assert shutil.which(tool), f"{tool} missing: the Makefile's APT_PKGS installs gcc-avr"
    res = _make("uno", tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    elf = tmp_path / "stage.elf"
    size = subprocess.run(["avr-size", "--format=berkeley", str(elf)], capture_output=True, text=True, check=True)
    text, data, bss = (int(v) for v in size.stdout.splitlines()[1].split()[:3])
    assert 1000 < text + data <= 32256  # Uno flash minus the Optiboot bootloader
    assert data + bss <= 2048
    hex_payload = sum(bytes.fromhex(line[1:])[0] for line in (tmp_path / "stage.hex").read_text().split()
                      if bytes.fromhex(line[1:])[3] == 0)
    assert hex_payload == text + data
    image = elf.read_bytes()
    for needle in (b"READY hopperlab-stage ", b"ERR LIMIT MAX ", b"DONE HOME 0", b"nm_per_step="):
        assert needle in image
    head = subprocess.run(["avr-objdump", "-f", str(elf)], capture_output=True, text=True, check=True).stdout
    assert re.search(r"architecture: avr:5", head)


def test_virtual_stage_replays_the_firmware_transcript():
    """The same file the host-compiled C++ core replays."""
    now = {"us": 0}
    switches = {"min": False, "max": False}
    with VirtualStage(nm_per_step=1250, travel_um=50000, speed_max=10000, boot_delay_s=0.0,
                      clock_us=lambda: now["us"], limit=lambda w: switches[w]) as vs:
        with serial.Serial(vs.port, 115200, timeout=3.0) as ser:
            def reply(port):
                line = port.readline()
                return line[:-2].decode("ascii") if line.endswith(b"\r\n") else repr(line)

            def advance(arg, where):
                time.sleep(0.005)  # commands sent before are served at the old time
                with vs.lock:
                    now["us"] += int(arg)
                    vs.protocol.poll(vs.micros())

            def limit(arg, where):
                which, state = arg.split()
                with vs.lock:
                    switches[which] = state == "1"

            def position(arg, where):
                time.sleep(0.005)
                with vs.lock:
                    assert vs.protocol.pos == int(arg.split()[1]), where
                return True

            checks = replay_transcript(TRANSCRIPT, ser, reply, {"+": advance, "L": limit, "=": position})
            assert checks == _n_checks()
            ser.timeout = 0.2
            assert ser.read(100) == b"", "reply left unconsumed"


def test_driver_homes_and_moves_the_carriage():
    motions = []
    with VirtualStage(start_um=700.0, on_motion=lambda *a: motions.append(a), boot_delay_s=0.2) as vs:
        with ArduinoStage(vs.port, timeout=1.0, motion_margin_s=1.0) as stage:
            assert vs.opens == 1
            assert (stage.travel_um, stage.speed_max, stage.nm_per_step) == (50000, 10000, 1250)
            assert not stage.homed
            with pytest.raises(StageNotHomed):
                stage.move_to(1000, 5000)
            assert stage.home(10000) == 0.0 and stage.homed
            assert vs.physical_um == pytest.approx(0.0, abs=1.25)  # the MIN switch closes at 0
            assert stage.move_to(1500, 10000) == 1500.0
            assert vs.physical_um == pytest.approx(1500.0, abs=1.25)
            assert stage.move_by(-250, 5000) == 1250.0
            assert stage.position_um() == 1250.0
            assert vs.physical_um == pytest.approx(1250.0, abs=1.25)
            assert stage.limits() == (False, False)
            with pytest.raises(StageRangeError):
                stage.move_to(60000, 5000)
            with pytest.raises(StageRangeError):
                stage.move_to(100, 20000)
    # The hopper model sees every start and stop of the carriage.
    assert [m[0] for m in motions] == [True, False] * 3
    assert motions[-1][1] == pytest.approx(1250.0, abs=1.25)


def test_limit_hit_lost_done_and_vanishing_port():
    with VirtualStage(start_um=200.0, boot_delay_s=0.05) as vs:
        with ArduinoStage(vs.port, timeout=0.5, motion_margin_s=0.3, reconnect_timeout=3.0) as stage:
            stage.home(10000)
            stage.move_to(1000, 10000)
            # A limit switch trips half-way: the motion stops, the stage must be homed again.
            vs.inject("limit")
            with pytest.raises(StageLimitHit) as hit:
                stage.move_to(2000, 10000)
            assert hit.value.which == "max" and 1400 <= hit.value.position_um <= 1600
            assert not stage.homed
            with pytest.raises(StageNotHomed):
                stage.move_by(10, 1000)
            stage.home(10000)
            # The DONE reply is lost: the position query shows the motion finished.
            vs.inject("no_done")
            assert stage.move_to(800, 10000) == 800.0
            assert vs.physical_um == pytest.approx(800.0, abs=1.25)
            # The command is lost on the wire: no ACK -> timeout, nothing moved.
            vs.inject("ignore")
            with pytest.raises(StageTimeout):
                stage.move_to(900, 10000)
            assert stage.position_um() == 800.0
            # The board resets mid-move (watchdog): no DONE ever comes, the READY banner says why.
            vs.inject("reboot")
            with pytest.raises(StageReset):
                stage.move_to(1800, 10000)
            assert not stage.homed and 800 < vs.physical_um < 1800
            stage.home(10000)
            stage.move_to(800, 10000)
            # USB unplugged mid-session and back: the board rebooted, position lost.
            vs.unplug()
            vs_timer = threading.Timer(0.3, vs.replug)
            vs_timer.start()
            with pytest.raises(StageDisconnected) as lost:
                stage.move_to(1200, 10000)
            vs_timer.join()
            assert lost.value.reconnected and not stage.homed and stage.resets == 2  # the watchdog reset, then this one
            assert vs.physical_um == pytest.approx(800.0, abs=1.25)  # the carriage itself did not move
            stage.home(10000)
            assert stage.move_to(1200, 10000) == 1200.0
            # Gone for good: a clear DeviceError, not a hang.
            vs.unplug()
            with pytest.raises(StageDisconnected) as gone:
                stage.reconnect_timeout = 0.3
                stage.position_um()
            assert not gone.value.reconnected
            assert isinstance(gone.value, DeviceError)


def test_upload_recipe(tmp_path):
    # The README's upload command, dry-run: flashing needs a board, the recipe must be right.
    res = subprocess.run(["make", "-n", "-C", str(FIRMWARE), "-f", "stage.mk", "upload", "PORT=/dev/ttyACM0",
                          f"BUILD={tmp_path}"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert f"avrdude -p atmega328p -c arduino -P /dev/ttyACM0 -b 115200 -D -U flash:w:{tmp_path}/stage.hex:i" \
        in res.stdout
