"""Snapshots of a real (small) twin run: recorded forces balance gravity; ``sim analyze`` works."""

import json
from pathlib import Path

import pytest

from hopperlab.rundir.discharges import read_discharges

from helpers import SMALL_TOML, check_snapshots_carry_the_weight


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


@pytest.mark.slow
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
    assert out["obstacle_load"] == 0.0 and out["share_arch_on_obstacle"] is None  # no obstacle
    assert set(out["figures"]) == {"density_rz", "wall_layers", "example_clog"}
    import numpy as np

    reduced = np.load(Path(out["figures"]["density_rz"]).with_suffix(".npz"))
    assert int(reduced["n_clogs"]) == 4 and reduced["wall_p"].shape == reduced["wall_t_d"].shape
    assert len(reduced["example_x_d"]) > 0 and np.all(np.abs(reduced["example_x_d"]) <= 3.0)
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
