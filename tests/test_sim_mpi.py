"""One twin run on two MPI ranks (``mpiexec -n 2 hopperlab sim run``), with MPICH from the wheels.

The grains are split between the ranks; the run directory must be what one rank writes: every
grain counted once, every snapshot whole and in force balance, resumable on any number of ranks,
Ctrl-C saved, errors said once. Hydra and the ranks it starts listen on the loopback only
(``helpers.loopback_env``).
"""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hopperlab.rundir.discharges import load_run, read_discharges

from helpers import SMALL_TOML, check_snapshots_carry_the_weight, descendants, listeners_until_exit, loopback_env

MPIEXEC = Path(sys.executable).with_name("mpiexec")  # MPICH's, from the mpich wheel of lammps[mpi]


def hopperlab(*args, ranks=2):
    """``mpiexec -n ranks python -m hopperlab ...`` (ranks=1: no launcher at all)."""
    cmd = [sys.executable, "-m", "hopperlab", *map(str, args)]
    return cmd if ranks == 1 else [str(MPIEXEC), "-n", str(ranks), *cmd]


def config(tmp_path, discharges):
    path = tmp_path / f"small{discharges}.toml"
    path.write_text(SMALL_TOML.format(discharges=discharges), encoding="utf-8")
    return path


@pytest.mark.slow
def test_one_run_on_two_ranks_then_resumed_on_one_and_two(tmp_path, loopback_bind):
    run = tmp_path / "run"
    env = loopback_env(loopback_bind)
    done = subprocess.run(hopperlab("sim", "run", config(tmp_path, 4), "--out", run, "--no-progress"),
                          capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    assert len(done.stdout.splitlines()) == 1  # rank 0 reports, once
    assert json.loads(done.stdout)["discharges_written"] == 5
    assert "2 by 1 by 1 MPI processor grid" in (run / "log.lammps").read_text()
    perf = load_run(run).meta["performance"]
    assert perf["ranks"] == 2 and perf["grains"] == 250
    first = read_discharges(run)
    assert list(first["index"]) == [0, 1, 2, 3, 4] and first["clogged"].all()
    assert (first["grains"][1:] > 0).all()  # the start-up row may be empty; genuine ones flowed
    # Gathered from both ranks: all 250 grains once, each contact once, the walls carry the weight.
    check_snapshots_carry_the_weight(run, discharges=4)

    # The restart moves between rank counts: one more discharge on one rank, one more on two.
    for n, ranks in ((5, 1), (6, 2)):
        more = subprocess.run(hopperlab("sim", "run", config(tmp_path, n), "--out", run, "--resume",
                                        "--no-progress", ranks=ranks), capture_output=True, text=True, timeout=600,
                              env=env if ranks > 1 else None)
        assert more.returncode == 0, more.stderr[-3000:]
    table = read_discharges(run)
    assert list(table["index"]) == list(range(7)) and table["clogged"].all()
    assert table.iloc[:5].equals(first)
    assert np.all(np.diff(table["start_s"]) > 0)
    assert load_run(run).meta["performance"]["ranks"] == 2


@pytest.mark.slow
def test_ctrl_c_under_mpiexec_saves_and_resumes(tmp_path, loopback_bind):
    run = tmp_path / "run"
    env = loopback_env(loopback_bind)
    proc = subprocess.Popen(hopperlab("sim", "run", config(tmp_path, 40), "--out", run, "--no-progress"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 300
    csv = run / "discharges.csv"
    while time.monotonic() < deadline and proc.poll() is None:
        if csv.exists() and len(csv.read_text().splitlines()) >= 3:  # header + 2 rows
            break
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)  # mpiexec passes Ctrl-C on to both ranks
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-3000:]
    assert "Traceback" not in err and err.count("continue with --resume") == 1
    table = read_discharges(run)
    assert not table["clogged"].iloc[-1]  # the discharge in progress, censored
    n_cut = len(table)
    done = subprocess.run(hopperlab("sim", "run", config(tmp_path, n_cut), "--out", run, "--resume", "--no-progress"),
                          capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    final = read_discharges(run)
    assert list(final["index"]) == list(range(n_cut + 1)) and final["clogged"].all()
    assert final["start_s"].iloc[n_cut - 1] == table["start_s"].iloc[-1]  # the cut discharge, continued


def test_errors_under_mpiexec_are_one_line_once(tmp_path, loopback_bind):
    bad = tmp_path / "bad.toml"
    bad.write_text("[grains]\ncount = -3\n", encoding="utf-8")
    done = subprocess.run(hopperlab("sim", "run", bad, "--out", tmp_path / "run"), capture_output=True, text=True,
                          timeout=300, env=loopback_env(loopback_bind))
    assert done.returncode == 2
    lines = [line for line in done.stderr.splitlines() if line.startswith("hopperlab: error:")]
    assert len(lines) == 1 and "grains.count" in lines[0], done.stderr
    assert "Traceback" not in done.stderr


def test_mpiexec_and_its_ranks_listen_on_the_loopback_only(tmp_path, loopback_bind):
    """Every TCP listener of the mpiexec tree (Hydra's PMI port, the ranks' UCX) while a two-rank
    twin runs: 127.0.0.1 or ::1. Without the shim Hydra binds 0.0.0.0, and without
    UCX_NET_DEVICES=lo each rank's UCX also listens on every network device's address."""
    proc = subprocess.Popen(hopperlab("sim", "run", config(tmp_path, 2), "--out", tmp_path / "run", "--no-progress"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=loopback_env(loopback_bind))
    seen, samples, err = listeners_until_exit(proc, lambda: descendants(proc.pid))
    assert proc.returncode == 0, err[-3000:]
    commands = {command for command, _, _ in seen}
    assert "mpiexec" in commands and "python" in commands, (samples, seen)  # the probe is not blind
    assert {address for _, address, _ in seen} <= {"127.0.0.1", "::1"}, sorted(seen)
