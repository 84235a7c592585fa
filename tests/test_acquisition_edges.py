"""The bench at its edges (issue 15): what a Ctrl-C leaves, resuming with another config, a start that
recorded nothing, a balance that fails for the whole run, retries that must not push strikes late.

Everything runs the real procedure on the virtual bench (virtual devices on real ptys); the Ctrl-C
case runs the real CLI in a child process."""

import math
import signal

import pytest

from hopperlab.audio.bench_run import reduce_bench_run
from hopperlab.rundir.benchlogs import read_rows
from hopperlab.rundir.discharges import read_discharges
from hopperlab.rundir.meta import read_run_json

from helpers import start_acquire, wait_for

GEOMETRY = """
[geometry]
outlet_d = 3.2
obstacle = "rod"
obstacle_diameter_d = 0.5
obstacle_height_d = 3.0
"""


def test_ctrl_c_during_an_acknowledged_pulse_writes_the_strike(tmp_path):
    """Issue 15.2: Ctrl-C while the coil is on (OK FIRE read, DONE not yet): the strike is in hammer.csv
    when the process has exited, with the board's seq and on-time; resume does not write it again;
    analyze judges it on its own session's audio (issue 15.1), which stopped right after it."""
    import time

    config = tmp_path / "bench.toml"
    config.write_text(f"[run]\nstrikes = 5\n[balance]\nprotocol = \"mt-sics\"\n{GEOMETRY}"
                      "[simulate]\nseed = 2\nstrike_period_s = 0.7\npulse_ms = 100\n")
    run = tmp_path / "run"
    p = start_acquire(config, run)
    wait_for(run / "log.txt", "FIRE-SENT strike=2 ", p)
    time.sleep(0.03)  # OK FIRE is back within a millisecond; DONE comes 100 ms after it
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 130 and "interrupted" in err
    hammer = read_rows(run / "hammer.csv")
    assert [int(r["strike"]) for r in hammer] == [0, 1, 2]
    row = hammer[2]
    if row["status"] != "ok":  # (the DONE came before the signal: an ordinary strike)
        assert row["status"] == "interrupted" and "after OK FIRE, before DONE" in row["note"]
        assert row["seq"] == "3" and row["board_on_us"] != "" and row["board_off_us"] == ""
        assert float(row["host_time_s"]) > 0 and row["audio_time_s"] != ""

    p = start_acquire(config, run, "--resume")
    _, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert [int(r["strike"]) for r in read_rows(run / "hammer.csv")] == list(range(5))
    assert "recorded as interrupted" not in (run / "log.txt").read_text()
    reduce_bench_run(run)
    d = read_discharges(run).set_index("index")
    if row["status"] == "interrupted":
        # the recording stopped a few tens of ms after the strike: no verdict on its release
        assert math.isnan(d.loc[2, "duration_s"]) and not d.loc[2, "clogged"]
        assert "before the recording of session 0 stopped" in d.loc[2, "note"]
        assert math.isfinite(d.loc[2, "mass_g"])
