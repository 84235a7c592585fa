"""Snapshots of a real (small) twin run: recorded forces balance gravity; ``sim analyze`` works."""

import json

import numpy as np
import pytest

from hopperlab.analysis.rundir import read_discharges
from hopperlab.analysis.snapshots import list_snapshots, read_snapshot

from test_sim_run import SMALL_TOML


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """``hopperlab sim run small.toml --out run`` (the README's command), run once for this file."""
    from conftest import run_cli

    base = tmp_path_factory.mktemp("simrun")
    config = base / "small.toml"
    config.write_text(SMALL_TOML.format(discharges=4), encoding="utf-8")
    done = run_cli("sim", "run", config, "--out", base / "run")
    assert done.returncode == 0, done.stderr
    base.joinpath("stdout.json").write_text(done.stdout)
    return base


def check_snapshots_carry_the_weight(run_dir, discharges, grains=250):
    """Every clog snapshot of ``run_dir`` holds all grains once, and its forces balance gravity."""
    files = list_snapshots(run_dir)
    assert [f.name for f in files] == [f"clog_{i:05d}.npz" for i in range(discharges + 1)]
    ratios, residuals = [], []
    for f in files:
        s = read_snapshot(f)
        assert len(s["id"]) == grains and sorted(s["id"]) == list(range(1, grains + 1))
        pairs = {tuple(sorted(p)) for p in s["pair_id"].tolist()}
        assert len(pairs) == len(s["pair_id"])  # each contact once
        mass = (2 * s["radius"]) ** 3
        # A clog is (nearly) static: the walls carry the weight of all grains.
        ratios.append(s["wall_f"][:, 2].sum() / mass.sum())
        # Per grain: contact forces (pair, action = -reaction; walls) + gravity ~ 0 for grains at rest.
        row = {int(i): k for k, i in enumerate(s["id"])}
        force = np.zeros((len(mass), 3))
        force[:, 2] -= mass
        for (i, j), fn, ft in zip(s["pair_id"], s["pair_fn"], s["pair_ft"]):
            force[row[int(i)]] += fn + ft
            force[row[int(j)]] -= fn + ft
        for i, fw in zip(s["wall_id"], s["wall_f"]):
            force[row[int(i)]] += fw
        still = np.linalg.norm(s["v"], axis=1) < 0.02
        residuals.append(np.median(np.linalg.norm(force[still], axis=1)))
        # Nothing falls through the outlet at a clog: a grain below its plane rests in the arch, on the rim.
        below = s["x"][:, 2] < 0
        assert np.all(s["x"][below, 2] > -0.3) and np.all(np.linalg.norm(s["v"][below], axis=1) < 0.02)
    # The start-up clog (snapshot 0) is caught just after the floor opened, the bed still ringing
    # on its rebound (the walls no longer stick): a looser bound there.
    assert 0.85 < ratios[0] < 1.1 and all(0.9 < r < 1.05 for r in ratios[1:]), ratios
    assert min(abs(r - 1) for r in ratios) < 0.02, ratios
    # Net force on a still grain: a fraction of its weight (the bed still rings a little); with the
    # tangential forces of the wrong sign it would be ~1.3 weights.
    assert max(residuals) < 0.25, residuals  # in units of one grain weight


def test_snapshot_forces_carry_the_weight(small_run):
    check_snapshots_carry_the_weight(small_run / "run", discharges=4)


def test_cli_sim_run_and_analyze(small_run, cli):
    run = small_run / "run"
    summary = json.loads((small_run / "stdout.json").read_text())
    assert summary["discharges_written"] == 5
    assert read_discharges(run)["clogged"].all()
    res = cli("sim", "analyze", run)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["n_clogs"] == 4  # the start-up clog (excluded) is left out
    assert out["params"]["excluded_indices"] == [0]
    assert 0 < out["h_clog_d"]["mean"] < 2.5  # arches sit just above a 2.5 d outlet
    # First wall layer: grains touching the cone, t = d.
    assert out["wall_layer_peaks_t_d"][0] == pytest.approx(1.0, abs=0.05)
    for png in out["figures"].values():
        with open(png, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    csv = cli("sim", "analyze", run, "--format", "csv", "--out", small_run / "an2")
    assert csv.returncode == 0 and csv.stdout.splitlines()[0].startswith("index,h_clog_d")
    bad = cli("sim", "analyze", small_run / "nothing")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_bench_reference_reads_a_run(small_run):
    import subprocess
    import sys
    from pathlib import Path

    bench = Path(__file__).resolve().parent.parent / "bench" / "sim.py"
    done = subprocess.run([sys.executable, str(bench), "reference", str(small_run / "run")], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "discharges per CPU-hour" in done.stdout and "<m> at a = 3 d" in done.stdout
