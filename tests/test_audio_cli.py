"""``hopperlab audio durations`` and the sample recording in data_samples/audio."""

import csv
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from hopperlab.cli import main as hopperlab_main
from hopperlab.audio.cli import durations
from hopperlab.audio.synth import sample_scene, write_sample

SAMPLE_DIR = Path(__file__).resolve().parent.parent / "data_samples" / "audio"
SAMPLE = SAMPLE_DIR / "sample.wav"
HAMMER = SAMPLE_DIR / "hammer.csv"


@pytest.fixture
def hopperlab(capsys):
    """Run the ``hopperlab`` entry point in this process (stdout, stderr captured)."""

    def run(*argv):
        code = hopperlab_main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return code, out, err

    return run


def read_truth():
    with open(SAMPLE_DIR / "truth.csv") as fh:
        return [(float(r["start_s"]), float(r["end_s"])) for r in csv.DictReader(fh)]


def test_sample_is_what_the_generator_makes(tmp_path):
    write_sample(tmp_path)
    new, rate = sf.read(str(tmp_path / "sample.wav"), dtype="int16")
    old, rate_old = sf.read(str(SAMPLE), dtype="int16")
    assert rate == rate_old == 16000
    assert np.max(np.abs(new.astype(int) - old)) <= 1  # float rounding across platforms
    for name in ("hammer.csv", "truth.csv"):
        assert (tmp_path / name).read_text() == (SAMPLE_DIR / name).read_text()
    assert read_truth() == list(sample_scene().flows)


def test_sample_expected_output(cli):
    proc = cli("audio", "durations", SAMPLE)  # python -m hopperlab, as a user runs it
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert out == (SAMPLE_DIR / "expected_durations.csv").read_text()
    rows = list(csv.DictReader(io.StringIO(out)))
    truth = read_truth()
    assert len(rows) == len(truth)
    for r, (a, b) in zip(rows, truth):
        assert abs(float(r["start_s"]) - a) <= 0.04 and abs(float(r["duration_s"]) - (b - a)) <= 0.04


def test_sample_expected_json_with_strikes(hopperlab, tmp_path):
    out_file = tmp_path / "durations.json"
    code, out, err = hopperlab("audio", "durations", SAMPLE, "--strikes", HAMMER, "--format", "json", "-o", out_file)
    assert code == 0 and out == "", err
    doc = json.loads(out_file.read_text())
    expected = json.loads((SAMPLE_DIR / "expected_durations_strikes.json").read_text())
    assert doc["events"] == expected["events"]
    assert doc["sample_rate"] == 16000 and doc["duration_s"] == 20.0
    assert set(doc) == {"events", "noise", "quality", "params", "sample_rate", "duration_s"}
    assert doc["noise"] == [] and doc["quality"]["verdict"] == "good"  # the clean sample
    assert [e["strike_index"] for e in doc["events"]] == [0, 1, 2, 3]
    assert doc["events"][1]["duration_s"] == 0.0  # the failed strike at 6 s
    for key in ("on_db", "off_db", "noise_floor_db", "centre_hz", "smooth_s", "min_gap_s", "channel"):
        assert doc["params"][key] is not None


def test_segments_plot_and_window(hopperlab, tmp_path):
    data, rate = sf.read(str(SAMPLE), dtype="int16")
    run = tmp_path / "run"  # segments named as the bench's microphone writes them
    run.mkdir()
    shutil.copy(HAMMER, run / "hammer.csv")
    for i, (a, b) in enumerate([(0, 99_999), (99_999, 200_001), (200_001, len(data))]):
        sf.write(str(run / f"audio_{i:04d}.wav"), data[a:b], rate, subtype="PCM_16")
    segs = sorted(run.glob("audio_*.wav"))
    png = tmp_path / "audio.png"
    code, out, err = hopperlab("audio", "durations", *segs, "--strikes", run / "hammer.csv",
                               "--plot", png, "--plot-window", 0, 10)
    assert code == 0, err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    one = durations(SAMPLE, strikes=HAMMER)[1]
    assert out == one
    table = tmp_path / "t.csv"
    code, _, err = hopperlab("audio", "durations", SAMPLE, "-o", table, "--plot", png, "--plot-window", 30, 40)
    assert code == 2 and "audio.png: exists; use --force" in err and not table.exists()  # never replaced unasked
    before = png.read_bytes()
    code, _, err = hopperlab("audio", "durations", SAMPLE, "-o", table, "--plot", png, "--plot-window", 30, 40,
                             "--force")
    assert code == 2 and "after the recording's end" in err and not table.exists() and png.read_bytes() == before


def test_fixed_levels_and_channel_on_the_command_line(hopperlab):
    code, out, err = hopperlab("audio", "durations", SAMPLE, "--on-db", -40, "--off-db", -50, "--channel", 0,
                               "--format", "json")
    assert code == 0, err
    p = json.loads(out)["params"]
    assert p["threshold"] == "fixed" and p["on_db"] == -40.0 and p["off_db"] == -50.0 and p["channel"] == 0


def test_bad_input_exits_2_with_one_line(hopperlab, tmp_path):
    bad = tmp_path / "notes.wav"
    bad.write_text("not audio\n")
    code, out, err = hopperlab("audio", "durations", bad)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("hopperlab: error: ") and "not a readable audio file" in err
    target = tmp_path / "out.csv"
    code, _, err = hopperlab("audio", "durations", SAMPLE, "--channel", 3, "-o", target)
    assert code == 2 and "channel 3 out of range" in err and not target.exists()
    with pytest.raises(SystemExit) as exc:
        hopperlab("audio", "durations", SAMPLE, "--channel", "left")
    assert exc.value.code == 2


def test_inputs_that_would_give_a_wrong_table_are_refused(hopperlab, tmp_path):
    """A segment given twice (it would be heard twice, its flows doubled), a strike table without a strike
    on the audio (every flow would read "spontaneous"), a stereo recording whose channels cancel in the mix
    (named as such, with the way out): one line each, exit 2, no table."""
    target = tmp_path / "out.csv"
    same = tmp_path / "same.wav"
    shutil.copy(SAMPLE, same)
    code, _, err = hopperlab("audio", "durations", SAMPLE, tmp_path / ".." / tmp_path.name / "same.wav", same, "-o", target)
    assert code == 2 and err == f"hopperlab: error: {same}: given twice; each segment of a recording is given once, in order\n"
    no_strikes = tmp_path / "hammer.csv"
    no_strikes.write_text("strike,audio_time_s,status\n0,,ERR busy\n")
    code, _, err = hopperlab("audio", "durations", SAMPLE, "--strikes", no_strikes, "-o", target)
    assert code == 2 and err == (f"hopperlab: error: {no_strikes}: no strike placed on the audio (no row with an "
                                 "audio_time_s); without --strikes every flow is found unattributed\n")
    x, rate = sf.read(str(SAMPLE))
    anti = tmp_path / "anti.wav"
    sf.write(str(anti), np.stack([x, -x], axis=1), rate, subtype="FLOAT")
    code, _, err = hopperlab("audio", "durations", anti, "-o", target)
    assert code == 2 and err.count("\n") == 1
    assert "silent throughout (the mean of its 2 channels: channels in anti-phase cancel; try --channel 0)" in err
    assert not target.exists()
    code, out, _ = hopperlab("audio", "durations", anti, "--channel", 1)
    assert code == 0 and [(round(float(r["start_s"]), 1), round(float(r["end_s"]), 1)) for r in
                          csv.DictReader(io.StringIO(out))] == [(round(a, 1), round(b, 1)) for a, b in read_truth()]


def test_strikes_after_the_end_are_reported(hopperlab, tmp_path):
    hammer = tmp_path / "hammer.csv"
    hammer.write_text(HAMMER.read_text() + "4,1030.0,30.0,30,0,0,ok\n")
    code, out, err = hopperlab("audio", "durations", SAMPLE, "--strikes", hammer)
    assert code == 0
    assert "1 strike(s) after the end of the recording" in err
    assert len(list(csv.DictReader(io.StringIO(out)))) == 4


def test_sample_generator_command(tmp_path):
    import subprocess
    import sys

    subprocess.run([sys.executable, "-m", "hopperlab.audio.synth", str(tmp_path)], check=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hammer.csv", "sample.wav", "truth.csv"]
    assert (tmp_path / "truth.csv").read_text() == (SAMPLE_DIR / "truth.csv").read_text()


@pytest.mark.slow
def test_benchmark_runs_and_finds_every_flow(tmp_path):
    import re
    import subprocess
    import sys

    bench = Path(__file__).resolve().parent.parent / "bench" / "audio.py"
    out = subprocess.run([sys.executable, str(bench), "--minutes", "1", "--repeats", "1", "--workdir", str(tmp_path),
                          "--baseline-seconds", "30", "--noisy-seeds", "1", "--noisy-cases", "speech -12"],
                         check=True, capture_output=True, text=True).stdout
    assert "ratio vs float32 read" in out and "speed-up" in out and "peak RSS" in out
    for found, total, false in re.findall(r"(\d+)/(\d+) flows within 40 ms, (\d+) false events", out)[:2]:
        assert found == total and false == "0"
    # the noisy lab, ours and the paper's method side by side on the same session
    (line,) = [ln for ln in out.splitlines() if ln.strip().startswith("speech -12 dB")]
    ours, strikes, paper = re.findall(r"(\d+)/11 (?:found|ends), +(\d+) (?:false|other)", line)
    assert ours == ("11", "0") and strikes == ("11", "0")
    assert 0 <= int(paper[0]) <= 11  # the paper's method's column is there, on the same 11 flows


def test_a_recording_sampled_too_slowly_is_refused(hopperlab, tmp_path):
    """4 kHz cannot carry the granular band the detector measures: one line, exit 2, not a number."""
    import numpy as np
    import soundfile as sf

    from hopperlab.audio.envelope import MIN_SAMPLE_RATE_HZ

    wav = tmp_path / "slow.wav"
    sf.write(str(wav), np.random.default_rng(0).normal(0, 0.1, 4000 * 3), 4000, subtype="PCM_16")
    rc, out, err = hopperlab("audio", "durations", wav)
    assert MIN_SAMPLE_RATE_HZ == 8000
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert "sampled at 4000 Hz; the audio analysis needs at least 8000 Hz" in err
