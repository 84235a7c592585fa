"""``hopperlab imaging hclog`` end to end: formats, batches with bad images, debug panels, p(h_clog)."""

import csv
import io
import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hopperlab.imaging import load_calibration
from hopperlab.imaging.synth import render_side_view, write_sample_set

SAMPLES = Path(__file__).resolve().parent.parent / "data_samples" / "imaging"
CAL = {"px_per_d": 14, "orifice_center_px": [160, 200], "orifice_diameter_d": 5}


def _rows(path):
    return _rows_text(Path(path).read_text())


def _rows_text(text):
    return list(csv.DictReader(io.StringIO(text)))


@pytest.fixture(scope="module")
def sample_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("views")
    rows = write_sample_set(d, CAL, [1.0, 3.0, 5.0], shape=(240, 320), seed=11, suffix=".png")
    return d, rows


def test_readme_sample_command_matches_the_recorded_truth(hopperlab, tmp_path):
    rc, out, err = hopperlab("imaging", "hclog", SAMPLES, "--calibration", SAMPLES / "calibration.json",
                             "--format", "json", "--hist-csv", tmp_path / "p.csv", "--hist-png", tmp_path / "p.png")
    assert rc == 0, err
    doc = json.loads(out)
    truth = {r["file"]: float(r["h_clog_mask_d"]) for r in _rows(SAMPLES / "truth.csv")}
    assert doc["n_measured"] == len(truth) == len(doc["images"])
    for img in doc["images"]:
        assert set(img) >= {"file", "h_clog_d", "h_clog_px", "rho_clog_px", "rho_orifice_px", "threshold"}
        assert abs(img["h_clog_d"] - truth[Path(img["file"]).name]) <= 0.3
    assert doc["params"]["calibration"]["px_per_d"] == 20.0  # px_per_mm 8 x diameter 2.5 mm
    hist = _rows(tmp_path / "p.csv")
    assert sum(int(r["count"]) for r in hist) == len(truth)
    width = doc["histogram"]["bin_width_d"]
    assert sum(float(r["p_per_d"]) * width for r in hist) == pytest.approx(1.0)
    assert cv2.imread(str(tmp_path / "p.png")).shape[2] == 3


def test_readme_debug_command_writes_the_panels(hopperlab, tmp_path):
    rc, out, err = hopperlab("imaging", "hclog", SAMPLES / "clog_02_h2.00d.jpg", "--calibration",
                             SAMPLES / "calibration.json", "--debug-dir", tmp_path / "debug")
    assert rc == 0, err
    (row,) = _rows_text(out)
    assert row["error"] == "" and float(row["h_clog_d"]) > 1
    panel = cv2.imread(str(tmp_path / "debug" / "clog_02_h2.00d_hclog.png"))
    assert panel.shape[0] > 400 and panel.shape[1] > 400


def test_csv_output_and_glob(hopperlab, sample_dir, tmp_path):
    d, rows = sample_dir
    out_file = tmp_path / "h.csv"
    rc, out, _ = hopperlab("imaging", "hclog", d / "clog_0*.png", "--calibration", d / "calibration.json",
                           "-o", out_file)
    assert rc == 0 and out == ""
    got = _rows(out_file)
    assert list(got[0])[:6] == ["file", "h_clog_d", "h_clog_px", "rho_clog_px", "rho_orifice_px", "threshold"]
    assert len(got) == 3
    for g, r in zip(got, rows):
        assert Path(g["file"]).name == r["file"]
        assert abs(float(g["h_clog_d"]) - r["h_clog_mask_d"]) <= 0.3
        assert g["error"] == ""


def test_bad_images_get_error_entries_and_the_batch_goes_on(hopperlab, sample_dir, tmp_path):
    d, rows = sample_dir
    (tmp_path / "broken.png").write_bytes(b"not an image")
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((240, 320), 90, np.uint8))
    cv2.imwrite(str(tmp_path / "small.tif"), np.full((50, 50), 90, np.uint8))  # orifice outside it
    good = d / rows[1]["file"]
    rc, out, err = hopperlab("imaging", "hclog", tmp_path / "broken.png", good, tmp_path / "blank.png",
                             tmp_path / "small.tif", tmp_path / "missing.png", "--calibration",
                             d / "calibration.json", "--format", "json")
    assert rc == 0
    images = json.loads(out)["images"]
    errors = [i["error"] for i in images]
    assert "readable" in errors[0] and errors[1] is None and "blank image" in errors[2]
    assert "calibration outside the image" in errors[3] and "no such file" in errors[4]
    assert images[1]["h_clog_d"] is not None and images[0]["h_clog_d"] is None
    assert err.count("hopperlab: ") == 4


def test_nothing_measured_exits_2_with_one_line(hopperlab, sample_dir, tmp_path):
    d, _ = sample_dir
    cv2.imwrite(str(tmp_path / "blank.png"), np.zeros((240, 320), np.uint8))
    rc, out, err = hopperlab("imaging", "hclog", tmp_path / "blank.png", "--calibration", d / "calibration.json")
    assert rc == 2 and out == ""  # nothing that looks like a result
    (line,) = err.strip().splitlines()  # one line, naming the first image and why
    assert line.startswith("hopperlab: error: no image could be measured") and "blank.png" in line


def test_16bit_tiff_colour_and_toml_calibration(hopperlab, tmp_path):
    (tmp_path / "cal.toml").write_text('px_per_d = 14\norifice_center_px = [160, 200]\norifice_diameter_d = 5\n'
                                       'cone_half_angle_deg = 30\nroi = [0, 0, 320, 240]\n')
    cal = load_calibration(tmp_path / "cal.toml")
    view = render_side_view(cal, 2.0, shape=(240, 320), seed=3, bits=16, color=True)
    cv2.imwrite(str(tmp_path / "v16.tif"), view.image)
    assert cv2.imread(str(tmp_path / "v16.tif"), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    from hopperlab.imaging import measure_hclog_mask

    truth = measure_hclog_mask(view.mask, cal)["h_clog_d"]
    rc, out, _ = hopperlab("imaging", "hclog", tmp_path, "--calibration", tmp_path / "cal.toml", "--format", "json")
    assert rc == 0
    (img,) = json.loads(out)["images"]
    assert abs(img["h_clog_d"] - truth) <= 0.3


@pytest.mark.parametrize("text, message", [
    ('{"orifice_center_px": [1, 2], "orifice_diameter_d": 5}', "missing 'px_per_d'"),
    ('{"px_per_d": 10, "orifice_center_px": [1, 2], "orifice_diameter_d": 5, "px_per_D": 3}', "unknown key"),
    ('{"px_per_d": 10, "orifice_center_px": [1, 2]}', "need 'origin_px'"),
    ('{"px_per_d": -1, "origin_px": [1, 2]}', "'px_per_d' must be > 0"),
    ('{"px_per_d": 10, "origin_px": [1, 2], "roi": [0, 0, 10]}', "'roi' must be"),
    ('{"px_per_d": 10, "origin_px": [1, 2], "theta_deg": [10, -10]}', "min < max"),
    ("{not json", "not valid JSON"),
])
def test_bad_calibration_is_a_one_line_error(hopperlab, sample_dir, tmp_path, text, message):
    d, rows = sample_dir
    (tmp_path / "cal.json").write_text(text)
    rc, out, err = hopperlab("imaging", "hclog", d / rows[0]["file"], "--calibration", tmp_path / "cal.json")
    assert rc == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and message in err and str(tmp_path / "cal.json") in err


def test_bad_option_is_a_one_line_error(hopperlab, sample_dir):
    d, rows = sample_dir
    rc, _, err = hopperlab("imaging", "hclog", d / rows[0]["file"], "--calibration", d / "calibration.json",
                           "--threshold", "128")
    assert rc == 2 and "fraction of full scale" in err and len(err.strip().splitlines()) == 1


def test_roi_restricts_the_analysis(sample_dir):
    from hopperlab.imaging import calibration_from_dict, measure_hclog

    d, rows = sample_dir
    image = cv2.imread(str(d / rows[2]["file"]), cv2.IMREAD_UNCHANGED)
    full = measure_hclog(image, calibration_from_dict(CAL))
    cropped = measure_hclog(image, calibration_from_dict({**CAL, "roi": [40, 0, 240, 230]}))
    assert cropped["rho_orifice_px"] == full["rho_orifice_px"]
    assert abs(cropped["h_clog_d"] - full["h_clog_d"]) <= 0.1


def test_imports_stay_light():
    code = ("import sys, hopperlab.imaging.cli, hopperlab.friction.cli, hopperlab.imaging, hopperlab.friction; "
            "print(sorted(m for m in ('cv2', 'matplotlib', 'scipy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_histogram_of_known_heights():
    from hopperlab.imaging import hclog_histogram

    h = hclog_histogram([0.1, 0.2, 0.6, 1.4, float("nan"), -0.3], bin_width_d=0.5)
    assert h["n"] == 5
    assert [(b["h_low_d"], b["count"]) for b in h["bins"]] == [(-0.5, 1), (0.0, 2), (0.5, 1), (1.0, 1)]
    assert sum(b["p_per_d"] for b in h["bins"]) * 0.5 == pytest.approx(1.0)
    assert h["mean_d"] == pytest.approx(0.4)


def test_histogram_bin_width_bounds_are_inclusive():
    from hopperlab.imaging.distribution import MAX_BIN_WIDTH_D, MIN_BIN_WIDTH_D, hclog_histogram

    fine = hclog_histogram([0.0, 0.005, 0.015], bin_width_d=MIN_BIN_WIDTH_D)
    assert [b["count"] for b in fine["bins"]] == [2, 1]
    coarse = hclog_histogram([0.1, 9.9, 12.0], bin_width_d=MAX_BIN_WIDTH_D)
    assert [(b["h_low_d"], b["count"]) for b in coarse["bins"]] == [(0.0, 2), (10.0, 1)]


@pytest.mark.parametrize("width", [1e-9, 0.0, -1.0, math.inf, math.nan, 1e9, "0.5", None])
def test_histogram_refuses_a_bin_width_out_of_bounds(width):
    from hopperlab.errors import InputError
    from hopperlab.imaging.distribution import hclog_histogram

    with pytest.raises(InputError, match=r"bin_width_d must be a bin width in \[0.01, 10\] grain diameters"):
        hclog_histogram([1.0, 2.0], bin_width_d=width)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(h=st.lists(st.floats(-1e6, 1e6) | st.sampled_from([math.nan, math.inf, 1e300, -1e300]), max_size=20),
       width=st.floats(0.01, 10.0))
def test_histogram_is_a_density_or_one_line_refusal(h, width):
    """Whatever the heights: at most MAX_HIST_BINS bins holding every finite height once, or InputError."""
    from hopperlab.errors import InputError
    from hopperlab.imaging.distribution import MAX_HIST_BINS, hclog_histogram

    finite = [v for v in h if math.isfinite(v)]
    try:
        hist = hclog_histogram(h, bin_width_d=width)
    except InputError as exc:
        assert "\n" not in str(exc) and (max(finite) - min(finite)) / width > MAX_HIST_BINS - 2 or \
            max(map(abs, finite)) / width >= 2.0 ** 53
        return
    assert hist["n"] == len(finite) == sum(b["count"] for b in hist["bins"]) and len(hist["bins"]) <= MAX_HIST_BINS
    if finite:
        assert sum(b["p_per_d"] for b in hist["bins"]) * width == pytest.approx(1.0)
        low, high = hist["bins"][0]["h_low_d"], hist["bins"][-1]["h_high_d"]
        assert low <= min(finite) + 1e-9 * abs(low) and max(finite) <= high + 1e-9 * abs(high)


def test_a_noise_image_is_left_out_and_alone_exits_2(hopperlab, tmp_path):
    """Beside a real clog a noise image is an error entry; alone it is one error line, exit 2."""
    noise = tmp_path / "noise.png"
    cv2.imwrite(str(noise), np.random.default_rng(2).integers(0, 256, (480, 640), dtype=np.uint8))
    real = SAMPLES / "clog_02_h2.00d.jpg"
    rc, out, err = hopperlab("imaging", "hclog", real, noise, "--calibration", SAMPLES / "calibration.json")
    assert rc == 0
    rows = {Path(r["file"]).name: r for r in _rows_text(out)}
    assert float(rows[real.name]["h_clog_d"]) == pytest.approx(1.84, abs=0.01) and rows["noise.png"]["h_clog_d"] == ""
    assert "not a clog" in rows["noise.png"]["error"] and err.count("\n") == 1 and "(left out)" in err
    rc, out, err = hopperlab("imaging", "hclog", noise, "--calibration", SAMPLES / "calibration.json")
    assert rc == 2 and out == "" and err.count("\n") == 1
    assert err.startswith("hopperlab: error: no image could be measured") and "no packing above the edge" in err


def test_debug_panels_also_for_an_image_without_packing(hopperlab, sample_dir, tmp_path):
    d, _ = sample_dir
    image = np.zeros((240, 320), np.uint8)
    image[200:230, 30:60] = 200  # bright patch near a corner, far from every ray
    cv2.imwrite(str(tmp_path / "empty.png"), image)
    rc, out, err = hopperlab("imaging", "hclog", tmp_path / "empty.png", "--calibration", d / "calibration.json",
                             "--debug-dir", tmp_path / "dbg", "--format", "json")
    assert rc == 2 and out == "" and "no image could be measured" in err and "no packing found" in err
    # the debug panel is what tells why: it is written even so
    assert cv2.imread(str(tmp_path / "dbg" / "empty_hclog.png")) is not None


def test_one_histogram_per_directory(hopperlab, tmp_path):
    low, high = tmp_path / "h_low", tmp_path / "h_high"
    write_sample_set(low, CAL, [0.5, 1.0], shape=(240, 320), seed=21, suffix=".png")
    write_sample_set(high, CAL, [4.0, 4.5, 5.0], shape=(240, 320), seed=31, suffix=".png")
    rc, out, err = hopperlab("imaging", "hclog", low, high, "--calibration", low / "calibration.json",
                             "--group-by-dir", "--format", "json", "--bin-width-d", "1",
                             "--hist-csv", tmp_path / "p.csv", "--hist-png", tmp_path / "p.png")
    assert rc == 0, err
    doc = json.loads(out)
    by_group = {h["group"]: h for h in doc["histograms"]}
    assert by_group[str(low)]["n"] == 2 and by_group[str(high)]["n"] == 3
    assert by_group[str(low)]["mean_d"] < 1.5 < 3.5 < by_group[str(high)]["mean_d"]
    rows = _rows(tmp_path / "p.csv")
    assert {r["group"] for r in rows} == {str(low), str(high)}
    assert sum(int(r["count"]) for r in rows if r["group"] == str(high)) == 3
    assert cv2.imread(str(tmp_path / "p.png")) is not None


def test_a_damaged_png_is_one_line_quoting_libpng(cli, tmp_path):
    """libpng prints its complaint on the process's stderr itself; it becomes part of the one line."""
    image = cv2.imread(str(Path(__file__).resolve().parents[1] / "data_samples" / "imaging" / "clog_02_h2.00d.jpg"))
    cv2.imwrite(str(tmp_path / "ok.png"), image)
    data = (tmp_path / "ok.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    done = cli("imaging", "hclog", tmp_path / "cut.png", "--calibration",
               Path(__file__).resolve().parents[1] / "data_samples" / "imaging" / "calibration.json")
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and done.stdout == "" and len(lines) == 1, done.stderr
    assert lines[0].startswith("hopperlab: error:") and "(libpng error:" in lines[0]
