"""Walls that test only the grains near them (decision 0030): the same trajectories, bit for bit.

The distances are checked against surfaces sampled point by point; the trajectories against the
deck whose walls test every grain, from the same seed, through settling, discharges and releases.
"""

import numpy as np
import pytest

from hopperlab.sim.deck import NEAR_GROUPS, hopper_geometry, wall_distances
from hopperlab.sim.hopper import HopperSim

from test_sim_run import small_cfg

SPHERE = {"outlet_d": 3.5, "cylinder_radius_d": 4.2, "obstacle": "sphere", "obstacle_diameter_d": 1.0,
          "obstacle_height_d": 2.5}
ROD = {"outlet_d": 3.5, "obstacle": "rod", "obstacle_diameter_d": 0.6, "obstacle_height_d": 1.5}


def _curve_distance(r, z, curve):
    """Distance in the (r, z) half-plane from each point to the densest sample of a curve (m, 2)."""
    return np.min(np.hypot(r[:, None] - curve[None, :, 0], z[:, None] - curve[None, :, 1]), axis=1)


@pytest.mark.parametrize("geometry", [SPHERE, ROD])
def test_wall_distances_are_the_distances_to_the_sampled_surfaces(geometry):
    cfg = small_cfg(**geometry)
    geom = hopper_geometry(cfg)
    a, big_r, z_cone = geom["a"], geom["R"], geom["z_cone"]
    rng = np.random.default_rng(3)
    n = 400
    r = rng.uniform(0, big_r, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(-1.0, z_cone + 3.0, n)
    x = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    got = wall_distances(cfg, geom, x)
    s = np.linspace(0, 1, 20001)[:, None]
    cone = np.array([a / 2, 0.0]) + s * np.array([big_r - a / 2, z_cone])
    cyl = np.column_stack([np.full(20001, big_r), np.linspace(-10, 30, 20001)])
    step = 4e-3  # the samples' spacing bounds the error
    assert np.allclose(got["wcone"], _curve_distance(r, z, cone), atol=step)
    assert np.allclose(got["wcyl"], _curve_distance(r, z, cyl), atol=step)
    half, h = geometry["obstacle_diameter_d"] / 2, geometry["obstacle_height_d"]
    if geometry["obstacle"] == "sphere":
        t = np.linspace(-np.pi / 2, np.pi / 2, 20001)
        obst = np.column_stack([half * np.cos(t), h + half * np.sin(t)])
    else:  # the flat tip and the side of the rod
        obst = np.vstack([np.column_stack([np.linspace(0, half, 2001), np.full(2001, h)]),
                          np.column_stack([np.full(20001, half), np.linspace(h, 40, 20001)])])
    outside = got["wobst"] > 0  # the samples describe the outside of the obstacle
    assert np.allclose(got["wobst"][outside], _curve_distance(r, z, obst)[outside], atol=step)
    assert set(got) == {"wcone", "wcyl", "wobst"}


def _group_sizes(sim):
    mask = sim._local("mask")
    return {fix: int(((mask & bit) != 0).sum()) for fix, bit in sim.near_bits.items()}


@pytest.mark.parametrize("geometry", [dict(SPHERE, outlet_d=2.5), dict(ROD, outlet_d=2.5)])  # outlets that clog
def test_near_walls_give_the_trajectories_of_walls_testing_every_grain(geometry):
    cfg = small_cfg(**geometry)
    sims = [HopperSim(cfg), HopperSim(cfg, deck={"near_walls": False})]
    try:
        for sim in sims:
            sim.build()
            sim.open()
        near, every = sims
        assert set(near.near_bits) == set(NEAR_GROUPS) and not every.near_bits
        clogs, sizes = 0, []
        for _ in range(1500):  # 75 tau at most
            if clogs == 3:
                break
            ended = [sim.advance() for sim in sims]
            assert ended[0] == ended[1]
            if ended[0]:
                clogs += 1
                assert near.disc["grains"] == every.disc["grains"]
                for sim in sims:
                    sim.release()
            sizes.append(_group_sizes(near))
            a, b = near._arrays(), every._arrays()
            order_a, order_b = np.argsort(a[0]), np.argsort(b[0])
            assert np.array_equal(np.asarray(a[1])[order_a], np.asarray(b[1])[order_b])  # bit for bit
            assert np.array_equal(np.asarray(a[2])[order_a], np.asarray(b[2])[order_b])
        assert clogs == 3  # releases and re-insertions were crossed
        # the groups really are shells: each wall tests well under all of the 250 grains
        assert max(s["wcone"] for s in sizes) < 200 and max(s["wobst"] for s in sizes) < 100
        assert min(s["wcyl"] for s in sizes) > 0
    finally:
        for sim in sims:
            sim.close()


def test_a_grain_touching_a_wall_it_is_not_tested_against_stops_the_run():
    sim = HopperSim(small_cfg(**SPHERE))
    try:
        sim.build()
        _, x, _, radius, _ = sim._arrays()
        touching = wall_distances(sim.cfg, sim.geom, x)["wcone"] < radius
        assert touching.any()  # the settled bed rests on the cone
        mask = sim._local("mask")
        mask[touching] &= ~sim.near_bits["wcone"]
        with pytest.raises(RuntimeError, match="wcone: a grain outside its near group touches the wall"):
            sim._run(1)
    finally:
        sim.close()



def test_a_checkpoint_of_walls_testing_every_grain_resumes_with_near_walls_on_the_same_trajectory(tmp_path):
    cfg = small_cfg(**dict(SPHERE, outlet_d=2.5))
    old = HopperSim(cfg, deck={"near_walls": False})  # as the studies' checkpoints before decision 0030
    try:
        old.build()
        old.open()
        for _ in range(40):
            if old.advance():
                old.release()
        old.checkpoint(tmp_path / "ckpt", {"next_index": 1})
    finally:
        old.close()
    sims = [HopperSim.from_checkpoint(cfg, tmp_path / "ckpt", deck=deck)[0] for deck in (None, {"near_walls": False})]
    try:
        near, every = sims
        assert min(_group_sizes(near).values()) > 0  # the old restart had no such groups: filled on resuming
        for _ in range(200):
            ended = [sim.advance() for sim in sims]
            assert ended[0] == ended[1]
            if ended[0]:
                for sim in sims:
                    sim.release()
        a, b = near._arrays(), every._arrays()
        assert np.array_equal(np.asarray(a[1])[np.argsort(a[0])], np.asarray(b[1])[np.argsort(b[0])])
        near.checkpoint(tmp_path / "ckpt2", {"next_index": 2})  # a near deck's checkpoint resumes with either deck
        again = [HopperSim.from_checkpoint(cfg, tmp_path / "ckpt2", deck=deck)[0] for deck in (None, {"near_walls": False})]
        try:
            for _ in range(40):
                for sim in again:
                    sim.advance()
            a, b = again[0]._arrays(), again[1]._arrays()
            assert np.array_equal(np.asarray(a[1])[np.argsort(a[0])], np.asarray(b[1])[np.argsort(b[0])])
        finally:
            for sim in again:
                sim.close()
    finally:
        for sim in sims:
            sim.close()
