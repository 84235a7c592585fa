"""h_clog pipeline against analytic masks and synthetic side views with a known interface."""

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hopperlab.errors import InputError
from hopperlab.imaging import calibration_from_dict, measure_hclog, measure_hclog_mask
from hopperlab.imaging.hclog import binarize, packing_mask, profile_knee
from hopperlab.imaging.synth import render_side_view

# Analytic geometry: 400x400 image, ray origin (200, 380), orifice plane 80 px above it.
ORIGIN = (200.0, 380.0)
CAL = calibration_from_dict({"px_per_d": 20, "orifice_center_px": [200, 300], "origin_px": list(ORIGIN),
                             "theta_deg": [-20, 20]})


def _polar(shape=(400, 400), origin=ORIGIN):
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    rho = np.hypot(xx - origin[0], origin[1] - yy)
    theta = np.degrees(np.arctan2(xx - origin[0], origin[1] - yy))
    return yy, rho, theta


def test_default_origin_is_the_cone_apex():
    cal = calibration_from_dict({"px_per_mm": 16, "diameter_mm": 2.5, "orifice_center_px": [640, 760],
                                 "orifice_diameter_d": 5})
    assert cal.px_per_d == 40
    # apex (a/2)/tan(30°) below the orifice: 2.5 d * sqrt(3) * 40 px/d
    assert cal.origin_px == (640, pytest.approx(760 + 100 * math.sqrt(3)))
    assert cal.rho_orifice_px == pytest.approx(100 * math.sqrt(3))
    assert cal.theta_deg == (-25, 25)


def test_arc_interface_is_exact_to_a_pixel():
    _, rho, theta = _polar()
    for radius in (95.0, 140.0, 210.5):
        mask = (rho >= radius) & (np.abs(theta) <= 28)
        r = measure_hclog_mask(mask, CAL)
        assert r["rho_clog_px"] == pytest.approx(radius, abs=1.0)
        assert r["h_clog_px"] == pytest.approx(radius - 80.0, abs=1.0)
        assert r["h_clog_d"] == pytest.approx((radius - 80.0) / 20, abs=1.0 / 20)
        assert r["rho_orifice_source"] == "calibration" and r["error"] is None


def test_flat_interface_matches_the_ray_average_formula():
    # Interface a horizontal line H above the orifice plane: ray θ meets it at (ρ_o + H)/cos θ;
    # half the rays (uniform over ±20°) have met it at ρ = (ρ_o + H)/cos 10°.
    yy, _, theta = _polar()
    for height_px in (0.0, 45.0, 120.0):
        line_y = 300 - height_px
        mask = (yy <= line_y) & (np.abs(theta) <= 28)
        expected = (80 + height_px + 0.5) / math.cos(math.radians(10))  # edge half a pixel below line_y
        r = measure_hclog_mask(mask, CAL)
        assert r["rho_clog_px"] == pytest.approx(expected, abs=1.0)
        # the same through the image path (5x5 mean + Otsu keeps a straight edge in place)
        image = np.where(mask, 210, 40).astype(np.uint8)
        ri = measure_hclog(image, CAL)
        assert ri["rho_clog_px"] == pytest.approx(expected, abs=1.0)
        assert ri["threshold"] == pytest.approx(125 / 255, abs=2 / 255)


def test_knee_detects_the_orifice_plane():
    # Packing above the orifice plane beyond an interface that rises linearly with θ from where
    # the outermost ray (-20°) crosses the plane: the mean profile is 0 up to ρ_o / cos 20° and
    # then a straight ramp, so knee x cos 20° = ρ_o and the 0.5 crossing is half-way up the ramp.
    yy, rho, theta = _polar()
    rho_o, ramp = 80.0, 160.0
    start = rho_o / math.cos(math.radians(20))
    frac = (np.clip(theta, -20, 20) + 20) / 40
    mask = (rho >= start + ramp * frac) & (yy <= 380 - rho_o) & (np.abs(theta) <= 28)
    cal = calibration_from_dict({"px_per_d": 20, "origin_px": list(ORIGIN), "theta_deg": [-20, 20]})
    r = measure_hclog_mask(mask, cal)
    assert r["rho_orifice_source"] == "knee"
    assert r["rho_orifice_px"] == pytest.approx(rho_o, abs=2.0)
    assert r["rho_clog_px"] == pytest.approx(start + ramp / 2, abs=1.5)
    assert r["h_clog_px"] == pytest.approx(start + ramp / 2 - rho_o, abs=3.0)


@pytest.mark.parametrize("h_d, seed", [(1.0, 1), (3.0, 2)])
def test_knee_on_a_rim_supported_arch_is_within_half_a_grain(h_d, seed):
    # Grains resting on the outlet's rim start a little above the plane: the knee sits high, by < 0.6 d.
    view = render_side_view(SYN, h_d, shape=(360, 480), seed=seed, arch="rim")
    no_orifice = calibration_from_dict({"px_per_d": 16, "origin_px": list(SYN.origin_px)})
    r = measure_hclog(view.image, no_orifice)
    assert r["rho_orifice_source"] == "knee"
    assert -0.3 <= (r["rho_orifice_px"] - SYN.rho_orifice_px) / 16 <= 0.6
    # with the orifice from the calibration, the image agrees with its noise-free mask
    assert abs(measure_hclog(view.image, SYN)["h_clog_d"] - measure_hclog_mask(view.mask, SYN)["h_clog_d"]) <= 0.3


def test_profile_knee_on_a_hinge():
    rho = np.arange(0.0, 200.0)
    profile = np.clip((rho - 63.0) / 100.0, 0, None)
    assert profile_knee(rho, profile, 150.0) == pytest.approx(63.0, abs=1.0)


def test_fill_holes_and_keep_largest_component():
    binary = np.zeros((60, 60), np.uint8)
    binary[10:40, 10:40] = 255
    binary[20:25, 20:25] = 0  # interior hole: filled
    binary[10:15, 35:40] = 0  # notch open to the outside: stays empty
    binary[50:55, 50:55] = 255  # smaller component: dropped
    mask = packing_mask(binary)
    expected = np.zeros_like(binary)
    expected[10:40, 10:40] = 255
    expected[10:15, 35:40] = 0
    assert np.array_equal(mask, expected)


def test_binarize_fixed_and_inverted():
    gray = np.zeros((50, 50), np.uint16)
    gray[:, 25:] = 40000
    b, thr = binarize(gray, 0.3)
    assert thr == pytest.approx(0.3)
    assert b[:, :22].max() == 0 and b[:, 28:].min() == 255
    bi, _ = binarize(gray, 0.3, invert=True)
    assert np.array_equal(bi, 255 - b)
    _, otsu = binarize(gray)
    assert otsu == pytest.approx(20000 / 65535, abs=0.01)


SYN = calibration_from_dict({"px_per_d": 16, "orifice_center_px": [240, 300], "orifice_diameter_d": 5})


@pytest.mark.parametrize("h_d, seed, variant", [
    (0.5, 1, "gray8"), (2.5, 2, "gray8"), (5.0, 3, "gray8"),
    (3.0, 4, "color16"), (1.5, 5, "inverted"), (4.0, 6, "fixed"),
])
def test_synthetic_side_view_within_0_3_d_of_the_noise_free_mask(h_d, seed, variant):
    view = render_side_view(SYN, h_d, shape=(360, 480), seed=seed, bits=16 if variant == "color16" else 8,
                            color=variant == "color16")
    truth = measure_hclog_mask(view.mask, SYN)["h_clog_d"]
    # the grains straddle the arc, so the mask's answer sits near the requested height
    assert truth == pytest.approx(h_d, abs=0.5)
    image, options = view.image, {}
    if variant == "inverted":
        image, options = 255 - image, {"invert": True}
    elif variant == "fixed":
        options = {"threshold": 0.25}
    r = measure_hclog(image, SYN, **options)
    assert r["error"] is None
    assert abs(r["h_clog_d"] - truth) <= 0.3
    assert r["rho_orifice_px"] == pytest.approx(SYN.rho_orifice_px)


def test_synthetic_view_is_seeded():
    a = render_side_view(SYN, 2.0, shape=(120, 160), seed=7)
    b = render_side_view(SYN, 2.0, shape=(120, 160), seed=7)
    c = render_side_view(SYN, 2.0, shape=(120, 160), seed=8)
    assert np.array_equal(a.image, b.image) and not np.array_equal(a.image, c.image)


def test_bad_images_raise_clear_errors():
    blank = np.full((400, 400), 128, np.uint8)
    with pytest.raises(InputError, match="blank image"):
        measure_hclog(blank, CAL)
    dark = np.zeros((400, 400), np.uint8)
    dark[330:370, 50:80] = 200  # bright patch inside the analysed box, away from every ray
    with pytest.raises(InputError, match="no packing found"):
        measure_hclog(dark, CAL)
    outside = calibration_from_dict({"px_per_d": 20, "orifice_center_px": [900, 300], "orifice_diameter_d": 4})
    with pytest.raises(InputError, match="calibration outside the image"):
        measure_hclog(np.where(_polar()[1] > 150, 200, 20).astype(np.uint8), outside)
    with pytest.raises(InputError, match="unsupported pixel type"):
        measure_hclog(np.zeros((400, 400), np.float32), CAL)


def test_10_bit_data_in_a_16_bit_image():
    _, rho, theta = _polar()
    mask = (rho >= 150.0) & (np.abs(theta) <= 28)
    image = np.where(mask, 900, 60).astype(np.uint16)  # a 10-bit camera's range
    r = measure_hclog(image, CAL)
    assert r["rho_clog_px"] == pytest.approx(150.0, abs=1.0)
    assert r["threshold"] == pytest.approx(480 / 65535, abs=2 / 65535)
    with pytest.raises(InputError, match="blank image"):
        measure_hclog(np.full((400, 400), 700, np.uint16), CAL)


def test_debug_panels_for_a_detected_orifice(tmp_path):
    import cv2

    from hopperlab.imaging.debug import plot_debug_panels
    from hopperlab.imaging.hclog import measure_hclog_stages

    view = render_side_view(SYN, 2.0, shape=(360, 480), seed=9, arch="rim")
    no_orifice = calibration_from_dict({"px_per_d": 16, "origin_px": list(SYN.origin_px)})
    result, stages = measure_hclog_stages(view.image, no_orifice)
    assert result["rho_orifice_source"] == "knee"
    plot_debug_panels(tmp_path / "p.png", result, stages, no_orifice)
    assert cv2.imread(str(tmp_path / "p.png")).shape[0] > 400


def test_an_edge_far_below_the_orifice_is_not_a_clog():
    """A packing edge 1.5 d below the orifice plane (what noise or a wrong calibration gives) is an
    error for that image, not h_clog = -1.4 d; 0.3 d below is still measured (grains dip into it)."""
    from hopperlab.imaging.calibration import load_calibration
    from hopperlab.imaging.hclog import MIN_HCLOG_D, measure_hclog_stages

    cal = load_calibration(Path(__file__).resolve().parents[1] / "data_samples" / "imaging" / "calibration.json")
    masks = {}
    for h in (-1.5, -0.3):
        mask = np.zeros((480, 640), np.uint8)
        mask[: int(round(400 - h * cal.px_per_d)), :] = 255  # packing above the edge (the orifice is at y = 400)
        masks[h] = mask
    with pytest.raises(InputError, match="below the orifice plane: not a clog"):
        measure_hclog_stages(masks[-1.5], cal, binary=masks[-1.5])
    result, _ = measure_hclog_stages(masks[-0.3], cal, binary=masks[-0.3])
    assert MIN_HCLOG_D == -0.5 and MIN_HCLOG_D < result["h_clog_d"] < 0


def test_an_image_of_another_size_than_the_calibration_is_refused(tmp_path):
    """Twice the calibration's size: its pixels are not the calibration's (h would be 1.25 d, not 1.84 d)."""
    import cv2

    from hopperlab.imaging.calibration import load_calibration
    from hopperlab.imaging.hclog import measure_hclog_stages

    samples = Path(__file__).resolve().parents[1] / "data_samples" / "imaging"
    cal = load_calibration(samples / "calibration.json")
    image = cv2.imread(str(samples / "clog_02_h2.00d.jpg"), cv2.IMREAD_GRAYSCALE)
    assert (image.shape[1], image.shape[0]) == cal.image_size_px == (640, 480)
    measure_hclog_stages(image, cal)  # its own size: measured
    with pytest.raises(InputError, match="1280x960 px, but the calibration .* was made on 640x480 px images"):
        measure_hclog_stages(cv2.resize(image, (1280, 960)), cal)


def _sample_calibration():
    from hopperlab.imaging.calibration import load_calibration

    return load_calibration(Path(__file__).resolve().parents[1] / "data_samples" / "imaging" / "calibration.json")


def test_an_image_of_noise_is_not_a_clog():
    """Uniform noise (seed 2) was measured as h_clog = 6.77 d: its "edge" has a sponge of noise beyond
    it (mean ray intensity 0.53), where a clog has its packing (the sample: 0.99)."""
    import cv2

    from hopperlab.imaging.hclog import MIN_PACKED_ABOVE, measure_hclog_stages

    cal = _sample_calibration()
    noise = np.random.default_rng(2).integers(0, 256, (480, 640), dtype=np.uint8)
    with pytest.raises(InputError, match=r"no packing above the edge at 6\.77 d \(mean ray intensity beyond it "
                                         r"0\.53 < 0\.75\): not a clog \(an image of noise\?\)"):
        measure_hclog_stages(noise, cal)
    image = cv2.imread(str(Path(__file__).resolve().parents[1] / "data_samples" / "imaging" / "clog_02_h2.00d.jpg"),
                       cv2.IMREAD_GRAYSCALE)
    result, stages = measure_hclog_stages(image, cal)  # the real sample still measured, its packing near 1
    assert result["h_clog_d"] == pytest.approx(1.84, abs=0.01)
    assert stages.profile[stages.grid.rho_px >= result["rho_clog_px"]].mean() > 0.98 > MIN_PACKED_ABOVE


@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2 ** 32 - 1), shape=st.sampled_from([(480, 640), (240, 320)]))
def test_no_uniform_noise_image_is_measured(seed, shape):
    """Whatever the seed: noise is refused by one of the verdicts (below the orifice, packing from the
    first sample, no packing above the edge, none at all), never given an h_clog."""
    from hopperlab.imaging.calibration import calibration_from_dict
    from hopperlab.imaging.hclog import measure_hclog_stages

    cal = _sample_calibration() if shape == (480, 640) else calibration_from_dict(
        {"px_per_d": 10, "orifice_center_px": [160, 200], "orifice_diameter_d": 5})
    noise = np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)
    with pytest.raises(InputError, match="not a clog|packing covers the rays|no packing found"):
        measure_hclog_stages(noise, cal)
