"""Crash safety of `hopperlab bench acquire`: Ctrl-C stops cleanly, SIGKILL mid-strike loses nothing
completed, `--resume` finishes the run with the same numbering and no row duplicated or lost."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from hopperlab.audio.bench_run import reduce_bench_run
from hopperlab.audio.reader import probe_all
from hopperlab.rundir.benchlogs import read_rows, segment_paths
from hopperlab.rundir.discharges import read_discharges
from hopperlab.rundir.meta import read_run_json

N = 14
CONFIG = f"""
[run]
strikes = {N}
[balance]
protocol = "and"
[geometry]
outlet_d = 3.2
obstacle = "rod"
obstacle_diameter_d = 0.5
obstacle_height_d = 3.0
[simulate]
seed = 4
strike_period_s = 0.5
"""


def start(config, run, *extra):
    # SIGINT back to its default in the child (a test run in the background inherits it ignored)
    return subprocess.Popen([sys.executable, "-m", "hopperlab", "bench", "acquire", "--config", str(config),
                             "--simulate", "--out", str(run), "-q", *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def wait_for(path, text, proc, timeout=60):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.002)
    raise AssertionError(f"{text!r} never appeared in {path}")


def snapshot(run):
    return {name: (run / name).read_bytes() for name in ("hammer.csv", "balance.csv", "clock.csv")}


def test_ctrl_c_then_kill_9_then_resume(tmp_path):
    config = tmp_path / "bench.toml"
    config.write_text(CONFIG)
    run = tmp_path / "run"

    # Session 0: Ctrl-C while strike 3 is being fired.
    p = start(config, run)
    wait_for(run / "log.txt", "FIRE-SENT strike=3 ", p)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 130 and "interrupted" in err
    assert read_run_json(run)["status"] == "interrupted"
    assert "devices closed, files saved" in (run / "log.txt").read_text()
    before = snapshot(run)

    # Session 1: resumed, then killed -9 right after the FIRE of strike 8 went out.
    p = start(config, run, "--resume")
    wait_for(run / "log.txt", "FIRE-SENT strike=8 ", p)
    os.kill(p.pid, signal.SIGKILL)
    p.communicate(timeout=30)  # reaps it and closes its pipes
    killed = snapshot(run)
    for name, data in before.items():
        assert killed[name].startswith(data), name  # appended only: nothing earlier rewritten or lost
    # The directory is readable as it is: every CSV row parses, every audio segment opens.
    assert read_run_json(run)["status"] == "running"
    hammer = read_rows(run / "hammer.csv")
    assert [int(r["strike"]) for r in hammer] in (list(range(8)), list(range(9)))
    infos = probe_all(segment_paths(run / "audio"))
    assert len(infos) == 2 and all(i.frames > 0 for i in infos)

    # Session 2: resume to the end.
    p = start(config, run, "--resume")
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert out.strip() == str(run)
    final = snapshot(run)
    for name, data in killed.items():
        # a torn last line (killed mid-write) is the only thing a later session may cut
        keep = data[: data.rfind(b"\n") + 1]
        assert final[name].startswith(keep), name
    meta = read_run_json(run)
    assert meta["status"] == "complete" and meta["sessions"] == 3
    assert [s["session"] for s in meta["audio_sessions"]] == [0, 1, 2]

    hammer = read_rows(run / "hammer.csv")
    assert [int(r["strike"]) for r in hammer] == list(range(N))  # same numbering, none twice, none lost
    statuses = {int(r["strike"]): r["status"] for r in hammer}
    assert set(statuses.values()) <= {"ok", "interrupted"}
    balance = read_rows(run / "balance.csv")
    keys = [(r["session"], r["strike"], r["purpose"]) for r in balance]
    assert len(keys) == len(set(keys))
    pre = sorted(int(r["strike"]) for r in balance if r["purpose"] == "pre-strike")
    assert set(range(N)) - set(pre) <= {8}  # strike 8's pre-read may have been the one interrupted
    assert [r["purpose"] for r in balance if r["session"] == "1"][0] == "resume"
    frames = [int(r["frame"]) for r in read_rows(run / "clock.csv")]
    assert frames == sorted(frames)
    assert len(segment_paths(run / "audio")) == 3

    summary = reduce_bench_run(run)
    d = read_discharges(run)
    assert list(d["index"]) == list(range(N))
    assert summary["n_strikes"] == N
