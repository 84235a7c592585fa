"""Sweeps really run the twin (tiny hoppers) through real executors."""

import json
import os
import re
import signal
import threading
import time
from pathlib import Path

import distributed
import pandas as pd
import pytest

from hopperlab.errors import ConfigError
from hopperlab.rundir.discharges import load_run, read_discharges
from hopperlab.sim.sweep import expand_sweep, load_sweep, plan_sweep, run_sweep

from helpers import loopback_env, write_tiny_sweep as write_sweep



#: Two tiny points, two replicas each, one discharge a replica.
TWO_POINTS = """
replicas = 2
discharges_per_point = 2
[axes]
"geometry.outlet_d" = [2.5, 2.7]
"""


def test_expand_axes_points_and_seeds(tmp_path):
    path = write_sweep(tmp_path, """
replicas = 2
discharges_per_point = 5
seed = 7
[axes]
"geometry.obstacle_height_d" = {start = 1.0, stop = 2.0, num = 3}
[config]
geometry.obstacle = "sphere"
geometry.obstacle_diameter_d = 1.0
geometry.cylinder_radius_d = 3.5
[[points]]
"geometry.obstacle" = "none"
""")
    tasks = expand_sweep(load_sweep(path))
    assert len(tasks) == 8
    assert [t["params"].get("geometry.obstacle_height_d") for t in tasks[::2]] == [1.0, 1.5, 2.0, None]
    assert all(t["target"] == 3 and t["config"]["protocol"]["discharges"] == 3 for t in tasks)
    seeds = [t["config"]["protocol"]["seed"] for t in tasks]
    assert len(set(seeds)) == len(seeds)
    assert tasks[-1]["config"]["geometry"]["obstacle"] == "none"


@pytest.mark.parametrize("body, message", [
    ("discharges_per_point = 2\n[axes]\n\"geometry.bogus\" = [1]\n", "unknown key geometry.bogus"),
    ("discharges_per_point = 0\n[axes]\n\"geometry.outlet_d\" = [3]\n", "discharges_per_point must be a positive"),
    ("discharges_per_point = 2\n", "needs \\[axes\\] or \\[\\[points\\]\\]"),
    ("discharges_per_point = 2\n[axes]\n\"geometry.outlet_d\" = []\n", "axes.geometry.outlet_d is empty"),
    ("discharges_per_point = 2\n[[points]]\n\"geometry.outlet_d\" = []\n", "geometry.outlet_d is an empty list"),
    ("discharges_per_point = 2\ncpu_hours_per_discharge = 0\n[axes]\n\"geometry.outlet_d\" = [3]\n",
     "cpu_hours_per_discharge must be a positive number"),
])
def test_bad_sweep_files(tmp_path, body, message):
    with pytest.raises(ConfigError, match=message):
        load_sweep(write_sweep(tmp_path, body))


def _snapshot(out):
    return {p: p.stat().st_mtime_ns for p in Path(out).rglob("*") if p.is_file() and p.name != "index.csv"}


def test_points_with_lists_are_blocks(tmp_path):
    path = write_sweep(tmp_path, """
discharges_per_point = 1
[config]
geometry.obstacle = "sphere"
geometry.cylinder_radius_d = 5.0
grain.count = 1000
[[points]]
"geometry.obstacle" = "none"
[[points]]
"contacts.mu" = 0.1
"geometry.obstacle_diameter_d" = [1.0, 2.0]
"geometry.obstacle_height_d" = [2.0, 3.0, 4.0]
""")
    tasks = expand_sweep(load_sweep(path))
    assert len(tasks) == 7
    blocks = [(t["config"]["geometry"]["obstacle_diameter_d"], t["config"]["geometry"]["obstacle_height_d"])
              for t in tasks[1:]]
    assert blocks == [(1.0, 2.0), (1.0, 3.0), (1.0, 4.0), (2.0, 2.0), (2.0, 3.0), (2.0, 4.0)]
    assert all(t["config"]["contacts"]["mu"] == 0.1 for t in tasks[1:]) and tasks[0]["config"]["contacts"]["mu"] == 0.5
    assert tasks[1]["point"] == "p001_mu0.1_diameter1_height2"


def test_dry_run_of_the_shipped_campaign(data_samples, hopperlab, tmp_path):
    """The paper-scale campaign's plan, worked out by hand: 2 references + 11 heights (Fig. 2) +
    11 x 6 (Fig. 3: six D at two mu, less the D = 2 d row at mu = 0.5 that Fig. 2 holds)."""
    out = tmp_path / "campaign"
    rc, stdout, err = hopperlab("sim", "sweep", data_samples / "twin" / "paper_campaign.toml", "--out", out,
                                "--dry-run")
    assert rc == 0, err
    assert not out.exists() and not (Path.cwd() / "campaign_logs").exists()  # nothing written or submitted
    plan = plan_sweep(load_sweep(data_samples / "twin" / "paper_campaign.toml"))
    assert plan["points"] == 2 + 11 + 11 * 6 == 79 and plan["replicas"] == 79 * 8
    assert plan["discharges_per_replica"] == 25 and plan["discharges"] == 79 * 200
    assert plan["cpu_hours"] == pytest.approx(79 * 200 * 0.36)
    # 632 replicas of 25 x 0.36 = 9 CPU-hours: 10 waves on 64 slots, 3 on 256
    assert plan["wall_hours"] == {64: pytest.approx(90.0), 256: pytest.approx(27.0)}
    assert plan["executor"]["jobs"] == 64 and plan["executor"]["slots"] == 64
    assert "#SBATCH -t 24:00:00" in plan["executor"]["job_script"] and "--mem=2G" in plan["executor"]["job_script"]
    assert "15800 discharges" in stdout and "5,688 CPU-hours" in stdout and "90 h (3.8 days) on 64 slots" in stdout
    readme = (data_samples.parent / "docs" / "cluster.md").read_text()
    shown = stdout.replace(str(data_samples / "twin"), "data_samples/twin")
    assert all(line in readme for line in shown.splitlines() if "python" not in line)  # the captured plan is current
    tasks = expand_sweep(load_sweep(data_samples / "twin" / "paper_campaign.toml"))
    cfg = tasks[-1]["config"]
    assert cfg["contacts"]["preset"] == "paper" and cfg["grains"]["count"] == 10000
    assert {t["config"]["contacts"]["mu"] for t in tasks} == {0.1, 0.5}
    assert {t["config"]["geometry"]["obstacle_diameter_d"] for t in tasks} == {None, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0}
    assert all(t["config"]["contacts"]["mu"] == t["config"]["contacts"]["mu_wall"] for t in tasks)


@pytest.mark.parametrize("slurm, message", [
    ("jobs = 0\ncores = 1\nmemory = \"1GB\"", "jobs must be an integer >= 1"),
    ("cores = 1\nmemory = \"1GB\"\nbogus = 3", "unexpected keyword argument 'bogus'"),
])
def test_dry_run_rejects_bad_slurm_sections(tmp_path, hopperlab, slurm, message):
    path = write_sweep(tmp_path, TWO_POINTS + f"[executor]\nkind = \"dask\"\n[executor.slurm]\n{slurm}\n")
    rc, _, err = hopperlab("sim", "sweep", path, "--out", tmp_path / "out", "--dry-run")
    assert rc == 2 and err.startswith("hopperlab: error: [executor.slurm]") and message in err, err

def test_a_slurm_sweeps_dashboard_answers_on_this_machine_only_unless_the_file_says():
    from hopperlab.sim.sweep import DASHBOARD_ADDRESS, _slurm_args

    args, jobs, resubmit = _slurm_args({"cores": 1, "memory": "1GB", "jobs": 3})
    assert DASHBOARD_ADDRESS.startswith("127.0.0.1:")
    assert args["scheduler_options"] == {"dashboard_address": DASHBOARD_ADDRESS} and jobs == 3 and resubmit is None
    mine = {"cores": 1, "scheduler_options": {"dashboard_address": ":8788", "port": 8786}}
    args, _, _ = _slurm_args(mine)
    assert args["scheduler_options"] == {"dashboard_address": ":8788", "port": 8786}
    assert mine["scheduler_options"] == {"dashboard_address": ":8788", "port": 8786}  # the file's table untouched
    # the workers' HTTP servers too (dask's default is every interface of the node), unless the file chooses
    assert args["worker_extra_args"] == ["--dashboard-address", DASHBOARD_ADDRESS]
    for chosen in (["--no-dashboard"], ["--dashboard-address", ":8789"], ["--dashboard-address=:8789", "--nthreads", "1"]):
        assert _slurm_args({"cores": 1, "worker_extra_args": chosen})[0]["worker_extra_args"] == chosen
    assert _slurm_args({"cores": 1, "worker_extra_args": ["--nthreads", "1"]})[0]["worker_extra_args"] == [
        "--nthreads", "1", "--dashboard-address", DASHBOARD_ADDRESS]
    with pytest.raises(ConfigError, match=r"worker_extra_args must be a list of strings"):
        _slurm_args({"cores": 1, "worker_extra_args": "--no-dashboard"})


def test_shipped_scan_meets_issue_12s_counts(data_samples):
    """Issue 12's counts on the shipped h_pk scan: >= 120 usable discharges at every height within
    0.6 d of the h_pk its report finds, >= 60 at every other height, >= 150 at the reference (the
    pool's included, as the report counts them); its sweep file, the record of what ran, loads, and
    its index holds every replica of it complete."""
    from hopperlab.analysis.scan import peak_table
    from hopperlab.analysis.stats import usable_discharges
    from hopperlab.rundir.discharges import load_run

    scan = data_samples / "twin" / "scan"
    tasks = expand_sweep(load_sweep(scan / "sweep.toml"))
    index = pd.read_csv(scan / "index.csv")
    assert sorted(zip(index["point"], index["replica"])) == sorted((t["point"], t["replica"]) for t in tasks)
    assert (index["state"] == "complete").all()
    runs = [load_run(p) for p in sorted(scan.glob("p0*"))]
    refs = [r for r in runs if r.geometry["obstacle"] == "none"]
    points = [r for r in runs if r not in refs]
    n = {r.geometry["obstacle_height_d"]: len(usable_discharges(r.discharges)) for r in points}
    assert len(refs) == 1 and len(usable_discharges(refs[0].discharges)) >= 150
    peak, = peak_table(points, refs, "obstacle_height_d", n_boot=300, seed=0, explicit=refs).query(
        "quantity == 'mass'").itertuples()
    assert peak.resolved
    near = {h for h in n if abs(h - peak.h_pk_d) <= 0.6}
    assert len(near) >= 4 and all(n[h] >= 120 for h in near) and all(n[h] >= 60 for h in n), (peak.h_pk_d, n)


def test_the_shipped_scan_agrees_with_its_provenance(data_samples):
    """Issue 12's check of the shipped twin scan: its tables hold what its provenance.json records:
    the replicas and points of its index, their CPU-hours, every point's counted discharges (its
    replicas' in index.csv, plus what a pool added: ship_scan.py --pool, decision 0033), and the
    commit(s) it ran."""
    import re

    from hopperlab.rundir.discharges import load_run
    from hopperlab.sim.run import counted_discharges

    scan = data_samples / "twin" / "scan"
    index = pd.read_csv(scan / "index.csv")
    prov = json.loads((scan / "provenance.json").read_text())
    assert len(index) == prov["replicas"] and index["point"].nunique() == prov["points"]
    assert index["cpu_s"].sum() / 3600 == pytest.approx(prov["cpu_hours"], abs=1e-3)
    pooled = prov.get("pooled", {})
    for point, rows in index.groupby("point"):
        table = load_run(scan / point).discharges
        assert counted_discharges(table) == rows["discharges"].sum() + pooled.get(point, {}).get("discharges", 0)
    if "discharges" in prov:  # a study kept by bench/studies/keep.py across sessions
        assert prov["discharges"] == index["discharges"].sum()
    commits = [prov["commit"]] if "commit" in prov else [inv["commit"] for inv in prov["invocations"]]
    commits += [c for record in pooled.values() for c in record["commits"]]
    assert commits and all(re.fullmatch(r"[0-9a-f]{40}", c) for c in commits)


def test_what_the_twin_ships_stays_small(data_samples):
    """Issue 12: data_samples/twin/ stays under 20 MB, its scan holding per point the tables and the
    reduced structure only (no raw snapshot, checkpoint or LAMMPS log)."""
    twin = data_samples / "twin"
    files = [p for p in twin.rglob("*") if p.is_file()]
    assert sum(p.stat().st_size for p in files) < 20e6
    raw = [p for p in files if p.parent.name in ("snapshots", "checkpoint") or p.name == "log.lammps"
           or p.suffix == ".restart"]
    assert not raw, raw[:3]


def test_shipped_twin_scan_shows_the_obstacle_effect(data_samples):
    """The shipped scan (a = 3 d, sphere D = 2 d, mu = 0.5, N = 1500): the sphere plugs the outlet
    while its gap to the wall s <= 1.6 d (<m> and <tau> below the reference's at 95 %), and lets
    more through than the reference at s = 1.9 d, the paper's s_pk, at 95 %."""
    from hopperlab.analysis.scan import scan_table
    from hopperlab.rundir.discharges import load_run

    scan = data_samples / "twin" / "scan"
    runs = [load_run(p) for p in sorted(scan.glob("p0*"))]
    refs = [r for r in runs if r.geometry["obstacle"] == "none"]
    table = scan_table([r for r in runs if r not in refs], refs, "obstacle_height_d").set_index("obstacle_height_d")
    assert list(table.index) == [2.0, 2.6, 2.9, 3.2, 3.5, 3.8, 4.1, 4.4, 4.7, 5.0, 5.6, 6.2]
    plugged = table[table["s_d"] < 1.65]
    assert list(plugged.index) == [2.0, 2.6]
    assert (plugged["m_norm_high"] < 1).all() and (plugged["tau_norm_high"] < 1).all()
    assert table.loc[3.2, "m_norm_low"] > 1 and table.loc[3.2, "tau_norm_low"] > 1


@pytest.mark.slow
def test_local_sweep_completes_merges_and_rerun_does_nothing(tmp_path, cli, monkeypatch):
    monkeypatch.setenv("HOPPERLAB_PROGRESS_S", "1")  # lines however fast the machine runs it
    path = write_sweep(tmp_path, TWO_POINTS)
    out = tmp_path / "out"
    assert plan_sweep(load_sweep(path), out)["todo_replicas"] == 4
    r = cli("sim", "sweep", path, "--out", out, "--workers", "2")
    assert r.returncode == 0, r.stderr[-2000:]
    # progress (stderr a pipe: plain lines) counts discharges, of 4 (one a replica), and replicas done
    lines = re.findall(r"^hopperlab: sweep (\d+)/4 discharges? \(\d+%\), elapsed [\d:]+, ETA [\d:?]+, "
                       r"replicas=(\d)/4$", r.stderr, flags=re.M)
    assert lines and lines[-1] == ("4", "4"), r.stderr[-2000:]
    assert [int(n) for n, _ in lines] == sorted(int(n) for n, _ in lines)
    table = pd.read_csv(out / "index.csv")
    assert list(table["state"]) == ["complete"] * 4 and (table["discharges"] >= 1).all()
    assert (table["cpu_s"] > 0).all()
    for point in table["point"].unique():
        merged = load_run(out / "points" / point / "merged")
        parts = [read_discharges(out / "points" / point / f"r{k}") for k in (0, 1)]
        assert len(merged.discharges) == sum(len(p) for p in parts)
        assert merged.discharges["grains"].sum() == sum(p["grains"].sum() for p in parts)
        assert _pooled_clogs(out, point) == _counted_clogs(merged.discharges) > 0  # snapshots on: pooled
    point = table["point"].iloc[0]
    again = cli("sim", "analyze", out / "points" / point / "merged", "--out", tmp_path / "again")
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["n_clogs"] == _pooled_clogs(out, point)
    assert plan_sweep(load_sweep(path), out)["todo_discharges"] == 0
    before = _snapshot(out)
    again = run_sweep(load_sweep(path), out, executor="local", workers=2, progress=False)
    assert [r["state"] for r in again] == ["complete"] * 4
    after = _snapshot(out)
    changed = [p for p in after if before.get(p) != after[p] and "merged" not in p.parts]
    assert changed == [], changed  # no replica was touched
    # A raised target continues the same sweep: every replica resumes, keeps its rows, adds more.
    first = {(p, k): read_discharges(out / "points" / p / f"r{k}") for p in table["point"].unique() for k in (0, 1)}
    path.write_text(path.read_text().replace("discharges_per_point = 2", "discharges_per_point = 4"))
    more = run_sweep(load_sweep(path), out, executor="local", workers=2, progress=False)
    assert [r["state"] for r in more] == ["complete"] * 4 and all(r["discharges"] >= 2 for r in more)
    for (p, k), t in first.items():
        grown = read_discharges(out / "points" / p / f"r{k}")
        assert len(grown) > len(t) and grown.iloc[:len(t)].equals(t)
        assert list(grown["index"]) == list(range(len(grown)))
    for point in table["point"].unique():  # the pooled structure follows the grown tables
        assert _pooled_clogs(out, point) == _counted_clogs(load_run(out / "points" / point / "merged").discharges)
    # Anything else changed is another sweep.
    path.write_text(path.read_text().replace("[2.5, 2.7]", "[2.5, 2.8]"))
    with pytest.raises(Exception, match="holds a different sweep"):
        run_sweep(load_sweep(path), out, executor="local", workers=2, progress=False)


def _pooled_clogs(out, point):
    from hopperlab.rundir.structure import read_structure

    return read_structure(out / "points" / point / "merged")["n_clogs"]


def _counted_clogs(table):
    return int((table["clogged"] & ~table["excluded"]).sum())


def sweep_killing_a_worker(tmp_path):
    """Run the two-point sweep on a 2-worker LocalCluster, SIGKILL a worker mid-replica.

    Returns ``(sweep, out, index)``; asserts that the killed worker really died.
    """
    path = write_sweep(tmp_path, TWO_POINTS)
    out = tmp_path / "out"
    sweep = load_sweep(path)
    # no dashboard; the scheduler's HTTP server (metrics) on 127.0.0.1 (":0" is every interface) and a
    # free port, not dask's fixed 8787, which another dask scheduler on the machine (a test on the other
    # xdist worker) may hold: a warning here
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}) as cluster, \
            distributed.Client(cluster) as client:
        pids = client.run(os.getpid)  # worker address -> pid
        result = {}
        th = threading.Thread(target=lambda: result.update(index=run_sweep(
            sweep, out, executor="dask", scheduler=cluster.scheduler_address, progress=False)))
        th.start()
        deadline = time.monotonic() + 300
        # wait until a replica is mid-run (its table exists), then kill hard a worker that is running one
        busy = []
        while time.monotonic() < deadline:
            busy = [addr for addr, tasks in client.processing().items() if tasks]
            if busy and list(out.glob("points/*/r*/discharges.csv")):
                break
            time.sleep(0.2)
        assert busy, "no replica started"
        os.kill(pids[busy[0]], signal.SIGKILL)
        th.join(timeout=600)
        assert pids[busy[0]] not in client.run(os.getpid).values()  # that worker really died
    assert not th.is_alive()
    return sweep, out, result["index"]


@pytest.mark.slow
def test_dask_sweep_survives_a_killed_worker(tmp_path):
    sweep, out, index = sweep_killing_a_worker(tmp_path)
    assert [r["state"] for r in index] == ["complete"] * 4
    for r in index:
        t = read_discharges(out / "points" / r["point"] / f"r{r['replica']}")
        assert t["index"].is_unique and list(t["index"]) == list(range(len(t)))
        assert int((~t["excluded"] & t["clogged"]).sum()) == r["discharges"] >= 1


@pytest.mark.slow
def test_dask_sweep_leaves_a_replica_partial_when_its_worker_dies_too_often(tmp_path):
    """With allowed-failures = 0 one lost worker makes its replicas dask KilledWorkers: the sweep
    records them from their directories (not complete), finishes the others without a traceback,
    and the same sweep run again completes them."""
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        sweep, out, index = sweep_killing_a_worker(tmp_path)
    states = [r["state"] for r in index]
    # the replica it ran, and any queued on it, are lost; the other worker completed the rest
    assert 1 <= states.count("complete") <= 3 and set(states) <= {"complete", "partial", "pending"}, states
    again = run_sweep(sweep, out, executor="local", workers=2, progress=False)
    assert [r["state"] for r in again] == ["complete"] * 4
    for r in again:
        t = read_discharges(out / "points" / r["point"] / f"r{r['replica']}")
        assert list(t["index"]) == list(range(len(t))) and int((~t["excluded"] & t["clogged"]).sum()) == 1


def test_mpi_sweep_under_mpiexec(tmp_path, loopback_bind):
    import subprocess
    import sys

    path = write_sweep(tmp_path, """
replicas = 2
discharges_per_point = 2
[axes]
"geometry.outlet_d" = [2.5]
""")
    mpiexec = Path(sys.executable).with_name("mpiexec")  # MPICH's, from the mpich wheel of lammps[mpi]
    out = tmp_path / "out"
    r = subprocess.run([str(mpiexec), "-n", "3", sys.executable, "-m", "mpi4py.futures", "-m", "hopperlab", "sim",
                        "sweep", str(path), "--out", str(out), "--executor", "mpi", "--no-progress"],
                       capture_output=True, text=True, timeout=600, env=loopback_env(loopback_bind))
    assert r.returncode == 0, r.stderr[-2000:]
    table = pd.read_csv(out / "index.csv")
    assert list(table["state"]) == ["complete", "complete"]
    assert table["worker"].str.match(r".+:\d+$").all()  # done by pool ranks, recorded as host:pid
    assert (table["discharges"] >= 1).all()


def test_progress_reads_a_running_replicas_table_as_it_grows(tmp_path):
    """The sweep's progress counts what counts toward the target: not the start-up row, not a
    discharge cut by a stop (a resume replaces it); a torn last line reads short, never high."""
    from hopperlab.rundir.discharges import DischargeWriter
    from hopperlab.sim.run import CUT_NOTE, STARTUP_NOTE
    from hopperlab.sim.sweep import _discharges_on_disk

    task = {"point": "p000_x", "replica": 1, "target": 5}
    run = tmp_path / "points" / "p000_x" / "r1"
    cache = {}
    assert _discharges_on_disk(tmp_path, task, cache) == 0  # not started
    run.mkdir(parents=True)
    row = dict(start_s=0.0, duration_s=0.1, mass_g=1.0, grains=10, source="sim")
    with DischargeWriter(run) as w:
        w.write(**row, clogged=True, excluded=True, note=STARTUP_NOTE)
        assert _discharges_on_disk(tmp_path, task, cache) == 0
        for _ in range(3):
            w.write(**row, clogged=True, excluded=False, note="")
        w.write(**row, clogged=False, excluded=False, note=CUT_NOTE)
    assert _discharges_on_disk(tmp_path, task, cache) == 3
    table = run / "discharges.csv"
    with open(table, "a") as f:
        f.write("5,0.0,0.1,1.0,")  # a row caught half-written
    assert _discharges_on_disk(tmp_path, task, cache) <= 3
