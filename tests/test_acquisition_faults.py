"""Device faults injected into the virtual bench, each with its expected outcome in the run directory."""

import pytest

from hopperlab.acquisition.config import parse_config
from hopperlab.acquisition.virtual_bench import run_virtual_bench
from hopperlab.audio.bench_run import reduce_bench_run
from hopperlab.audio.reader import probe_all
from hopperlab.cli import main
from hopperlab.errors import DeviceError
from hopperlab.rundir.benchlogs import read_rows, segment_paths
from hopperlab.rundir.discharges import read_discharges
from hopperlab.rundir.meta import read_run_json


def config(strikes, faults=(), protocol="mt-sics", refill=None):
    # a rod far above the outlet: flows of ~0.1 s, settled by each pre-strike read 0.2 s after the
    # strike before; the read starts 0.45 s before its strike: room for a retry after a lost reply
    # (0.1 s silence, 0.05 s back-off, a stable read within 0.1 s) on a loaded machine too (0.25 s
    # once left too little in CI); it gives up at the strike
    return parse_config({
        "run": {"strikes": strikes},
        "refill": refill or {},
        "balance": {"protocol": protocol},
        "geometry": {"outlet_d": 3.2, "obstacle": "rod", "obstacle_diameter_d": 0.5, "obstacle_height_d": 10.0},
        "simulate": {"seed": 11, "strike_period_s": 0.65, "read_lead_s": 0.45, "faults": list(faults)},
    }, "faults.toml")


def by_strike(rows, purpose=None):
    return {int(r["strike"]): r for r in rows if purpose is None or r["purpose"] == purpose}


def test_recoverable_faults_are_retried_logged_and_marked(tmp_path):
    faults = [
        {"device": "balance", "kind": "silence", "at_strike": 1},
        {"device": "balance", "kind": "garbage", "at_strike": 2},
        {"device": "hammer", "kind": "no-ack", "at_strike": 3},
        {"device": "hammer", "kind": "drop-reply", "at_strike": 4},
        {"device": "hammer", "kind": "cooldown", "at_strike": 5},
        {"device": "hammer", "kind": "busy", "at_strike": 6},
        {"device": "hammer", "kind": "nak", "at_strike": 7},
        {"device": "balance", "kind": "error", "at_strike": 8},
        {"device": "hammer", "kind": "brownout", "at_strike": 8},
        {"device": "balance", "kind": "unstable", "at_strike": 9, "count": 60},
    ]
    res = run_virtual_bench(config(10, faults, protocol="and"), tmp_path / "run")
    run = res.run_dir
    assert len(res.faults_fired) == len(faults)
    assert read_run_json(run)["status"] == "complete"
    hammer = by_strike(read_rows(run / "hammer.csv"))
    pre = by_strike(read_rows(run / "balance.csv"), "pre-strike")
    assert sorted(hammer) == list(range(10))
    # balance: silence retried with back-off to a good stable reading
    assert pre[1]["status"] == "retried" and pre[1]["stable"] == "true" and pre[1]["mass_g"] != ""
    # garbage and a transmission error: the driver asked again at once; its warning is in the log
    for k in (2, 8):
        assert pre[k]["stable"] == "true" and pre[k]["mass_g"] != ""
    # the unstable balance: the last unstable reading is kept, marked
    assert pre[9]["status"] == "unstable" and pre[9]["stable"] == "false" and pre[9]["mass_g"] != ""
    # hammer: a lost FIRE line (no pulse, STATUS says so) is fired again
    assert hammer[3]["status"] == "retried" and int(hammer[3]["attempts"]) == 2
    # lost replies of a pulse that happened: counted once, marked unconfirmed, never fired twice
    assert hammer[4]["status"] == "unconfirmed" and hammer[4]["board_on_us"] == ""
    # the coil's inrush reset the board after OK FIRE: the pulse happened, written once
    assert hammer[8]["status"] == "unconfirmed" and hammer[8]["seq"] != ""
    assert len(res.truth) == 10  # the model saw exactly one pulse per strike
    for k in (5, 6, 7):  # COOLDOWN, BUSY, ERR SYNTAX: waited / backed off, then fired
        assert hammer[k]["status"] == "retried" and int(hammer[k]["attempts"]) >= 2, k
    assert all(hammer[k]["status"] == "ok" for k in (0, 1, 2, 9))
    log = (run / "log.txt").read_text()
    assert "COOLDOWN on strike 5" in log and "BUSY on strike 6" in log and "no ACK" in log
    assert "balance: pre-strike read for strike 1: failed" not in log and "garbage" in log

    summary = reduce_bench_run(run)
    d = read_discharges(run).set_index("index")
    assert summary["n_strikes"] == 10
    assert "strike unconfirmed" in d.loc[4, "note"]
    assert "end reading unstable" in d.loc[8, "note"] and "baseline reading unstable" in d.loc[9, "note"]


def test_balance_silent_for_good_marks_the_rows_and_the_run_goes_on(tmp_path):
    faults = [{"device": "balance", "kind": "silence", "at_strike": 1, "count": 100_000}]
    run = run_virtual_bench(config(3, faults), tmp_path / "run").run_dir
    assert read_run_json(run)["status"] == "complete"
    assert sorted(by_strike(read_rows(run / "hammer.csv"))) == [0, 1, 2]
    balance = read_rows(run / "balance.csv")
    assert [(r["purpose"], r["status"]) for r in balance] == [
        ("pre-strike", "ok"), ("pre-strike", "failed"), ("pre-strike", "failed"), ("final", "failed")]
    assert all(r["mass_g"] == "" for r in balance[1:])
    reduce_bench_run(run)
    d = read_discharges(run)
    assert d["mass_g"].isna().all() and "end reading failed" in d.loc[0, "note"]


def test_ports_that_vanish_and_come_back(tmp_path):
    faults = [{"device": "balance", "kind": "vanish", "at_strike": 1, "duration_s": 0.4},
              {"device": "hammer", "kind": "vanish", "at_strike": 3, "duration_s": 0.3}]
    # with a column rule too: refill once 0.5 g has left the column (tracked from the balance)
    res = run_virtual_bench(config(5, faults, refill={"column_mass_g": 10, "refill_below_g": 9.5}),
                            tmp_path / "run")
    run = res.run_dir
    assert read_run_json(run)["status"] == "complete"
    hammer = by_strike(read_rows(run / "hammer.csv"))
    assert sorted(hammer) == list(range(5))
    balance = read_rows(run / "balance.csv")
    first_refill = next(int(r["strike"]) for r in balance if r["purpose"] == "refill")
    due = next(int(r["strike"]) for r in balance if r["purpose"] == "pre-strike" and r["mass_g"]
               and float(r["mass_g"]) > 0.5)
    assert first_refill == due
    assert "column down to" in (run / "log.txt").read_text()
    assert hammer[3]["seq"] == "1"  # the board rebooted when it was plugged back
    pre = by_strike(read_rows(run / "balance.csv"), "pre-strike")
    # the read during the outage waits for the port, within the strike's grace time
    assert pre[1]["status"] in ("ok", "retried", "failed")
    assert all(pre[k]["status"] == "ok" and pre[k]["mass_g"] != "" for k in (2, 3, 4))
    log = (run / "log.txt").read_text()
    assert "balance: " in log and "reopening" in log and "hammer: port lost, reopening" in log
    assert len(res.truth) == 5
    # audio kept recording through the faults: one contiguous segment covering the run
    (info,) = probe_all(segment_paths(run / "audio"))
    clock = read_rows(run / "clock.csv")
    assert info.frames >= int(clock[-1]["frame"]) - 2 * 256


@pytest.mark.parametrize("device", ["hammer", "balance"])
def test_port_gone_for_good_stops_the_run_with_everything_saved(tmp_path, device):
    faults = [{"device": device, "kind": "vanish", "at_strike": 2, "duration_s": -1}]
    with pytest.raises(DeviceError, match=rf"{device}: port gone and not back.*continue it with --resume"):
        run_virtual_bench(config(5, faults), tmp_path / "run")
    run = tmp_path / "run"
    meta = read_run_json(run)
    assert meta["status"] == "stopped" and device in meta["stop_reason"]
    assert sorted(by_strike(read_rows(run / "hammer.csv"))) == [0, 1]
    assert "run stopped" in (run / "log.txt").read_text()
    assert probe_all(segment_paths(run / "audio"))[0].frames > 0


def test_unrecoverable_fault_exits_2_with_one_line(tmp_path, capsys):
    cfg = tmp_path / "bench.toml"
    cfg.write_text("""
[run]
strikes = 4
[balance]
protocol = "ohaus"
[geometry]
outlet_d = 3.2
obstacle = "none"
[simulate]
strike_period_s = 0.4
[[simulate.faults]]
device = "hammer"
kind = "vanish"
at_strike = 1
duration_s = -1
""")
    assert main(["bench", "acquire", "--config", str(cfg), "--simulate", "--out", str(tmp_path / "run"), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hopperlab: error: hammer: port gone and not back")


def test_real_bench_without_its_devices_exits_2(tmp_path, capsys):
    """`hopperlab bench acquire --config bench.toml --out RUN` where no device is plugged in."""
    cfg = tmp_path / "bench.toml"
    cfg.write_text(f"""
[run]
strikes = 3
[hammer]
port = "{tmp_path / 'ttyACM-unplugged'}"
[balance]
port = "{tmp_path / 'ttyUSB-unplugged'}"
protocol = "mt-sics"
[microphone]
device = "no such sound card"
[geometry]
outlet_d = 3.2
obstacle = "none"
""")
    assert main(["bench", "acquire", "--config", str(cfg), "--out", str(tmp_path / "run"), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hopperlab: error: microphone: ")
    assert read_run_json(tmp_path / "run")["status"] == "stopped"
