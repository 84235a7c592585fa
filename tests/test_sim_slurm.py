"""Sweeps and multi-rank runs against a real one-node Slurm (``slurm_cluster.SlurmCluster``).

The cluster is Debian's slurmctld + slurmd + munge, started by the module's fixture; the sweeps
are ``hopperlab sim sweep`` processes as a user runs them, whose ``[executor.slurm]`` makes a
dask-jobqueue ``SLURMCluster``: real ``sbatch`` job scripts, real job ids, ``scancel`` and time
limits enforced by slurmctld. The twin is the tiny 250-grain hopper (``data_samples/twin/tiny.toml``).
The daemons and srun run with the tests' loopback shim (``helpers.loopback_env``): every listener
they and a step open is on 127.0.0.1.
"""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from hopperlab.rundir.discharges import load_run, read_discharges

from helpers import descendants, listeners_until_exit, listening_of, listening_sockets, wait_for
from slurm_cluster import SlurmCluster, missing_slurm

TWIN = Path(__file__).resolve().parent.parent / "data_samples" / "twin"
pytestmark = pytest.mark.slow  # minutes of scheduler time: started first under xdist


@pytest.fixture(scope="module")
def slurm(tmp_path_factory, loopback_bind):
    reason = missing_slurm()
    if reason:
        pytest.skip(reason)
    cluster = SlurmCluster(tmp_path_factory.mktemp("slurm"), loopback=loopback_bind)
    try:
        yield cluster.start()
    finally:
        cluster.stop()


def write_sweep(tmp_path, body, slurm, *, jobs=2, walltime="00:10:00", extra=""):
    """A sweep of the tiny twin whose [executor.slurm] submits to the test cluster."""
    (tmp_path / "tiny.toml").write_text((TWIN / "tiny.toml").read_text())
    path = tmp_path / "sweep.toml"
    path.write_text(f"""base = "tiny.toml"
{body}
[executor]
kind = "dask"
[executor.slurm]
jobs = {jobs}
cores = 1
processes = 1
memory = "1GiB"
walltime = "{walltime}"
queue = "{slurm.partition}"
interface = "lo"          # scheduler and workers talk over the loopback only
log_directory = "{tmp_path / 'joblogs'}"
# no scheduler_options, no worker_extra_args: the sweep's defaults put the scheduler's dashboard and
# the workers' HTTP servers on 127.0.0.1, on free ports
{extra}
""")
    return path


def sweep_cmd(path, out, *more):
    return [sys.executable, "-m", "hopperlab", "sim", "sweep", str(path), "--out", str(out), "--no-progress", *more]


def run_sweep_cli(slurm, path, out, *more, timeout=300):
    return subprocess.run(sweep_cmd(path, out, *more), capture_output=True, text=True, timeout=timeout,
                          env=slurm.env, cwd=path.parent)


def holder(lock):
    """``(pid, slurm job id)`` of the process holding a replica's lock file open, or None."""
    lock = str(lock)
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fds = list((d / "fd").iterdir())
            if not any(os.readlink(fd) == lock for fd in fds):
                continue
            env = (d / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        jobs = [e.split(b"=", 1)[1].decode() for e in env if e.startswith(b"SLURM_JOB_ID=")]
        return int(d.name), (int(jobs[0]) if jobs else None)
    return None


def wait_for_rows(table, rows, proc, timeout=240):
    """Wait until ``table`` (a replica's discharges.csv) holds ``rows`` rows; returns the table."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        if table.exists() and len(table.read_text().splitlines()) > rows:
            return read_discharges(table)
        time.sleep(0.1)
    raise AssertionError(f"{table} never reached {rows} rows")


def check_replica(run, seen):
    """A resumed replica: every row once, in order, and what was checkpointed before the kill kept."""
    final = read_discharges(run)
    assert list(final["index"]) == list(range(len(final)))
    keep = len(seen) - 1  # the last row seen may have preceded its checkpoint: then it is simulated again
    assert final.iloc[:keep].equals(seen.iloc[:keep])
    return final


def files(out):
    return {p: p.stat().st_mtime_ns for p in Path(out).rglob("*") if p.is_file() and p.name != "index.csv"}


def test_sweep_on_two_slurm_jobs_matches_the_local_executor(tmp_path, slurm, cli):
    """Two Slurm jobs, each a dask worker; the four replicas spread over both, every discharge
    table identical to the local process pool's for the same seeds."""
    body = 'replicas = 2\ndischarges_per_point = 2\n[axes]\n"geometry.outlet_d" = [2.5, 2.7]\n'
    path = write_sweep(tmp_path, body, slurm)
    log = tmp_path / "sweep.stderr"
    with open(log, "w") as err:
        proc = subprocess.Popen(sweep_cmd(path, tmp_path / "out"), stdout=subprocess.DEVNULL, stderr=err,
                                text=True, env=slurm.env, cwd=path.parent)
    try:
        wait_for(log, "/status\n", proc, timeout=120)
        line = re.search(r"^hopperlab: dask dashboard on this machine only: http://127\.0\.0\.1:([1-9][0-9]*)/status$",
                         log.read_text(), re.M)
        assert line, log.read_text()[-3000:]
        # while the sweep runs, the dashboard's port listens on the loopback and nowhere else
        bound = {address for address, port, _ in listening_sockets() if port == int(line[1])}
        assert bound == {"127.0.0.1"}, bound
        # and the jobs' processes (the dask nannies and workers) listen on the loopback only
        jobs_listen, deadline = set(), time.monotonic() + 300
        while proc.poll() is None and time.monotonic() < deadline:
            jobs_listen |= listening_of(slurm.pids() - set(descendants(proc.pid)))
            time.sleep(0.1)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, log.read_text()[-3000:]
    assert "python" in {command for command, _, _ in jobs_listen}, jobs_listen  # the workers were seen
    assert {address for _, address, _ in jobs_listen} <= {"127.0.0.1", "::1"}, sorted(jobs_listen)
    table = pd.read_csv(tmp_path / "out" / "index.csv")
    assert list(table["state"]) == ["complete"] * 4 and (table["discharges"] == 1).all()
    jobs = set(table["slurm_job"])
    assert len(jobs) == 2, table  # both jobs ran replicas
    for job in jobs:  # slurmctld's record of each job: what [executor.slurm] asked for
        info = slurm.job_info(job)
        assert info["Partition"] == slurm.partition and info["TimeLimit"] == "00:10:00"
        assert info["NumCPUs"] == "1" and info["MinMemoryNode"] == "1G"
        assert info["JobState"] == "CANCELLED"  # dask-jobqueue ends its jobs with the sweep
        script = slurm.run("scontrol", "write", "batch_script", job, "-").stdout  # as slurmctld keeps it
        assert f"{sys.executable} -m distributed.cli.dask_worker tcp://127.0.0.1:" in script
    assert not slurm.run("squeue", "-h").stdout.strip()  # nothing left queued or running

    local = tmp_path / "local"
    r = cli("sim", "sweep", path, "--out", local, "--executor", "local", "--workers", "2", "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    for point, k in zip(table["point"], table["replica"]):
        a = read_discharges(tmp_path / "out" / "points" / point / f"r{k}")
        b = read_discharges(local / "points" / point / f"r{k}")
        assert len(a) == 2 and a.equals(b), (point, k)
        merged = load_run(tmp_path / "out" / "points" / point / "merged")
        assert merged.discharges.equals(load_run(local / "points" / point / "merged").discharges)


def test_scancel_of_a_job_holding_a_replica(tmp_path, slurm):
    """scancel the job running a replica: the sweep sees the job end in squeue, submits a
    replacement, and the replica resumes there from its checkpoint; the same command again finds
    nothing to do."""
    path = write_sweep(tmp_path, 'replicas = 1\ndischarges_per_point = 4\n[axes]\n"geometry.outlet_d" = [2.5]\n',
                       slurm, jobs=1)
    out = tmp_path / "out"
    proc = subprocess.Popen(sweep_cmd(path, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=slurm.env, cwd=tmp_path)
    try:
        run = out / "points" / "p000_outlet2.5" / "r0"
        seen = wait_for_rows(run / "discharges.csv", 3, proc)  # start-up row + 2 discharges, checkpointed
        pid, job = holder(run.with_name("r0.lock"))
        assert job is not None  # the replica runs inside a Slurm job
        slurm.run("scancel", job)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr[-3000:]
    # the sweep noticed; squeue may show the cancelled job still COMPLETING (its processes being killed)
    assert re.search(rf"Slurm job {job} ended \((CANCELLED|COMPLETING)\) with 1 replica\(s\) unfinished", stderr), stderr
    assert "submitted 1 replacement Slurm job(s) (1 of at most 2)" in stderr
    assert slurm.job_info(job)["JobState"] == "CANCELLED"
    table = pd.read_csv(out / "index.csv")
    assert list(table["state"]) == ["complete"] and table.loc[0, "discharges"] == 4
    assert table.loc[0, "slurm_job"] > job  # finished in the replacement
    final = check_replica(run, seen)
    assert int((~final["excluded"] & final["clogged"]).sum()) == 4
    before = files(out)
    again = run_sweep_cli(slurm, path, out)
    assert again.returncode == 0, again.stderr[-3000:]
    assert not slurm.run("squeue", "-h").stdout.strip()
    assert [p for p, t in files(out).items() if before.get(p) != t and "merged" not in p.parts] == []


def test_job_hitting_its_time_limit_leaves_the_replica_partial_and_a_rerun_completes_it(tmp_path, slurm):
    """A job with -t 1 is killed by slurmctld mid-replica. With resubmit = 0 the sweep, seeing no
    job left, stops and leaves the replica partial (exit 1); the same command again completes it.

    The replica's worker is paused (SIGSTOP) after two discharges, so that the job reaches its
    one-minute limit mid-replica without keeping a core busy for that minute; Slurm's time-limit
    kill (SIGCONT, SIGTERM, SIGKILL after KillWait) ends it like any running job.
    """
    path = write_sweep(tmp_path, 'replicas = 1\ndischarges_per_point = 5\n[axes]\n"geometry.outlet_d" = [2.5]\n',
                       slurm, jobs=1, walltime="00:01:00", extra="resubmit = 0")
    out = tmp_path / "out"
    proc = subprocess.Popen(sweep_cmd(path, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=slurm.env, cwd=tmp_path)
    try:
        run = out / "points" / "p000_outlet2.5" / "r0"
        seen = wait_for_rows(run / "discharges.csv", 3, proc)
        pid, job = holder(run.with_name("r0.lock"))
        os.kill(pid, signal.SIGSTOP)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    info = slurm.job_info(job)
    assert info["JobState"] == "TIMEOUT" and info["TimeLimit"] == "00:01:00"
    assert proc.returncode == 1, stderr[-3000:]
    assert f"Slurm job {job} ended (TIMEOUT" in stderr and "leaving 1 replica(s) partial" in stderr
    assert "run the same command again" in stderr and "Traceback" not in stderr
    table = pd.read_csv(out / "index.csv")
    assert list(table["state"]) == ["partial"]
    again = run_sweep_cli(slurm, path, out)
    assert again.returncode == 0, again.stderr[-3000:]
    table = pd.read_csv(out / "index.csv")
    assert list(table["state"]) == ["complete"] and table.loc[0, "slurm_job"] != job
    final = check_replica(run, seen)
    assert int((~final["excluded"] & final["clogged"]).sum()) == 5


def test_a_job_sbatch_refuses_is_one_line(tmp_path, slurm):
    path = write_sweep(tmp_path, 'discharges_per_point = 1\n[axes]\n"geometry.outlet_d" = [2.5]\n', slurm,
                       jobs=1)
    path.write_text(path.read_text().replace(f'queue = "{slurm.partition}"', 'queue = "nosuch"'))
    r = run_sweep_cli(slurm, path, tmp_path / "out", timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-3000:]
    assert r.stderr.strip() == ("hopperlab: error: [executor.slurm]: sbatch refused the job: "
                                "Batch job submission failed: Invalid partition name specified")
    assert not slurm.run("squeue", "-h").stdout.strip()


def test_twin_on_two_ranks_under_srun(tmp_path, slurm):
    """``srun --mpi=pmi2 -n 2``: Slurm's PMI2 wires up MPICH (from the mpich wheel) for one twin run
    on two ranks, which writes what ``mpiexec -n 2`` (MPICH's Hydra) writes."""
    config = tmp_path / "tiny.toml"
    config.write_text((TWIN / "tiny.toml").read_text().replace("[protocol]", "[protocol]\ndischarges = 2"))
    cmd = [sys.executable, "-m", "hopperlab", "sim", "run", str(config), "--no-progress", "--out"]
    r = slurm.run("srun", "--mpi=pmi2", "-n", "2", "-t", "5", "-J", "twin2", *cmd, tmp_path / "srun", timeout=300,
                  env=slurm.launcher_env)
    assert len(r.stdout.splitlines()) == 1  # rank 0 reports, once
    run = load_run(tmp_path / "srun")
    assert run.meta["performance"]["ranks"] == 2 and run.meta["performance"]["grains"] == 250
    assert "2 by 1 by 1 MPI processor grid" in (tmp_path / "srun" / "log.lammps").read_text()
    jobs = slurm.run("squeue", "-h", "-t", "all", "-n", "twin2", "-o", "%i").stdout.split()
    info = slurm.job_info(jobs[-1])
    deadline = time.monotonic() + 30  # srun returns while slurmctld may still say COMPLETING (epilog)
    while info["JobState"] == "COMPLETING" and time.monotonic() < deadline:
        time.sleep(0.2)
        info = slurm.job_info(jobs[-1])
    assert info["JobState"] == "COMPLETED" and info["NumTasks"] == "2"
    hydra = subprocess.run([str(Path(sys.executable).with_name("mpiexec")), "-n", "2", *cmd, str(tmp_path / "hydra")],
                           capture_output=True, text=True, timeout=300, env=slurm.launcher_env)
    assert hydra.returncode == 0, hydra.stderr[-3000:]
    a, b = read_discharges(tmp_path / "srun"), read_discharges(tmp_path / "hydra")
    assert len(a) == 3 and a.equals(b)


def test_the_daemons_and_an_srun_step_listen_on_the_loopback_only(tmp_path, slurm):
    """Every TCP listener of slurmctld, slurmd, srun, slurmstepd and the step's two ranks while a
    twin runs under ``srun --mpi=pmi2 -n 2``: 127.0.0.1 or ::1. Without the shim the daemons and
    srun bind 0.0.0.0 (slurm.conf's 127.0.0.1 only says where to reach them), and without
    UCX_NET_DEVICES=lo the ranks' UCX listens on the network devices' addresses too."""
    config = tmp_path / "tiny.toml"
    config.write_text((TWIN / "tiny.toml").read_text().replace("[protocol]", "[protocol]\ndischarges = 1"))
    cmd = ["srun", "--mpi=pmi2", "-n", "2", "-t", "5", "-J", "listen", sys.executable, "-m", "hopperlab", "sim",
           "run", str(config), "--no-progress", "--out", str(tmp_path / "run")]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=slurm.launcher_env)
    seen, samples, err = listeners_until_exit(proc, lambda: slurm.pids() | set(descendants(proc.pid)))
    assert proc.returncode == 0, err[-3000:]
    commands = {command for command, _, _ in seen}
    assert {"slurmctld", "slurmd", "srun", "python"} <= commands, (samples, seen)  # the probe is not blind
    assert {address for _, address, _ in seen} <= {"127.0.0.1", "::1"}, sorted(seen)
