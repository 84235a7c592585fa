"""``bench/studies/peak_check.py``: a fresh sample at the peak against the shipped one (decision 0038),
on replica directories whose means are known."""

from pathlib import Path

import numpy as np
import pytest
from helpers import TWIN_GRAIN, load_script, twin_geometry

from hopperlab.rundir.discharges import write_discharges
from hopperlab.rundir.meta import new_run_meta, write_run_json

SCRIPT = Path(__file__).resolve().parents[1] / "bench" / "studies" / "peak_check.py"


def write_point(root, name, replicas, seed0=1):
    """A sweep point's directory ``root/name`` with one replica ``r<k>`` per list of (grains, clogged)."""
    point = root / name
    for k, rows in enumerate(replicas):
        meta = new_run_meta("sim", twin_geometry(3.2), TWIN_GRAIN)
        meta["config"] = {"protocol": {"seed": seed0 + k}}
        write_run_json(point / f"r{k}", meta)
        write_discharges(point / f"r{k}", [
            {"index": i, "start_s": float(i), "duration_s": 1.0, "mass_g": g * 1e-5, "grains": float(g),
             "clogged": bool(c), "source": "test", "excluded": False} for i, (g, c) in enumerate(rows)])
    return point


def clogged(*grains):
    return [(g, True) for g in grains]


def test_the_means_ratios_and_the_replica_test_are_the_known_ones(tmp_path):
    """Fresh replicas of mean 200 (one with a cut flow), shipped ones of 100, a reference of 50:
    m/m∞ = 4 and 2, fresh over shipped 2; the fresh replicas share one mean (G = 0), all four do not
    (G > 0); without one replica at a time m/m∞ runs from 800/6 / 50 to 1000/6 / 50."""
    check = load_script(SCRIPT)
    fresh = write_point(tmp_path, "fresh", [clogged(100, 300), [(150, True), (100, False), (150, True)]], seed0=9202)
    shipped = write_point(tmp_path, "shipped", [clogged(100, 100), clogged(50, 150)])
    ref = write_point(tmp_path, "ref", [clogged(50, 50, 50, 50)])
    c = check.peak_check([fresh], [shipped], [ref])
    # the censored-exponential MLE: every grain of the sample over its clogs
    assert c["fresh"]["m"] == pytest.approx(200.0) and c["shipped"]["m"] == pytest.approx(100.0)
    assert [r["cut"] for r in c["fresh"]["replicas"]] == [0, 1] and [r["seed"] for r in c["fresh"]["replicas"]] == [9202, 9203]
    assert c["fresh_norm"][0] == pytest.approx(4.0) and c["shipped_norm"][0] == pytest.approx(2.0)
    assert c["fresh_norm"][1] < 4.0 < c["fresh_norm"][2]
    assert c["fresh_over_shipped"]["ratio"] == pytest.approx(2.0)
    assert c["homogeneity"]["fresh"]["g"] == pytest.approx(0.0, abs=1e-9) and c["homogeneity"]["fresh"]["p"] == pytest.approx(1.0)
    assert c["homogeneity"]["all"]["replicas"] == 4 and c["homogeneity"]["all"]["g"] > 0
    assert c["all_norm"][0] == pytest.approx(1200 / 8 / 50)
    assert c["loo"] == pytest.approx((800 / 6 / 50, 1000 / 6 / 50))
    lines = check.report_lines(c)
    assert "fresh,fresh/r1,9203,3,2,1,200" in lines
    assert any(line.startswith("fresh <m> over shipped <m>: 2.00 (") for line in lines)


def test_one_odd_replica_is_found_and_equal_samples_read_consistent(tmp_path):
    """Seeded exponential samples: fresh and shipped both of mean 200 over a reference of 100, 4
    replicas of 60 each, read as one sample (ratio interval holding 1, no replica effect); a fifth
    shipped replica of mean 2000 makes the test over all replicas reject."""
    check = load_script(SCRIPT)
    rng = np.random.default_rng(7)

    def reps(mean, k, n=60):
        return [clogged(*rng.exponential(mean, n).round() + 1) for _ in range(k)]

    fresh = write_point(tmp_path, "fresh", reps(200, 4))
    shipped = write_point(tmp_path, "shipped", reps(200, 4))
    ref = write_point(tmp_path, "ref", reps(100, 4))
    c = check.peak_check([fresh], [shipped], [ref])
    assert c["fresh_over_shipped"]["consistent"] and c["fresh_norm"][1] < 2.0 < c["fresh_norm"][2]
    assert c["homogeneity"]["all"]["p"] > 0.05
    odd = write_point(tmp_path, "odd", reps(200, 4) + reps(2000, 1))
    c = check.peak_check([fresh], [odd], [ref])
    assert c["homogeneity"]["all"]["p"] < 1e-6 and c["homogeneity"]["shipped"]["p"] < 1e-6
    assert c["homogeneity"]["fresh"]["p"] > 0.05


def test_a_directory_without_replicas_is_one_line_and_exit_2(tmp_path, capsys):
    check = load_script(SCRIPT)
    ref = write_point(tmp_path, "ref", [clogged(50, 60)])
    (tmp_path / "empty").mkdir()
    assert check.main([str(tmp_path / "empty"), "--shipped", str(ref), "--reference", str(ref)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("peak_check: ") and "no replica" in err
