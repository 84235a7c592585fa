"""``bench/studies/hpk_power.py``: seeded scans from known curves, read by the real peak analysis."""

from pathlib import Path

import numpy as np
import pytest

from helpers import load_script

SCRIPT = Path(__file__).resolve().parents[1] / "bench" / "studies" / "hpk_power.py"


@pytest.fixture(scope="module")
def power():
    return load_script(SCRIPT)


def test_a_strong_sharp_peak_is_resolved_where_it_is(power):
    f = np.ones(len(power.HEIGHTS))
    f[0], f[4], f[3], f[5] = 0.1, 3.0, 1.5, 1.5  # h = 3.5 d, its neighbours half as high
    rows = power.simulate(f, (300, 300, 0), scans=15, n_boot=30, rng=np.random.default_rng(3))
    assert all(r["resolved"] for r in rows)
    assert max(r["error"] for r in rows) < 0.1 and all(r["width"] <= 0.6 for r in rows)
    # the cost is the discharges times 0.49 + 0.44 m/m_inf G atom-steps, the reference's included
    assert rows[0]["cost_G"] == pytest.approx(300 * (power.G0 + power.G1 * f).sum() + 300 * (power.G0 + power.G1))


def test_a_plateau_is_rarely_called_a_peak(power):
    rows = power.simulate(power.TRUTHS["plateau"], power.DESIGNS["60 a height"], scans=40, n_boot=40,
                          rng=np.random.default_rng(4))
    assert np.mean([r["resolved"] for r in rows]) <= 0.1


def test_stage_two_raises_only_the_points_near_the_first_maximum(power):
    f = np.ones(len(power.HEIGHTS))
    f[4] = 3.0  # a peak at h = 3.5 d
    rows = power.simulate(f, (60, 152, 120), scans=5, n_boot=5, rng=np.random.default_rng(5))
    per = power.G0 + power.G1 * f
    for r in rows:
        assert abs(r["first_h"] - 3.5) < 0.3
        # within 0.6 d of the grid's height nearest stage 1's vertex: 2.9-4.1 d, a superset of the vertex's own window
        centre = power.HEIGHTS[np.argmin(np.abs(power.HEIGHTS - r["first_h"]))]
        near = np.abs(power.HEIGHTS - centre) <= 0.6 + 1e-9
        assert list(power.HEIGHTS[near]) == [2.9, 3.2, 3.5, 3.8, 4.1]
        assert list(r["counts"]) == [120 if n else 60 for n in near]
        assert (r["counts"][np.abs(power.HEIGHTS - r["first_h"]) <= 0.6] == 120).all()
        assert r["cost_G"] == pytest.approx((r["counts"] * per).sum() + 152 * (power.G0 + power.G1))


def test_the_peak_heights_interval_holds_where_the_percentiles_do_not(power):
    """On a plateau the highest of alike points is biased upward: the bootstrap's percentile interval
    misses the true height (it carries the bias twice), while the report's interval
    (analysis.scan.peak_interval, the hull of the basic bootstrap and the highest point's own) holds."""
    rows = power.simulate(power.TRUTHS["plateau"], power.DESIGNS["60 a height"], scans=60, n_boot=60,
                          rng=np.random.default_rng(6))
    assert np.mean([r["y_percentile"] for r in rows]) < 0.75
    assert np.mean([r["y_hull"] for r in rows]) >= 0.85
    assert all(r["y_hull"] for r in rows if r["y_basic"] or r["y_point"])  # the hull holds both


def test_flows_cut_at_a_cap_are_censored_and_the_mle_still_finds_the_mean(power):
    """A discharge drawn past the cap is cut there and censored, as the twin releases a flow still
    running at max_flow_tau: e^(-cap/mean) of them, and Σx/d recovers the mean (seeded, 20000 draws)."""
    from hopperlab.analysis.stats import exponential_mean

    rng = np.random.default_rng(7)
    values, observed = power.draw(rng, 800.0, 20000, cap=power.CAP_GRAINS)
    assert values.max() == power.CAP_GRAINS and (values[~observed] == power.CAP_GRAINS).all()
    assert (values[observed] < power.CAP_GRAINS).all()
    assert np.mean(~observed) == pytest.approx(np.exp(-power.CAP_GRAINS / 800.0), abs=0.01)
    assert exponential_mean(values, observed).value == pytest.approx(800.0, rel=0.03)  # what the reads use
    assert values.mean() < 0.9 * 800.0  # the plain mean of cut flows is biased low
    uncut = power.draw(np.random.default_rng(7), 800.0, 50)
    assert uncut[1].all() and exponential_mean(*uncut).value == pytest.approx(uncut[0].mean())


def test_a_peak_narrower_than_the_grid_gets_the_grids_error():
    """``hpk_grid.py``: a bump of width 0.08 d centred anywhere in h = 3.2 d's cell, at the shipped
    scan's counts. The bootstrap's 16-84 % range misses the centre in most scans, since every
    resample finds the peak at the same height; the reported error, with the grid's 0.3/√12 d, holds
    it within two errors in nearly all."""
    grid = load_script(SCRIPT.parent / "hpk_grid.py")
    top = grid.truth(3.2, 0.08)
    assert top[3] == pytest.approx(1.05 + grid.BUMP) and top[2] == pytest.approx(1.05, abs=2e-3)
    assert list(top[:2]) == pytest.approx([0.2, 0.45]) and len(grid.COUNTS) == len(grid.HEIGHTS)
    rows = grid.simulate(0.08, scans=40, n_boot=40, rng=np.random.default_rng(6))
    r = grid.summarise(rows)
    assert all(reported >= 0.3 / np.sqrt(12) - 1e-9 for _, _, reported, _, _ in rows)
    assert r["range_16_84"] < 0.5 and r["reported_2"] >= 0.9


def test_a_second_maximum_is_rarely_resolved_where_there_is_none_and_often_where_there_is():
    """``hpk_second.py`` at the shipped scan's counts: after a sharp peak at 3.2 d a flat tail shows a
    resolved second maximum in about the rule's 5 %, a bump like the scan's (1.6 at 4.1 d) in half."""
    second = load_script(SCRIPT.parent / "hpk_second.py")
    assert second.curve(0.0)[6] == pytest.approx(1.05, abs=1e-6) and second.curve(0.55)[6] == pytest.approx(1.6, abs=1e-3)
    flat, _ = second.share_resolved(second.curve(0.0), scans=300, n_boot=4, rng=np.random.default_rng(8))
    bump, at = second.share_resolved(second.curve(0.55), scans=150, n_boot=4, rng=np.random.default_rng(9))
    assert flat <= 0.09 and bump >= 0.35 and at <= bump
