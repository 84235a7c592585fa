"""`analyze` on a hand-built run directory whose every answer is known: synthetic audio with set
flows and strike rings, two sessions (a restart), a refill, and balance readings chosen by hand."""

import numpy as np
import pytest


from hopperlab.audio.bench_run import reduce_bench_run, clock_offset
from hopperlab.audio.reader import probe_all
from hopperlab.rundir.discharges import read_discharges

from helpers import SR, STRIKES, build_run

def test_every_number_of_a_hand_built_run(tmp_path):
    run = build_run(tmp_path)
    summary = reduce_bench_run(run)
    d = read_discharges(run)
    assert list(d["index"]) == [0, 1, 2, 3]
    assert d["start_s"].tolist() == pytest.approx(STRIKES, abs=1e-9)
    assert d["duration_s"].tolist() == pytest.approx([0.5, 0.8, 1.0, 0.6], abs=0.02)
    # strike 2's flow is still audible where session 0's recording stops (a crash): censored there
    assert d["clogged"].tolist() == [True, True, False, True]
    assert "where the recording stopped" in d.loc[2, "note"]
    # m_i: 10.48-10.00, 11.12-10.48; after the refill the refill reading is the baseline and the
    # restart's resume reading ends the discharge; the last one ends at the final reading
    assert d["mass_g"].tolist() == pytest.approx([0.48, 0.64, 0.95, 0.55], abs=1e-9)
    assert d["grains"].tolist() == pytest.approx([24.0, 32.0, 47.5, 27.5])
    assert summary["clock"]["offset_s"] == pytest.approx(0.0, abs=0.001)
    assert summary["n_censored"] == 1 and summary["n_unattributed_events"] == 0
    # the recording's quality figure (clean synthetic audio) is in the summary and the report
    assert summary["audio_quality"]["verdict"] == "good" and summary["audio_quality"]["non_granular_share"] == 0
    from hopperlab.audio.bench_run import format_report

    assert "audio quality: good" in format_report(summary)


def test_clock_offset_is_measured_and_applied(tmp_path):
    run = build_run(tmp_path, offset_s=0.025)  # the rings come 25 ms after the serial times
    infos = probe_all(sorted((run / "audio").glob("*.wav")))
    offsets = clock_offset(infos, np.array(STRIKES), SR)
    assert offsets == pytest.approx([0.025] * 4, abs=0.001)
    summary = reduce_bench_run(run)
    assert summary["clock"]["applied"] and summary["clock"]["offset_s"] == pytest.approx(0.025, abs=0.001)
    d = read_discharges(run)
    assert d["start_s"].tolist() == pytest.approx([t + 0.025 for t in STRIKES], abs=0.001)


@pytest.mark.parametrize("gain_g, duration, note", [
    (0.64, None, "audio heard no flow"),  # the balance saw a discharge the audio did not hear
    (0.03, 0.0, "no flow after strike"),  # 3 resolution steps: balance noise, a failed release
])
def test_a_silent_strike_is_judged_by_the_balance(tmp_path, gain_g, duration, note):
    """Strike 1 has no audible flow. If the pan gained more than UNHEARD_FLOW_STEPS resolution
    steps, a discharge too short to hear happened: its mass counts, τ is blank (NaN); otherwise it
    is a failed release (τ = 0) whose mass stays out of ⟨m⟩."""
    from helpers import FLOWS

    from hopperlab.analysis.stats import summarize_discharges
    from hopperlab.audio.bench_run import UNHEARD_FLOW_STEPS

    assert 0.03 < UNHEARD_FLOW_STEPS * 0.01 < 0.64
    run = build_run(tmp_path, flows=[f for f in FLOWS if f[0] != 3.0], masses=(10.00, 10.48, 10.48 + gain_g))
    summary = reduce_bench_run(run)
    d = read_discharges(run)
    assert d.loc[1, "mass_g"] == pytest.approx(gain_g, abs=1e-9) and note in d.loc[1, "note"]
    stats = summarize_discharges(d)
    if duration is None:
        assert np.isnan(d.loc[1, "duration_s"]) and summary["n_unheard_flows"] == 1
        # the mass enters ⟨m⟩ (4 discharges, one censored), the τ only of the three heard ones
        assert stats["n"] == 4 and stats["n_failed_releases"] == 0
        assert stats["mean_mass_g"]["value"] == pytest.approx((0.48 + 0.64 + 0.95 + 0.55) / 3)  # Σm / clogs
    else:
        assert d.loc[1, "duration_s"] == 0 and summary["n_unheard_flows"] == 0
        assert stats["n"] == 3 and stats["n_failed_releases"] == 1


def test_a_balance_glitch_blanks_the_two_masses_it_makes(tmp_path):
    """The reading before strike 1 glitches to -40 g: m0 = -50 g and m1 = +51.12 g would follow.
    Both are blank (out of ⟨m⟩), named in the notes; the other masses and every τ stay."""
    run = build_run(tmp_path, masses=(10.00, -40.0, 11.12))
    reduce_bench_run(run)
    d = read_discharges(run)
    assert np.isnan(d.loc[0, "mass_g"]) and np.isnan(d.loc[1, "mass_g"]) and np.isnan(d.loc[1, "grains"])
    assert "balance glitch (the reading -40.0 g" in d.loc[0, "note"] and "jumps away and back" in d.loc[1, "note"]
    assert d.loc[2:, "mass_g"].tolist() == pytest.approx([0.95, 0.55], abs=1e-9)
    assert d["duration_s"].tolist() == pytest.approx([0.5, 0.8, 1.0, 0.6], abs=0.02)


def _run_cut_by_a_stop(tmp_path, strike_2_s, flows, rings):
    """Two sessions (audio 0-6 s, 6-10 s); strikes at 1, 3 and ``strike_2_s`` in session 0, 7 and 8.5 in
    session 1; strike 2's time comes from session 0's clock although its recording stops at 6 s."""
    import soundfile as sf

    from hopperlab.audio.synth import Scene
    from hopperlab.rundir.benchlogs import open_bench_log
    from hopperlab.rundir.meta import new_run_meta, write_run_json

    strikes = [(1.0, 0), (3.0, 0), (strike_2_s, 0), (7.0, 1), (8.5, 1)]
    host = lambda t, s: 100.0 + t if s == 0 else 200.0 + t - 6.0  # noqa: E731
    run = tmp_path / "run"
    (run / "audio").mkdir(parents=True)
    scene = Scene(flows, rings, SR, seed=5, duration_s=10.0, ring_decay_s=0.01)
    sf.write(str(run / "audio" / "audio_0000.wav"), scene.render(0, 6 * SR), SR, subtype="PCM_16")
    sf.write(str(run / "audio" / "audio_0001.wav"), scene.render(6 * SR, 10 * SR), SR, subtype="PCM_16")
    write_run_json(run, new_run_meta(
        "bench", {"outlet_d": 3.2, "obstacle": "none"}, {"diameter_mm": 2.5, "density_kg_m3": 2500, "material": "glass"},
        bench={"grain_mass_g": 0.02}, strikes_planned=5, status="complete", sessions=2,
        audio_sessions=[{"session": 0, "first_frame": 0}, {"session": 1, "first_frame": 6 * SR}]))
    with open_bench_log(run, "clock.csv") as clock:
        for t in (0.5 * i for i in range(20)):
            s = int(t >= 6.0)
            clock.write({"host_time_s": host(t, s), "stream_time_s": t, "frame": int(t * SR), "session": s})
    with open_bench_log(run, "hammer.csv") as hammer:
        for k, (t, s) in enumerate(strikes):
            hammer.write({"strike": k, "seq": k + 1, "host_time_s": host(t, s), "audio_time_s": t, "pulse_ms": 40,
                          "status": "interrupted" if k == 2 else "ok", "session": s})
    readings = [(0, "pre-strike", 10.00, 0), (1, "pre-strike", 10.48, 0), (2, "pre-strike", 11.12, 0),
                (3, "resume", 11.80, 1), (3, "pre-strike", 11.80, 1), (4, "pre-strike", 12.30, 1),
                (5, "final", 12.70, 1)]
    with open_bench_log(run, "balance.csv") as balance:
        for k, purpose, mass, s in readings:
            balance.write({"strike": k, "purpose": purpose, "mass_g": mass, "stable": True, "status": "ok",
                           "session": s, "host_time_s": 0.0})
    return run


@pytest.mark.parametrize("case", ["killed after the strike", "stopped during the pulse"])
def test_a_strike_is_judged_on_its_own_session_only(tmp_path, case):
    """Issue 15.1. Killed: strike 2's time lies 19 ms past the end of session 0's recording (its last
    frames never reached the disk), and session 1 opens with a flow (the hopper heard at the restart):
    it must not become strike 2's. Stopped: strike 2 rang 10 ms before the recording stopped, its
    ring cut. Either way the release of strike 2 cannot be judged: τ blank, not clogged, mass kept."""
    from hopperlab.analysis.stats import summarize_discharges

    base = [(1.0, 1.5), (3.0, 3.8), (7.0, 7.6), (8.5, 9.0)]
    if case == "killed after the strike":
        t2, flows, rings, where = 6.019, base + [(6.1, 6.5)], [1.0, 3.0, 7.0, 8.5], "0.019 s after"
    else:
        t2, flows, rings, where = 5.99, base, [1.0, 3.0, 5.99, 7.0, 8.5], "0.010 s before"
    run = _run_cut_by_a_stop(tmp_path, t2, sorted(flows), rings)
    summary = reduce_bench_run(run)
    d = read_discharges(run)
    assert np.isnan(d.loc[2, "duration_s"]) and not d.loc[2, "clogged"] and not d.loc[2, "excluded"]
    assert f"strike {where} the recording of session 0 stopped" in d.loc[2, "note"]
    assert "no flow after strike" not in d.loc[2, "note"]
    assert d.loc[2, "mass_g"] == pytest.approx(11.80 - 11.12)  # ended by the restart's reading
    # the other strikes are judged as before, on their own audio
    assert d["duration_s"].drop(index=2).tolist() == pytest.approx([0.5, 0.8, 0.6, 0.5], abs=0.02)
    assert d["clogged"].drop(index=2).tolist() == [True, True, True, True]
    assert summary["n_unjudged"] == 1 and summary["n_no_flow"] == 0 and summary["n_unheard_flows"] == 0
    # the restart's flow is nobody's strike's (a spontaneous flow), never strike 2's
    assert summary["n_unattributed_events"] == (1 if case == "killed after the strike" else 0)
    stats = summarize_discharges(d)
    assert stats["n_failed_releases"] == 0
    # ⟨m⟩ over all five masses, strike 2's censored: Σm / 4 clogs; ⟨τ⟩ over the four heard flows
    assert stats["mean_mass_g"]["value"] == pytest.approx((12.70 - 10.00) / 4)
    assert stats["mean_duration_s"]["value"] == pytest.approx((0.5 + 0.8 + 0.6 + 0.5) / 4, abs=0.01)


def test_a_silent_recording_is_reduced_from_the_balance_alone(tmp_path):
    """A microphone unplugged or muted records zeros: no strike is read as a failed release (τ = 0)
    and no discharge as censored; the masses are the hand-built ones, as in a balance-only run."""
    import soundfile as sf

    from hopperlab.audio.bench_run import SILENT_AUDIO, format_report

    run = build_run(tmp_path)
    for wav in (run / "audio").glob("*.wav"):
        info = sf.info(str(wav))
        sf.write(str(wav), np.zeros(info.frames, np.int16), info.samplerate, subtype="PCM_16")
    summary = reduce_bench_run(run)
    d = read_discharges(run)
    assert d["duration_s"].isna().all()  # τ unknown, not 0
    assert d["mass_g"].tolist() == pytest.approx([0.48, 0.64, 0.95, 0.55], abs=1e-9)
    assert d["clogged"].all() and (d["source"] == "bench:balance").all()
    assert all(note.startswith(SILENT_AUDIO) for note in d["note"])
    assert summary["audio_quality"]["verdict"] == "silent" and summary["n_no_flow"] == 0
    assert format_report(summary).startswith(SILENT_AUDIO)


# -- the segments must play back as one recording --------------------------------------------------------
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=20, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(segment=st.sampled_from([0, 1]), cut_frames=st.integers(1, 3 * SR - 1), odd_byte=st.booleans())
def test_a_segment_cut_at_the_end_of_its_session_misplaces_nothing(tmp_path_factory, segment, cut_frames, odd_byte):
    """A finalised segment cut short (a copy that stopped) loses its session's last frames. The next
    session is placed from where its own first segment starts, so its strikes stay on their flows;
    a strike after the cut has τ unknown. The report says what is missing and what was moved."""
    from hopperlab.audio.bench_run import format_report

    run = build_run(tmp_path_factory.mktemp("cut"))
    wav = run / "audio" / f"audio_000{segment}.wav"
    data = wav.read_bytes()
    wav.write_bytes(data[:len(data) - 2 * cut_frames - odd_byte])  # 16-bit mono: 2 bytes a frame
    lost = cut_frames + odd_byte  # a partial frame left at the end is not a frame
    frames = (6 if segment == 0 else 3) * SR
    summary = reduce_bench_run(run)
    notes = summary["audio_notes"]
    assert notes[0].startswith(f"{wav.name} cut short: it holds {frames - lost} of the {frames} frames")
    assert f"audio: {notes[0]}" in format_report(summary)
    d = read_discharges(run)
    assert d["start_s"].tolist() == pytest.approx(STRIKES, abs=1e-9)  # on the run's own clock
    audio_end = (6.0 if segment == 0 else 9.0) - lost / SR  # where the cut session's audio now ends
    assert d["duration_s"].iloc[3] == pytest.approx(0.6, abs=0.02) or segment == 1 and audio_end < 7.8
    if segment == 0:  # session 1 moved back by the frames lost before it, onto its own audio
        assert notes[1] == (f"session 1 placed from frame {6 * SR - lost} of the audio, not {6 * SR}: "
                            "the segment before it is cut short")
        if audio_end > 1.7:
            assert d["duration_s"].iloc[0] == pytest.approx(0.5, abs=0.02)
        if audio_end < 5.0:
            assert np.isnan(d["duration_s"].iloc[2]) and "after the recording of session 0 stopped" in d["note"].iloc[2]


def _three_segments(run):
    """build_run's session 0 split into two segments (0-3 s, 3-6 s); session 1 in the third."""
    import json

    import soundfile as sf

    audio = run / "audio"
    (audio / "audio_0001.wav").rename(audio / "audio_0002.wav")
    x, sr = sf.read(str(audio / "audio_0000.wav"), dtype="int16")
    sf.write(str(audio / "audio_0000.wav"), x[:3 * sr], sr, subtype="PCM_16")
    sf.write(str(audio / "audio_0001.wav"), x[3 * sr:], sr, subtype="PCM_16")
    meta = json.loads((run / "run.json").read_text())
    meta["audio_sessions"][1]["first_segment"] = 2
    (run / "run.json").write_text(json.dumps(meta))


def test_a_segment_cut_inside_its_session_is_refused(tmp_path):
    """Frames lost inside a session would place every later strike of it too early: one line."""
    from hopperlab.errors import InputError

    run = build_run(tmp_path)
    _three_segments(run)
    assert reduce_bench_run(run, write=False)["n_flows"] == 4  # split, the run reads as before
    wav = run / "audio" / "audio_0000.wav"
    wav.write_bytes(wav.read_bytes()[:-2 * 800])
    with pytest.raises(InputError) as exc:
        reduce_bench_run(run)
    assert str(exc.value) == (f"{wav}: cut short (its header promises {3 * SR} frames, the file holds {3 * SR - 800}) "
                              "before the end of its session's recording: every later strike would be placed "
                              "0.050 s too early; restore it")
    assert not (run / "discharges.csv").exists()


def test_a_segment_with_no_frames_keeps_its_place(tmp_path):
    """A recorder killed as it opened a segment leaves a header without frames (or nothing at all):
    it holds no audio, and the run is read as without it, said in the report. probe refused it, so
    the run could not be analysed at all."""
    import soundfile as sf

    run = build_run(tmp_path)
    _three_segments(run)
    audio = run / "audio"
    (audio / "audio_0002.wav").rename(audio / "audio_0003.wav")
    with sf.SoundFile(str(audio / "audio_0002.wav"), "w", samplerate=SR, channels=1, subtype="PCM_16", format="WAV"):
        pass  # the header only
    import json

    meta = json.loads((run / "run.json").read_text())
    meta["audio_sessions"][1]["first_segment"] = 3  # the killed opening was session 0's last act
    (run / "run.json").write_text(json.dumps(meta))
    summary = reduce_bench_run(run)
    assert "audio_0002.wav holds no frames (a recorder stopped as it opened it)" in summary["audio_notes"]
    assert read_discharges(run)["duration_s"].tolist() == pytest.approx([0.5, 0.8, 1.0, 0.6], abs=0.02)
    (audio / "audio_0002.wav").write_bytes(b"")
    assert reduce_bench_run(run)["n_flows"] == 4


@pytest.mark.parametrize("damage, said", [
    ("delete 0", "audio_0000.wav: missing (the recording has 1 of its 2 segments)"),
    ("first_frame", "session 1 started at frame 95000 in segment 1, but the audio holds 96000 frames before it"),
    ("first_segment", "session 1 started at frame 96000 in segment 3, but the audio holds only 2 segment(s)"),
])
def test_a_lost_segment_or_a_session_off_its_frame_is_refused(tmp_path, damage, said):
    import json

    run = build_run(tmp_path)
    if damage.startswith("delete"):
        (run / "audio" / f"audio_000{damage[-1]}.wav").unlink()
    else:
        meta = json.loads((run / "run.json").read_text())
        key, value = ("first_frame", 95000) if damage == "first_frame" else ("first_segment", 3)
        meta["audio_sessions"][1][key] = value
        (run / "run.json").write_text(json.dumps(meta))
    from hopperlab.errors import InputError

    with pytest.raises(InputError) as exc:
        reduce_bench_run(run)
    assert said in str(exc.value) and "\n" not in str(exc.value)
    assert not (run / "discharges.csv").exists()


def test_a_session_whose_audio_never_reached_the_disk_is_judged_as_after_the_recording(tmp_path):
    """Killed before its first frame was written (or its only segment lost at the end): the last
    session starts where the audio ends, so no strike is misplaced; its strikes have τ unknown and
    say why, their masses kept."""
    run = build_run(tmp_path)
    (run / "audio" / "audio_0001.wav").unlink()
    summary = reduce_bench_run(run)
    d = read_discharges(run)
    assert d["duration_s"].tolist()[:3] == pytest.approx([0.5, 0.8, 1.0], abs=0.02)
    assert np.isnan(d["duration_s"].iloc[3]) and "after the recording of session 1 stopped" in d["note"].iloc[3]
    assert d["mass_g"].iloc[3] == pytest.approx(0.55) and summary["n_unjudged"] == 1


def test_a_stale_header_at_a_resume_moves_the_next_session_onto_its_audio(tmp_path):
    """A crash between a block's write and its header update leaves a header that counts fewer frames
    than the file holds. The runner counted the frames with libsndfile when it resumed (the
    header's count), the analysis reads them all: session 1 is placed from its own segment's start,
    and the report says so."""
    import json
    import struct

    run = build_run(tmp_path)
    wav = run / "audio" / "audio_0000.wav"
    data = bytearray(wav.read_bytes())
    stale = 6 * SR - 1024  # one block short
    assert data[36:40] == b"data"  # soundfile's 44-byte header: the data chunk's size at 40
    data[40:44] = struct.pack("<I", 2 * stale)
    data[4:8] = struct.pack("<I", 36 + 2 * stale)
    wav.write_bytes(bytes(data))
    meta = json.loads((run / "run.json").read_text())
    meta["audio_sessions"][1]["first_frame"] = stale
    (run / "run.json").write_text(json.dumps(meta))
    # the clock of session 1 counted on from the stale count
    rows = (run / "clock.csv").read_text().splitlines()
    out = [rows[0]]
    for line in rows[1:]:
        cells = line.split(",")
        header = rows[0].split(",")
        if cells[header.index("session")] == "1":
            cells[header.index("frame")] = str(int(cells[header.index("frame")]) - 1024)
        out.append(",".join(cells))
    (run / "clock.csv").write_text("\n".join(out) + "\n")
    summary = reduce_bench_run(run)
    assert summary["audio_notes"] == [f"session 1 placed from frame {6 * SR} of the audio, not {stale}: the segment "
                                      "before it held frames after its header's count when the run resumed"]
    d = read_discharges(run)
    assert d["duration_s"].tolist() == pytest.approx([0.5, 0.8, 1.0, 0.6], abs=0.02)
