"""The generators in data_samples/ reproduce the committed imaging and friction samples."""

from pathlib import Path

import cv2
import numpy as np

from helpers import load_script

SAMPLES = Path(__file__).resolve().parent.parent / "data_samples"


def _load(name):
    return load_script(SAMPLES / f"{name}.py", name)


def test_make_imaging_reproduces_the_samples(tmp_path):
    _load("make_imaging").main(["--out", str(tmp_path)])
    assert (tmp_path / "truth.csv").read_text() == (SAMPLES / "imaging" / "truth.csv").read_text()
    assert (tmp_path / "calibration.json").read_text() == (SAMPLES / "imaging" / "calibration.json").read_text()
    for committed in sorted((SAMPLES / "imaging").glob("*.jpg")):
        fresh = cv2.imread(str(tmp_path / committed.name), cv2.IMREAD_UNCHANGED)
        old = cv2.imread(str(committed), cv2.IMREAD_UNCHANGED)
        assert fresh.shape == old.shape == (480, 640)
        # identical renders; allow for a different JPEG codec build
        assert np.abs(fresh.astype(int) - old.astype(int)).max() <= 3


def test_make_friction_reproduces_the_samples(tmp_path):
    _load("make_friction").main(["--out", str(tmp_path)])
    for name in ("pullout_tests.csv", "truth.csv"):
        assert (tmp_path / name).read_text() == (SAMPLES / "friction" / name).read_text()
