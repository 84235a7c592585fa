"""Zaber stages through zaber-motion against a virtual Zaber axis on a real pty; the rig on a Zaber stage."""

import threading

import pytest
import serial

from hopperlab.acquisition.virtual_rig import run_virtual_rig
from hopperlab.rundir.rigtables import read_image_rows
from hopperlab.acquisition.rigconfig import rig_config_from_dict
from hopperlab.acquisition.stage import StageDisconnected, StageLimitHit, StageNotHomed, StageRangeError, StageTimeout
from hopperlab.acquisition.virtual.zaber import VirtualZaber, zaber_checksum
from hopperlab.acquisition.zaber import ZaberStage

MICROSTEP_UM = 0.1905  # X-LHM datasheet value


def test_checksummed_ascii_framing():
    assert zaber_checksum("1 1 00 get pos") == "2C"  # the library's own framing of "get pos"
    with VirtualZaber(start=1234) as vz, serial.Serial(vz.port, 115200, timeout=0.3) as ser:
        ser.write(b"/1 1 07 get pos:2C\n")  # wrong checksum for id 07: dropped
        assert ser.readline() == b""
        ser.write(f"/1 1 07 get pos:{zaber_checksum('1 1 07 get pos')}\n".encode())
        assert ser.readline() == b"@01 1 07 OK IDLE WR 1234\r\n"
        ser.write(b"/1 1 move abs 10\n")
        assert ser.readline() == b"@01 1 RJ IDLE WR BADDATA\r\n"  # no reference position yet
        ser.write(b"/1 2 get pos\n")
        assert ser.readline() == b"@01 2 RJ IDLE WR BADAXIS\r\n"


def test_zaber_stage_moves_and_handles_faults():
    with VirtualZaber(start=20_000, microstep_um=MICROSTEP_UM) as vz:
        with ZaberStage(vz.port, microstep_um=MICROSTEP_UM, timeout=0.5, motion_margin_s=0.3,
                        reconnect_timeout=2.0) as stage:
            assert not stage.homed and stage.travel_um == pytest.approx(1_000_000 * MICROSTEP_UM)
            with pytest.raises(StageNotHomed):
                stage.move_to(1000, 5000)
            assert stage.home(10000) == 0.0 and stage.homed and vz.pos == 0
            assert stage.move_to(1000, 10000) == pytest.approx(1000, abs=MICROSTEP_UM)
            assert vz.physical_um == pytest.approx(1000, abs=MICROSTEP_UM)
            assert any(line.endswith(zaber_checksum(line[1:line.rindex(":")])) for line in vz.lines
                       if "set maxspeed" in line)
            assert vz.maxspeed == round(10000 / MICROSTEP_UM * 1.6384)  # speed in Zaber data units
            assert stage.move_by(-200, 5000) == pytest.approx(800, abs=MICROSTEP_UM)
            assert stage.limits() == (False, False)
            with pytest.raises(StageRangeError):
                stage.move_to(500_000, 5000)  # beyond limit.max: rejected BADDATA
            vz.inject("limit")
            with pytest.raises(StageLimitHit) as hit:
                stage.move_to(2800, 10000)
            assert hit.value.which == "max" and hit.value.position_um == pytest.approx(1800, abs=50)
            assert not stage.homed
            stage.home(10000)
            vz.inject("stall")  # never arrives: no motion-done
            with pytest.raises(StageTimeout):
                stage.move_to(500, 10000)
            assert not vz.moving  # the driver stopped it
            assert stage.move_to(500, 10000) == pytest.approx(500, abs=MICROSTEP_UM)
            # USB gone and back: queries reconnect; a Zaber keeps its reference.
            vz.unplug()
            threading.Timer(0.3, vz.replug).start()
            assert stage.position_um() == pytest.approx(500, abs=MICROSTEP_UM)
            assert stage.reconnects == 1 and stage.homed
            # Pulled and back before the driver looks: the node is there, the old handle is dead.
            vz.replug()
            assert stage.position_um() == pytest.approx(500, abs=MICROSTEP_UM)
            assert stage.reconnects == 2 and stage.homed
            # A move whose port vanishes reports it; gone for good is a clear error.
            vz.unplug()
            stage.reconnect_timeout = 0.3
            with pytest.raises(StageDisconnected) as gone:
                stage.move_to(900, 10000)
            assert not gone.value.reconnected


def test_rig_runs_on_a_zaber_stage(tmp_path):
    cfg = rig_config_from_dict({
        "run": {"heights_d": [1.0, 4.5], "images_per_height": 2, "delta_h_mm": 0.5, "speed_mm_s": 10.0,
                "rest_s": 0.03, "home_speed_mm_s": 10.0},
        "geometry": {"outlet_d": 5.0, "obstacle_diameter_d": 0.5}, "grain": {"diameter_mm": 2.5},
        "stage": {"kind": "zaber", "zero_um": 1500, "microstep_um": MICROSTEP_UM}, "camera": {"discard_frames": 1},
        "simulate": {"seed": 5}}, base_dir=tmp_path)
    summary = run_virtual_rig(cfg, tmp_path / "run")
    assert summary["status"] == "complete" and summary["images"] == {0: 2, 1: 2}
    rows = read_image_rows(tmp_path / "run")
    assert [r["status"] for r in rows] == ["ok"] * 4
    for r in rows:
        assert float(r["tip_height_d"]) == pytest.approx(float(r["obstacle_height_d"]) + 0.2, abs=0.01)
