import math

import numpy as np
import pytest

from hopperlab.analysis.geometry import (
    gap,
    gap_rod,
    gap_sphere,
    h_model,
    height_from_gap,
    hopper_volume_d3,
    wall_radius,
)


def test_sphere_gap_hand_value():
    # Issue example: a = 3, D = 2, h = 2.47 -> s = (4.94 + 5.196 − 4)/4
    assert gap_sphere(2.47, 3.0, 2.0) == pytest.approx((4.94 + 3 * math.sqrt(3) - 4) / 4)


def test_sphere_gap_is_distance_to_wall_line_minus_radius():
    a, D = 3.0, 1.5
    for h in (1.0, 2.0, 4.0):
        # wall line through (a/2, 0) at 60°: sample it densely and take the nearest point
        r = np.linspace(a / 2, a / 2 + 20, 200001)
        z = math.sqrt(3) * (r - a / 2)
        dist = np.min(np.hypot(r, z - h)) - D / 2
        assert gap_sphere(h, a, D) == pytest.approx(dist, abs=1e-4)


def test_rod_gap_hand_value_and_edge_point():
    # rod D = 0.5 in outlet a = 3.2 with the tip at h = 2: |4 − √3(0.5 − 3.2)|/4
    assert gap_rod(2.0, 3.2, 0.5) == pytest.approx((4 + math.sqrt(3) * 2.7) / 4)
    a, D, h = 3.2, 0.5, 2.0
    r = np.linspace(a / 2, a / 2 + 20, 200001)
    z = math.sqrt(3) * (r - a / 2)
    assert gap_rod(h, a, D) == pytest.approx(np.min(np.hypot(r - D / 2, z - h)), abs=1e-4)


@pytest.mark.parametrize("obstacle", ["sphere", "rod"])
def test_height_from_gap_inverts(obstacle):
    h = np.array([1.0, 2.5, 4.0])
    s = gap(obstacle, h, 3.2, 0.6)
    assert np.allclose(height_from_gap(obstacle, s, 3.2, 0.6), h)


def test_h_model_hand_value():
    # θ = 60°: sec = 2, cot = 1/√3, cos·cosec² = 2/3
    D, a, t = 2.0, 3.0, 0.86
    assert h_model(D, a, t) == pytest.approx((D / 2 + 1) * 2 - (a / 2) / math.sqrt(3) - t * 2 / 3)


def test_gap_rejects_unknown_obstacle():
    with pytest.raises(ValueError, match="cube"):
        gap("cube", 1.0, 3.0, 1.0)


@pytest.mark.parametrize("a, big_r, half_angle", [(3.0, 6.5, 30.0), (2.5, 3.0, 30.0), (3.2, 8.0, 20.0)])
def test_hopper_volume_is_the_integral_of_the_wall_radius(a, big_r, half_angle):
    z_junction = (big_r - a / 2) / math.tan(math.radians(half_angle))
    for z in (0.3 * z_junction, z_junction, z_junction + 4.0):
        zz = np.linspace(0.0, z, 400_001)
        numeric = np.trapezoid(np.pi * wall_radius(zz, a, big_r, half_angle) ** 2, zz)
        assert hopper_volume_d3(z, a, big_r, half_angle) == pytest.approx(numeric, rel=1e-8)
    # above the junction: a cylinder; below the outlet: nothing
    assert hopper_volume_d3(z_junction + 3.0, a, big_r, half_angle) - hopper_volume_d3(z_junction + 1.0, a, big_r, half_angle) \
        == pytest.approx(2.0 * np.pi * big_r**2)
    assert hopper_volume_d3(-1.0, a, big_r, half_angle) == 0.0


@pytest.mark.parametrize("key", ["outlet_d", "obstacle_diameter_d", "obstacle_height_d", "cylinder_radius_d"])
def test_a_length_no_hopper_has_is_refused_naming_it(key):
    """1e300 d in a run.json (seen by an audit: compare took it) or 10^4 d: a unit slip, not a hopper;
    just under the bound is accepted."""
    from hopperlab.analysis.geometry import MAX_LENGTH_D, Geometry, GeometryError

    sane = {"outlet_d": 3.0, "obstacle": "rod", "obstacle_diameter_d": 0.5, "obstacle_height_d": 2.0,
            "cylinder_radius_d": 20.0}
    for value in (1e300, MAX_LENGTH_D):
        with pytest.raises(GeometryError, match=rf"^geometry\.{key} must be < 10000 d \(a length in grain "
                                                r"diameters: a unit slip\?\), got "):
            Geometry(**{**sane, key: value})
    if key != "obstacle_diameter_d":  # (a rod that wide cuts the wall at any height: refused otherwise)
        big = MAX_LENGTH_D * 0.999
        Geometry(**{**sane, key: big, **({"cylinder_radius_d": big / 2 + 2} if key == "outlet_d" else {})})
