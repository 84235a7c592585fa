"""The shared progress helper: plain lines off a terminal (with done/total, elapsed, ETA), a bar on one."""

import io
import os
import pty
import re
import select
import time

from hopperlab.progress import PlainProgress, format_duration, progress, track


class FakeClock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def _lines(stream):
    return [ln for ln in stream.getvalue().splitlines() if ln]


def test_format_duration():
    assert [format_duration(s) for s in (0, 59.4, 61, 3599.6, 3661)] == ["0:00", "0:59", "1:01", "1:00:00", "1:01:01"]
    assert format_duration(None) == format_duration(float("inf")) == format_duration(-1) == "?"


def test_plain_lines_carry_done_total_elapsed_and_eta():
    clock, out = FakeClock(), io.StringIO()
    bar = PlainProgress(10, desc="virtual bench", unit="run", file=out, interval_s=10, heartbeat=False, clock=clock)
    clock.t += 4
    bar.update(2)  # 4 s after the start: quieter than the interval, no line yet
    assert _lines(out) == []
    clock.t += 46
    bar.update(3)  # 5 of 10 in 50 s: 50 s to go
    assert _lines(out) == ["hopperlab: virtual bench 5/10 runs (50%), elapsed 0:50, ETA 0:50"]
    clock.t += 25
    bar.tick()  # no progress for 25 s (a long step): the heartbeat still says where it is
    assert _lines(out)[-1] == "hopperlab: virtual bench 5/10 runs (50%), elapsed 1:15, ETA 1:15"
    clock.t += 5
    bar.tick()  # 5 s after the last line: nothing
    assert len(_lines(out)) == 2
    bar.update(5)
    bar.close()
    assert _lines(out)[-1] == "hopperlab: virtual bench 10/10 runs (100%), elapsed 1:20, ETA 0:00"
    bar.close()
    assert len(_lines(out)) == 3


def test_resumed_work_counts_only_what_this_session_did():
    clock, out = FakeClock(), io.StringIO()
    bar = PlainProgress(10, desc="strikes", unit="strike", initial=4, file=out, interval_s=10, heartbeat=False,
                        clock=clock)
    clock.t += 30
    bar.update(3)  # 3 strikes in 30 s, 3 left
    assert bar.eta_s() == 30.0
    assert _lines(out) == ["hopperlab: strikes 7/10 strikes (70%), elapsed 0:30, ETA 0:30"]


def test_unknown_total_and_scaled_counts():
    clock, out = FakeClock(), io.StringIO()
    bar = PlainProgress(None, desc="audio", unit="frame", unit_scale=True, file=out, interval_s=1, heartbeat=False,
                        clock=clock)
    clock.t += 2
    bar.update(2_500_000)
    bar.set_postfix(segment=3)
    bar.close()
    assert _lines(out) == ["hopperlab: audio 2.5M frames, elapsed 0:02",
                           "hopperlab: audio 2.5M frames, elapsed 0:02, segment=3"]


def test_quick_work_stays_silent():
    out = io.StringIO()
    with PlainProgress(3, desc="x", file=out, interval_s=10) as bar:
        bar.update(3)
    assert out.getvalue() == ""


def test_heartbeat_thread_prints_while_nothing_finishes():
    out = io.StringIO()
    bar = PlainProgress(2, desc="twin", unit="discharge", file=out, interval_s=0.2)
    deadline = time.monotonic() + 20
    while bar.lines < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    bar.close()
    lines = _lines(out)
    assert len(lines) >= 3  # two heartbeats and the last line
    assert all(re.fullmatch(r"hopperlab: twin 0/2 discharges \(0%\), elapsed \d:\d\d, ETA \?", ln) for ln in lines)


def test_the_environment_sets_the_longest_silence(monkeypatch):
    """$HOPPERLAB_PROGRESS_S: lines every 0.2 s of a 0.5 s job that the default 10 s keeps silent;
    a value that is not a positive number of seconds is refused, naming it."""
    import pytest
    from hypothesis import given, strategies as st

    from hopperlab.errors import InputError
    from hopperlab.progress import INTERVAL_S, default_interval_s

    monkeypatch.delenv("HOPPERLAB_PROGRESS_S", raising=False)
    assert default_interval_s() == INTERVAL_S == 10.0
    monkeypatch.setenv("HOPPERLAB_PROGRESS_S", "0.2")
    out = io.StringIO()
    bar = PlainProgress(2, desc="twin", unit="discharge", file=out)
    assert bar.interval_s == 0.2
    time.sleep(0.5)
    bar.close()
    assert len(_lines(out)) >= 2

    @given(st.one_of(st.sampled_from(["0", "-1", "nan", "inf", "ten", "1e400", "-0"]),
                     st.floats(max_value=0).map(repr)))
    def refused(text):
        monkeypatch.setenv("HOPPERLAB_PROGRESS_S", text)
        with pytest.raises(InputError, match="HOPPERLAB_PROGRESS_S=.*not a positive number of seconds"):
            default_interval_s()

    refused()


def test_progress_picks_plain_lines_off_a_terminal_and_a_bar_on_one():
    out = io.StringIO()
    assert isinstance(progress(5, desc="a", file=out), PlainProgress)
    quiet = progress(5, desc="a", file=out, enabled=False)
    quiet.update(5)
    quiet.close()
    assert out.getvalue() == ""

    master, slave = pty.openpty()
    try:
        with os.fdopen(slave, "w", closefd=False) as tty_file:
            bar = progress(4, desc="images", unit="img", file=tty_file)
            assert not isinstance(bar, PlainProgress)
            for _ in range(4):
                bar.update(1)
            bar.close()
            tty_file.flush()
        drawn = b""
        while select.select([master], [], [], 0.5)[0]:  # everything the bar wrote, however it was chunked
            drawn += os.read(master, 65536)
        drawn = drawn.decode()
    finally:
        os.close(master)
        os.close(slave)
    assert "\r" in drawn and "images" in drawn and "4/4" in drawn


def test_track_iterates_everything_and_reports_the_total():
    out = io.StringIO()
    seen = []
    for item in track(["a", "b", "c"], desc="hclog", unit="img", file=out, interval_s=0.0):
        seen.append(item)
    assert seen == ["a", "b", "c"]
    assert _lines(out)[-1].startswith("hopperlab: hclog 3/3 imgs (100%)")


def test_a_command_refuses_a_bad_interval_before_writing(tmp_path, monkeypatch, cli):
    monkeypatch.setenv("HOPPERLAB_PROGRESS_S", "soon")
    done = cli("demo", "--out", tmp_path / "run")
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [
        "hopperlab: error: HOPPERLAB_PROGRESS_S='soon': not a positive number of seconds"]
    assert not (tmp_path / "run").exists()
