"""``bench/studies/serial_correlation.py``: the lag-1 rank correlation of a replica's discharges,
against series of known correlation (a Gaussian copula with exponential margins)."""

from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from helpers import load_script
from hopperlab.rundir.discharges import write_discharges

SCRIPT = Path(__file__).resolve().parents[1] / "bench" / "studies" / "serial_correlation.py"


@pytest.fixture(scope="module")
def serial():
    return load_script(SCRIPT)


def ar1_exponential(rng, n, phi):
    """n exponential sizes (mean 400 grains) whose normal scores are an AR(1) series of coefficient phi:
    their lag-1 Spearman correlation is (6/π) asin(phi/2)."""
    u = np.empty(n)
    u[0] = rng.standard_normal()
    for k in range(1, n):
        u[k] = phi * u[k - 1] + np.sqrt(1 - phi * phi) * rng.standard_normal()
    return stats.expon.ppf(stats.norm.cdf(u), scale=400.0)


def replica(path, grains, order=None, excluded=()):
    """A replica directory whose discharges.csv holds ``grains`` as discharges 0, 1, ... (rows written
    in ``order``)."""
    path.mkdir(parents=True)
    rows = [{"index": i, "start_s": 10.0 * i, "duration_s": g / 50.0, "mass_g": g * 0.02, "grains": g,
             "clogged": True, "source": "sim", "excluded": i in excluded} for i, g in enumerate(grains)]
    write_discharges(path, [rows[i] for i in (order or range(len(rows)))])
    return path


def test_independent_discharges_read_as_uncorrelated_and_an_ar1_series_as_its_rho(serial, tmp_path):
    rng = np.random.default_rng(11)
    flat = [replica(tmp_path / f"i{k}", rng.exponential(400.0, 200)) for k in range(8)]
    rho, n = serial.rank_correlation(serial.lag_pairs(flat))
    assert n == 8 * 199 and abs(rho) < 3 / np.sqrt(n)
    linked = [replica(tmp_path / f"c{k}", ar1_exponential(rng, 400, 0.5)) for k in range(5)]
    rho, n = serial.rank_correlation(serial.lag_pairs(linked))
    assert rho == pytest.approx(6 / np.pi * np.arcsin(0.25), abs=0.06) and n == 5 * 399


def test_pairs_follow_the_order_discharges_ran_and_skip_excluded_ones(serial, tmp_path):
    rep = replica(tmp_path / "r0", [10.0, 20.0, 30.0, 40.0], order=[2, 0, 3, 1], excluded={2})
    assert serial.lag_pairs([rep]).tolist() == [[10.0, 20.0], [20.0, 40.0]]
    assert serial.rank_correlation(serial.lag_pairs([rep])) == (None, 2)


def test_pooling_weights_by_pairs_and_q_sees_points_that_do_not_share_one_rho(serial):
    same = serial.pooled([(0.1, 103), (0.1, 203), (None, 2)])
    assert same["rho"] == pytest.approx(0.1) and same["points"] == 2 and same["pairs"] == 306
    assert same["q"] == pytest.approx(0.0, abs=1e-12) and same["z"] == pytest.approx(np.arctanh(0.1) * np.sqrt(300))
    assert same["low"] == pytest.approx(np.tanh(np.arctanh(0.1) - 1.959964 / np.sqrt(300)))
    split = serial.pooled([(0.5, 203), (-0.5, 203)])
    assert split["rho"] == pytest.approx(0.0, abs=1e-12) and split["q_p"] < 1e-6
    assert serial.inflation(0.6) == pytest.approx(2.0) and serial.inflation(-0.2) == 1.0


def test_a_study_without_points_or_with_a_corrupt_table_is_refused_in_one_line(serial, tmp_path, capsys):
    (tmp_path / "empty" / "points").mkdir(parents=True)
    assert serial.main([str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no kept points" in err
    (tmp_path / "bad" / "points" / "p000_x" / "r0").mkdir(parents=True)
    (tmp_path / "bad" / "points" / "p000_x" / "r0" / "discharges.csv").write_text("index,grains\n0,zz\n")
    assert serial.main([str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("serial_correlation: ")
