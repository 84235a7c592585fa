"""`sim sweep --points`: only the named points run, the others are left as they were, and the
same command without it completes the sweep (real LAMMPS, tiny configs)."""

import csv
import json
import shutil
from pathlib import Path

import pytest

from hopperlab.cli import main
from hopperlab.errors import InputError
from hopperlab.sim.sweep import expand_sweep, load_sweep, select_points

SAMPLES = Path(__file__).resolve().parents[1] / "data_samples"
SWEEP = """base = "tiny.toml"
replicas = 1
discharges_per_point = 1
seed = 7

[[points]]
name = "narrow"
"geometry.outlet_d" = 2.5

[[points]]
name = "wide"
"geometry.outlet_d" = 2.8
"""


@pytest.fixture()
def sweep_file(tmp_path):
    shutil.copy(SAMPLES / "twin" / "tiny.toml", tmp_path / "tiny.toml")
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP)
    return path


def _states(out):
    return {r["point"]: (r["state"], int(r["discharges"])) for r in csv.DictReader((out / "index.csv").read_text().splitlines())}


def test_select_points_by_either_name(sweep_file):
    tasks = expand_sweep(load_sweep(sweep_file))
    assert [t["point"] for t in select_points(tasks, ["wide"])] == ["p001_wide"]
    assert [t["point"] for t in select_points(tasks, ["p000_narrow", "wide"])] == ["p000_narrow", "p001_wide"]
    assert select_points(tasks, None) == tasks
    with pytest.raises(InputError, match="--points broad: no such point in this sweep .*p000_narrow, p001_wide"):
        select_points(tasks, ["broad"])


def test_only_the_named_points_run_then_the_rest(sweep_file, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["sim", "sweep", str(sweep_file), "--out", str(out), "--points", "wide", "--no-progress"]) == 1
    assert _states(out) == {"p000_narrow": ("pending", 0), "p001_wide": ("complete", 1)}
    assert not (out / "points" / "p000_narrow" / "r0" / "run.json").exists()
    wide_rows = (out / "points" / "p001_wide" / "r0" / "discharges.csv").read_bytes()
    capsys.readouterr()
    assert main(["sim", "sweep", str(sweep_file), "--out", str(out), "--no-progress"]) == 0
    assert _states(out) == {"p000_narrow": ("complete", 1), "p001_wide": ("complete", 1)}
    assert (out / "points" / "p001_wide" / "r0" / "discharges.csv").read_bytes() == wide_rows  # not run again
    assert json.loads(capsys.readouterr().out)["complete"] == 2


def test_an_unknown_point_is_one_line_and_writes_nothing(sweep_file, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["sim", "sweep", str(sweep_file), "--out", str(out), "--points", "wide,broad"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hopperlab: error: --points broad: no such point")
    assert not out.exists()
