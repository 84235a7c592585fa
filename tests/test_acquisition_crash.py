"""Crash safety of `hopperlab bench acquire`: Ctrl-C stops cleanly, SIGKILL mid-strike loses nothing
completed, `--resume` finishes the run with the same numbering and no row duplicated or lost."""

import math
import os
import signal

from hopperlab.audio.bench_run import reduce_bench_run
from hopperlab.audio.reader import probe_all
from hopperlab.rundir.benchlogs import read_rows, segment_paths
from hopperlab.rundir.discharges import read_discharges
from hopperlab.rundir.meta import read_run_json

from helpers import start_acquire as start, wait_for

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
    # the strike in flight at the Ctrl-C is written before the process exits (issue 15.2)
    assert [int(r["strike"]) for r in read_rows(run / "hammer.csv")] == [0, 1, 2, 3]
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
    # Strike 8 was killed a few ms after its FIRE: its session's audio stops before a flow could be
    # heard, so no verdict on its release (issue 15.1): neither τ = 0 nor the next session's audio.
    assert math.isnan(d.loc[8, "duration_s"]) and not d.loc[8, "clogged"]
    assert "before the recording of session 1 stopped" in d.loc[8, "note"] or "after the recording" in d.loc[8, "note"]
