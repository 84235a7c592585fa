"""Stopping a sweep's command: Ctrl-C, SIGTERM or kill -9 stop its replicas, checkpointed, and start
no other. (That a checkpointed partial replica continues is test_sim_sweep's and test_sim_run's.)

Before this, a Ctrl-C left the local process pool running every queued replica to the end (hours
at the study's sizes) with nothing on screen.
"""

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from hopperlab.rundir.discharges import read_discharges
from hopperlab.sim.run import CUT_NOTE
from helpers import write_tiny_sweep as write_sweep

#: One point, three replicas of 6 discharges: one worker is busy with r0 long enough to be stopped.
THREE_REPLICAS = """
replicas = 3
discharges_per_point = 18
[axes]
"geometry.outlet_d" = [2.5]
"""


def _start(path, out, executor="local", ignoring_ctrl_c=False):
    # a session of its own, as a terminal's job: a signal to the group reaches the workers too;
    # ignoring_ctrl_c: as a shell without job control starts `cmd &` (a script, nohup in one)
    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignoring_ctrl_c else None
    return subprocess.Popen([sys.executable, "-m", "hopperlab", "sim", "sweep", str(path), "--out", str(out),
                             "--executor", executor, "--workers", "1", "--no-progress"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, preexec_fn=ignore)


def _hold_port(port):
    """A socket listening on 127.0.0.1:port; None when something on the machine holds the port already
    (busy either way)."""
    sock = socket.socket()
    try:
        sock.bind(("127.0.0.1", port))
    except OSError:
        sock.close()
        return None
    sock.listen()
    return sock


def _wait_for_rows(out, rows, proc):
    deadline = time.monotonic() + 300
    csvs = []
    while time.monotonic() < deadline and proc.poll() is None:
        csvs = list(out.glob("points/*/r0/discharges.csv"))
        if csvs and len(csvs[0].read_text().splitlines()) >= rows + 1:
            return csvs[0].parent
        time.sleep(0.2)
    raise AssertionError(f"replica r0 did not reach {rows} rows (sweep exit {proc.poll()})")


def _stat(pid):
    """(state, parent pid) of a process from /proc, None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return fields[0], int(fields[1])


def _workers(pid):
    """Pids of the pool workers whose parent is ``pid``."""
    return [int(e) for e in os.listdir("/proc") if e.isdigit() and (_stat(e) or ("", 0))[1] == pid
            and b"multiprocessing-fork" in Path(f"/proc/{e}/cmdline").read_bytes()]


def _alive(pid):
    st = _stat(pid)
    return st is not None and st[0] != "Z"  # a zombie has left; whoever adopted it reaps it


def _what_it_left(out, err):
    """A failed stop's evidence: the command's last words, its index and r0's table."""
    tables = [p.read_text() for p in [out / "index.csv", *out.glob("points/*/r0/discharges.csv")] if p.exists()]
    return "\n".join([err[-2000:], *tables])


def _assert_stopped(out, r0, rows_before, index_written=True):
    """r0 stopped checkpointed with every row it had, r1 and r2 never started."""
    if index_written:
        index = pd.read_csv(out / "index.csv")
        assert list(index["state"]) == ["partial", "pending", "pending"], index
    assert (r0 / "checkpoint" / "state.json").exists()
    assert not list(out.glob("points/*/r1")) and not list(out.glob("points/*/r2"))  # queued: never started
    assert not list(out.glob("stop.*.request"))
    kept = read_discharges(r0)
    assert len(kept) >= rows_before and not kept["clogged"].iloc[-1]  # the discharge in flight, censored
    assert kept["note"].iloc[-1] == CUT_NOTE


@pytest.mark.slow
@pytest.mark.parametrize("how, executor", [("ctrl-c", "local"), ("sigterm", "dask")])
def test_a_stopped_sweep_checkpoints_its_replica_and_starts_no_other(tmp_path, how, executor):
    """Ctrl-C on the process pool: the worker gets the signal too, queued replicas are cancelled.
    SIGTERM on dask (a LocalCluster): the worker runs the replica in a thread, out of any signal's
    reach, and a future's cancel() does not stop it, so only the stop request does."""
    path = write_sweep(tmp_path, THREE_REPLICAS)
    out = tmp_path / "out"
    if executor == "dask":  # dask's fixed port busy, as while another scheduler runs on this machine
        held = _hold_port(8787)
    proc = _start(path, out, executor)
    r0 = _wait_for_rows(out, 3, proc)
    rows_before = len(read_discharges(r0))
    if how == "ctrl-c":  # a terminal sends it to the whole foreground job: sweep and workers
        os.killpg(proc.pid, signal.SIGINT)
    else:  # kill PID, a batch scheduler: the sweep's command only, so only its stop request reaches the worker
        os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=180)
    assert proc.returncode == (130 if how == "ctrl-c" else 143), _what_it_left(out, err)
    assert "Traceback" not in err
    if executor == "dask":
        if held is not None:
            held.close()
        assert "8787" not in err  # the LocalCluster's scheduler took a free port, without a warning
    last = err.strip().splitlines()[-1]
    assert last.startswith("hopperlab: sweep " + ("interrupted" if how == "ctrl-c" else "terminated (SIGTERM)"))
    assert "run the same command again" in last
    _assert_stopped(out, r0, rows_before)


@pytest.mark.slow
def test_a_sweep_started_ignoring_ctrl_c_ignores_it_in_its_workers_too(tmp_path):
    """A background job's sweep ignores Ctrl-C: a SIGINT to its group leaves its replica running uncut.
    Before, the worker (which ignores Ctrl-C between replicas only) checkpointed its replica and
    the sweep, which had not heard it, started the next one, leaving r0 partial without a word.
    SIGTERM still stops it."""
    path = write_sweep(tmp_path, THREE_REPLICAS)
    out = tmp_path / "out"
    proc = _start(path, out, ignoring_ctrl_c=True)
    r0 = _wait_for_rows(out, 3, proc)
    os.killpg(proc.pid, signal.SIGINT)
    rows_before = len(read_discharges(r0))
    _wait_for_rows(out, rows_before + 1, proc)  # a discharge more: the replica went on
    assert CUT_NOTE not in set(read_discharges(r0)["note"]) and not list(out.glob("points/*/r1"))
    os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=180)
    assert proc.returncode == 143, _what_it_left(out, err)
    _assert_stopped(out, r0, rows_before + 1)


@pytest.mark.slow
def test_a_local_worker_stops_checkpointed_when_its_sweep_is_killed(tmp_path):
    path = write_sweep(tmp_path, THREE_REPLICAS)
    out = tmp_path / "out"
    proc = _start(path, out)
    r0 = _wait_for_rows(out, 3, proc)
    rows_before = len(read_discharges(r0))
    workers = _workers(proc.pid)
    assert len(workers) == 1
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)  # not communicate(): the worker holds the pipes until it leaves
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and _alive(workers[0]):
        time.sleep(0.2)
    # the orphan noticed it had lost its sweep, checkpointed and left (not hours of work for nobody)
    assert not _alive(workers[0]), "the worker computes on without its sweep"
    proc.communicate(timeout=60)
    # the killed command wrote no index at its end: the next one reads the states from the directories
    _assert_stopped(out, r0, rows_before, index_written=False)


@pytest.mark.slow
def test_a_sweep_stopped_while_its_replica_settles_leaves_it_pending_and_no_debris(tmp_path):
    """SIGTERM while the only replica is still settling its bed (5000 tau: minutes): the worker sees
    the stop request between two chunks of the settling, not at its end; the replica, which has no
    discharge, is left pending with no directory (no ``r0.abandoned0`` for the next command)."""
    path = write_sweep(tmp_path, 'replicas = 1\ndischarges_per_point = 1\n[config.protocol]\nsettle_tau = 5000.0\n'
                                 '[axes]\n"geometry.outlet_d" = [2.5]\n')
    out = tmp_path / "out"
    proc = _start(path, out)
    deadline = time.monotonic() + 120
    logs = []
    while time.monotonic() < deadline and proc.poll() is None:
        logs = [p for p in out.glob("points/*/r0/log.lammps") if "Step" in p.read_text()]
        if logs:
            break
        time.sleep(0.2)
    assert logs, "the replica never began to settle"
    os.kill(proc.pid, signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        with contextlib.suppress(ProcessLookupError):  # a settling that does not stop would run on
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 143, err[-2000:]
    assert err.strip().splitlines()[-1].startswith("hopperlab: sweep terminated (SIGTERM)")
    point = logs[0].parent.parent
    assert sorted(p.name for p in point.iterdir()) == ["r0.lock"]
    index = pd.read_csv(out / "index.csv")
    assert index["state"].tolist() == ["pending"] and index["discharges"].tolist() == [0]


TWO_REPLICAS = """
replicas = 2
discharges_per_point = {total}
[axes]
"geometry.outlet_d" = [2.5]
"""


def test_a_refused_replica_stops_the_others_checkpointed_and_is_said_in_one_line(tmp_path):
    """One replica refused (a damaged checkpoint) while the other has hundreds of discharges to go:
    the sweep stops that one as Ctrl-C would and then says why, with exit 2. It used to re-raise at
    once, and the process pool's exit then waited for the other replica to end."""
    path = write_sweep(tmp_path, TWO_REPLICAS.format(total=2))
    out = tmp_path / "out"
    assert subprocess.run([sys.executable, "-m", "hopperlab", "sim", "sweep", str(path), "--out", str(out),
                           "--workers", "2", "--no-progress"], capture_output=True).returncode == 0
    r0, r1 = sorted(out.glob("points/*/r[01]"))
    rows_before = len(read_discharges(r0))
    damaged = r1 / "checkpoint" / "state.json"
    damaged.write_text("{")
    path.write_text(path.read_text().replace("discharges_per_point = 2", "discharges_per_point = 400"))
    proc = subprocess.run([sys.executable, "-m", "hopperlab", "sim", "sweep", str(path), "--out", str(out),
                           "--workers", "2", "--no-progress"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert any(line.startswith(f"hopperlab: replica {r1.parent.name}/r1 failed; stopping the sweep") for line in lines)
    assert lines[-1].startswith(f"hopperlab: error: {damaged}: not valid JSON")
    index = pd.read_csv(out / "index.csv")
    assert list(index["state"]) == ["partial", "partial"], index
    kept = read_discharges(r0)  # stopped long before its 200, checkpointed, every earlier row kept
    assert rows_before <= len(kept) < 200 and kept["note"].iloc[-1] == CUT_NOTE
    assert (r0 / "checkpoint" / "state.json").exists() and damaged.read_text() == "{"
    assert not list(out.glob("stop.*.request"))


def test_a_signal_in_the_collecting_loop_is_recorded_not_raised():
    """Inside the sweep's collecting loop Ctrl-C and SIGTERM become a flag the loop reads each round
    (an exception raised at an arbitrary point of the main thread could be lost); the handlers
    before it are back afterwards."""
    from hopperlab.errors import Terminated
    from hopperlab.sim.sweep import _stop_signals, _stopped_by

    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with _stop_signals() as signalled:
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGTERM)
        deadline = time.monotonic() + 5
        while len(signalled) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
    assert signalled == [signal.SIGINT, signal.SIGTERM]
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    assert type(_stopped_by(signal.SIGINT)) is KeyboardInterrupt
    assert isinstance(_stopped_by(signal.SIGTERM), Terminated)

    # a Ctrl-C the process was started ignoring (nohup, a background job) stays ignored
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with _stop_signals() as signalled:
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.1)
        assert signalled == [] and signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)
