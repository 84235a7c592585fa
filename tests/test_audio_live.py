"""The live view of a bench run, hopperlab.audio.live (issue 15, docs/decisions/0020): it reads the run directory as it grows, never the devices.

- One virtual bench run with ``--live --live-png`` (real drivers on ptys, a real process): one line per
  strike, no false alarm; ``bench watch RUN --once`` gives the masses of ``bench analyze`` and the
  model's truth within the balance resolution, τ within :data:`TAU_TOL_S` of the truth.
- Run directories grown by hand, poll by poll (the audio segment's WAV header left unfinalised as a
  recorder leaves it): a microphone that goes dead is reported within the strike it goes dead at, a
  balance that drifts at the first strike it drifts over.
"""

import json
import math
import os
import struct
from pathlib import Path

import numpy as np
import pytest

from hopperlab.audio.live import TAU_TOL_S, LiveRun, LiveView, strike_cells, write_png
from hopperlab.audio.detect import HEARD_FLOW_S
from hopperlab.audio.synth import Scene
from hopperlab.rundir.benchlogs import open_bench_log, read_rows
from hopperlab.rundir.discharges import read_discharges
from hopperlab.rundir.meta import new_run_meta, read_run_json, write_run_json

SAMPLE = Path(__file__).resolve().parents[1] / "data_samples" / "bench.toml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """The sample config on the virtual bench with the live view attached (stderr is a pipe: plain lines)."""
    from conftest import run_cli

    base = tmp_path_factory.mktemp("live")
    run, png = base / "run", base / "live.png"
    proc = run_cli("bench", "acquire", "--config", SAMPLE, "--simulate", "--out", run, "--live", "--live-png", png,
                   "-q")
    assert proc.returncode == 0, proc.stderr
    return run, png, proc.stderr


def _watch_json(hopperlab, run):
    rc, out, err = hopperlab("bench", "watch", run, "--once", "--format", "json")
    assert rc == 0, err
    return json.loads(out)


@pytest.mark.slow
def test_acquire_live_prints_one_line_per_strike_and_no_false_alarm(live_run):
    run, png, err = live_run
    lines = [line for line in err.splitlines() if line.startswith("live: ")]
    strikes = [int(line.split()[2]) for line in lines if line.startswith("live: strike ")]
    assert strikes == list(range(30)), err  # every strike once, in order, the last ones at the end of the run
    assert not [line for line in lines if "WARNING" in line], err  # a healthy run raises no warning
    assert png.read_bytes()[:8] == PNG_MAGIC


def test_watch_once_reproduces_analyze_and_the_truth(live_run, hopperlab):
    run, _, err = live_run
    state = _watch_json(hopperlab, run)
    assert state["status"] == "complete" and state["strikes_done"] == 30 and state["warnings"] == {}
    # the faults it counts are the run's own records (a loaded machine can fail a virtual reading)
    for device, name in (("hammer", "hammer.csv"), ("balance", "balance.csv")):
        assert state["faults"][device] == sum(r["status"] != "ok" for r in read_rows(run / name))
    rc, _, _ = hopperlab("bench", "analyze", run)
    assert rc == 0
    d = read_discharges(run)
    truth = read_rows(run / "virtual_truth.csv")
    resolution = 0.01
    resolvable_s = HEARD_FLOW_S  # shorter flows may go unheard (bench analyze)
    for s, row, t in zip(state["strikes"], d.itertuples(), truth):
        assert s["strike"] == row.index == int(t["strike"])
        assert s["tau_final"]
        # the same increment rule as bench analyze: the same masses (a reading that failed on a loaded
        # machine leaves both blank)
        if math.isnan(row.mass_g):
            assert s["mass_g"] is None and s["reading"] == "a reading failed", (s, row)
        else:
            assert abs(s["mass_g"] - row.mass_g) <= resolution / 2, (s, row)
        tau = float(t["duration_s"])
        # where neither heard a flow, both tell a flow too short to hear (τ blank, mass kept) from a failed
        # release (τ = 0) by the same rule (a window and the whole recording may differ on a flow this short)
        if (s["unheard"] or s["tau_s"] == 0) and (math.isnan(row.duration_s) or row.duration_s == 0):
            assert s["unheard"] == math.isnan(row.duration_s), (s, row)
        if s["unheard"]:
            assert 0 < tau < resolvable_s, (s, t)
        elif s["tau_s"] == 0 and tau > 0:
            assert tau < resolvable_s, (s, t)
        else:
            assert abs(s["tau_s"] - tau) <= TAU_TOL_S, (s, t)
            if math.isfinite(row.duration_s) and row.duration_s > 0:
                assert abs(s["tau_s"] - row.duration_s) <= 0.01, (s, row)  # a window judges like the whole
        # the truth, where the balance itself said both readings were stable (a reading taken while grains
        # land, late on a loaded machine, is marked unstable: bench analyze's test makes the same cut)
        if s["stable"]:
            assert abs(s["mass_g"] - float(t["mass_g"])) <= resolution + 1e-9 or _landing(truth, s["strike"]), (s, t)
        assert s["heard"] != "nothing", s
    # what the live lines said while the run grew is what a reading of the finished run says
    said = {int(line.split()[2]): line for line in err.splitlines() if line.startswith("live: strike ")}
    for s in state["strikes"]:
        tau_text = "·" if s["unheard"] else f"{s['tau_s']:.3f}"
        mass_text = "·" if s["mass_g"] is None else f"{s['mass_g']:.2f}"
        assert f"m {mass_text} g" in said[s["strike"]] and f"τ {tau_text} s" in said[s["strike"]]
    assert state["flow_rate_g_per_s"] == pytest.approx(3.21, rel=0.05)  # the model's Beverloo rate
    assert max(state["poll_s"]) < 10  # sanity only; the costs are measured in the decision note


def _landing(truth, k, landed_s=0.02 + 0.04 + 0.005):
    """Grains of strike k-1 or k were still landing (fall + settle of the model) near a bracketing read."""
    return any(truth[j]["flowing"] == "true" and float(truth[j + 1]["strike_host_s"]) - float(truth[j]["flow_end_s"])
               < landed_s + 0.2 for j in (k - 1, k) if 0 <= j < len(truth) - 1)


def test_watch_once_text_and_bad_input(live_run, hopperlab, tmp_path):
    run, _, _ = live_run
    rc, out, _ = hopperlab("bench", "watch", run, "--once")
    assert rc == 0
    lines = out.splitlines()
    assert lines[0].startswith("run: complete, strikes 30/30") and lines[1].split()[0] == "strike"
    assert len(lines) == 2 + 30 + 2 and lines[-1] == "warnings: none"
    rc, _, err = hopperlab("bench", "watch", tmp_path, "--once")
    assert rc == 2 and err.startswith("hopperlab: error:") and "no run.json" in err
    rc, _, err = hopperlab("bench", "watch", run, "--once", "--png", run / "live.png")
    assert rc == 2 and "inside the run directory" in err and not (run / "live.png").exists()
    rc, _, err = hopperlab("bench", "watch", run, "--interval", "0")
    assert rc == 2 and "--interval must be > 0" in err
    # a figure that cannot be written is refused before anything is acquired
    rc, _, err = hopperlab("bench", "acquire", "--config", SAMPLE, "--simulate", "--out", tmp_path / "new",
                           "--live-png", tmp_path / "no" / "such" / "dir.png", "-q")
    assert rc == 2 and err.startswith("hopperlab: error:") and "cannot write" in err
    assert not (tmp_path / "new").exists()


def test_png_is_valid_and_replaced_atomically(live_run, tmp_path):
    run, _, _ = live_run
    state = LiveRun(run)
    state.poll()
    png = tmp_path / "fig.png"
    write_png(state, png)
    first = png.stat().st_ino
    write_png(state, png)
    assert png.stat().st_ino != first  # a new file renamed over the old: a viewer never reads half a PNG
    assert os.listdir(tmp_path) == ["fig.png"]  # no temp file left
    import matplotlib.image

    img = matplotlib.image.imread(str(png))
    assert img.shape[0] > 100 and img.shape[1] > 100


# -- run directories grown by hand ---------------------------------------------------------------
SR = 16000
PERIOD = 2.0
Q = 10.0  # g/s
TAUS = [0.6, 0.3, 0.9, 0.0, 0.5, 0.7, 0.4, 0.8, 0.6, 0.5]  # the flow after each strike [s]; 0: the clog held


class GrowingRun:
    """A bench run directory written step by step as the runner would (append-only logs, one growing WAV
    segment whose header says 0 data bytes, as a recorder killed or still writing leaves it)."""

    def __init__(self, root, *, dead_from=None, drift_from=None, drift_g=0.0, unheard_g=None, taus=TAUS, seed=5,
                 strike_shift_s=0.0):
        self.dir = root / "run"
        (self.dir / "audio").mkdir(parents=True)
        strikes = [1.0 + PERIOD * k for k in range(len(taus))]
        flows = [(t, t + tau) for t, tau in zip(strikes, taus) if tau > 0]
        self.audio = Scene(flows, strikes, SR, seed=seed, duration_s=strikes[-1] + PERIOD).render(
            0, int((strikes[-1] + PERIOD) * SR))
        self.strikes = [t + strike_shift_s for t in strikes]  # as the hammer's log says (clock jitter)
        if dead_from is not None:  # the microphone is unplugged just before strike dead_from
            self.audio[int((strikes[dead_from] - 0.5) * SR):] = 0.0
        unheard_g = unheard_g or {}  # strike -> grams the pan gains without a sound (a flow too short to hear)
        pan = np.concatenate([[0.0], np.cumsum([Q * tau + unheard_g.get(k, 0.0) for k, tau in enumerate(taus)])])
        self.readings = [round(m + (drift_g * (k - drift_from + 1) if drift_from is not None and k >= drift_from
                                    else 0.0), 2) for k, m in enumerate(pan)]  # before strike k
        meta = new_run_meta("virtual-bench", {"outlet_d": 3.2, "obstacle": "none"},
                            {"diameter_mm": 2.5, "density_kg_m3": 2500, "material": "glass"},
                            config={"balance": {"resolution_g": 0.01}, "microphone": {"samplerate": SR},
                                    "run": {"strike_period_s": PERIOD}, "refill": {"every_strikes": 0}},
                            strikes_planned=len(taus), status="running", sessions=1,
                            audio_sessions=[{"session": 0, "first_frame": 0}])
        write_run_json(self.dir, meta)
        self.hammer = open_bench_log(self.dir, "hammer.csv")
        self.balance = open_bench_log(self.dir, "balance.csv")
        self.clock = open_bench_log(self.dir, "clock.csv")

    def record_until(self, t):
        """The audio up to ``t`` [s], in a WAV whose header was never finalised (data size 0)."""
        import io

        import soundfile as sf

        buf = io.BytesIO()
        sf.write(buf, self.audio[: int(t * SR)], SR, subtype="PCM_16", format="WAV")
        data = bytearray(buf.getvalue())
        pos = data.index(b"data")
        data[pos + 4: pos + 8] = struct.pack("<I", 0)
        data[4:8] = struct.pack("<I", 36)
        (self.dir / "audio" / "audio_0000.wav").write_bytes(bytes(data))

    def strike(self, k):
        """The pre-strike read of strike k, then its FIRE."""
        t = self.strikes[k]
        self.balance.write({"strike": k, "purpose": "pre-strike", "mass_g": self.readings[k], "stable": True,
                            "status": "ok", "session": 0, "host_time_s": 100 + t - 0.3, "audio_time_s": t - 0.3})
        self.hammer.write({"strike": k, "seq": k + 1, "host_time_s": 100 + t, "audio_time_s": t, "pulse_ms": 40,
                           "status": "ok", "session": 0})
        self.clock.write({"host_time_s": 100 + t, "stream_time_s": t, "frame": int(t * SR), "session": 0})

    def close(self):
        self.hammer.close()
        self.balance.close()
        self.clock.close()


def _grow(run, view, k):
    """Strike k, then audio up to 1.2 s after it (its attach window recorded), polled."""
    run.strike(k)
    run.record_until(run.strikes[k] + 1.2)
    view.update()
    return dict(view.run.warnings)


def test_a_dead_microphone_is_reported_within_its_strike(tmp_path):
    import io

    run = GrowingRun(tmp_path, dead_from=5)
    out = io.StringIO()
    view = LiveView(LiveRun(run.dir), stream=out, table=False)
    for k in range(5):
        assert "microphone" not in _grow(run, view, k), (k, out.getvalue())
    warnings = _grow(run, view, 5)  # 1.2 s after the first strike the microphone did not hear
    assert "microphone hears nothing" in warnings["microphone"] and "strike 5" in warnings["microphone"]
    assert "live: WARNING microphone hears nothing" in out.getvalue()
    assert "audio silent" in warnings["audio"]
    judged = {s.strike: s for s in view.run.strikes}
    assert judged[3].heard == "ring" and judged[3].tau_s == 0.0  # a clog that held is heard (its ring)
    for k in range(5):
        if TAUS[k] > 0:
            assert abs(judged[k].tau_s - TAUS[k]) <= TAU_TOL_S, k
    run.close()


@pytest.mark.parametrize("gain_g, unheard", [(0.30, True), (0.04, False)])
def test_a_flow_too_short_to_hear_shows_a_blank_tau_like_bench_analyze(tmp_path, hopperlab, gain_g, unheard):
    """Strike 3 heard no flow. A pan gain above 5 resolution steps (0.05 g) is a flow too short to
    hear (τ blank, mass kept); at most 5 steps it is a failed release (τ = 0). bench analyze agrees."""
    import io

    run = GrowingRun(tmp_path, unheard_g={3: gain_g})
    view = LiveView(LiveRun(run.dir), stream=io.StringIO(), table=False)
    for k in range(6):
        _grow(run, view, k)
    s3 = next(s for s in view.run.strikes if s.strike == 3)
    assert s3.mass_g == pytest.approx(gain_g, abs=1e-9) and s3.heard == "ring"
    assert s3.unheard is unheard and s3.tau_s == (None if unheard else 0.0)
    assert strike_cells(s3)[2] == ("·" if unheard else "0.000")
    run.close()
    rc, _, err = hopperlab("bench", "analyze", run.dir)
    assert rc == 0, err
    row = read_discharges(run.dir).iloc[3]
    assert math.isnan(row.duration_s) is unheard and (unheard or row.duration_s == 0.0)
    assert row.mass_g == pytest.approx(gain_g, abs=1e-9)


def test_a_window_judges_a_borderline_flow_as_the_whole_recording_does(tmp_path, hopperlab):
    """Flows of 0.17-0.3 s (seed 8; the one after strike 8 lasts 0.19 s, at the edge of what the window test
    resolves), strikes logged 3 samples off the audio frames: the live view's windows start on the whole
    recording's feature-window grid, so every strike's τ is bench analyze's (off the grid, the window heard
    0.185 s after strike 8 where bench analyze heard nothing)."""
    import io

    taus = list(np.random.default_rng(8).uniform(0.17, 0.3, 10))
    run = GrowingRun(tmp_path, taus=taus, seed=8, strike_shift_s=3 / SR)
    view = LiveView(LiveRun(run.dir), stream=io.StringIO(), table=False)
    for k in range(len(taus)):
        _grow(run, view, k)
    run.record_until(run.strikes[-1] + PERIOD - 0.01)
    run.close()
    meta = read_run_json(run.dir)
    write_run_json(run.dir, meta | {"status": "complete"})
    view.update()
    rc, _, err = hopperlab("bench", "analyze", run.dir)
    assert rc == 0, err
    rows = read_discharges(run.dir)
    live = {s.strike: s for s in view.run.strikes}
    assert math.isnan(rows.duration_s.iloc[8]) and live[8].unheard  # the borderline flow: unheard by both
    for k, row in enumerate(rows.itertuples()):
        s = live[k]
        assert s.tau_final and s.unheard == math.isnan(row.duration_s), (k, s, row)
        if not s.unheard:
            assert abs(s.tau_s - row.duration_s) <= 1e-3, (k, s, row)
            assert abs(s.tau_s - taus[k]) <= TAU_TOL_S, (k, s)


@pytest.mark.parametrize("drift_g", [2.5, -2.5])
def test_a_drifting_balance_is_reported_at_the_first_strike_it_drifts_over(tmp_path, drift_g):
    import io

    run = GrowingRun(tmp_path, drift_from=6, drift_g=drift_g)  # the reading before strike 6 is off by drift_g
    view = LiveView(LiveRun(run.dir), stream=io.StringIO(), table=False)
    for k in range(6):
        assert "balance" not in _grow(run, view, k), (k, view.run.warnings)
    # strike 5's increment ends with the first drifted reading, taken before strike 6
    warnings = _grow(run, view, 6)
    assert "balance drifting" in warnings["balance"] and "strike 5" in warnings["balance"], warnings
    assert "microphone" not in warnings
    s5 = next(s for s in view.run.strikes if s.strike == 5)
    assert s5.residual_g == pytest.approx(drift_g, abs=Q * TAU_TOL_S + 0.02)
    assert view.run.flow_rate_g_per_s(view.run.strikes[:5]) == pytest.approx(Q, rel=0.05)
    run.close()


def test_the_log_tail_returns_each_completed_row_once(tmp_path):
    """BenchLogTail: rows appended since the last read, a line still being written left for the next, bad
    numbers refused with the file's own line number."""
    from hopperlab.errors import InputError
    from hopperlab.rundir.benchlogs import HAMMER_COLUMNS, BenchLogTail

    path = tmp_path / "hammer.csv"
    tail = BenchLogTail(tmp_path, "hammer.csv")
    assert tail.read() == []  # not there yet
    row = {c: "" for c in HAMMER_COLUMNS} | {"host_time_s": "1.5", "strike": "0", "status": "ok", "session": "0"}
    line = ",".join(row[c] for c in HAMMER_COLUMNS)
    second = line.replace("1.5", "2.5")
    path.write_text(",".join(HAMMER_COLUMNS) + "\n" + line + "\n" + second[:10])  # a row being written
    got = tail.read()
    assert [r["strike"] for r in got] == ["0"] and got[0]["host_time_s"] == "1.5"
    with open(path, "a") as fh:  # the torn line is completed, one more row follows
        fh.write(second[10:] + "\n" + line.replace("1.5", "3.5") + "\n")
    assert [r["host_time_s"] for r in tail.read()] == ["2.5", "3.5"]
    assert tail.read() == []
    with open(path, "a") as fh:
        fh.write(line.replace("1.5", "nan?") + "\n")
    with pytest.raises(InputError, match=r"hammer.csv: line 5: host_time_s = 'nan\?' is not a number"):
        tail.read()
