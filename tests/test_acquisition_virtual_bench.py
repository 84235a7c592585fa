"""End to end: `hopperlab bench acquire --simulate` (real drivers on virtual pty devices + hopper model)
-> `hopperlab bench analyze` -> the discharges match the model's ground truth."""

import json
import math
from pathlib import Path

import pytest

from hopperlab.audio.detect import HEARD_FLOW_S
from hopperlab.cli import main
from hopperlab.rundir.benchlogs import read_rows
from hopperlab.rundir.discharges import read_discharges
from hopperlab.rundir.meta import read_run_json

SAMPLE = Path(__file__).resolve().parents[1] / "data_samples" / "bench.toml"


@pytest.fixture(scope="module")
def sample_run(tmp_path_factory):
    """The README's commands on the sample config: 30 strikes, 2 refills (every 12 strikes)."""
    run = tmp_path_factory.mktemp("bench") / "run"
    assert main(["bench", "acquire", "--config", str(SAMPLE), "--simulate", "--out", str(run), "-q"]) == 0
    return run


@pytest.mark.slow
def test_run_directory_follows_the_contract(sample_run):
    meta = read_run_json(sample_run)
    assert meta["kind"] == "virtual-bench" and meta["status"] == "complete"
    assert meta["geometry"]["obstacle_height_d"] == 2.5 and meta["bench"]["rod_material"] == "glass"
    hammer = read_rows(sample_run / "hammer.csv")
    assert [int(r["strike"]) for r in hammer] == list(range(30))
    assert all(r["status"] == "ok" for r in hammer)
    assert list(hammer[0])[:7] == ["seq", "host_time_s", "audio_time_s", "pulse_ms", "board_on_us",
                                   "board_off_us", "status"]
    balance = read_rows(sample_run / "balance.csv")
    purposes = [(int(r["strike"]), r["purpose"]) for r in balance]
    assert [p for p in purposes if p[1] == "pre-strike"] == [(k, "pre-strike") for k in range(30)]
    assert [p for p in purposes if p[1] == "refill"] == [(12, "refill"), (24, "refill")]
    assert purposes[-1] == (30, "final")
    clock = read_rows(sample_run / "clock.csv")
    frames = [int(r["frame"]) for r in clock]
    hosts = [float(r["host_time_s"]) for r in clock]
    assert frames == sorted(frames) and max(b - a for a, b in zip(hosts, hosts[1:])) <= 1.0
    assert (sample_run / "audio").glob("*.wav")
    log = (sample_run / "log.txt").read_text()
    assert "refill: pausing before strike 12" in log and "run complete" in log


def test_discharges_match_the_ground_truth(sample_run, capsys):
    assert main(["bench", "analyze", str(sample_run)]) == 0
    report = capsys.readouterr().out
    assert "strikes: 30 of 30 planned" in report and "clock check" in report
    d = read_discharges(sample_run)
    truth = read_rows(sample_run / "virtual_truth.csv")
    assert list(d["index"]) == list(range(30)) == [int(t["strike"]) for t in truth]  # every strike accounted for
    resolution = 0.01
    balance = read_rows(sample_run / "balance.csv")
    reads = {}  # strike -> host times of the readings that precede it (refill last)
    for r in balance:
        reads.setdefault(int(r["strike"]), []).append((r["purpose"], float(r["host_time_s"])))
    landed = 0.02 + 0.04 + 0.005  # fall + settle (+ a margin): a flow's grains are at rest this long after it ends
    checked_mass = unheard = failed = 0
    # A flow starting under the strike's ring is judged on what follows the ring: shorter ones than
    # HEARD_FLOW_S may go unheard (measured, decision 0032).
    resolvable_s = HEARD_FLOW_S
    for k, (row, t) in enumerate(zip(d.itertuples(), truth)):
        tau = float(t["duration_s"])
        if math.isnan(row.duration_s):  # the balance saw it, the audio could not resolve it
            assert tau < resolvable_s and "audio heard no flow" in row.note, (k, tau, row.note)
            unheard += 1
        else:
            assert abs(row.duration_s - tau) <= 0.05, (k, row.duration_s, tau)
        if t["flowing"] == "true":
            assert row.clogged == (t["clogged"] == "true"), k
        # m_i is exact to the balance resolution when both bracketing reads saw settled grains
        base_t = reads[k][-1][1]
        end_t = [h for p, h in reads[k + 1] if p != "refill"][-1]
        settled = all(truth[j]["flowing"] == "false" or float(truth[j]["flow_end_s"]) + landed < when
                      for j, when in ((k - 1, base_t), (k, end_t)) if j >= 0)
        # ... as the balance itself says: a reading it marks unstable (its host time is taken when the
        # reply arrives, late on a loaded machine) saw grains still landing
        if "reading failed" in row.note:
            # a reading can fail on a loaded machine (the reply comes too late, docs/bench.md): then the
            # mass is blank, never a number made from the other reading
            assert math.isnan(row.mass_g) and math.isnan(row.grains), (k, row.mass_g, row.note)
            failed += 1
        elif settled and "unstable" not in row.note:
            assert abs(row.mass_g - float(t["mass_g"])) <= resolution + 1e-9, (k, row.mass_g, t["mass_g"])
            assert row.grains == pytest.approx(row.mass_g / 0.02045307717180855)
            checked_mass += 1
    assert checked_mass >= 20 and failed <= 3
    assert unheard <= 5 and summary_unheard(sample_run) == unheard
    summary = json.loads((sample_run / "analysis.json").read_text())
    assert summary["n_strikes"] == 30 and summary["clock"]["n_transients"] >= 15
    assert abs(summary["clock"]["offset_s"]) < 0.005  # the serial strike times land on the audible rings


def summary_unheard(run):
    return json.loads((run / "analysis.json").read_text())["n_unheard_flows"]


def test_analyze_json_output(sample_run, capsys):
    assert main(["bench", "analyze", str(sample_run), "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_strikes"] == 30 and len(out["discharges"]) == 30
    assert out["params"]["detect"]["attach_s"] > 0


def test_run_virtual_bench_from_python_and_clock_offset(tmp_path):
    """The demo's entry point, with a known audio/serial offset that the clock check must report."""
    from hopperlab.acquisition.virtual_bench import run_virtual_bench
    from hopperlab.audio.bench_run import reduce_bench_run

    res = run_virtual_bench(str(SAMPLE), tmp_path / "h4", obstacle_height_d=4.0, strikes=8, seed=7,
                            simulate={"clock_offset_s": 0.03, "p_break": 0.5})
    assert read_run_json(res.run_dir)["geometry"]["obstacle_height_d"] == 4.0
    assert len(res.truth) == 8
    summary = reduce_bench_run(res.run_dir)
    assert summary["clock"]["offset_s"] == pytest.approx(0.03, abs=0.003)


def test_existing_run_is_not_overwritten(sample_run, capsys):
    assert main(["bench", "acquire", "--config", str(SAMPLE), "--simulate", "--out", str(sample_run), "-q"]) == 2
    assert "already holds a run; use --resume" in capsys.readouterr().err
    assert main(["bench", "acquire", "--config", str(SAMPLE), "--simulate", "--out", str(sample_run), "--resume",
                 "-q"]) == 2
    assert "the run is complete (30 strikes); nothing to resume" in capsys.readouterr().err


def test_analyze_bad_run_directories(tmp_path, capsys):
    assert main(["bench", "analyze", str(tmp_path / "missing")]) == 2
    assert "no such run directory" in capsys.readouterr().err
    from hopperlab.rundir.meta import new_run_meta, write_run_json

    run = tmp_path / "empty"
    run.mkdir()
    write_run_json(run, new_run_meta("bench", {"outlet_d": 3.2, "obstacle": "none"}, {"diameter_mm": 2.5}))
    assert main(["bench", "analyze", str(run)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "hammer.csv: no such file" in err[0]
    assert not (run / "discharges.csv").exists()


def _record_a_late_strike(latency_s, late):
    """The virtual bench's hopper on its microphone; one strike at host time T that the model hears of
    only when ``late(mic, T)`` returns (the virtual hammer's thread, scheduled late).

    Returns (recorded audio, what the model renders for the same frames now that it knows the strike,
    the strike's frame, the lag of each block's render behind its last frame's host time [s], how much
    later than T the model placed the strike [s]).
    """
    import threading
    import time

    import numpy as np

    from hopperlab.acquisition.config import load_bench_config, simulated
    from hopperlab.acquisition.virtual_audio import VirtualAudio
    from hopperlab.acquisition.virtual_hopper import HopperModel

    config = simulated(load_bench_config(SAMPLE).with_overrides(simulate={"p_break": 0.0}))  # a ring, no flow
    c = config.microphone
    model = HopperModel.from_config(config)
    mic = VirtualAudio(model, c["samplerate"], c["channels"], c["blocksize"], latency_s=latency_s).microphone
    render, lags, blocks, lock = mic.source, [], [], threading.Lock()

    def timed(frame0, n):
        if stopping is None:  # the blocks flushed at the stop come early on purpose
            lags.append(time.monotonic() - mic.host_time_of(frame0 + n))
        return render(frame0, n)

    stopping = None

    mic.source = timed
    stream = mic.open_stream(lambda x, n, info, status: blocks.append(x.copy()), samplerate=c["samplerate"],
                             channels=c["channels"], blocksize=c["blocksize"])
    stream.start()
    try:
        time.sleep(0.3)
        t = time.monotonic()
        late(mic, t)
        model.on_fire(0, 20, t)
        time.sleep(0.3 + latency_s)
    finally:
        stopping = time.monotonic()
        stream.stop()
        stream.close()
    x = np.concatenate(blocks)[:, 0]
    f = int(round((t + model.clock_offset_s - mic.t0) * c["samplerate"]))
    n = int(0.1 * c["samplerate"])
    return x[f - n: f + n], render(f - n, 2 * n)[:, 0], n, lags, model.ground_truth()[0].strike_s - t


def test_a_strike_the_hammer_thread_reports_late_keeps_its_whole_ring():
    """The virtual bench's microphone renders each block BENCH_LATENCY_S after its last frame, so a strike the
    virtual hammer's thread reports a block and more after its pulse is still heard whole, at its pulse's time;
    without that latency the same strike is heard, whole, where the model placed it: at the end of what had
    been rendered when it heard of it, and the truth says so (the sound and the truth never disagree)."""
    import time

    import numpy as np

    from hopperlab.acquisition.virtual_audio import BENCH_LATENCY_S

    x, truth, f, lags, moved_s = _record_a_late_strike(BENCH_LATENCY_S, lambda mic, t: time.sleep(0.04))
    assert min(lags) >= BENCH_LATENCY_S - 1e-3  # never rendered early
    assert moved_s == 0.0  # at the pulse's host time
    assert np.array_equal(x, truth) and np.abs(x[f:]).max() > 0.1  # the ring is there, sample for sample

    def after_its_block(mic, t):  # the strike's first 50 ms rendered before the model hears of it
        while mic.frames_delivered / mic.samplerate + mic.t0 < t + 0.05:
            time.sleep(0.005)

    x, truth, f, _, moved_s = _record_a_late_strike(0.0, after_its_block)
    assert 0.05 <= moved_s < 0.1  # placed after what had been rendered (the window ends 0.1 s after the pulse)
    moved = f + int(round(moved_s * f / 0.1))  # f frames are 0.1 s
    assert np.array_equal(x, truth) and np.abs(x[moved: moved + f // 3]).max() > 0.1  # whole, not lost
    assert np.abs(x[f: moved]).max() < 0.1  # and not at the pulse: hum
