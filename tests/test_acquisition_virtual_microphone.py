"""`[microphone] device = "virtual"`: the real `bench acquire` (no --simulate) with the hammer and the balance
as serial devices on real pseudo-terminals, and the virtual hopper's synthetic sound as its microphone.

The peers are the project's pty hammer (firmware protocol) and MT-SICS balance; the balance's pan gains a
known mass at each pulse the hammer board counts. `bench analyze` must find the sound model's flows (its truth
in virtual_truth.csv) at the real strikes, the balance peer's masses, and say everywhere that the audio was
virtual.
"""

import json
import math
import threading

import pytest

from hopperlab.audio.detect import HEARD_FLOW_S
from hopperlab.cli import main
from hopperlab.rundir.benchlogs import read_rows, segment_paths
from hopperlab.rundir.discharges import read_discharges
from hopperlab.rundir.meta import read_run_json

#: what the balance peer's pan gains at each pulse [g] (0: nothing came out, whatever the sound says)
MASSES = [0.73, 0.0, 1.46, 2.19, 0.35, 0.0]
RESOLUTION_G = 0.01
#: the audio's resolution for a flow it hears (the virtual bench's end-to-end test uses the same)
TAU_TOL_S = 0.05
#: a flow starting under its strike's ring is judged on what follows the ring: shorter ones may go unheard
RESOLVABLE_S = HEARD_FLOW_S


class Peers:
    """A hammer board and a balance on ptys; each pulse the board counts puts ``MASSES[i]`` on the pan."""

    def __init__(self):
        from hopperlab.acquisition.virtual.balance import VirtualBalance
        from hopperlab.acquisition.virtual.hammer import VirtualHammer

        self.pan_g = 0.0
        self.fires = 0
        self._lock = threading.Lock()
        self.hammer = VirtualHammer(on_fire=self._fire, min_gap_ms=100, boot_delay_s=0.02).start()
        self.balance = VirtualBalance("mt-sics", self._weigh, resolution_g=RESOLUTION_G).start()

    def _fire(self, seq, pulse_ms, host_time):
        with self._lock:
            self.pan_g += MASSES[self.fires % len(MASSES)]
            self.fires += 1

    def _weigh(self):
        with self._lock:
            return self.pan_g, True

    def close(self):
        self.hammer.close()
        self.balance.close()


def bench_toml(path, peers, *, device='"virtual"', strikes=len(MASSES)):
    path.write_text(f"""\
[run]
strikes = {strikes}
strike_period_s = 0.7
pulse_ms = 20
first_strike_delay_s = 0.3
final_read_delay_s = 0.5
audio_tail_s = 0.4
[hammer]
port = "{peers.hammer.port}"
ready_timeout_s = 1.0
[balance]
port = "{peers.balance.port}"
protocol = "mt-sics"
read_lead_s = 0.25
stable_timeout_s = 0.2
[microphone]
device = {device}
samplerate = 16000
blocksize = 512
[geometry]
outlet_d = 3.2
obstacle = "none"
[simulate]
seed = 34
p_break = 0.7
tau_inf_s = 0.3
ring_decay_s = 0.01
""")
    return path


@pytest.fixture(scope="module")
def lab_run(tmp_path_factory):
    """`bench acquire` on the pty hammer and balance with the virtual microphone, then `bench analyze`."""
    tmp = tmp_path_factory.mktemp("virtual-mic")
    peers = Peers()
    try:
        config = bench_toml(tmp / "bench.toml", peers)
        run = tmp / "run"
        assert main(["bench", "acquire", "--config", str(config), "--out", str(run), "-q"]) == 0
        fires = peers.fires
    finally:
        peers.close()
    return run, config, fires


def test_the_run_is_a_lab_run_marked_virtual_audio(lab_run):
    run, _, fires = lab_run
    meta = read_run_json(run)
    assert meta["kind"] == "bench" and meta["status"] == "complete"
    assert meta["audio_source"] == "virtual" and meta["config"]["microphone"]["device"] == "virtual"
    hammer = read_rows(run / "hammer.csv")
    assert fires == len(MASSES) and [r["status"] for r in hammer] == ["ok"] * len(MASSES)
    assert segment_paths(run / "audio") and read_rows(run / "clock.csv")
    assert 'audio: virtual ([microphone] device = "virtual")' in (run / "log.txt").read_text()
    truth = read_rows(run / "virtual_truth.csv")
    assert [int(t["strike"]) for t in truth] == list(range(len(MASSES)))
    # the sound was placed at the real strikes' host timestamps; the model never weighed anything
    assert [float(t["strike_host_s"]) for t in truth] == [float(r["host_time_s"]) for r in hammer]
    assert all(t["mass_g"] == "" for t in truth)


def test_analyze_finds_the_sound_models_flows_and_the_balance_peers_masses(lab_run, capsys):
    run = lab_run[0]
    capsys.readouterr()
    assert main(["bench", "analyze", str(run)]) == 0
    report = capsys.readouterr().out.splitlines()
    assert report[0].startswith('virtual audio ([microphone] device = "virtual"): the sound is the virtual hopper')
    assert "not measurements" in report[0] and sum("virtual audio" in line for line in report) == 1
    summary = json.loads((run / "analysis.json").read_text())
    assert summary["audio_source"] == "virtual" and summary["virtual_audio"] == report[0]
    assert abs(summary["clock"]["offset_s"]) < 0.005  # the rings are at the serial strike times

    d = read_discharges(run)
    truth = read_rows(run / "virtual_truth.csv")
    assert list(d["index"]) == list(range(len(MASSES)))
    assert set(d["source"]) == {"bench:virtual-audio+balance"}
    compared = failed = 0
    for row, t, mass in zip(d.itertuples(), truth, MASSES):
        assert abs(row.mass_g - mass) <= RESOLUTION_G + 1e-9, (row.index, row.mass_g, mass)
        tau = float(t["duration_s"])
        if t["flowing"] == "false":  # the model's clog held: a failed release, unless the balance disagrees
            failed += 1
            if mass <= 5 * RESOLUTION_G:
                assert row.duration_s == 0 and "no flow after strike" in row.note, row
            else:
                assert math.isnan(row.duration_s) and "audio heard no flow" in row.note, row
        elif tau >= RESOLVABLE_S:
            assert abs(row.duration_s - tau) <= TAU_TOL_S, (row.index, row.duration_s, tau)
            assert row.clogged == (t["clogged"] == "true"), row
            compared += 1
        else:  # too short to resolve: heard, or left blank / taken for no flow
            assert math.isnan(row.duration_s) or row.duration_s == 0 or abs(row.duration_s - tau) <= TAU_TOL_S
    assert compared >= 2 and failed >= 1, (compared, failed)


def test_summarize_says_the_audio_was_virtual(lab_run, capsys):
    run = lab_run[0]
    if not (run / "discharges.csv").exists():
        assert main(["bench", "analyze", str(run), "-q"]) == 0
    capsys.readouterr()
    assert main(["summarize", str(run)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and lines[2].startswith('virtual audio ([microphone] device = "virtual") in run:')
    assert main(["summarize", str(run), "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)["runs"][0]
    assert out["audio_source"] == "virtual" and "not measurements" in out["virtual_audio"]


def test_resume_with_another_microphone_is_refused_in_one_line(lab_run, tmp_path, capsys):
    """The one inconsistent combination: a run recorded with the virtual microphone continued with a real
    one (or none), which would mix synthetic and measured τ in one run."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(lab_run[0], run)
    text = lab_run[1].read_text().replace('device = "virtual"', 'device = "none"')
    config = tmp_path / "bench.toml"
    config.write_text(text.replace(f"strikes = {len(MASSES)}", f"strikes = {len(MASSES) + 2}"))
    capsys.readouterr()
    assert main(["bench", "acquire", "--config", str(config), "--out", str(run), "--resume", "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("hopperlab: error: ")
    assert "[microphone] device was 'virtual', now 'none'" in err
    assert len(read_rows(run / "hammer.csv")) == len(MASSES)  # nothing was fired


def test_bench_check_reports_the_virtual_microphone_as_virtual(tmp_path):
    from hopperlab.acquisition.setupcli import check_bench, format_check

    peers = Peers()
    try:
        results = check_bench(bench_toml(tmp_path / "bench.toml", peers), seconds=0.4)
    finally:
        peers.close()
    by = {r.device: r for r in results}
    assert all(r.ok for r in results), format_check(results)
    mic = by["microphone"]
    assert mic.where == "virtual" and "synthetic sound, not a measurement" in mic.text
    assert mic.values["seconds"] >= 0.3 and mic.values["rms_dbfs"] > -60  # it really recorded its hum and noise
    assert peers.fires == 0  # check fires only with --fire


def test_compare_warns_of_a_virtual_audio_run(lab_run, tmp_path):
    """`compare` given the virtual-audio run (as the reference of a run with an obstacle) warns in one line."""
    import shutil

    from hopperlab.analysis.compare import compare_runs
    from hopperlab.rundir.meta import write_run_json

    ref = lab_run[0]
    if not (ref / "discharges.csv").exists():
        assert main(["bench", "analyze", str(ref), "-q"]) == 0
    rod = tmp_path / "rod_h2.5"
    rod.mkdir()
    shutil.copy(ref / "discharges.csv", rod / "discharges.csv")
    meta = read_run_json(ref)
    meta["geometry"].update(obstacle="rod", obstacle_diameter_d=0.5, obstacle_height_d=2.5)
    write_run_json(rod, meta)
    seen = []
    result = compare_runs([str(rod)], [str(ref)], "obstacle_height_d", tmp_path / "report", n_boot=20, warn=seen.append)
    line = [w for w in seen if w.startswith("virtual audio")]
    assert line == [f'virtual audio ([microphone] device = "virtual") in {ref.name}, rod_h2.5: <tau> there is the '
                    "virtual hopper's synthetic sound, not a measurement; <m> is the real balance's"]
    assert line[0] in result["warnings"]


def test_a_run_json_with_an_unknown_audio_source_is_refused(lab_run, tmp_path, capsys):
    text = (lab_run[0] / "run.json").read_text()
    assert '"audio_source": "virtual"' in text
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text(text.replace('"audio_source": "virtual"', '"audio_source": "headset"'))
    for name in ("hammer.csv", "balance.csv", "clock.csv"):
        (run / name).write_text((lab_run[0] / name).read_text())
    assert main(["bench", "analyze", str(run), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'audio_source' must be one of microphone, virtual, none, got 'headset'" in err
    assert not (run / "discharges.csv").exists()


def test_the_live_view_says_the_audio_is_virtual(lab_run, capsys):
    """`bench watch` of such a run carries the same one-line mark as analyze and summarize."""
    run = lab_run[0]
    capsys.readouterr()
    assert main(["bench", "watch", str(run), "--once"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].startswith('note: virtual audio ([microphone] device = "virtual")'), lines[:3]
    assert sum("virtual audio" in line for line in lines) == 1
