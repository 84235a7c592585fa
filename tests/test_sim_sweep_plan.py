"""``sim sweep --dry-run`` on a sweep that has run: each point priced by what its replicas booked
(atom-steps, converted to CPU-hours at the sweep's pooled rate, decision 0025), the others by the
sweep file's estimate; the wall time of unequal replicas; a directory holding another sweep or a
damaged plan refused in one line (real LAMMPS for the booked replicas, tiny configs)."""

import json
import math
import re
import shutil
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hopperlab.cli import main
from hopperlab.errors import ConfigError, InputError
from hopperlab.rundir.meta import read_run_json, write_run_json
from hopperlab.sim.sweep import (DONE_FILE, executor_options, format_plan, load_sweep, makespan, plan_sweep, priced_left_s, read_done,
                                 run_sweep)

SAMPLES = Path(__file__).resolve().parents[1] / "data_samples"
SWEEP = """base = "tiny.toml"
replicas = 1
discharges_per_point = 1
seed = 7
{cost}
[[points]]
name = "narrow"
discharges = {narrow}
"geometry.outlet_d" = 2.5

[[points]]
name = "wide"
"geometry.outlet_d" = 2.6

[[points]]
name = "block"
"geometry.outlet_d" = [2.7, 2.8]
"""


def write(folder, narrow=1, cost=""):
    shutil.copy(SAMPLES / "twin" / "tiny.toml", folder / "tiny.toml")
    path = folder / "sweep.toml"
    path.write_text(SWEEP.format(narrow=narrow, cost=cost))
    return path


@pytest.fixture(scope="module")
def booked(tmp_path_factory):
    """narrow and wide run to their one discharge each (the block's two points never run); their
    run.json then book known costs, so that every number of the plan has a known answer."""
    folder = tmp_path_factory.mktemp("booked")
    out = folder / "out"
    assert main(["sim", "sweep", str(write(folder)), "--out", str(out), "--no-progress",
                 "--points", "narrow,wide"]) == 1  # the block is left pending: exit 1
    for point, steps, cpu in (("p000_narrow", 1_000_000, 100.0), ("p001_wide", 3_000_000, 400.0)):
        meta = read_run_json(out / "points" / point / "r0")
        meta["performance"].update(steps=steps, grains=500, cpu_seconds=cpu)
        write_run_json(out / "points" / point / "r0", meta)
    return folder


def _copy(booked, tmp_path):
    shutil.copytree(booked / "out", tmp_path / "out")
    return tmp_path / "out"


@pytest.mark.parametrize("hours, slots, expected", [
    ([9.0] * 632, 64, 90.0),            # equal replicas go in waves: ceil(632 / 64) = 10 of 9 h
    ([5, 3, 3, 2, 2, 2], 2, 9.0),       # longest first: 5+2+2 | 3+3+2
    ([10, 1, 1, 1], 2, 10.0),           # one replica longer than all the others together
    ([4, 1], 8, 4.0),                   # more slots than replicas
    ([], 4, 0.0),
])
def test_makespan_known_answers(hours, slots, expected):
    assert makespan(hours, slots) == pytest.approx(expected)


def test_priced_left_known_answers():
    left = {("a", 0): 2, ("a", 1): 1, ("b", 0): 3, ("c", 0): 0}
    cost = {"a": 10.0, "b": 5.0}  # c has no price, and nothing left
    assert priced_left_s(left, cost, 1) == pytest.approx(45.0)
    assert priced_left_s(left, cost, 2) == pytest.approx(25.0)  # 20 | 15 + 10
    assert priced_left_s(left, cost, 8) == pytest.approx(20.0)
    assert priced_left_s({**left, ("c", 0): 1}, cost, 2) is None  # a point left unpriced: no guess
    assert priced_left_s(left, cost, None) is None  # an mpi pool: its size is mpiexec's
    assert priced_left_s({("a", 0): 0}, cost, 2) == 0.0


def test_a_running_sweep_shows_the_priced_time_left_from_its_start(booked, tmp_path, monkeypatch, capsys):
    """narrow raised to 3 discharges, one core: 2 x 125 s (its booking, as the dry run prices it) are left
    before this call has finished a discharge, whose own rate-based ETA is still "?"; then 2:05, then none;
    and the line says when --wall-time stops the sweep."""
    import hopperlab.progress

    real = hopperlab.progress.progress
    monkeypatch.setattr(hopperlab.progress, "progress", lambda *a, **kw: real(*a, **dict(kw, interval_s=0.05)))
    monkeypatch.setattr("hopperlab.sim.sweep._POLL_TABLES_S", 0.05)  # the running replica's table, read often
    out = _copy(booked, tmp_path)
    t0 = time.time()
    run_sweep(load_sweep(write(tmp_path, narrow=3)), out, executor="local", workers=1, points=["narrow"],
              wall_time_s=3600)
    err = capsys.readouterr().err
    lines = re.findall(r"^hopperlab: sweep (\d)/3 discharges \(\d+%\), elapsed [\d:]+, ETA ([\d:?]+), replicas=(\d)/1, "
                       r"left=([\d:]+) \(priced as --dry-run\), stops=(\d\d:\d\d) \(--wall-time\)$", err, flags=re.M)
    assert lines, err[-2000:]
    assert lines[0][:2] == ("1", "?") and lines[0][3] == "4:10"  # before any discharge of this call
    assert [left for n, _, _, left, _ in lines] == [{"1": "4:10", "2": "2:05", "3": "0:00"}[n] for n, *_ in lines]
    # the time left falls with the discharge the running replica finished, not only when it ends
    assert any(n == "2" and left == "2:05" for n, _, _, left, _ in lines), err[-2000:]
    assert lines[-1][:4] == ("3", "0:00", "1", "0:00")
    assert {stop for *_, stop in lines} <= {time.strftime("%H:%M", time.localtime(t0 + 3600 + d)) for d in (0, 60)}


def test_a_point_that_ran_is_priced_by_its_booking(booked, tmp_path, capsys):
    """narrow raised to 3 discharges: 2 to run at its booked 5e8 atom-steps each; the pooled rate is
    (5e8 + 1.5e9) / (100 + 400) s = 4e6 atom-steps per CPU-second, so 5e8 / 4e6 / 3600 CPU-hours each."""
    out = _copy(booked, tmp_path)
    per = 5e8 / 4e6 / 3600
    plan = plan_sweep(load_sweep(write(tmp_path, narrow=3)), out)
    assert plan["atom_steps_per_cpu_s"] == pytest.approx(4e6)
    assert set(plan["costs"]) == {"p000_narrow", "p002_block", "p003_block"}  # wide is complete
    narrow = plan["costs"]["p000_narrow"]
    assert narrow["todo"] == 2 and narrow["measured_over"] == 1
    assert narrow["atom_steps_per_discharge"] == pytest.approx(5e8)
    assert narrow["cpu_hours_per_discharge"] == pytest.approx(per)
    assert plan["atom_steps"] == pytest.approx(1e9)
    # the block has never run and the file gives no estimate: no total, and the plan says why
    assert plan["cpu_hours"] is None and plan["wall_hours"] == {}
    text = format_plan(plan)
    assert "1 of 3 points to run measured" in text and "CPU-hours unknown" in text
    assert "p000_narrow: 2 to run x 0.50 G atom-steps (measured over 1)" in text
    assert "p002_block: 1 to run x no estimate" in text

    # with the file's estimate for the rest: 2 x 0.5 h for the block, narrow at its own cost
    plan = plan_sweep(load_sweep(write(tmp_path, narrow=3, cost="cpu_hours_per_discharge = 0.5")), out,
                      cores=(1,))
    assert plan["costs"]["p002_block"]["measured_over"] == 0
    assert plan["costs"]["p000_narrow"]["cpu_hours_per_discharge"] == pytest.approx(per)  # not the file's 0.5
    assert plan["cpu_hours"] == pytest.approx(2 * per + 2 * 0.5)
    slots = plan["executor"]["slots"]
    assert plan["wall_hours"][1] == pytest.approx(2 * per + 1.0)
    assert plan["wall_hours"][slots] == pytest.approx(makespan([2 * per, 0.5, 0.5], slots))
    assert "0.5 CPU-hours (the sweep file's estimate) = 0.5 CPU-hours" in format_plan(plan)

    # --points plans only those points; the CLI prints the same plan
    only = plan_sweep(load_sweep(write(tmp_path, narrow=3)), out, points=["narrow"])
    assert only["todo_replicas"] == 1 and set(only["costs"]) == {"p000_narrow"}
    assert only["cpu_hours"] == pytest.approx(2 * per)
    capsys.readouterr()
    assert main(["sim", "sweep", str(tmp_path / "sweep.toml"), "--out", str(out), "--dry-run",
                 "--points", "narrow"]) == 0
    assert f"-> {2 * per:,.1f} CPU-hours" in capsys.readouterr().out


def test_a_dry_run_of_complete_replicas_says_nothing_is_left(booked, tmp_path, capsys):
    """--points narrow,wide: both complete, the sweep file without an estimate. Once a TypeError (the
    thomas_durian_paper study, complete, could not be planned); now 0 CPU-hours and why."""
    out = _copy(booked, tmp_path)
    capsys.readouterr()
    assert main(["sim", "sweep", str(write(tmp_path)), "--out", str(out), "--dry-run", "--points", "narrow,wide"]) == 0
    said = capsys.readouterr().out
    assert "to run: 0 replicas, 0 discharges" in said and "estimate: nothing to run (every replica complete)" in said


def test_an_unmeasured_sweep_keeps_the_files_estimate(tmp_path):
    plan = plan_sweep(load_sweep(write(tmp_path, cost="cpu_hours_per_discharge = 0.25")), None, cores=())
    assert plan["cpu_hours"] == pytest.approx(4 * 0.25) and plan["atom_steps"] is None
    assert "estimate: 0.25 CPU-hours a discharge -> 1 CPU-hours" in format_plan(plan)


@pytest.mark.parametrize("damage", ["not json {", "[]", '{"tasks": 5}', '{"tasks": [1, 2]}', "other sweep"])
def test_a_directory_holding_another_or_a_damaged_plan_is_refused(booked, tmp_path, capsys, damage):
    """Planned or run into such a --out, the sweep stops with one line (exit 2) and leaves the plan
    as it was: a dry run must not price another sweep's replicas as this one's."""
    out = _copy(booked, tmp_path)
    plan_file = out / "sweep.json"
    if damage == "other sweep":
        stored = json.loads(plan_file.read_text())
        stored["tasks"][0]["config"]["protocol"]["seed"] += 1
        plan_file.write_text(json.dumps(stored))
        said = "holds a different sweep"
    else:
        plan_file.write_text(damage)
        said = "not a sweep plan"
    before = plan_file.read_bytes()
    sweep = write(tmp_path)
    for extra in (["--dry-run"], ["--no-progress"]):
        capsys.readouterr()
        assert main(["sim", "sweep", str(sweep), "--out", str(out), *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and said in err[0], err
        assert plan_file.read_bytes() == before


@pytest.mark.parametrize("damage", ["", "{", "[3]", '{"discharges": "1"}', '{"cpu_s": 4}', '{"discharges": -1}'])
def test_a_damaged_replica_record_is_refused_in_one_line(booked, tmp_path, capsys, damage):
    """wide's replica.json (what makes it complete) damaged: the dry run and the run stop with one line
    naming it (exit 2), and leave it as it was, rather than price or skip the replica on a guess."""
    out = _copy(booked, tmp_path)
    record = out / "points" / "p001_wide" / "r0" / DONE_FILE
    record.write_text(damage)
    for extra in (["--dry-run"], ["--no-progress"]):
        capsys.readouterr()
        assert main(["sim", "sweep", str(write(tmp_path)), "--out", str(out), *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"hopperlab: error: {record}: "), err
        assert record.read_text() == damage


@settings(max_examples=150, deadline=None)
@given(record=st.dictionaries(st.sampled_from(["discharges", "cpu_s", "target", "other"]),
                              st.none() | st.booleans() | st.integers(-3, 50) | st.floats(allow_nan=True)
                              | st.text(max_size=4), max_size=4) | st.text(max_size=20))
def test_any_replica_record_is_read_whole_or_refused(tmp_path_factory, record):
    """read_done: a count of discharges >= 0 and a CPU time (or None) back, or an InputError naming the file."""
    folder = tmp_path_factory.mktemp("r")
    (folder / DONE_FILE).write_text(record if isinstance(record, str) else json.dumps(record))
    try:
        info = read_done(folder)
    except InputError as exc:
        assert str(exc).startswith(f"{folder / DONE_FILE}: ") and "\n" not in str(exc)
        return
    assert isinstance(info["discharges"], int) and not isinstance(info["discharges"], bool)
    assert info["discharges"] >= 0
    assert info["cpu_s"] is None or (isinstance(info["cpu_s"], (int, float)) and 0 <= info["cpu_s"] < math.inf)
    # as JSON: a NaN under a key the record only carries (target) comes back as it went, and NaN != NaN
    assert json.dumps(info, sort_keys=True) == json.dumps({"cpu_s": None, **record}, sort_keys=True)


@settings(max_examples=40, deadline=None)
@given(kind=st.sampled_from(["local", "dask", "mpi", "slurm", "slurm2", "", 3]),
       workers=st.none() | st.integers(-2, 3) | st.sampled_from([True, 1.5, "2"]),
       flag=st.none() | st.integers(-1, 2))
def test_an_executor_out_of_its_range_is_refused_before_anything_is_written(tmp_path_factory, kind, workers, flag):
    """[executor] kind and workers in the file, --workers on the command line: accepted as given (the
    flag over the file) when valid, else refused in one line naming where, by the dry run as by the run,
    and before the run writes anything into --out; never replaced by a default."""
    folder = tmp_path_factory.mktemp("ex")
    table = f"[executor]\nkind = {json.dumps(kind)}\n" + ("" if workers is None else f"workers = {json.dumps(workers)}\n")
    sweep = write(folder)
    sweep.write_text(sweep.read_text() + table)
    file_ok = kind in ("local", "dask", "mpi") and (workers is None or (type(workers) is int and workers >= 1))
    if not file_ok:
        with pytest.raises(ConfigError, match=r"sweep.toml \[executor\] (kind|workers): must be "):
            load_sweep(sweep)
        return
    loaded = load_sweep(sweep)
    out = folder / "out"
    if flag is not None and flag < 1:
        for dry in (True, False):
            with pytest.raises(ConfigError, match=rf"^--workers: must be a whole number >= 1, got {flag}$"):
                if dry:
                    executor_options(loaded, workers=flag)
                else:
                    run_sweep(loaded, out, workers=flag, progress=False)
        assert not out.exists()
        return
    opts = executor_options(loaded, workers=flag)
    assert opts["executor"] == kind and opts["workers"] == (flag if flag is not None else workers)


def test_a_copy_with_a_slurm_section_continues_the_same_out(booked, tmp_path, capsys):
    """docs/cluster.md: a study run here goes on on a cluster by a copy of its file with an
    [executor.slurm] section; the executor is not physics, so the same --out accepts the copy."""
    out = _copy(booked, tmp_path)
    sweep = write(tmp_path, narrow=3)
    sweep.write_text(sweep.read_text() + '\n[executor]\nkind = "dask"\n[executor.slurm]\njobs = 2\ncores = 1\n'
                     'memory = "1GB"\nwalltime = "01:00:00"\n')
    capsys.readouterr()
    assert main(["sim", "sweep", str(sweep), "--out", str(out), "--dry-run"]) == 0
    said = capsys.readouterr().out
    assert "to run: 3 replicas, 4 discharges" in said and "executor: dask on Slurm: 2 jobs" in said
    assert "#SBATCH -t 01:00:00" in said
