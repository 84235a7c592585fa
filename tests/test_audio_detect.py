"""Avalanche detection on synthetic recordings with known intervals (hopperlab.audio.detect)."""

import numpy as np
import pytest
import soundfile as sf

from hopperlab.audio import detect_avalanches
from hopperlab.audio.synth import Scene, write_wav
from hopperlab.errors import InputError

TOL = 0.04  # s: the tolerance on start and duration

# A session: 10 strikes; those at 17 s and 49 s fail (a ring, no flow); flows start 5-30 ms
# after their strike and their levels span 20 dB; the last flow has no strike (outlet opened).
STRIKES = [1.0, 9.0, 17.0, 25.0, 33.0, 41.0, 49.0, 57.0, 65.0, 73.0]
FLOWS = [(1.012, 4.3), (9.025, 9.65), (25.006, 31.2), (33.03, 35.0), (41.018, 41.9),
         (57.011, 62.4), (65.02, 66.1), (73.009, 78.5), (81.0, 83.5)]
LEVELS = [-26.0, -46.0, -31.0, -41.0, -36.0, -29.0, -44.0, -34.0, -38.0]


def scene(**kw):
    args = dict(flows=FLOWS, strikes=STRIKES, sample_rate=44100, seed=3, duration_s=85.0, flow_db=LEVELS,
                hum_db=-24.0, noise_db=-62.0)
    args.update(kw)
    return Scene(**args)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = tmp_path_factory.mktemp("audio") / "session.wav"
    write_wav(path, scene())
    return path


def assert_matches(events, truth, *, starts=None):
    """Every truth interval found once (start, duration within TOL), nothing else."""
    assert len(events) == len(truth), (events, truth)
    for ev, (a, b), s in zip(events, truth, starts or [None] * len(truth)):
        assert abs(ev["start_s"] - (a if s is None else s)) <= TOL, (ev, a, b)
        assert abs(ev["start_s"] - a) <= TOL, (ev, a, b)
        assert abs(ev["duration_s"] - (b - a)) <= TOL, (ev, a, b)
        assert ev["end_s"] == pytest.approx(ev["start_s"] + ev["duration_s"], abs=2e-6)


def test_every_avalanche_found_without_strikes(session):
    res = detect_avalanches(session)
    assert_matches(res.events, FLOWS)
    assert all(ev["clogged"] for ev in res.events)
    assert "strike_index" not in res.events[0]
    assert res.params["rings_rejected"] == 2  # the two failed strikes
    assert res.sample_rate == 44100 and res.duration_s == pytest.approx(85.0)
    # the floor is estimated from the recording, the thresholds sit above it
    p = res.params
    assert p["threshold"] == "auto"
    assert p["noise_floor_db"] < p["off_db"] < p["on_db"] < p["flow_db"]


def test_strikes_attribute_each_flow_and_failed_strikes_are_zero(session):
    res = detect_avalanches(session, strikes=STRIKES)
    by_strike = {ev["strike_index"]: ev for ev in res.events if ev["strike_index"] is not None}
    assert sorted(by_strike) == list(range(len(STRIKES)))
    flows = iter(FLOWS)
    for k, t in enumerate(STRIKES):
        ev = by_strike[k]
        assert ev["start_s"] == pytest.approx(t)
        if t in (17.0, 49.0):
            assert ev["duration_s"] == 0.0 and ev["end_s"] == ev["start_s"] and ev["clogged"]
            continue
        a, b = next(flows)
        assert abs(ev["end_s"] - b) <= TOL
        assert abs(ev["duration_s"] - (b - a)) <= TOL
    spontaneous = [ev for ev in res.events if ev["strike_index"] is None]
    assert_matches(spontaneous, FLOWS[-1:])
    assert [ev["start_s"] for ev in res.events] == sorted(ev["start_s"] for ev in res.events)


def test_strikes_from_hammer_csv(session, tmp_path):
    csv_path = tmp_path / "hammer.csv"
    rows = ["seq,host_time_s,audio_time_s,pulse_ms,board_on_us,board_off_us,status"]
    rows += [f"{i},{100 + t},{t},30,{i},{i + 1},ok" for i, t in enumerate(STRIKES)]
    rows.insert(3, "99,101.5,,30,0,0,ok")  # not placed on the audio clock: skipped
    rows.insert(5, "98,102.5,5.0,30,0,0,ERR COOLDOWN 300")  # refused by the firmware: skipped
    csv_path.write_text("\n".join(rows) + "\n")
    from_csv = detect_avalanches(session, strikes=csv_path)
    assert from_csv.events == detect_avalanches(session, strikes=STRIKES).events
    assert from_csv.params["strike_times_s"] == STRIKES


def test_result_does_not_depend_on_block_size(session):
    ref = detect_avalanches(session, blocksize=1 << 16)
    whole = detect_avalanches(session, blocksize=sf.info(str(session)).frames)
    for bs in (4097, 22050 * 3 + 1):
        res = detect_avalanches(session, blocksize=bs, strikes=STRIKES)
        assert np.array_equal(res.envelope_db, ref.envelope_db)
        assert res.events == detect_avalanches(session, strikes=STRIKES).events
    assert np.array_equal(whole.envelope_db, ref.envelope_db)
    assert whole.events == ref.events


def test_float_recording_is_block_size_independent_too(tmp_path):
    sc = scene(flows=FLOWS[:3], strikes=STRIKES[:4], flow_db=LEVELS[:3], duration_s=32.0, sample_rate=48000)
    path = tmp_path / "float.wav"
    write_wav(path, sc, subtype="FLOAT")
    a = detect_avalanches(path, blocksize=5001)
    b = detect_avalanches(path, blocksize=1 << 20)
    assert a.params["arithmetic"] == "float32"
    assert np.array_equal(a.envelope_db, b.envelope_db) and a.events == b.events
    assert_matches(a.events, FLOWS[:3])


def test_segments_back_to_back_equal_one_file(session, tmp_path):
    data, rate = sf.read(str(session), dtype="int16")
    cuts = [0, 300_001, 1_700_003, 2_222_222, len(data)]
    paths = []
    for i in range(len(cuts) - 1):
        p = tmp_path / f"seg{i:03d}.wav"
        sf.write(str(p), data[cuts[i] : cuts[i + 1]], rate, subtype="PCM_16")
        paths.append(p)
    one = detect_avalanches(session, strikes=STRIKES)
    segs = detect_avalanches(paths, strikes=STRIKES)
    assert np.array_equal(segs.envelope_db, one.envelope_db)
    assert segs.events == one.events
    assert segs.duration_s == pytest.approx(one.duration_s)


@pytest.mark.parametrize("rate", [8000, 16000, 48000])
def test_other_sample_rates(tmp_path, rate):
    flows, strikes = [(0.51, 2.0), (6.02, 9.1)], [0.5, 4.0, 6.0]
    sc = Scene(flows, strikes, rate, seed=rate, duration_s=11.0, flow_db=[-30.0, -42.0])
    path = tmp_path / f"r{rate}.wav"
    write_wav(path, sc)
    res = detect_avalanches(path)
    assert_matches(res.events, flows)
    with_strikes = detect_avalanches(path, strikes=strikes)
    assert [ev["duration_s"] == 0 for ev in with_strikes.events] == [False, True, False]


def test_flow_still_running_at_next_strike_is_censored(tmp_path):
    # the hammer fires at 9 s while the flow released at 1 s still runs: cut there, censored
    flows, strikes = [(1.01, 12.0)], [1.0, 9.0]
    path = tmp_path / "cut.wav"
    write_wav(path, Scene(flows, strikes, 22050, seed=5, duration_s=14.0))
    ev = detect_avalanches(path, strikes=strikes).events
    assert [e["strike_index"] for e in ev] == [0, 1]
    assert ev[0]["end_s"] == pytest.approx(9.0) and not ev[0]["clogged"]
    assert ev[1]["start_s"] == pytest.approx(9.0) and abs(ev[1]["end_s"] - 12.0) <= TOL and ev[1]["clogged"]
    # and a flow still running when the recording ends is censored as well
    path2 = tmp_path / "end.wav"
    write_wav(path2, Scene([(1.01, 5.0)], [1.0], 22050, seed=5, duration_s=4.0))
    (only,) = detect_avalanches(path2).events
    assert not only["clogged"] and abs(only["end_s"] - 4.0) <= TOL


def test_loud_ring_without_flow_is_not_an_avalanche(tmp_path):
    # rings 20-40 dB above a quiet flow level, several failed strikes in a row
    strikes = [1.0, 3.0, 5.0, 7.0]
    path = tmp_path / "rings.wav"
    write_wav(path, Scene([(7.015, 9.0)], strikes, 44100, seed=9, duration_s=10.0, flow_db=-46.0, ring_db=-3.0))
    res = detect_avalanches(path)
    assert_matches(res.events, [(7.015, 9.0)])
    assert res.params["rings_rejected"] == 3


def test_stereo_channel_choice_and_mix(tmp_path):
    sc = scene(flows=FLOWS[:2], strikes=STRIKES[:2], flow_db=[-30.0, -36.0], duration_s=12.0)
    x = sc.render()
    quiet = Scene((), (), 44100, seed=77, duration_s=12.0).render()
    path = tmp_path / "stereo.wav"
    sf.write(str(path), np.stack([quiet, x], axis=1), 44100, subtype="PCM_16")
    assert_matches(detect_avalanches(path, channel=1).events, FLOWS[:2])
    assert_matches(detect_avalanches(path, channel="mix").events, FLOWS[:2])
    assert detect_avalanches(path, channel=None).params["channel"] == "mix"
    assert detect_avalanches(path, channel=0).events == []
    with pytest.raises(InputError, match="channel 2 out of range"):
        detect_avalanches(path, channel=2)


def test_silence_and_noise_only_give_no_events(tmp_path):
    silent = tmp_path / "silent.wav"
    sf.write(str(silent), np.zeros(44100 * 3, np.int16), 44100, subtype="PCM_16")
    res = detect_avalanches(silent)
    assert res.events == [] and res.params["on_db"] is None
    # nothing in the band: the background is unknown, not the 0 dB of full scale
    assert res.quality["verdict"] == "silent" and res.quality["background_db"] is None
    noise = tmp_path / "noise.wav"
    write_wav(noise, Scene((), (), 44100, seed=1, duration_s=5.0))
    res = detect_avalanches(noise, strikes=[1.0, 2.5])
    assert [ev["duration_s"] for ev in res.events] == [0.0, 0.0]
    assert res.params["flow_db"] is None


def test_fixed_thresholds_override_and_are_echoed(session):
    auto = detect_avalanches(session)
    fixed = detect_avalanches(session, on_db=auto.params["on_db"] + 3, off_db=auto.params["off_db"] + 1)
    assert fixed.params["threshold"] == "fixed"
    assert fixed.params["on_db"] == pytest.approx(auto.params["on_db"] + 3)
    assert_matches(fixed.events, FLOWS)
    # an on level above every flow finds nothing
    assert detect_avalanches(session, on_db=0.0, off_db=-1.0).events == []
    with pytest.raises(InputError, match="off level"):
        detect_avalanches(session, on_db=-50.0, off_db=-40.0)


def test_params_echo_everything_needed_to_reproduce(session):
    res = detect_avalanches(session, min_gap_s=0.1, smooth_s=0.012)
    p = res.params
    again = detect_avalanches(
        p["files"], channel=p["channel"], centre_hz=p["centre_hz_requested"], hop_s=p["hop_s"],
        smooth_s=p["smooth_s"], on_db=p["on_db"], off_db=p["off_db"], min_gap_s=p["min_gap_s"],
        min_duration_s=p["min_duration_s"], ring_peak_s=p["ring_peak_s"], ring_max_s=p["ring_max_s"],
        ring_tol_db=p["ring_tol_db"], attach_s=p["attach_s"])
    assert again.events == res.events
    assert p["band_hz"][0] < p["centre_hz"] < p["band_hz"][1]


def test_bad_parameters_are_one_line_errors(session):
    with pytest.raises(InputError, match="min_gap_s"):
        detect_avalanches(session, min_gap_s=-1)
    with pytest.raises(InputError, match="strictly increasing"):
        detect_avalanches(session, strikes=[3.0, 2.0])
    with pytest.raises(InputError, match="centre_hz"):
        detect_avalanches(session, centre_hz=50.0)


def test_short_flows_right_after_a_ring_are_kept(tmp_path):
    strikes = [1.0, 4.0, 7.0, 10.0]
    flows = [(s + 0.015, s + 0.015 + d) for s, d in zip(strikes, (0.1, 0.2, 0.3, 0.6))]
    path = tmp_path / "short.wav"
    write_wav(path, Scene(flows, strikes, 22050, seed=1, duration_s=12.0, flow_db=-40.0))
    assert_matches(detect_avalanches(path).events, flows)
    ev = detect_avalanches(path, strikes=strikes).events
    assert [abs(e["end_s"] - b) <= TOL and e["duration_s"] > 0 for e, (a, b) in zip(ev, flows)] == [True] * 4


def test_closely_spaced_strikes_do_not_claim_the_next_flow(tmp_path):
    # strike spacing (0.7 s) shorter than attach_s (1 s), as on a time-compressed virtual bench:
    # each strike gets its own flow, every flow clogged before the next strike
    strikes = [1.0, 1.7, 2.4, 3.1]
    flows = [(1.006, 1.35), (1.702, 2.1), (2.403, 2.65), (3.101, 3.55)]
    path = tmp_path / "dense.wav"
    write_wav(path, Scene(flows, strikes, 22050, seed=11, duration_s=4.5))
    ev = detect_avalanches(path, strikes=strikes, attach_s=1.0).events
    assert [e["strike_index"] for e in ev] == [0, 1, 2, 3]
    assert all(e["clogged"] for e in ev), ev
    for e, (a, b), t in zip(ev, flows, strikes):
        assert e["start_s"] == pytest.approx(t) and abs(e["end_s"] - b) <= TOL


@pytest.mark.parametrize("rate", [8000, 44100])
def test_an_excerpt_on_the_window_grid_sees_the_windows_of_the_whole(tmp_path, rate):
    """window_grid_samples: an excerpt starting at a multiple of it has the whole recording's envelope frames
    and granular windows (past its first windows, where the filter and the spans start up); one starting a
    few samples off the grid sees the same sound through shifted windows (the live view's windows, decision
    0020, judged a borderline flow otherwise until they were put on the grid)."""
    from hopperlab.audio.detect import window_grid_samples

    sc = Scene([(1.01, 3.5), (5.02, 5.3), (7.0, 9.5)], [1.0, 5.0, 7.0], rate, seed=11, duration_s=10.0,
               flow_db=[-30.0, -36.0, -42.0], hum_db=-40.0)
    whole_path = tmp_path / "whole.wav"
    write_wav(whole_path, sc)
    x, _ = sf.read(whole_path, dtype="int16")
    whole = detect_avalanches(whole_path)
    grid = window_grid_samples(rate)
    frame = grid // whole.window_frames  # samples per envelope frame
    assert grid % frame == 0 and abs(grid / rate - 0.016) < 0.002  # a 16 ms window hop in whole frames

    def windows(start):
        path = tmp_path / f"from{start}.wav"
        sf.write(path, x[start:], rate, subtype="PCM_16")
        return detect_avalanches(path)

    k = 97  # windows skipped: the excerpt starts 1.55 s in, in quiet
    part = windows(k * grid)
    skip = 8  # windows at the excerpt's start that see its edge
    g_whole, g_part = whole.granular_windows[k + skip:], part.granular_windows[skip:]
    n = min(len(g_whole), len(g_part))
    assert n > 400 and g_part[:n].sum() > 100
    assert np.array_equal(g_part[:n], g_whole[:n])
    e0 = (k + skip) * whole.window_frames
    m = min(len(whole.envelope_db) - e0, len(part.envelope_db) - skip * whole.window_frames)
    assert np.allclose(part.envelope_db[skip * whole.window_frames:][:m], whole.envelope_db[e0:][:m], atol=1e-4)
    off = windows(k * grid + frame // 2 + 1)  # half a frame and a sample off the grid
    assert not np.array_equal(off.granular_windows[skip:][:n], g_whole[:n])


@pytest.mark.parametrize("smooth_s", [0.001, 0.003, 0.02])
def test_the_narrowest_smoothing_allowed_finds_the_same_avalanches(session, smooth_s):
    """smooth_s from just over one envelope frame (44 samples at 44.1 kHz: 0.9977 ms; the moving average
    is then 3 frames wide) to 20 ms: every avalanche found, as with the default 10 ms."""
    res = detect_avalanches(session, smooth_s=smooth_s)
    assert_matches(res.events, FLOWS)


@pytest.mark.parametrize("smooth_s", [0.0, 0.0005, 44 / 44100])
def test_a_smoothing_of_one_frame_or_less_is_refused(session, smooth_s):
    """Up to one frame the moving average is one frame wide: the raw envelope's level steps split one
    flow into several (12-13 flows found of the 9 here), and two touching pieces once crashed the merge.
    Refused in one line, before the recording is read."""
    with pytest.raises(InputError, match=r"^smooth_s = .* s is not longer than one envelope frame \(0\.9977 ms\): "
                                         r".*use smooth_s > 0\.0009977 s \(default 0\.01\)$"):
        detect_avalanches(session, smooth_s=smooth_s)
