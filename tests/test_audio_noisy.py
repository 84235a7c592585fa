"""Detection in a noisy lab (issue 18): speech, a fan, footsteps and a door, a second hopper,
clipping and an automatic gain, mixed into two-minute sessions with known flows.

Speech is spoken by Debian's espeak-ng at test time (cached in a temporary directory); levels
are relative to the flow's RMS. Expected: up to speech -12 dB and fan -12 dB every flow within
40 ms (start and duration) and no other event; louder than that fewer or less exact events
with a lower quality figure, but never an event where no flow was.
"""

import numpy as np
import pytest
import soundfile as sf

from hopperlab.audio import detect_avalanches
from hopperlab.audio.labnoise import lab_session

TOL = 0.04  # s


@pytest.fixture(scope="module")
def make(tmp_path_factory):
    """``make(**lab_session kwargs) -> (wav path, session dict)``, each session written once."""
    root = tmp_path_factory.mktemp("noisy")
    cache, done = root / "speech", {}

    def build(**kw):
        key = tuple(sorted(kw.items()))
        if key not in done:
            s = lab_session(cache_dir=cache, **kw)
            path = root / f"session_{len(done)}.wav"
            sf.write(str(path), s["samples"], s["sample_rate"], subtype="PCM_16")
            done[key] = (path, s)
        return done[key]

    return build


def found(events, flows):
    """Flows matched by an event (start and duration within TOL), and the unmatched events."""
    hits, used = 0, set()
    for a, b in flows:
        for j, e in enumerate(events):
            if j not in used and abs(e["start_s"] - a) <= TOL and abs(e["duration_s"] - (b - a)) <= TOL:
                hits += 1
                used.add(j)
                break
    return hits, [e for j, e in enumerate(events) if j not in used]


def overlap(e, flows):
    """Seconds of event ``e`` that lie inside the true flows."""
    return sum(max(0.0, min(e["end_s"], b) - max(e["start_s"], a)) for a, b in flows)


def assert_exact(res, flows):
    hits, extra = found(res.events, flows)
    assert hits == len(flows) and not extra, (hits, extra)


def assert_discharges(res, s):
    """With strikes: one discharge per strike ending within TOL of its flow; nothing else."""
    dis = [e for e in res.events if e["kind"] == "discharge"]
    assert [e["strike_index"] for e in dis] == list(range(len(s["strikes"])))
    for e, t, (a, b) in zip(dis, s["strikes"], s["flows"]):
        assert e["start_s"] == pytest.approx(t)
        assert abs(e["end_s"] - b) <= TOL, (e, a, b)
        assert e["clogged"]


@pytest.mark.parametrize("level", [-24, -18, -12])
def test_speech_up_to_minus_12_db_every_flow_no_false_event(make, level):
    path, s = make(speech_re_flow_db=level, seed=1)
    res = detect_avalanches(path)
    assert_exact(res, s["flows"])
    q = res.quality
    assert q["verdict"] == "good" and q["contrast_db"] > 12
    assert q["non_granular_share"] > 0 and res.noise  # the speech is seen, and reported apart
    for n in res.noise:  # every noise segment lies in the speech, none in a flow
        assert overlap(n, s["flows"]) < 0.5 * n["duration_s"]
    with_strikes = detect_avalanches(path, strikes=s["strikes"])
    assert_discharges(with_strikes, s)
    assert all(e["kind"] == "discharge" for e in with_strikes.events)


@pytest.mark.parametrize("seed", [2, 3])
def test_other_voices_and_sentences_at_minus_12_db(make, seed):
    path, s = make(speech_re_flow_db=-12, seed=seed)
    assert_exact(detect_avalanches(path), s["flows"])


def test_fan_at_minus_12_db_and_with_speech(make):
    path, s = make(fan_re_flow_db=-12, seed=4)
    res = detect_avalanches(path)
    assert_exact(res, s["flows"])
    assert res.noise == []  # a steady fan is the background, not an event
    path, s = make(fan_re_flow_db=-12, speech_re_flow_db=-12, seed=5)
    res = detect_avalanches(path)
    assert_exact(res, s["flows"])
    assert_discharges(detect_avalanches(path, strikes=s["strikes"]), s)


def test_louder_speech_degrades_gracefully(make):
    quality = []
    for level in (-24, -12, -6, 0):
        path, s = make(speech_re_flow_db=level, seed=1)
        res = detect_avalanches(path)
        # never an event where no flow was: each lies mostly inside a true flow
        for e in res.events:
            assert overlap(e, s["flows"]) >= 0.8 * e["duration_s"], (level, e)
        assert len(res.events) <= len(s["flows"])
        quality.append(res.quality)
        strikes = detect_avalanches(path, strikes=s["strikes"])
        assert [e for e in strikes.events if e["kind"] != "discharge"] == []
    contrast = [q["contrast_db"] for q in quality]
    share = [q["non_granular_share"] for q in quality]
    assert contrast == sorted(contrast, reverse=True) and contrast[0] - contrast[-1] > 15
    assert share == sorted(share) and share[-1] > 0.2
    assert quality[0]["verdict"] == "good" and quality[-1]["verdict"] != "good"


def test_speech_alone_is_never_a_flow(make):
    # the same lab with the hopper silent: speech at the same absolute level, no flow, no ring
    path, s = make(speech_re_flow_db=-6, seed=1, hopper=False)
    assert s["flows"] == [] and s["noise"]
    res = detect_avalanches(path)
    assert res.events == []
    assert res.noise and res.quality["verdict"] in ("poor", "no flow")


def test_footsteps_and_a_door(make):
    path, s = make(footsteps=True, seed=6)
    assert any(w == "door" for _, _, w in s["noise"])
    assert_exact(detect_avalanches(path), s["flows"])
    assert_discharges(detect_avalanches(path, strikes=s["strikes"]), s)


def test_second_hopper_20_db_down(make):
    path, s = make(neighbour_re_flow_db=-20, seed=7)
    other = s["neighbour_flows"]
    res = detect_avalanches(path, strikes=s["strikes"])
    assert_discharges(res, s)
    # the neighbour's flows are granular but no strike released them: reported apart
    spont = [e for e in res.events if e["kind"] == "spontaneous"]
    assert spont and all(e["strike_index"] is None for e in spont)
    for e in spont:
        assert overlap(e, other) >= 0.8 * e["duration_s"] and overlap(e, s["flows"]) < 0.05, e
    # without strikes it is flow too (it is granular sound), and ours are measured exactly
    hits, extra = found(detect_avalanches(path).events, s["flows"])
    assert hits == len(s["flows"])
    assert all(overlap(e, other) >= 0.8 * e["duration_s"] for e in extra)


@pytest.mark.parametrize("gain_db", [20, 30])
def test_clipped_recording(make, gain_db):
    path, s = make(gain_db=gain_db, seed=8)
    x, _ = sf.read(str(path), dtype="float32")
    assert np.mean(np.abs(x) >= 0.999) > 1e-3  # really clipped
    assert_exact(detect_avalanches(path), s["flows"])


def test_automatic_gain(make):
    path, s = make(agc=True, seed=9)
    assert_exact(detect_avalanches(path), s["flows"])
    path, s = make(agc=True, speech_re_flow_db=-12, seed=10)
    assert_exact(detect_avalanches(path), s["flows"])


def test_quality_in_the_json_and_csv(make, hopperlab, tmp_path):
    import csv
    import io
    import json

    path, s = make(speech_re_flow_db=-12, seed=1)
    code, out, err = hopperlab("audio", "durations", path, "--format", "json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["quality"]["verdict"] == "good" and doc["noise"]
    for e in doc["events"]:
        assert e["contrast_db"] > 12 and e["granular_share"] > 0.8 and e["kind"] == "flow"
    code, out, err = hopperlab("audio", "durations", path)
    rows = list(csv.DictReader(io.StringIO(out)))
    assert len(rows) == len(s["flows"]) and float(rows[0]["contrast_db"]) > 12
    png = tmp_path / "q.png"
    code, _, err = hopperlab("audio", "durations", path, "--plot", png)
    assert code == 0 and png.read_bytes()[:4] == b"\x89PNG"


def test_level_only_mode_is_the_old_detector(make):
    # granular=False: every loud pulse that is not a ring is flow; the speech makes events
    path, s = make(speech_re_flow_db=-12, seed=1)
    res = detect_avalanches(path, granular=False)
    hits, extra = found(res.events, s["flows"])
    assert len(extra) > 5
