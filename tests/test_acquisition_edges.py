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


def _config(tmp_path, strikes=3, name="bench.toml", extra="", balance="", simulate=""):
    path = tmp_path / name
    path.write_text(f"[run]\nstrikes = {strikes}\n[balance]\nprotocol = \"and\"\n{balance}\n{GEOMETRY}{extra}\n"
                    f"[simulate]\nseed = 3\nstrike_period_s = 0.45\n{simulate}\n")
    return path


def _files(run):
    return {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}


@pytest.mark.parametrize("change, named", [
    (("obstacle_height_d = 3.0", "obstacle_height_d = 4.0"), "[geometry] obstacle_height_d was 3.0, now 4.0"),
    (("strike_period_s = 0.45", "strike_period_s = 0.5"), "[run] strike_period_s was 0.45, now 0.5"),
    (("protocol = \"and\"", "protocol = \"ohaus\""), "[balance] protocol was 'and', now 'ohaus'"),
])
def test_resume_with_a_config_that_changes_the_run_is_refused(tmp_path, capsys, change, named):
    """Issue 15.7: extending a run (more strikes) on its own config is a resume; with its geometry, its
    strike period or its balance changed it is one line naming the difference, exit 2, nothing written."""
    from hopperlab.cli import main

    run = tmp_path / "run"
    assert main(["bench", "acquire", "--config", str(_config(tmp_path)), "--simulate", "--out", str(run), "-q"]) == 0
    before = _files(run)
    other = _config(tmp_path, strikes=5, name="other.toml")
    other.write_text(other.read_text().replace(*change))
    assert main(["bench", "acquire", "--config", str(other), "--simulate", "--out", str(run), "-q", "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"hopperlab: error: {run}: {other} changes the run: {named}")
    assert _files(run) == before
    # the run's own config with more strikes extends it
    same = _config(tmp_path, strikes=5, name="more.toml")
    assert main(["bench", "acquire", "--config", str(same), "--simulate", "--out", str(run), "-q", "--resume"]) == 0
    meta = read_run_json(run)
    assert meta["status"] == "complete" and meta["strikes_planned"] == 5 and meta["sessions"] == 2
    assert [int(r["strike"]) for r in read_rows(run / "hammer.csv")] == list(range(5))


def test_a_complete_run_is_not_resumed_with_fewer_strikes_nor_an_unfinished_one_cut_short(tmp_path, capsys):
    """Issue 15.7: the report's case, a complete run of 3 resumed with `strikes = 2` and another geometry:
    refused (complete), nothing written; an unfinished run resumed with fewer strikes than it holds too."""
    import json

    from hopperlab.cli import main

    run = tmp_path / "run"
    assert main(["bench", "acquire", "--config", str(_config(tmp_path)), "--simulate", "--out", str(run), "-q"]) == 0
    before = _files(run)
    fewer = _config(tmp_path, strikes=2, name="fewer.toml")
    fewer.write_text(fewer.read_text().replace("obstacle_height_d = 3.0", "obstacle_height_d = 4.0"))
    assert main(["bench", "acquire", "--config", str(fewer), "--simulate", "--out", str(run), "-q", "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"hopperlab: error: {run}: the run is complete (3 strikes); nothing to resume"]
    assert _files(run) == before and read_run_json(run)["strikes_planned"] == 3
    meta = read_run_json(run)
    meta["status"] = "interrupted"  # as if its last session had been stopped before the final read
    (run / "run.json").write_text(json.dumps(meta))
    fewer.write_text(fewer.read_text().replace("obstacle_height_d = 4.0", "obstacle_height_d = 3.0"))
    assert main(["bench", "acquire", "--config", str(fewer), "--simulate", "--out", str(run), "-q", "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "[run] strikes = 2" in err[0] and "3 strikes are already recorded" in err[0]


def test_a_start_that_recorded_nothing_does_not_occupy_the_directory(tmp_path, capsys):
    """Issue 15.8: a start that stopped before its first strike and reading (no such sound card) leaves
    a directory a new start may use; a run that recorded a strike still refuses a new start."""
    from hopperlab.cli import main

    bad = _config(tmp_path, name="bad.toml", extra="[microphone]\ndevice = \"no such sound card\"\n",
                  balance=f"port = \"{tmp_path / 'ttyUSB-unplugged'}\"")
    bad.write_text(bad.read_text() + f"[hammer]\nport = \"{tmp_path / 'ttyACM-unplugged'}\"\n")
    run = tmp_path / "run"
    for _ in range(2):  # the second start meets the same fault, not "already holds a run"
        assert main(["bench", "acquire", "--config", str(bad), "--out", str(run), "-q"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("hopperlab: error: microphone: "), err
        assert read_run_json(run)["status"] == "stopped" and read_run_json(run)["sessions"] == 1
    good = _config(tmp_path)
    assert main(["bench", "acquire", "--config", str(good), "--simulate", "--out", str(run), "-q"]) == 0
    meta = read_run_json(run)
    assert meta["kind"] == "virtual-bench" and meta["status"] == "complete" and meta["sessions"] == 1
    assert [int(r["strike"]) for r in read_rows(run / "hammer.csv")] == [0, 1, 2]
    assert {r["session"] for r in read_rows(run / "clock.csv")} == {"0"}
    log = (run / "log.txt").read_text()
    assert log.count("the previous start recorded no strike and no reading (stopped: microphone: ") == 2

    # A run that recorded strikes before it stopped (the hammer's port gone for good) holds a run.
    faults = "[[simulate.faults]]\ndevice = \"hammer\"\nkind = \"vanish\"\nat_strike = 1\nduration_s = -1\n"
    stopped = _config(tmp_path, name="stopped.toml", simulate=faults)
    other = tmp_path / "other"
    assert main(["bench", "acquire", "--config", str(stopped), "--simulate", "--out", str(other), "-q"]) == 2
    capsys.readouterr()
    assert read_run_json(other)["status"] == "stopped" and read_rows(other / "hammer.csv")
    assert main(["bench", "acquire", "--config", str(good), "--simulate", "--out", str(other), "-q"]) == 2
    assert "already holds a run; use --resume" in capsys.readouterr().err


def test_a_port_lost_for_good_during_a_fire_keeps_the_strike(tmp_path, monkeypatch, capsys):
    """The hammer's port vanishes for good while strike 1's FIRE waits for its reply (the board has
    fired): the run stops saved, and strike 1 is in hammer.csv as ``interrupted`` (the audio decides
    whether it rang), not left to a ``--resume`` that may never come. A resume then continues after it."""
    import threading

    from hopperlab.acquisition.virtual_bench import VirtualBench
    from hopperlab.cli import main

    fire = VirtualBench._on_fire

    def fire_then_vanish(self, seq, pulse_ms, host_time):
        fire(self, seq, pulse_ms, host_time)
        if self._fires == 2:  # strike 1: gone before its DONE (20 ms), never back
            threading.Timer(0.002, self.hammer_dev.unplug).start()

    monkeypatch.setattr(VirtualBench, "_on_fire", fire_then_vanish)
    run = tmp_path / "run"
    config = _config(tmp_path, name="lost.toml", extra="[retry]\nreopen_timeout_s = 0.5\n")
    assert main(["bench", "acquire", "--config", str(config), "--simulate", "--out", str(run), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "port gone and not back" in err[0] and "--resume" in err[0], err
    assert read_run_json(run)["status"] == "stopped"
    hammer = read_rows(run / "hammer.csv")
    assert [(int(r["strike"]), r["status"]) for r in hammer] == [(0, "ok"), (1, "interrupted")]
    assert "port lost after" in hammer[1]["note"] and float(hammer[1]["host_time_s"]) > float(hammer[0]["host_time_s"])
    if "after OK FIRE, before DONE" in hammer[1]["note"]:  # the acknowledgement was read before the port went
        assert hammer[1]["seq"] == "2" and hammer[1]["board_on_us"] != ""

    monkeypatch.setattr(VirtualBench, "_on_fire", fire)
    assert main(["bench", "acquire", "--config", str(config), "--simulate", "--out", str(run), "--resume", "-q"]) == 0
    assert [int(r["strike"]) for r in read_rows(run / "hammer.csv")] == [0, 1, 2]
    assert "recorded as interrupted" not in (run / "log.txt").read_text()


def _dead_balance(kind, strikes, balance, period=0.45):
    from hopperlab.acquisition.config import parse_config

    return parse_config({
        "run": {"strikes": strikes}, "balance": {"protocol": "mt-sics", **balance},
        "geometry": {"outlet_d": 3.2, "obstacle": "rod", "obstacle_diameter_d": 0.5, "obstacle_height_d": 10.0},
        "simulate": {"seed": 11, "strike_period_s": period,
                     "faults": [{"device": "balance", "kind": kind, "at_strike": 2, "count": 100_000}]},
    }, "dead.toml")


def test_a_balance_garbled_for_good_stops_the_run_saved_with_one_line(tmp_path, capsys):
    """Issue 15.4: garbage on every reading from strike 2 on: after [balance] max_failed_in_row (3 here)
    failed readings the run stops, saved, with one line naming --resume; the log says how many readings
    failed and writes the repeated garbage line once (then counts it); --resume continues the run."""
    from hopperlab.acquisition.virtual_bench import run_virtual_bench
    from hopperlab.cli import main

    config = tmp_path / "dead.toml"
    config.write_text(f"[run]\nstrikes = 8\n[balance]\nprotocol = \"mt-sics\"\nmax_failed_in_row = 3\n{GEOMETRY}"
                      "[simulate]\nseed = 11\nstrike_period_s = 0.45\n[[simulate.faults]]\ndevice = \"balance\"\n"
                      "kind = \"garbage\"\nat_strike = 2\ncount = 100000\n")
    run = tmp_path / "run"
    assert main(["bench", "acquire", "--config", str(config), "--simulate", "--out", str(run), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["hopperlab: error: balance: 3 readings in a row failed ([balance] max_failed_in_row = 3): no "
                   "answer or garbage, check its cable and settings; the run is saved, continue it with --resume"]
    meta = read_run_json(run)
    assert meta["status"] == "stopped" and "3 readings in a row failed" in meta["stop_reason"]
    balance = read_rows(run / "balance.csv")
    failed = [r["status"] == "failed" for r in balance]
    # The time-compressed bench's first reading may miss its strike's 0.12 s lead on a loaded machine
    # (seen once in CI, session 21): the run then stops at the same place, one more reading failed.
    assert failed[1:] == [False, True, True, True]
    assert [int(r["strike"]) for r in read_rows(run / "hammer.csv")] == [0, 1, 2, 3]  # stopped before strike 4
    log = (run / "log.txt").read_text()
    n = sum(failed)
    assert f"summary: 4 strike(s) this session; balance readings failed: {n} of 5 this session, {n} of 5 in the run" in log
    garbage = [line for line in log.splitlines() if ": garbage '" in line and "balance: balance " in line]
    # written once, once more at 10 repeats, and its total at the end (it came back ~10 times a reading)
    assert len(garbage) <= 4 and garbage[-1].endswith(" times in all)"), garbage
    assert int(garbage[-1].rsplit("(seen ", 1)[1].split()[0]) >= 10

    # the balance mended: --resume finishes the run, the summary counting the run's failures
    run_virtual_bench(config, run, resume=True, faults=[])
    meta = read_run_json(run)
    assert meta["status"] == "complete" and meta["sessions"] == 2
    assert [int(r["strike"]) for r in read_rows(run / "hammer.csv")] == list(range(8))
    assert f"balance readings failed: 0 of 6 this session, {n} of 11 in the run" in (run / "log.txt").read_text()


def test_a_balance_failing_for_a_share_of_the_session_stops_it(tmp_path):
    """Issue 15.4: with the in-a-row rule off, the share rule stops a balance silent from strike 2 at
    the tenth reading (8 of 10 failed > 0.2). On a machine loaded past its cores the two healthy
    readings may time out too (the virtual balance answers within 0.1 s of a time-compressed
    strike period): then 9 or 10 of 10, and the rule still stops at the tenth."""
    from hopperlab.acquisition.virtual_bench import run_virtual_bench
    from hopperlab.errors import DeviceError

    config = _dead_balance("silence", 15, {"max_failed_in_row": 0})
    with pytest.raises(DeviceError, match=r"(8|9|10) of this session's 10 readings failed \(\[balance\] "
                                          r"max_failed_share = 0.2\).*continue it with --resume"):
        run_virtual_bench(config, tmp_path / "run")
    assert len(read_rows(tmp_path / "run" / "balance.csv")) == 10


def test_a_dead_balance_does_not_push_strikes_late(tmp_path):
    """Issue 15.5: the balance silent from strike 2 on, both stop rules off: every pre-strike reading
    gives up by its strike's time, so the strikes keep the configured period (they were ~30% late)."""
    import numpy as np

    from hopperlab.acquisition.virtual_bench import run_virtual_bench

    period = 0.45
    config = _dead_balance("silence", 8, {"max_failed_in_row": 0, "max_failed_share": 1.0}, period)
    run = run_virtual_bench(config, tmp_path / "run").run_dir
    assert read_run_json(run)["status"] == "complete"
    pre = [r for r in read_rows(run / "balance.csv") if r["purpose"] == "pre-strike"]
    assert [r["status"] for r in pre] == ["ok", "ok"] + ["failed"] * 6
    t = np.array([float(r["host_time_s"]) for r in read_rows(run / "hammer.csv")])
    spacing = np.diff(t)
    # before the fix every strike after a silent reading was late: 0.59 s (silence) against 0.45 s (ok).
    # A loaded machine may delay one strike; the systematic lateness shows in the median and in the count.
    assert abs(np.median(spacing) - period) < 0.1 * period, spacing
    assert np.sum(np.abs(spacing - period) > 0.2 * period) <= 1, spacing
    assert "balance readings failed: 7 of 9 this session" in (run / "log.txt").read_text()


def test_a_balance_only_run_without_a_microphone(tmp_path, capsys):
    """Issue 15.6: `[microphone] device = "none"`: the run records hammer and balance only (no audio, no
    clock rows); `bench analyze` says it is balance-only and gives the masses, matching the virtual
    hopper's truth to the balance resolution, and τ = 0 exactly for the strikes that released nothing."""
    from hopperlab.cli import main
    from hopperlab.rundir.benchlogs import segment_paths

    config = tmp_path / "bench.toml"
    config.write_text("[run]\nstrikes = 8\n[balance]\nprotocol = \"ohaus\"\n[microphone]\ndevice = \"none\"\n"
                      "[geometry]\noutlet_d = 3.2\nobstacle = \"rod\"\nobstacle_diameter_d = 0.5\nobstacle_height_d = 10.0\n"
                      "[simulate]\nseed = 7\nstrike_period_s = 0.45\np_break = 0.6\n")
    run = tmp_path / "run"
    assert main(["bench", "acquire", "--config", str(config), "--simulate", "--out", str(run), "-q"]) == 0
    assert read_run_json(run)["status"] == "complete" and "audio_sessions" not in read_run_json(run)
    assert segment_paths(run / "audio") == [] and read_rows(run / "clock.csv") == []
    hammer = read_rows(run / "hammer.csv")
    assert len(hammer) == 8 and all(r["audio_time_s"] == "" for r in hammer)
    assert "a balance-only run" in (run / "log.txt").read_text()
    capsys.readouterr()

    assert main(["bench", "analyze", str(run)]) == 0
    report = capsys.readouterr().out
    assert report.startswith("balance-only run ([microphone] device = \"none\"): balance times and masses only")
    d = read_discharges(run)
    truth = read_rows(run / "virtual_truth.csv")
    assert list(d["index"]) == [int(t["strike"]) for t in truth] == list(range(8))
    t0 = float(hammer[0]["host_time_s"])
    assert d["start_s"].tolist() == pytest.approx([float(r["host_time_s"]) - t0 for r in hammer])
    failed = [t["flowing"] == "false" for t in truth]
    assert 0 < sum(failed) < 8  # both kinds of strike were seen
    checked = 0
    for row, t, no_flow in zip(d.itertuples(), truth, failed):
        assert "balance-only run" in row.note
        if "reading failed" in row.note:
            # on a machine loaded past its cores a reading of the time-compressed bench can miss its
            # strike's deadline: its mass is then unknown (NaN, said in the note), never a wrong number
            assert math.isnan(row.mass_g), row
        elif "unstable" not in row.note:
            assert abs(row.mass_g - float(t["mass_g"])) <= 0.01 + 1e-9, (row.index, row.mass_g, t["mass_g"])
            checked += 1
        if no_flow and "reading failed" not in row.note:
            assert row.duration_s == 0, row
        elif float(t["mass_g"]) > 0.06:
            assert math.isnan(row.duration_s), row
    assert checked >= 5, d["note"].tolist()


@pytest.mark.slow
def test_bench_devices_lists_the_ports_with_what_answers(tmp_path, capsys):
    """Issue 15.6: `hopperlab bench devices` says what each serial port is (virtual hammer and balance on
    ptys, and a port where nothing answers) and lists the audio inputs; it fires and writes nothing."""
    import os

    from hopperlab.acquisition.virtual.balance import VirtualBalance
    from hopperlab.acquisition.virtual.hammer import VirtualHammer
    from hopperlab.acquisition.virtual.ptydevice import PtyDevice
    from hopperlab.cli import main

    with VirtualHammer(boot_delay_s=0.02) as hammer, VirtualBalance("ohaus", lambda: (12.5, True)) as balance, \
            PtyDevice("silent").start() as silent:
        before = os.listdir(tmp_path)
        assert main(["bench", "devices", "--no-scan", "--port", hammer.port, "--port", balance.port,
                     "--port", silent.port]) == 0
        assert hammer.fires == 0 and os.listdir(tmp_path) == before
        ports = (hammer.port, balance.port, silent.port)
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "Serial ports:"
    assert out[1:4] == [f"  {ports[0]}: hopperlab board: PONG hopperlab-hammer 1",
                        f"  {ports[1]}: ohaus balance: 12.5 g (stable)",
                        f"  {ports[2]}: no hopperlab device answered"]
    assert out[4] == "Audio inputs:" and any(line.startswith("Cameras: ") for line in out)
    assert "[microphone] device" in out[-1] and '"none": a balance-only run' in out[-1]


def test_bench_check_of_a_balance_only_config_skips_the_microphone():
    """Issue 15.6: `bench check` on a `[microphone] device = "none"` config checks hammer and balance and
    says the run is balance-only, without opening any audio input."""
    from hopperlab.acquisition.config import parse_config
    from hopperlab.acquisition.setupcli import check_bench
    from hopperlab.acquisition.virtual.balance import VirtualBalance
    from hopperlab.acquisition.virtual.hammer import VirtualHammer

    with VirtualHammer(boot_delay_s=0.02) as hammer, VirtualBalance("mt-sics", lambda: (250.0, True)) as balance:
        config = parse_config({"run": {"strikes": 3}, "hammer": {"port": hammer.port},
                               "balance": {"port": balance.port, "protocol": "mt-sics", "stable_timeout_s": 0.5,
                                           "read_lead_s": 1.0},
                               "microphone": {"device": "None"}, "geometry": {"outlet_d": 3.2, "obstacle": "none"}}, "bench.toml")
        assert config.microphone["device"] == "none"
        results = check_bench(config, seconds=0.2)
    by = {r.device: r for r in results}
    assert all(r.ok for r in results), [r.text for r in results]
    assert by["microphone"].where == "none" and "balance-only run, no audio" in by["microphone"].text
