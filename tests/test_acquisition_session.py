"""One session engine under both acquisition procedures, and the rig procedure on injected devices.

The bench (virtual hammer, balance and microphone on ptys + the hopper model) and the imaging
rig (virtual stage on a pty + rendered camera) run their real procedures; the behaviour the
engine owns is checked once for both: no overwrite, nothing to resume, a complete run not
resumed, a virtual run not resumed on hardware, SIGTERM ending a session ``interrupted`` with
every completed row kept and a resume finishing the run.
"""

import csv
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hopperlab.acquisition.config import load_bench_config
from hopperlab.acquisition.rig import acquire_images, read_image_rows
from hopperlab.acquisition.rigconfig import load_rig_config
from hopperlab.acquisition.runner import run_bench
from hopperlab.rundir.benchlogs import read_rows
from hopperlab.acquisition.virtual.rig import VirtualRig
from hopperlab.acquisition.virtual_bench import run_virtual_bench
from hopperlab.acquisition.virtual_rig import VirtualRigDevices, run_virtual_rig
from hopperlab.errors import ConfigError, InputError

SAMPLES = Path(__file__).resolve().parent.parent / "data_samples"
STRIKES = 4


class Bench:
    """The bench procedure as the engine sees it: its files, its units, how to run it."""

    name = "bench"
    meta_file, table, label, unit = "run.json", "hammer.csv", "run", "strikes"
    kind, planned = "virtual-bench", STRIKES

    def config(self, tmp_path):
        """The sample bench.toml with 4 strikes."""
        text = (SAMPLES / "bench.toml").read_text()
        assert "\nstrikes = 30 " in text
        path = tmp_path / "bench.toml"
        path.write_text(text.replace("\nstrikes = 30 ", f"\nstrikes = {STRIKES} "))
        return path

    def run_virtual(self, config, run, resume=False):
        run_virtual_bench(config, run, resume=resume)

    def run_hardware(self, config, run, resume=False):
        run_bench(load_bench_config(config), run, resume=resume)

    def cli(self, config, run):
        return ["acquire", "--config", str(config), "--simulate", "--out", str(run), "-q"]

    def units(self, run):
        """The run's units on disk: strike numbers of hammer.csv."""
        return [int(r["strike"]) for r in read_rows(run / "hammer.csv")]


class Rig:
    name = "rig"
    meta_file, table, label, unit = "rig.json", "images.csv", "rig run", "images"
    kind, planned = "virtual-imaging-rig", 6

    def config(self, tmp_path):
        """The sample rig.toml with 2 images per height."""
        text = (SAMPLES / "rig" / "rig.toml").read_text()
        assert "images_per_height = 4" in text
        path = tmp_path / "rig.toml"
        path.write_text(text.replace("images_per_height = 4", "images_per_height = 2"))
        return path

    def run_virtual(self, config, run, resume=False):
        run_virtual_rig(load_rig_config(config), run, resume=resume)

    def run_hardware(self, config, run, resume=False):
        acquire_images(load_rig_config(config), run, resume=resume)

    def cli(self, config, run):
        return ["acquire-images", "--config", str(config), "--out", str(run), "--simulate"]

    def units(self, run):
        """The run's units on disk: (height index, image number) of the images taken."""
        return [(int(r["height_index"]), int(r["image"])) for r in read_image_rows(run) if r["status"] == "ok"]


PROCEDURES = [Bench(), Rig()]


def _meta(proc, run):
    return json.loads((run / proc.meta_file).read_text())


def _files(run):
    return {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}


@pytest.mark.parametrize("proc", PROCEDURES, ids=lambda p: p.name)
def test_a_run_is_neither_overwritten_nor_resumed_when_complete_nor_on_other_devices(tmp_path, proc):
    config = proc.config(tmp_path)
    run = tmp_path / "run"
    proc.run_virtual(config, run)
    meta = _meta(proc, run)
    assert meta["kind"] == proc.kind and meta["status"] == "complete" and meta["sessions"] == 1
    assert len(proc.units(run)) == proc.planned
    before = _files(run)
    with pytest.raises(InputError, match=rf"already holds a {proc.label}; use --resume to continue it"):
        proc.run_virtual(config, run)
    with pytest.raises(InputError, match=rf"the run is complete \({proc.planned} {proc.unit}\); nothing to resume"):
        proc.run_virtual(config, run, resume=True)
    with pytest.raises(ConfigError, match=rf"holds a {proc.kind} run; resume it with --simulate"):
        proc.run_hardware(config, run, resume=True)
    assert _files(run) == before  # refused before anything was written, log included


@pytest.mark.parametrize("proc", PROCEDURES, ids=lambda p: p.name)
def test_nothing_to_resume_creates_nothing(tmp_path, proc):
    run = tmp_path / "missing"
    with pytest.raises(InputError, match=rf"nothing to resume \(no {proc.meta_file}\)"):
        proc.run_virtual(proc.config(tmp_path), run, resume=True)
    assert not run.exists()


@pytest.mark.parametrize("proc", PROCEDURES, ids=lambda p: p.name)
def test_sigterm_ends_the_session_interrupted_and_resume_completes(tmp_path, proc):
    config = proc.config(tmp_path)
    run = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "hopperlab", *proc.cli(config, run)], stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not ((run / proc.table).exists() and (run / proc.table).read_text().count("\n") >= 2):
            assert p.poll() is None and time.monotonic() < deadline, p.communicate()
            time.sleep(0.01)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 143 and "terminated (SIGTERM)" in err  # 128 + SIGTERM, like any well-behaved job
    meta = _meta(proc, run)
    assert meta["status"] == "interrupted" and meta["sessions"] == 1
    log = (run / "log.txt").read_text()
    assert "interrupted by SIGTERM; devices closed, files saved" in log
    assert re.search(r"session \d+ ended: interrupted\n$", log)
    first = proc.units(run)
    assert 1 <= len(first) < proc.planned
    table = (run / proc.table).read_text()
    proc.run_virtual(config, run, resume=True)
    meta = _meta(proc, run)
    assert meta["status"] == "complete" and meta["sessions"] == 2
    assert (run / proc.table).read_text().startswith(table)  # nothing rewritten
    units = proc.units(run)
    assert len(units) == len(set(units)) == proc.planned and units[:len(first)] == first


class _Recording(VirtualRigDevices):
    """Virtual-rig devices that count what the procedure asks of them."""

    def __init__(self, config, rig):
        super().__init__(config, rig)
        self.calls = []

    def write_calibration(self, path):
        self.calls.append("write_calibration")
        super().write_calibration(path)

    def open_stage(self):
        self.calls.append("open_stage")
        return super().open_stage()

    def open_camera(self):
        self.calls.append("open_camera")
        return super().open_camera()

    def close(self):
        self.calls.append("close")
        super().close()


@pytest.mark.slow
def test_the_rig_procedure_runs_on_the_devices_it_is_given(tmp_path):
    cfg = load_rig_config(Rig().config(tmp_path))
    with VirtualRig(cfg.stage["zero_um"], cfg.grain["diameter_mm"], seed=9) as rig:
        rig.stage.inject("no_done")  # the driver's warning (DONE lost, POS says finished) goes to log.txt
        devices = _Recording(cfg, rig)
        summary = acquire_images(cfg, tmp_path / "a", devices)
        assert devices.calls == ["write_calibration", "open_stage", "open_camera", "close"]
        assert summary["status"] == "complete" and summary["images"] == {0: 2, 1: 2, 2: 2}
        # The injected rig is its owner's: still running, a second run uses it again.
        summary = acquire_images(cfg, tmp_path / "b", _Recording(cfg, rig))
        assert summary["status"] == "complete" and summary["rows"] == 6
        clogs = {c.clog_id: c for c in rig.arches.clogs}
    run = tmp_path / "a"
    meta = json.loads((run / "rig.json").read_text())
    assert meta["kind"] == "virtual-imaging-rig" and meta["devices"]["stage"]["port"] == rig.stage.port
    assert json.loads((run / "calibration.json").read_text()) == rig.calibration_dict
    assert "DONE of" in (run / "log.txt").read_text()
    rows = read_image_rows(run)
    with open(run / "virtual_truth.csv", newline="") as fh:
        truth = list(csv.DictReader(fh))
    assert [t["index"] for t in truth] == [r["index"] for r in rows if r["status"] == "ok"]
    assert [t["file"] for t in truth] == [r["file"] for r in rows if r["status"] == "ok"]
    for t in truth:  # each image's truth is the arch the injected rig had formed
        assert float(t["h_clog_d"]) == clogs[int(t["clog_id"])].h_clog_d
