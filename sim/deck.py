"""The hopper's geometry and the LAMMPS commands that build it (reduced units, see ``config``).

Coordinates: the outlet is the disc of diameter ``a`` in the plane z = 0, centred on the z axis;
the cone (half-angle 30°, interior angle 60°) rises from radius a/2 at z = 0 to the cylinder
radius R at ``z_cone = sqrt(3) (R - a/2)``; the cylinder continues to the top of the box.
Grains whose centre falls below ``Z_EXIT`` have left the hopper (they cannot touch anything
at z >= 0) and are put back at the top.
"""

import math

import numpy as np

from hopperlab.analysis.geometry import BED_PACKING, CONE_HALF_ANGLE_DEG, wall_radius

__all__ = ["Z_EXIT", "Z_BOTTOM", "BOX_MARGIN_D", "DECOMPOSITION", "WALL_DAMPING_FACTOR", "WALL_LAYOUTS", "PAIR_STYLES", "hopper_geometry",
           "wall_radius", "initial_positions", "contact_model", "pair_commands", "wall_fixes", "NEAR_GROUPS", "wall_distances", "deck_commands", "floor_command"]

Z_EXIT = -1.0
Z_BOTTOM = -4.0
#: The box reaches this far past the cylinder in x and y [d]; its walls are fixed, so no grain is outside.
BOX_MARGIN_D = 1.0
#: Slope dz/dr of the cone wall: cot of the half-angle (√3 for the paper's 30°).
SQRT3 = 1.0 / math.tan(math.radians(CONE_HALF_ANGLE_DEG))
#: Sub-domains of a run on several ranks: a grid across the hopper, none along its axis, so each
#: rank holds a column through the whole bed (balanced; the tall box would otherwise be cut in z,
#: leaving the top ranks with the empty head space).
DECOMPOSITION = "processors * * 1"


def hopper_geometry(cfg):
    """Derived sizes [d]: ``a``, ``R``, ``z_cone``, ``d_max`` (largest grain), ``lattice`` (initial
    spacing), ``z_init`` (top of the initial lattice) and ``z_top`` (top of the box, leaving room
    above the bed for the grains a release puts back).
    """
    geo, grains = cfg["geometry"], cfg["grains"]
    a, big_r = geo["outlet_d"], geo["cylinder_radius_d"]
    d_max = 1.0 + grains["polydispersity"]
    geom = {"a": a, "R": big_r, "z_cone": SQRT3 * (big_r - a / 2), "d_max": d_max, "lattice": d_max + 0.03}
    z_init = float(_lattice_sites(cfg, geom)[:, 2].max())
    per_layer = max(1.0, 0.8 * (big_r - 0.5) ** 2)
    released = _cone_grains(a, cfg["protocol"]["release_height_d"])
    geom["z_init"] = z_init
    geom["z_top"] = z_init + 4.0 + 1.2 * math.ceil(2 * released / per_layer)
    return geom


def _cone_grains(a, height):
    """Grains (at BED_PACKING) in the cone from the outlet up to ``height`` [d], the cone continued
    past the cylinder: an upper bound of what :func:`~hopperlab.analysis.geometry.grains_below` gives."""
    r0, r1 = a / 2, a / 2 + height / SQRT3
    return BED_PACKING * math.pi * height / 3 * (r0 * r0 + r0 * r1 + r1 * r1) / (math.pi / 6)


def initial_positions(cfg, geom, rng):
    """Grain centres on a simple cubic lattice filling the closed hopper from the outlet up.

    Returns
    -------
    ndarray, shape (N, 3)
        Lowest N lattice sites at least ``d_max/2 + 0.02`` inside the walls and outside the obstacle,
        jittered by 1 % of a diameter (breaks the lattice's symmetry without overlaps).
    """
    pos = _lattice_sites(cfg, geom)
    return pos + rng.uniform(-0.005, 0.005, size=pos.shape)


def _lattice_sites(cfg, geom):
    n = cfg["grains"]["count"]
    s, a, big_r = geom["lattice"], geom["a"], geom["R"]
    half = geom["d_max"] / 2 + 0.02
    coords = np.arange(-big_r, big_r + s, s)
    gx, gy = np.meshgrid(coords, coords, indexing="ij")
    gx, gy = gx.ravel(), gy.ravel()
    r_xy = np.hypot(gx, gy)
    out = []
    z = half
    count = 0
    while count < n:
        # Clearance from the cone wall is measured normal to it (wall at 60° from horizontal).
        r_max = wall_radius(z, a, big_r) - half / math.cos(math.radians(CONE_HALF_ANGLE_DEG)) if z < geom["z_cone"] else big_r - half
        keep = r_xy <= r_max
        keep &= _outside_obstacle(cfg["geometry"], gx, gy, z, half)
        layer = np.column_stack([gx[keep], gy[keep], np.full(keep.sum(), z)])
        out.append(layer)
        count += len(layer)
        z += s
    return np.concatenate(out)[:n]


def _outside_obstacle(geo, x, y, z, half):
    if geo["obstacle"] == "sphere":
        r = geo["obstacle_diameter_d"] / 2 + half
        return x**2 + y**2 + (z - geo["obstacle_height_d"]) ** 2 > r**2
    if geo["obstacle"] == "rod":
        if z < geo["obstacle_height_d"] - half:
            return np.ones_like(x, dtype=bool)
        return np.hypot(x, y) > geo["obstacle_diameter_d"] / 2 + half
    return np.ones_like(x, dtype=bool)


#: Normal (and with it tangential) damping of a wall relative to the grains' (docs/decisions/0008).
#: With the paper's law, m_eff δ'' = -sqrt(R_eff δ) (k_n δ + m_eff γ_n δ'), the restitution of a
#: contact depends only on γ_n R_eff^(1/5) m_eff^(3/5) (k_n)^(-3/5) v^(1/5). A wall is a grain of
#: infinite mass and radius: R_eff = d/2 and m_eff = m against d/4 and m/2 between two grains, so the
#: same γ_n would make every wall 2^(4/5) = 1.74 times as dissipative (e = 0.08 against 0.16 for
#: the soft contacts). Scaling the wall's γ_n by 2^(-4/5) gives walls the grains' restitution at
#: every impact speed; k_n, k_t, γ_t/γ_n and μ stay the same.
WALL_DAMPING_FACTOR = 2.0 ** -0.8

#: Wall layouts of :func:`deck_commands`: "analytic" (the default: the floor and the cylinder are
#: LAMMPS's analytic ``zplane``/``zcylinder`` walls) or "regions" (one ``wall/gran/region`` per
#: surface). Same contact law.
WALL_LAYOUTS = ("analytic", "regions")
#: Grain–grain pair styles of :func:`deck_commands`, the same law: "classic" (the default,
#: ``gran/hertz/history``, 1.6 times as fast) or "granular" (the walls' ``granular`` model).
#: "regions" + "granular" is the straightforward deck, the speed benchmark's baseline
#: (``bench/sim.py walls``, docs/decisions/0008).
PAIR_STYLES = ("classic", "granular")


def contact_model(units, mu, *, wall=False):
    """The paper's contact law as a LAMMPS ``granular`` model (the same words for every surface).

    ``hertz`` + ``damping viscoelastic`` + ``tangential mindlin`` is the law of the Methods,
    F = sqrt(R_eff δ) [k_n δ n - m_eff γ_n v_n - k_t Δs_t - m_eff γ_t v_t], i.e. LAMMPS's classic
    ``gran/hertz/history``; ``limit_damping`` keeps a separating contact from pulling. With
    ``wall=True`` the damping is scaled by :data:`WALL_DAMPING_FACTOR`.
    """
    gamma_n = units["gamma_n"] * (WALL_DAMPING_FACTOR if wall else 1.0)
    x_gamma_t = units["gamma_t"] / units["gamma_n"] if units["gamma_n"] > 0 else 0.0
    return (f"hertz {units['kn']:.8g} {gamma_n:.8g} tangential mindlin {units['kt']:.8g} {x_gamma_t:.8g} "
            f"{mu:.8g} damping viscoelastic limit_damping")


def pair_commands(units, mu, pair="classic"):
    """The grain–grain contacts: the law of :func:`contact_model` as ``pair_style``/``pair_coeff``.

    "classic" writes it as LAMMPS's ``gran/hertz/history`` (the same equation: restitution equal to
    1e-6, tests/test_sim_contacts.py), whose kernel is 1.6 times as fast as the ``granular`` one.
    """
    if pair == "granular":
        return ["pair_style granular", f"pair_coeff * * {contact_model(units, mu)}"]
    if pair != "classic":
        raise ValueError(f"pair must be one of {PAIR_STYLES}, got {pair!r}")
    return [f"pair_style gran/hertz/history {units['kn']:.8g} {units['kt']:.8g} {units['gamma_n']:.8g} "
            f"{units['gamma_t']:.8g} {mu:.8g} 1 limit_damping", "pair_coeff * *"]


def wall_fixes(obstacle):
    """IDs of the wall fixes in :func:`deck_commands`, in the order of the snapshots' ``wall_part``."""
    return ["wcone", "wcyl"] + (["wobst"] if obstacle != "none" else [])


#: The group each wall fix acts on with ``near_walls``: the grains near that wall, refreshed by
#: the running twin before every run (:meth:`hopperlab.sim.hopper.HopperSim._refresh_near_walls`,
#: docs/decisions/0030). LAMMPS refuses dynamic groups for region walls, hence static ones.
NEAR_GROUPS = {"wcone": "near_cone", "wcyl": "near_cyl", "wobst": "near_obst"}


def wall_distances(cfg, geom, x):
    """Distance [d] of each grain centre ``x`` (n, 3) to each wall surface of :func:`deck_commands`.

    A dict keyed by the wall fixes' IDs (:func:`wall_fixes`). Every surface is one of revolution
    about the z axis, so a centre's nearest point lies in its own meridional half-plane: the cone
    is the segment from (a/2, 0) to (R, z_cone) in (r, z), its outlet rim included; the cylinder is
    r = R at any height (the analytic and the region cylinder touch the same grains, see
    :func:`deck_commands`); the sphere is a circle; the rod is a half-line r = D/2 from its tip up,
    with the flat tip. A grain touches a surface when the distance is below its radius.
    """
    x = np.asarray(x, dtype=float).reshape(-1, 3)
    r, z = np.hypot(x[:, 0], x[:, 1]), x[:, 2]
    a, big_r, z_cone = geom["a"], geom["R"], geom["z_cone"]
    dr, dz = big_r - a / 2, z_cone
    t = np.clip(((r - a / 2) * dr + z * dz) / (dr * dr + dz * dz), 0.0, 1.0)
    out = {"wcone": np.hypot(r - a / 2 - t * dr, z - t * dz), "wcyl": np.abs(big_r - r)}
    geo = cfg["geometry"]
    if geo["obstacle"] != "none":
        half, h = geo["obstacle_diameter_d"] / 2, geo["obstacle_height_d"]
    if geo["obstacle"] == "sphere":
        out["wobst"] = np.abs(np.hypot(r, z - h) - half)
    elif geo["obstacle"] == "rod":
        out["wobst"] = np.hypot(np.maximum(r - half, 0.0), np.maximum(h - z, 0.0))
    return out


def deck_commands(cfg, units, geom, *, create_box=True, walls="analytic", pair="classic", near_walls=False):
    """LAMMPS commands defining the hopper: box, contacts, walls, obstacle, gravity, integrator.

    Every surface (cone, cylinder, obstacle, and the floor of :func:`floor_command`) is its own
    granular wall fix with the grains' law (:func:`contact_model`); a union of regions misbehaves
    at its edges. ``walls`` picks the layout (:data:`WALL_LAYOUTS`), ``pair`` the grain–grain
    pair style (:data:`PAIR_STYLES`). With ``near_walls`` the cone, cylinder and obstacle act on
    the (empty) groups of :data:`NEAR_GROUPS`, which whoever runs the deck must fill before every
    run: the running twin does (the same trajectories, decision 0030); without, on every grain.

    Atoms are not created here (see :func:`initial_positions`); the closed outlet is
    :func:`floor_command`.
    """
    if walls not in WALL_LAYOUTS:
        raise ValueError(f"walls must be one of {WALL_LAYOUTS}, got {walls!r}")
    geo = cfg["geometry"]
    a, big_r, z_cone, z_top, d_max = geom["a"], geom["R"], geom["z_cone"], geom["z_top"], geom["d_max"]
    c = cfg["contacts"]
    half_box = big_r + BOX_MARGIN_D
    cmds = []
    if create_box:
        cmds += [
            "units lj",
            DECOMPOSITION,
            "atom_style sphere",
            "boundary f f f",
            "newton off",
            "comm_modify vel yes",
            f"region box block {-half_box} {half_box} {-half_box} {half_box} {Z_BOTTOM} {z_top:.6g}",
            "create_box 1 box",
        ]
    cmds += pair_commands(units, c["mu"], pair)
    cmds += [
        f"neighbor {0.2 * d_max:.4g} bin",
        "neigh_modify delay 0 every 1 check yes",
        f"timestep {units['dt']:.8g}",
        f"region cone cone z 0 0 {a / 2:.8g} {big_r:.8g} 0 {z_cone:.8g} side in open 1 open 2",
    ]
    obstacle = geo["obstacle"]
    group = {fix: "all" for fix in wall_fixes(obstacle)}
    if near_walls:
        group = {fix: NEAR_GROUPS[fix] for fix in group}
        cmds += [f"group {name} empty" for name in group.values()]
    wall = contact_model(units, c["mu_wall"], wall=True)
    cmds.append(f"fix wcone {group['wcone']} wall/gran/region granular {wall} region cone contacts")
    if walls == "regions":
        cmds += [f"region cyl cylinder z 0 0 {big_r:.8g} {z_cone:.8g} {z_top + 10:.8g} side in open 1 open 2",
                 f"fix wcyl {group['wcyl']} wall/gran/region granular {wall} region cyl contacts"]
    else:
        # Inside the cone a grain is at least 0.58 d from the cylinder's radius, so the analytic
        # cylinder, which has no lower edge, touches only the grains the region cylinder would.
        cmds.append(f"fix wcyl {group['wcyl']} wall/gran granular {wall} zcylinder {big_r:.8g} contacts")
    if obstacle == "sphere":
        cmds.append(f"region obst sphere 0 0 {geo['obstacle_height_d']:.8g} {geo['obstacle_diameter_d'] / 2:.8g} side out")
    elif obstacle == "rod":
        cmds.append(f"region obst cylinder z 0 0 {geo['obstacle_diameter_d'] / 2:.8g} "
                    f"{geo['obstacle_height_d']:.8g} {z_top + 10:.8g} side out")
    if obstacle != "none":
        cmds.append(f"fix wobst {group['wobst']} wall/gran/region granular "
                    f"{contact_model(units, c['mu_obstacle'], wall=True)} region obst contacts")
    cmds += [
        "fix grav all gravity 1.0 vector 0 0 -1",
        "fix integrate all nve/sphere",
        "compute contacts all pair/local dist force p1 p2 p3",
        "compute contactids all property/local patom1 patom2",
        "thermo_style custom step atoms ke",
        "thermo 0",
    ]
    return cmds


def floor_command(cfg, units):
    """The closed outlet: a flat granular wall in the plane z = 0 (``unfix floor`` opens it)."""
    return f"fix floor all wall/gran granular {contact_model(units, cfg['contacts']['mu_wall'], wall=True)} zplane 0.0 NULL"
