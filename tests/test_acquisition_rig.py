"""The imaging rig end to end on the virtual rig: stage on a pty, rendered camera, h_clog against the truth."""

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from hopperlab.acquisition.camera import Camera, CameraError, CameraNoFrame
from hopperlab.acquisition.rig import acquire_images
from hopperlab.acquisition.virtual_rig import run_virtual_rig
from hopperlab.imaging.rig_run import rig_hclog
from hopperlab.rundir.rigtables import read_image_rows
from hopperlab.acquisition.rigconfig import load_rig_config, rig_config_from_dict
from hopperlab.acquisition.virtual.rig import VirtualRig
from hopperlab.errors import ConfigError, DeviceError, InputError

SAMPLE = Path(__file__).resolve().parent.parent / "data_samples" / "rig" / "rig.toml"


def _config(tmp_path, n=4, seed=1, reconnect=3.0):
    """The sample config with the number of images, seed and reconnect timeout changed."""
    text = SAMPLE.read_text()
    for old, new in (("images_per_height = 4", f"images_per_height = {n}"), ("seed = 1", f"seed = {seed}"),
                     ("reconnect_timeout_s = 3.0", f"reconnect_timeout_s = {reconnect}")):
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return path




def _truth(run):
    with open(run / "virtual_truth.csv", newline="") as fh:
        return {r["file"]: r for r in csv.DictReader(fh)}


def _check_complete(run, heights, n):
    """Every height has images 0..n-1 exactly once, each a readable PNG; indices unique and increasing."""
    rows = read_image_rows(run)
    idx = [int(r["index"]) for r in rows]
    assert idx == list(range(len(rows)))
    ok = [r for r in rows if r["status"] == "ok"]
    for hi, h in enumerate(heights):
        mine = sorted(int(r["image"]) for r in ok if int(r["height_index"]) == hi)
        assert mine == list(range(n)), (h, mine)
    for r in ok:
        img = cv2.imread(str(run / r["file"]), cv2.IMREAD_UNCHANGED)
        assert img is not None and img.shape == (240, 320, 3)
    return rows


def test_virtual_run_measures_the_rigs_arches(tmp_path, hopperlab):
    """3 heights: measured <h_clog> follows the virtual rig's truth within 0.3 d; bimodal in h."""
    run = tmp_path / "run"
    rc, out, err = hopperlab("rig", "acquire", "--config", SAMPLE, "--out", run, "--simulate")
    assert rc == 0, err
    assert "complete, 12 image(s) over 3 height(s)" in out
    rows = _check_complete(run, [1.0, 2.5, 4.5], 4)
    assert all(r["status"] == "ok" for r in rows)
    # The rod is imaged up: stage at zero + (h + delta_h) d, read back from the board.
    for r in rows:
        assert float(r["stage_um"]) == pytest.approx(2000 + 2500 * float(r["obstacle_height_d"]) + 500, abs=1)
        assert float(r["tip_height_d"]) == pytest.approx(float(r["obstacle_height_d"]) + 0.2, abs=1e-3)

    # The imaging pipeline's own command works on the run as it is (calibration included).
    rc, out, err = hopperlab("imaging", "hclog", *sorted((run / "images").iterdir()), "--calibration",
                             run / "calibration.json", "--group-by-dir", "--hist-csv", tmp_path / "p.csv")
    assert rc == 0, err
    assert len(out.strip().splitlines()) == 1 + 12

    rc, out, err = hopperlab("rig", "hclog", run, "--format", "json")
    assert rc == 0, err
    doc = json.loads(out)
    truth = _truth(run)
    assert set(truth) == {im["file"] for im in doc["images"]}
    for h in doc["heights"]:
        mine = [im for im in doc["images"] if im["obstacle_height_d"] == h["obstacle_height_d"]]
        true_mean = np.mean([float(truth[im["file"]]["h_clog_d"]) for im in mine])
        assert h["n_measured"] == 4
        assert abs(h["mean_h_clog_d"] - true_mean) <= 0.3, (h, true_mean)
        for im in mine:  # and image by image
            assert abs(im["h_clog_d"] - float(truth[im["file"]]["h_clog_d"])) <= 0.35
    low, mid, high = (h["mean_h_clog_d"] for h in doc["heights"])
    assert low > 0.7 and high < 0.6  # arches at the tip below h_pk, at the orifice above
    table = (run / "hclog_by_height.csv").read_text().splitlines()
    assert table[0].startswith("obstacle_height_d,imaging_tip_height_d,n_images,n_measured,mean_h_clog_d,ci_low_d")
    assert len(table) == 4
    assert [float(line.split(",")[4]) for line in table[1:]] == [low, mid, high]
    assert [h["imaging_tip_height_d"] for h in doc["heights"]] == pytest.approx([1.2, 2.7, 4.7], abs=1e-3)
    hist = list(csv.DictReader((run / "p_hclog_by_height.csv").read_text().splitlines()))
    for h in (1.0, 2.5, 4.5):
        bins = [b for b in hist if float(b["obstacle_height_d"]) == h]
        assert sum(int(b["count"]) for b in bins) == 4
        assert sum(float(b["p_per_d"]) for b in bins) * 0.5 == pytest.approx(1.0)


def test_stage_and_camera_faults_are_recorded_and_the_run_completes(tmp_path):
    cfg = load_rig_config(_config(tmp_path, n=2, seed=2))
    run = tmp_path / "run"
    with VirtualRig(cfg.stage["zero_um"], 2.5, seed=2, arch_options={"h_pk_d": 3.0}) as rig:
        rig.stage.inject("limit")      # the first move (to h = 1 d) meets a tripped switch
        rig.stage.inject("no_done")    # the retry's DONE is lost: POS shows it finished
        rig.camera.inject("no_frame", 12)  # settle + 8 reads + a reopen fail: one image lost
        starts = {"n": 0}
        on_motion = rig.stage.on_motion

        def unplug_on_the_8th_move(moving, um, t):
            on_motion(moving, um, t)
            if moving:
                starts["n"] += 1
                if starts["n"] == 8:
                    rig.stage.unplug()
                    threading.Timer(0.3, rig.stage.replug).start()

        rig.stage.on_motion = unplug_on_the_8th_move
        summary = run_virtual_rig(cfg, run, rig=rig)
        assert rig.camera.opens >= 2  # the camera was reopened
    assert summary["status"] == "complete" and summary["images"] == {0: 2, 1: 2, 2: 2}
    rows = _check_complete(run, [1.0, 2.5, 4.5], 2)
    statuses = [r["status"] for r in rows if r["status"] != "ok"]
    assert statuses[:2] == ["stage_limit", "no_frame"]
    assert statuses[2] in ("stage_lost", "stage_error") and len(statuses) == 3
    assert all(r["file"] == "" and r["note"] for r in rows if r["status"] != "ok")
    log = (run / "log.txt").read_text()
    assert "stage_limit" in log and "no_frame" in log and "homing the stage" in log
    # Every saved image still shows the arch the rig had at that moment.
    truth = _truth(run)
    doc = rig_hclog(run)
    for im in doc["images"]:
        assert abs(im["h_clog_d"] - float(truth[im["file"]]["h_clog_d"])) <= 0.35


def test_port_gone_for_good_stops_saved_and_resume_completes(tmp_path, hopperlab):
    cfg = load_rig_config(_config(tmp_path, n=2, seed=3, reconnect=0.4))
    run = tmp_path / "run"
    with VirtualRig(cfg.stage["zero_um"], 2.5, seed=3) as rig:
        on_motion, starts = rig.stage.on_motion, {"n": 0}

        def unplug_on_the_6th_move(moving, um, t):
            on_motion(moving, um, t)
            starts["n"] += moving
            if moving and starts["n"] == 6:
                rig.stage.unplug()

        rig.stage.on_motion = unplug_on_the_6th_move
        with pytest.raises(DeviceError, match="continue it with --resume"):
            run_virtual_rig(cfg, run, rig=rig)
        assert json.loads((run / "rig.json").read_text())["status"] == "stopped"
        taken = [r for r in read_image_rows(run) if r["status"] == "ok"]
        assert 1 <= len(taken) < 6
        with pytest.raises(InputError, match="use --resume"):
            run_virtual_rig(cfg, run, rig=rig)
        rig.stage.on_motion = on_motion
        rig.stage.replug()
        summary = run_virtual_rig(cfg, run, rig=rig, resume=True)
    assert summary["status"] == "complete" and summary["sessions"] == 2
    rows = _check_complete(run, [1.0, 2.5, 4.5], 2)
    assert {r["session"] for r in rows} == {"1", "2"}


def _start_and_stop(cmd, run, n_lines, sig):
    """Start the CLI, send ``sig`` once images.csv has ``n_lines`` lines; return the exit code."""
    # SIGINT back to its default in the child: a test run started in the background inherits it
    # ignored, and the rig, like any background job, then rightly ignores Ctrl-C
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if (run / "images.csv").exists() and (run / "images.csv").read_text().count("\n") >= n_lines:
                break
            time.sleep(0.02)
        os.kill(proc.pid, sig)
    finally:
        rc = proc.wait(timeout=20)
    return rc


def test_interrupted_and_killed_run_resumes_without_loss_or_duplicates(tmp_path):
    config = _config(tmp_path, n=2, seed=4)
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "hopperlab", "rig", "acquire", "--config", str(config), "--out", str(run),
           "--simulate"]
    # Ctrl-C: a clean stop, files closed, the run marked interrupted.
    assert _start_and_stop(cmd, run, 1 + 1, signal.SIGINT) == 130
    assert json.loads((run / "rig.json").read_text())["status"] == "interrupted"
    first = read_image_rows(run)
    # kill -9 in the middle of the resumed session: every completed row survives.
    assert _start_and_stop(cmd + ["--resume"], run, len(first) + 1 + 2, signal.SIGKILL) == -signal.SIGKILL
    second = read_image_rows(run)
    assert second[:len(first)] == first and len(second) < 6
    res = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    rows = _check_complete(run, [1.0, 2.5, 4.5], 2)
    assert rows[:len(second)] == second  # nothing rewritten
    assert {r["session"] for r in rows} == {"1", "2", "3"}
    assert json.loads((run / "rig.json").read_text())["status"] == "complete"


def test_camera_reads_a_real_opencv_source(tmp_path):
    frames = []
    for i in range(3):
        img = np.full((48, 64, 3), 40 * (i + 1), np.uint8)
        img[i, i] = 255
        cv2.imwrite(str(tmp_path / f"f_{i:03d}.png"), img)
        frames.append(img)
    with Camera(str(tmp_path / "f_%03d.png"), width=1280, height=960, exposure=-6, discard_frames=0,
                retry_delay_s=0.0) as cam:
        # An image sequence has neither a settable resolution nor an exposure: recorded as refused.
        assert cam.settings["width"] == 64 and cam.settings["resolution_as_requested"] is False
        assert cam.settings["exposure_manual"] is False
        got = [cam.capture().image for _ in range(3)]
        assert all(np.array_equal(a, b) for a, b in zip(got, frames))
        # The sequence has ended: reads fail, the reopen starts it again.
        again = cam.capture()
        assert cam.reopens == 1 and cam.failed_reads == 4 and np.array_equal(again.image, frames[0])
    with pytest.raises(CameraError, match="cannot open"):
        Camera(str(tmp_path / "missing_%03d.png")).open()
    rig_cam = VirtualRig(2000, 2.5).camera
    rig_cam.inject("no_frame", 8)
    cam = Camera(0, discard_frames=0, read_retries=3, retry_delay_s=0.0, opener=lambda s: rig_cam.reopen()).open()
    with pytest.raises(CameraNoFrame):
        cam.capture()
    assert cam.capture().image.shape == (240, 320, 3)


@pytest.mark.parametrize("edit, message", [
    (("heights_d = [1.0, 2.5, 4.5]", "heights_d = []"), r"\[run\]: 'heights_d' must be a non-empty list"),
    (("images_per_height = 4", "images_per_height = 2.5"), r"'images_per_height' must be a whole number"),
    (("kind = \"arduino\"", "kind = \"newport\""), r"\[stage\]: 'kind' must be \"arduino\" or \"zaber\""),
    (("up_sign = 1", "up_sign = -1"), r"height 1 d puts the stage at a negative position"),
    (("heights_d = [1.0, 2.5, 4.5]", "heights_d = [1.0, 1e6]"),  # once 4 faults later, a run left behind
     r"\[run\] heights_d: 1e\+06 d: obstacle_height_d must be < 10000 d \(a length in grain diameters"),
    (("heights_d = [1.0, 2.5, 4.5]", "heights_d = [-2.0, 1.0]"), r"\[run\] heights_d: -2 d: obstacle_height_d must be > 0"),
    (("discard_frames = 2", "discard_frames = 2\nfps = 30"), r"\[camera\]: unknown key\(s\) 'fps'"),
    (("[grain]", "[grains]"), r"unknown section\(s\) 'grains'"),
])
def test_bad_config_is_one_line_error(tmp_path, hopperlab, edit, message):
    path = _config(tmp_path)
    path.write_text(path.read_text().replace(*edit))
    with pytest.raises(ConfigError, match=message):
        load_rig_config(path)
    rc, out, err = hopperlab("rig", "acquire", "--config", path, "--simulate", "--out", tmp_path / "r")
    assert rc == 2 and err.startswith("hopperlab: error: ") and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()


def test_height_beyond_the_travel_stops_at_once(tmp_path, hopperlab):
    path = _config(tmp_path)
    path.write_text(path.read_text().replace("heights_d = [1.0, 2.5, 4.5]", "heights_d = [1.0, 30.0]"))
    rc, out, err = hopperlab("rig", "acquire", "--config", path, "--simulate", "--out", tmp_path / "r")
    assert rc == 2 and "h = 30 d" in err and "ERR RANGE target_um=77000 allowed=0..50000" in err
    assert json.loads((tmp_path / "r" / "rig.json").read_text())["status"] == "stopped"
    assert [r["status"] for r in read_image_rows(tmp_path / "r")] == ["ok"] * 4  # h = 1 d was done


def test_real_run_needs_port_and_calibration(tmp_path):
    cfg = rig_config_from_dict({"run": {"heights_d": [1.0], "images_per_height": 1}, "geometry": {"outlet_d": 5, "obstacle_diameter_d": 0.5},
                                "grain": {"diameter_mm": 2.5}, "stage": {"zero_um": 1000}}, base_dir=tmp_path)
    with pytest.raises(ConfigError, match="'calibration' is required"):
        acquire_images(cfg, tmp_path / "run")
    with pytest.raises(InputError, match="nothing to resume"):
        acquire_images(cfg, tmp_path / "other", resume=True)
