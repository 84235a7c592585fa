"""Sweeps really run the twin (tiny hoppers) through real executors."""

import os
import signal
import threading
import time
from pathlib import Path

import distributed
import pandas as pd
import pytest

from hopperlab.analysis.rundir import load_run, read_discharges
from hopperlab.errors import ConfigError
from hopperlab.sim.sweep import expand_sweep, load_sweep, run_sweep

TINY = (Path(__file__).resolve().parent.parent / "data_samples" / "twin" / "tiny.toml").read_text()


#: Two tiny points, two replicas each, one discharge a replica.
TWO_POINTS = """
replicas = 2
discharges_per_point = 2
[axes]
"geometry.outlet_d" = [2.5, 2.7]
"""


def write_sweep(tmp_path, body):
    (tmp_path / "tiny.toml").write_text(TINY)
    path = tmp_path / "sweep.toml"
    path.write_text('base = "tiny.toml"\n' + body)
    return path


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
])
def test_bad_sweep_files(tmp_path, body, message):
    with pytest.raises(ConfigError, match=message):
        load_sweep(write_sweep(tmp_path, body))


def _snapshot(out):
    return {p: p.stat().st_mtime_ns for p in Path(out).rglob("*") if p.is_file() and p.name != "index.csv"}


def test_shipped_scan_record_is_refused_now(data_samples):
    """The shipped scan's sweep file is kept as the record of what ran; its spheres at h >= 4.6 d
    reach the cone's junction with the R = 5 d cylinder, which the twin now refuses, naming the
    radius that would do; the shipped index holds every replica of the record complete."""
    import json

    record = data_samples / "twin" / "scan" / "sweep.toml"
    with pytest.raises(ConfigError, match="junction with the cylinder at z = 6.06 d: raise geometry.cylinder_radius_d"):
        load_sweep(record)
    shipped = pd.read_csv(data_samples / "twin" / "scan" / "index.csv")
    provenance = json.loads((data_samples / "twin" / "scan" / "provenance.json").read_text())
    assert len(shipped) == provenance["replicas"] and shipped["point"].nunique() == provenance["points"]
    assert (shipped["state"] == "complete").all()


def test_shipped_twin_scan_shows_the_obstacle_effect(data_samples):
    """The shipped scan (a = 3 d, sphere D = 2 d, 40 discharges a point): the sphere plugs the
    outlet while its gap to the wall s < 1.9 d (the paper's s_pk) and no longer does beyond."""
    from hopperlab.analysis.rundir import load_run
    from hopperlab.analysis.scan import scan_table

    scan = data_samples / "twin" / "scan"
    runs = [load_run(p) for p in sorted(scan.glob("p0*"))]
    refs = [r for r in runs if r.geometry["obstacle"] == "none"]
    table = scan_table([r for r in runs if r not in refs], refs, "obstacle_height_d").set_index("obstacle_height_d")
    assert list(table.index) == [2.0, 2.6, 3.2, 3.8, 4.6, 6.0] and (table["n"] >= 40).all()
    plugged, open_ = table[table["s_d"] < 1.85], table[table["s_d"] > 1.85]
    assert (plugged["m_norm_high"] < 0.5).all() and (plugged["tau_norm_high"] < 0.6).all()
    assert (open_["m_norm_low"] > 0.75).all() and (open_["m_norm"] > 1.0).all()


def test_local_sweep_completes_merges_and_rerun_does_nothing(tmp_path, cli):
    path = write_sweep(tmp_path, TWO_POINTS)
    out = tmp_path / "out"
    r = cli("sim", "sweep", path, "--out", out, "--workers", "2", "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    table = pd.read_csv(out / "index.csv")
    assert list(table["state"]) == ["complete"] * 4 and (table["discharges"] >= 1).all()
    assert (table["cpu_s"] > 0).all()
    for point in table["point"].unique():
        merged = load_run(out / "points" / point / "merged")
        parts = [read_discharges(out / "points" / point / f"r{k}") for k in (0, 1)]
        assert len(merged.discharges) == sum(len(p) for p in parts)
        assert merged.discharges["grains"].sum() == sum(p["grains"].sum() for p in parts)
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
    # Anything else changed is another sweep.
    path.write_text(path.read_text().replace("[2.5, 2.7]", "[2.5, 2.8]"))
    with pytest.raises(Exception, match="holds a different sweep"):
        run_sweep(load_sweep(path), out, executor="local", workers=2, progress=False)


def test_dask_sweep_survives_a_killed_worker(tmp_path):
    path = write_sweep(tmp_path, TWO_POINTS)
    out = tmp_path / "out"
    sweep = load_sweep(path)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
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
    index = result["index"]
    assert [r["state"] for r in index] == ["complete"] * 4
    for r in index:
        t = read_discharges(out / "points" / r["point"] / f"r{r['replica']}")
        assert t["index"].is_unique and list(t["index"]) == list(range(len(t)))
        assert int((~t["excluded"] & t["clogged"]).sum()) == r["discharges"] >= 1


def test_mpi_sweep_under_mpiexec(tmp_path):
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
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    table = pd.read_csv(out / "index.csv")
    assert list(table["state"]) == ["complete", "complete"]
    assert table["worker"].str.match(r".+:\d+$").all()  # done by pool ranks, recorded as host:pid
    assert (table["discharges"] >= 1).all()


SBATCH = """#!/bin/bash
# Stand-in for Slurm's sbatch on a machine without Slurm: keep the job script, run it here in its
# own session (as a batch job would run on a node) and answer like sbatch does.
id=$$  # unique among concurrent submissions (dask-jobqueue submits its jobs at once)
cp "$1" "$FAKE_SLURM/job-$id.sh"
setsid bash "$FAKE_SLURM/job-$id.sh" > "$FAKE_SLURM/job-$id.out" 2>&1 < /dev/null &
echo $! > "$FAKE_SLURM/job-$id.pid"
echo "Submitted batch job $id"
"""

SCANCEL = """#!/bin/bash
for id in "$@"; do kill -- -"$(cat "$FAKE_SLURM/job-$id.pid")" 2>/dev/null; echo "$id" >> "$FAKE_SLURM/cancelled"; done
"""


def test_slurm_sweep_through_dask_jobqueue(tmp_path):
    """[executor.slurm] builds a dask-jobqueue SLURMCluster: its job scripts go to sbatch (here a
    stand-in that runs them locally), their dask workers run the replicas, scancel ends them."""
    import subprocess
    import sys

    fake = tmp_path / "slurm"
    bindir = tmp_path / "bin"
    fake.mkdir()
    bindir.mkdir()
    for name, text in (("sbatch", SBATCH), ("scancel", SCANCEL)):
        (bindir / name).write_text(text)
        (bindir / name).chmod(0o755)
    path = write_sweep(tmp_path, """
replicas = 2
discharges_per_point = 2
[axes]
"geometry.outlet_d" = [2.5]
[executor]
kind = "dask"
[executor.slurm]
jobs = 2
cores = 1
processes = 1
memory = "2GB"
walltime = "00:20:00"
queue = "short"
""")
    out = tmp_path / "out"
    env = dict(os.environ, PATH=f"{bindir}{os.pathsep}{os.environ['PATH']}", FAKE_SLURM=str(fake))
    r = subprocess.run([sys.executable, "-m", "hopperlab", "sim", "sweep", str(path), "--out", str(out),
                        "--no-progress"], capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    table = pd.read_csv(out / "index.csv")
    assert list(table["state"]) == ["complete", "complete"] and (table["discharges"] >= 1).all()
    scripts = sorted(fake.glob("job-*.sh"))
    assert len(scripts) == 2
    text = scripts[0].read_text()
    assert "#SBATCH -p short" in text and "#SBATCH -t 00:20:00" in text and "#SBATCH --mem=" in text
    assert sys.executable in text  # the workers run this environment's Python
    # The jobs' dask workers joined the scheduler (the second may come too late to get work); the
    # replicas ran in worker processes, which end when scancel ends their jobs with the sweep.
    assert any("Registered to" in f.read_text() for f in fake.glob("job-*.out"))
    assert sorted((fake / "cancelled").read_text().split()) == sorted(p.stem[4:] for p in scripts)
    pids = {int(w.rsplit(":", 1)[1]) for w in table["worker"]}
    assert os.getpid() not in pids
    deadline = time.monotonic() + 60
    while pids and time.monotonic() < deadline:
        pids = {p for p in pids if _alive(p)}
        time.sleep(0.2)
    assert not pids, f"worker processes {pids} outlived their cancelled jobs"


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True
