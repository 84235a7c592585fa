"""Single collisions in the twin's own deck: restitution and contact time against every surface.

A grain (or two, for the grain–grain reference) is placed a little away from a surface of the real
hopper deck (:func:`hopperlab.sim.deck.deck_commands`), gravity is switched off, and it is sent
at the surface along its normal. Stepping one timestep at a time until contact ends gives

* ``e``: coefficient of normal restitution (normal speed after / before),
* ``contact_tau``: duration of the contact [tau],
* ``max_pull``: the largest force component pulling the grain *towards* the surface during the
  contact [m g] (0 when no surface is cohesive; the paper's law must never pull).

This is how the "same law on every surface" is checked (docs/decisions/0008).
"""

import numpy as np

from hopperlab.sim.config import reduced_units
from hopperlab.sim.deck import SQRT3, deck_commands, floor_command, hopper_geometry
from hopperlab.sim.lmp import open_lammps

__all__ = ["SURFACES", "collision"]

#: What a grain can hit. The obstacle needs a config with one.
SURFACES = ("grain", "floor", "cone", "cylinder", "obstacle")


def _start(cfg, geom, surface, gap, offset=0.0):
    """(position(s), unit direction of travel) for a grain ``gap`` [d] away from ``surface``
    (two grains ``offset`` [d] apart across their line of travel, for ``"grain"``)."""
    a, big_r, z_cone = geom["a"], geom["R"], geom["z_cone"]
    if surface == "grain":  # on the axis in the cylinder, clear of every wall and obstacle
        z = z_cone + 3.0
        dx = np.sqrt(max((1.0 + gap) ** 2 - offset**2, 0.0)) / 2
        return [(-dx, -offset / 2, z), (dx, offset / 2, z)], np.array([1.0, 0.0, 0.0])
    if surface == "floor":
        return [(0.0, 0.0, 0.5 + gap)], np.array([0.0, 0.0, -1.0])
    if surface == "cone":
        z0 = 0.5 * z_cone  # a point of the cone wall halfway up, where it is far from both edges
        r0 = a / 2 + z0 / SQRT3
        out = np.array([SQRT3 / 2, 0.0, -0.5])  # outward normal of a wall at 60° from horizontal
        p = np.array([r0, 0.0, z0]) - (0.5 + gap) * out
        return [tuple(p)], out
    if surface == "cylinder":
        return [(big_r - 0.5 - gap, 0.0, z_cone + 3.0)], np.array([1.0, 0.0, 0.0])
    geo = cfg["geometry"]
    if geo["obstacle"] == "sphere":
        top = geo["obstacle_height_d"] + geo["obstacle_diameter_d"] / 2
        return [(0.0, 0.0, top + 0.5 + gap)], np.array([0.0, 0.0, -1.0])
    if geo["obstacle"] == "rod":  # from below, against the rod's flat tip
        return [(0.0, 0.0, geo["obstacle_height_d"] - 0.5 - gap)], np.array([0.0, 0.0, 1.0])
    raise ValueError("surface 'obstacle' needs a config with an obstacle")


def collision(cfg, surface, speed=1.0, *, walls="analytic", pair="classic", gap=0.02, offset=0.0):
    """Send a grain at ``surface`` with normal speed ``speed`` [sqrt(g d)] in the deck of ``cfg``.

    Parameters
    ----------
    cfg : dict
        Validated twin config (:func:`hopperlab.sim.config.validate_config`); its grain count is
        ignored (one or two grains).
    surface : str
        One of :data:`SURFACES`.
    speed : float
        Normal approach speed [sqrt(g d)]; for ``"grain"`` the relative speed of the two grains.
    walls, pair : str
        Wall layout and pair style of :func:`hopperlab.sim.deck.deck_commands`.
    gap : float
        Initial distance to contact [d].
    offset : float
        For ``"grain"``: impact parameter [d] (0: head-on; > 0 tests the tangential law).

    Returns
    -------
    dict
        ``e``, ``contact_tau`` and ``max_pull`` (see the module docstring), ``steps`` in contact,
        and the grains' final ``v`` and ``omega`` (arrays).
    """
    if surface not in SURFACES:
        raise ValueError(f"surface must be one of {SURFACES}, got {surface!r}")
    units, geom = reduced_units(cfg), hopper_geometry(cfg)
    lmp = open_lammps(None)
    try:
        for c in deck_commands(cfg, units, geom, walls=walls, pair=pair):
            lmp.command(c)
        if surface == "floor":
            lmp.command(floor_command(cfg, units))
        lmp.command("unfix grav")
        sites, direction = _start(cfg, geom, surface, gap, offset)
        n = len(sites)
        lmp.create_atoms(n, list(range(1, n + 1)), [1] * n, [c for s in sites for c in s])
        radius, rmass, v = (lmp.numpy.extract_atom(k)[:n] for k in ("radius", "rmass", "v"))
        radius[:] = 0.5
        rmass[:] = 1.0
        if n == 2:  # head-on, equal and opposite
            v[0] = 0.5 * speed * direction
            v[1] = -0.5 * speed * direction
        else:
            v[0] = speed * direction
        lmp.command("run 0 post no")
        dt = units["dt"]
        limit = int(10 * (gap / speed + 1.0) / dt)
        touching, steps, max_pull = False, 0, 0.0
        for _ in range(limit):
            lmp.command("run 1 pre no post no")
            f = lmp.numpy.extract_atom("f")[:n]
            # Force on grain 0 along its direction of travel: > 0 pulls it on towards the surface
            # (or towards grain 1, which travels the other way).
            along = float(np.dot(f[0], direction))
            if np.any(f != 0.0):
                touching = True
                steps += 1
                max_pull = max(max_pull, along)
            elif touching:
                break
        else:
            raise RuntimeError(f"collision with {surface} did not end within {limit} steps")
        v = np.array(lmp.numpy.extract_atom("v")[:n])
        omega = np.array(lmp.numpy.extract_atom("omega")[:n])
        normal_after = float(np.dot(v[0] - v[1], direction)) if n == 2 else float(np.dot(v[0], direction))
        return {"e": -normal_after / speed, "contact_tau": steps * dt, "max_pull": max_pull, "steps": steps,
                "v": v, "omega": omega}
    finally:
        lmp.close()
