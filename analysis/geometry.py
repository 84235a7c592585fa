"""Geometry of the obstacle in the cone (DESIGN §6; paper Supplement "Geometric model").

All lengths are in grain diameters (suffix ``_d``). The cone wall makes 60° with the
horizontal (half-angle 30°); in the (r, z) half-plane its line passes through the outlet
edge (a/2, 0): z = √3 (r − a/2).
"""

import math

import numpy as np

__all__ = [
    "gap_sphere",
    "gap_rod",
    "gap",
    "height_from_gap_sphere",
    "height_from_gap_rod",
    "height_from_gap",
    "h_model",
    "h_model_tangent",
]

_SQRT3 = math.sqrt(3.0)


def _scalar(x):
    """A float for scalar input, the array otherwise."""
    return float(x) if np.ndim(x) == 0 else x


def gap_sphere(h_d, outlet_d, diameter_d):
    """Shortest distance s from a sphere's surface to the cone wall.

    Sphere of diameter D centred on the axis at height h above the outlet plane:
    s = (2h + √3 a − 2D)/4 (distance from (0, h) to the wall line minus D/2).

    Parameters
    ----------
    h_d : float or ndarray
        Height of the sphere centre above the outlet [d].
    outlet_d : float
        Outlet diameter a [d].
    diameter_d : float
        Obstacle diameter D [d].

    Examples
    --------
    >>> round(gap_sphere(2.47, 3.0, 2.0), 6)
    1.534038
    """
    return _scalar((2.0 * np.asarray(h_d, float) + _SQRT3 * outlet_d - 2.0 * diameter_d) / 4.0)


def gap_rod(h_d, outlet_d, diameter_d):
    """Shortest distance s from a rod's tip edge (D/2, h) to the cone wall.

    s = |2h − √3 (D − a)|/4 for a rod of diameter D whose tip is at height h.

    Examples
    --------
    >>> round(gap_rod(2.0, 3.2, 0.5), 6)
    2.169134
    """
    return _scalar(np.abs(2.0 * np.asarray(h_d, float) - _SQRT3 * (diameter_d - outlet_d)) / 4.0)


def gap(obstacle, h_d, outlet_d, diameter_d):
    """s(h) for ``obstacle`` in {"sphere", "rod"}."""
    if obstacle == "sphere":
        return gap_sphere(h_d, outlet_d, diameter_d)
    if obstacle == "rod":
        return gap_rod(h_d, outlet_d, diameter_d)
    raise ValueError(f"obstacle must be 'sphere' or 'rod' to compute a gap, got {obstacle!r}")


def height_from_gap_sphere(s_d, outlet_d, diameter_d):
    """Inverse of :func:`gap_sphere`: h = (4s − √3 a + 2D)/2."""
    return _scalar((4.0 * np.asarray(s_d, float) - _SQRT3 * outlet_d + 2.0 * diameter_d) / 2.0)


def height_from_gap_rod(s_d, outlet_d, diameter_d):
    """Inverse of :func:`gap_rod` on the physical branch (tip above the wall point):
    h = (4s + √3 (D − a))/2."""
    return _scalar((4.0 * np.asarray(s_d, float) + _SQRT3 * (diameter_d - outlet_d)) / 2.0)


def height_from_gap(obstacle, s_d, outlet_d, diameter_d):
    """h(s) for ``obstacle`` in {"sphere", "rod"}."""
    if obstacle == "sphere":
        return height_from_gap_sphere(s_d, outlet_d, diameter_d)
    if obstacle == "rod":
        return height_from_gap_rod(s_d, outlet_d, diameter_d)
    raise ValueError(f"obstacle must be 'sphere' or 'rod', got {obstacle!r}")


def h_model(diameter_d, outlet_d, t_d, theta_deg=60.0):
    """Optimal height of the supplement's 2D disc model, as printed (its Eqn. for h_model).

    h_model = (D/2 + 1)·sec θ − (a/2)·cot θ − t·cos θ·cosec² θ, with θ = 60° the wall angle
    from the horizontal and t the spacing of the wall layers [d]. Re-deriving the model from the
    supplement's own construction gives :func:`h_model_tangent` instead (docs/decisions/0011):
    the printed a- and t-terms do not follow from it.

    Examples
    --------
    >>> round(h_model(2.0, 3.0, 0.86), 4)
    2.5606
    """
    th = math.radians(theta_deg)
    return (diameter_d / 2.0 + 1.0) / math.cos(th) - (outlet_d / 2.0) / math.tan(th) - t_d * math.cos(th) / math.sin(th) ** 2


def h_model_tangent(diameter_d, outlet_d, t_d, theta_deg=60.0, *, reference="centre"):
    """Optimal obstacle height of the supplement's 2D construction, re-derived [d].

    In the meridian plane the wall is L: z = tan θ (r − a/2); the wall layer's outer envelope
    L' runs parallel to it at the distance t inside the hopper (the supplement's
    L': z = √3 r − (−2d + √3 a/2) is L lifted by 2 d, i.e. t = 2 d·cos 60° = 1 d). The layer of
    grains on the obstacle has its outer edge on a circle of radius D/2 + 1 about the obstacle's
    centre (0, h_c). At h_pk that circle touches L': the distance from (0, h_c) to L,
    h_c cos θ + (a/2) sin θ, equals D/2 + 1 + t, so

        h_c = (D/2 + 1 + t)·sec θ − (a/2)·tan θ,

    and the gap between obstacle and wall there is s = 1 + t, whatever D and a.

    Parameters
    ----------
    diameter_d, outlet_d : float
        Obstacle diameter D and outlet diameter a [d].
    t_d : float
        Distance between L and L' [d] (first wall layer: t = 1 d, the peak of P(t/d)).
    theta_deg : float
        Wall angle from the horizontal (60° for the paper's hopper).
    reference : {"centre", "bottom"}
        Height of the obstacle's centre (the twin's ``obstacle_height_d``) or of its lowest point
        (h_c − D/2).

    Examples
    --------
    >>> round(h_model_tangent(2.0, 3.0, 1.0), 4)      # 2·4 − 1.5·√3
    3.4019
    >>> round(gap_sphere(h_model_tangent(2.0, 3.0, 1.0), 3.0, 2.0), 6)
    2.0
    """
    if reference not in ("centre", "bottom"):
        raise ValueError(f"reference must be 'centre' or 'bottom', got {reference!r}")
    th = math.radians(theta_deg)
    h_c = (diameter_d / 2.0 + 1.0 + t_d) / math.cos(th) - (outlet_d / 2.0) * math.tan(th)
    return h_c if reference == "centre" else h_c - diameter_d / 2.0
