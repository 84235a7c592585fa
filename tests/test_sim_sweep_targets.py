"""A ``[[points]]`` entry's own ``discharges``: per-point targets in one sweep (issue 12: more
discharges near the peak and at the reference), raised later without starting another sweep
(real LAMMPS, tiny configs)."""

import csv
import json
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from hopperlab.cli import main
from hopperlab.errors import ConfigError
from hopperlab.rundir.discharges import read_discharges
from hopperlab.sim.run import counted_discharges
from hopperlab.sim.sweep import expand_sweep, format_plan, load_sweep, plan_sweep

SAMPLES = Path(__file__).resolve().parents[1] / "data_samples"
SWEEP = """base = "tiny.toml"
replicas = {replicas}
discharges_per_point = {default}
seed = 7

[axes]
"geometry.outlet_d" = [2.6]

[[points]]
name = "narrow"
{narrow}
"geometry.outlet_d" = 2.5

[[points]]
name = "block"
discharges = 3
"geometry.outlet_d" = [2.7, 2.8]
"""


def write(tmp_path, narrow="discharges = 5", replicas=2, default=2):
    shutil.copy(SAMPLES / "twin" / "tiny.toml", tmp_path / "tiny.toml")
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP.format(narrow=narrow, replicas=replicas, default=default))
    return path


def test_each_point_gets_its_own_target_split_over_the_replicas(tmp_path):
    tasks = expand_sweep(load_sweep(write(tmp_path)))
    targets = {}
    for t in tasks:
        targets.setdefault(t["point"], []).append(t["target"])
        assert t["config"]["protocol"]["discharges"] == t["target"]
    # the axis point keeps discharges_per_point (2 over 2 replicas); 5 over 2 rounds up to 3 each;
    # the block's 3 applies to both of its points
    assert targets == {"p000_outlet2.6": [1, 1], "p001_narrow": [3, 3], "p002_block": [2, 2], "p003_block": [2, 2]}
    plan = plan_sweep(load_sweep(write(tmp_path)), None)
    assert plan["discharges_per_replica"] == [1, 3] and plan["discharges"] == 2 + 6 + 4 + 4
    assert "replicas of 1 to 3 discharges (16 discharges)" in format_plan(plan)


@pytest.mark.parametrize("value", ["0", "-4", "2.5", '"10"', "true", "[3, 4]"])
def test_a_bad_point_target_is_one_line(tmp_path, capsys, value):
    path = write(tmp_path, narrow=f"discharges = {value}")
    with pytest.raises(ConfigError, match="a point's discharges must be a whole number >= 1"):
        expand_sweep(load_sweep(path))
    assert main(["sim", "sweep", str(path), "--out", str(tmp_path / "out"), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a point's discharges must be a whole number >= 1" in err[0]
    assert not (tmp_path / "out").exists()


def _rows(out, point):
    return {r["point"]: (r["state"], int(r["discharges"]), int(r["target"]))
            for r in csv.DictReader((out / "index.csv").read_text().splitlines())}[point]


def test_raising_one_points_target_continues_the_same_sweep(tmp_path, capsys):
    """Run with narrow at 1 discharge, then raise it to 2: the same --out accepts the file, narrow's
    replica resumes from its first discharge and adds one, the other points are not touched."""
    lean = write(tmp_path, narrow="discharges = 1", replicas=1, default=1)
    lean.write_text(lean.read_text().replace("discharges = 3\n", "discharges = 1\n"))
    out = tmp_path / "out"
    assert main(["sim", "sweep", str(lean), "--out", str(out), "--no-progress", "--points", "narrow,outlet2.6"]) == 1
    assert _rows(out, "p001_narrow") == ("complete", 1, 1)
    first = (out / "points" / "p001_narrow" / "r0" / "discharges.csv").read_text().splitlines()
    other = (out / "points" / "p000_outlet2.6" / "r0" / "discharges.csv").read_bytes()
    lean.write_text(lean.read_text().replace('name = "narrow"\ndischarges = 1', 'name = "narrow"\ndischarges = 2'))
    capsys.readouterr()
    assert main(["sim", "sweep", str(lean), "--out", str(out), "--no-progress", "--points", "narrow,outlet2.6"]) == 1
    assert _rows(out, "p001_narrow") == ("complete", 2, 2)
    again = (out / "points" / "p001_narrow" / "r0" / "discharges.csv").read_text().splitlines()
    assert again[:len(first)] == first and len(again) > len(first)  # what was written is kept, rows added
    assert counted_discharges(read_discharges(out / "points" / "p001_narrow" / "r0")) == 2
    assert (out / "points" / "p000_outlet2.6" / "r0" / "discharges.csv").read_bytes() == other
    assert _rows(out, "p002_block") == ("pending", 0, 1)


def test_a_point_may_have_its_own_replicas(tmp_path):
    """``replicas`` in a [[points]] entry: that point's target split over its own replicas, each with
    its own seed (seed + 1000 * point + replica, as every replica's); the other points keep the file's."""
    tasks = expand_sweep(load_sweep(write(tmp_path, narrow="discharges = 6\nreplicas = 3")))
    narrow = [t for t in tasks if t["point"] == "p001_narrow"]
    assert [t["replica"] for t in narrow] == [0, 1, 2] and {t["target"] for t in narrow} == {2}
    assert [t["config"]["protocol"]["seed"] for t in narrow] == [1007, 1008, 1009]
    assert all(sum(t["point"] == p for t in tasks) == 2 for p in ("p000_outlet2.6", "p002_block", "p003_block"))
    assert len({t["config"]["protocol"]["seed"] for t in tasks}) == len(tasks)
    plan = plan_sweep(load_sweep(write(tmp_path, narrow="discharges = 6\nreplicas = 3")), None)
    assert plan["replicas"] == 9 and plan["replicas_per_point"] == [2, 3]
    assert "4 points of 2 to 3 replicas = 9 replicas of 1 to 2 discharges (16 discharges)" in format_plan(plan)


@pytest.mark.parametrize("value", ["0", "1000", "2.5", '"3"', "true"])
def test_a_bad_point_replica_count_is_one_line(tmp_path, capsys, value):
    path = write(tmp_path, narrow=f"replicas = {value}")
    with pytest.raises(ConfigError, match="a point's replicas must be a whole number from 1 to 999"):
        load_sweep(path)
    assert main(["sim", "sweep", str(path), "--out", str(tmp_path / "out"), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a point's replicas must be a whole number from 1 to 999" in err[0]
    assert not (tmp_path / "out").exists()


def test_a_point_without_checkpoints_grows_by_replicas_not_by_a_raised_target(tmp_path, capsys):
    """A complete replica restored without its checkpoint (keep.py keeps only the unfinished ones')
    cannot resume: a raised target is refused in one line before anything is touched (it would run
    again from its start), and more replicas at the point continue the same sweep, the old replica
    untouched. Fewer replicas than ran make another sweep, refused."""
    lean = write(tmp_path, narrow="discharges = 1", replicas=1, default=1)
    out = tmp_path / "out"
    assert main(["sim", "sweep", str(lean), "--out", str(out), "--no-progress", "--points", "narrow"]) == 1
    r0 = out / "points" / "p001_narrow" / "r0"
    shutil.rmtree(r0 / "checkpoint")  # as restored from a keep
    before = sorted((p.relative_to(out), p.read_bytes()) for p in out.rglob("*") if p.is_file())
    raised = lean.read_text().replace('name = "narrow"\ndischarges = 1', 'name = "narrow"\ndischarges = 2')
    lean.write_text(raised)
    capsys.readouterr()
    for extra in ([], ["--dry-run"]):
        assert main(["sim", "sweep", str(lean), "--out", str(out), "--no-progress", "--points", "narrow", *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "1 complete replica(s) (p001_narrow/r0) have no checkpoint" in err[0], err
        assert "(1 -> 2)" in err[0] and "replicas = N" in err[0]
    assert sorted((p.relative_to(out), p.read_bytes()) for p in out.rglob("*") if p.is_file()) == before
    lean.write_text(raised.replace('name = "narrow"\ndischarges = 2', 'name = "narrow"\ndischarges = 2\nreplicas = 2'))
    assert main(["sim", "sweep", str(lean), "--out", str(out), "--no-progress", "--points", "narrow"]) == 1
    assert _rows(out, "p001_narrow") == ("complete", 1, 1)  # r0's row: untouched
    assert dict(before)[Path("points/p001_narrow/r0/discharges.csv")] == (r0 / "discharges.csv").read_bytes()
    r1 = out / "points" / "p001_narrow" / "r1"
    assert counted_discharges(read_discharges(r1)) == 1 and not list(r0.parent.glob("*.abandoned*"))
    from hopperlab.rundir.meta import read_run_json

    assert read_run_json(r1)["config"]["protocol"]["seed"] == read_run_json(r0)["config"]["protocol"]["seed"] + 1 == 1008
    lean.write_text(raised.replace('name = "narrow"\ndischarges = 2', 'name = "narrow"\ndischarges = 1'))
    assert main(["sim", "sweep", str(lean), "--out", str(out), "--no-progress", "--points", "narrow", "--dry-run"]) == 2
    assert "holds a different sweep" in capsys.readouterr().err


TOML_VALUES = st.one_of(st.integers(-5, 1500), st.floats(allow_nan=False, allow_infinity=False), st.booleans(),
                        st.text(max_size=4), st.lists(st.integers(0, 5), max_size=2))


def _toml(value):
    # JSON's escapes are TOML's, but JSON leaves DEL (0x7f) raw, which a TOML string may not hold
    return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f") if not isinstance(value, bool) else str(value).lower()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(value=TOML_VALUES)
@example(value="\x7f")  # a string of DEL, which JSON leaves raw (CI's hypothesis found it, session 34)
def test_any_point_replica_count_loads_as_that_many_or_is_refused_in_one_line(tmp_path, value):
    path = write(tmp_path, narrow=f"replicas = {_toml(value)}")
    if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= 999:
        tasks = expand_sweep(load_sweep(path))
        assert [t["replica"] for t in tasks if t["point"] == "p001_narrow"] == list(range(value))
        assert len({t["config"]["protocol"]["seed"] for t in tasks}) == len(tasks)
    else:
        with pytest.raises(ConfigError, match="a point's replicas must be a whole number from 1 to 999") as exc:
            load_sweep(path)
        assert "\n" not in str(exc.value)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(before=st.lists(st.integers(1, 4), min_size=2, max_size=2), after=st.lists(st.integers(1, 4), min_size=2, max_size=2))
def test_a_started_sweep_takes_more_replicas_at_a_point_never_fewer(tmp_path, before, after):
    """The same --out holds the sweep with any point's replicas raised (its old replicas unchanged);
    one with a point's replicas lowered is another sweep, refused in one line."""
    from hopperlab.errors import InputError

    def sweep(counts):
        return load_sweep(write(tmp_path, narrow=f"discharges = 6\nreplicas = {counts[0]}",
                                replicas=counts[1]))

    out = tmp_path / "out"
    out.mkdir(exist_ok=True)
    (out / "sweep.json").write_text(json.dumps({"tasks": expand_sweep(sweep(before))}))
    if all(a >= b for a, b in zip(after, before)):
        assert plan_sweep(sweep(after), out)["todo_replicas"] == after[0] + 3 * after[1]  # narrow, then 3 points
    else:
        with pytest.raises(InputError, match="holds a different sweep") as exc:
            plan_sweep(sweep(after), out)
        assert "\n" not in str(exc.value)
