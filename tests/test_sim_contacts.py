"""The same contact law on every surface (docs/decisions/0008), measured by single collisions in
the twin's own deck (:mod:`hopperlab.sim.collisions`)."""

import numpy as np
import pytest

from hopperlab.sim.collisions import SURFACES, collision
from hopperlab.sim.config import validate_config

SOFT = {"preset": "custom", "kn_N_m": 1400.0, "kt_N_m": 1800.0, "gamma_n_per_s": 1.13e5,
        "gamma_t_per_s": 5.65e4, "timestep_s": 1.2e-5}
SPHERE = {"outlet_d": 3.0, "cylinder_radius_d": 5.0, "obstacle": "sphere", "obstacle_diameter_d": 2.0,
          "obstacle_height_d": 3.2}
ROD = {"outlet_d": 3.0, "cylinder_radius_d": 5.0, "obstacle": "rod", "obstacle_diameter_d": 1.0,
       "obstacle_height_d": 2.0}


def _cfg(contacts, geometry=SPHERE):
    return validate_config({"geometry": geometry, "contacts": contacts})  # the collision deck makes its own grains


@pytest.fixture(scope="module")
def soft_table():
    cfg = _cfg(SOFT)
    table = {s: collision(cfg, s, 1.0) for s in SURFACES}
    table["rod"] = collision(_cfg(SOFT, ROD), "obstacle", 1.0)
    return table


def test_no_surface_pulls_on_a_separating_grain(soft_table):
    for surface, r in soft_table.items():
        assert r["max_pull"] <= 1e-12, (surface, r)
        assert r["steps"] > 20  # the contact was resolved in time


def test_every_surface_restitutes_like_a_grain(soft_table):
    e_gg = soft_table["grain"]["e"]
    assert 0.1 < e_gg < 0.25  # the soft contacts' grain–grain restitution at 1 sqrt(g d)
    for surface, r in soft_table.items():
        assert abs(r["e"] / e_gg - 1) < 0.25, (surface, r["e"], e_gg)
    # The flat walls' damping is matched exactly (WALL_DAMPING_FACTOR): within 3 %.
    for surface in ("floor", "cone", "cylinder"):
        assert soft_table[surface]["e"] == pytest.approx(e_gg, rel=0.03)


def test_wall_contact_lasts_two_to_the_fifth_longer(soft_table):
    """Same restitution, heavier and flatter partner: Hertz's contact time scales as
    (m_eff^2 / (k^2 R_eff v))^(1/5), so a flat wall's contact lasts 2^(1/5) = 1.149 times a grain's."""
    t_gg = soft_table["grain"]["contact_tau"]
    for surface in ("floor", "cone", "cylinder"):
        assert soft_table[surface]["contact_tau"] / t_gg == pytest.approx(2 ** 0.2, rel=0.04)


def test_analytic_and_region_walls_are_the_same_wall():
    cfg = _cfg(SOFT)
    for surface in ("cylinder", "floor"):
        a = collision(cfg, surface, 0.5, walls="analytic")
        b = collision(cfg, surface, 0.5, walls="regions")
        assert a["e"] == pytest.approx(b["e"], rel=1e-9) and a["steps"] == b["steps"]


@pytest.mark.parametrize("contacts", [SOFT, {"preset": "paper"}], ids=["soft", "paper"])
def test_grain_pairs_follow_the_walls_law(contacts):
    """The deck's fast ``gran/hertz/history`` pair and the ``granular`` model of the walls are one
    law: head-on to 1e-6, and oblique (the tangential part: Mindlin's history against the classic
    one, which differ only in how a slipping contact's history is rescaled) to 1 %."""
    cfg = _cfg(contacts)
    for speed in (0.3, 1.0):
        ours = collision(cfg, "grain", speed, pair="classic")
        walls_law = collision(cfg, "grain", speed, pair="granular")
        assert ours["e"] == pytest.approx(walls_law["e"], rel=1e-6)
        assert ours["steps"] == walls_law["steps"]
    a = collision(cfg, "grain", 1.0, pair="classic", offset=0.4)
    b = collision(cfg, "grain", 1.0, pair="granular", offset=0.4)
    assert np.abs(a["omega"]).max() > 0.1  # friction really spun the grains
    scale = np.abs(b["v"]).max()
    assert np.abs(a["v"] - b["v"]).max() < 0.01 * scale
    assert np.abs(a["omega"] - b["omega"]).max() < 0.01 * np.abs(b["omega"]).max()
