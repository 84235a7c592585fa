"""The granular window test (hopperlab.audio.granular) against signals whose statistics are known,
and the lab-noise generator (hopperlab.audio.labnoise)."""

import numpy as np
import pytest

from hopperlab.audio.envelope import EnvelopeStream
from hopperlab.audio.granular import GRANULAR_DEFAULTS, window_features
from hopperlab.audio.labnoise import active_rms, automatic_gain, fan, impacts, speech

FS = 44100


def features(x, **kw):
    st = EnvelopeStream(FS)
    a, s = st.push_power(np.asarray(x, np.float32))
    return window_features(a, s, st.frame_s, **kw)


def test_gaussian_noise_impulsiveness_is_sqrt_2_over_pi():
    x = np.random.default_rng(0).standard_normal(FS * 4) * 0.05
    r, p = features(x)
    assert np.median(r) == pytest.approx(np.sqrt(2 / np.pi), abs=0.01)  # E|g| / rms g
    assert np.mean(r < GRANULAR_DEFAULTS["r_max"]) < 0.02  # a fan is not granular


def test_tone_impulsiveness_is_2_sqrt2_over_pi():
    t = np.arange(FS * 2) / FS
    r, _ = features(0.1 * np.sin(2 * np.pi * 5000 * t))
    assert np.median(r[2:-2]) == pytest.approx(2 * np.sqrt(2) / np.pi, abs=0.01)  # mean|sin| / rms sin


def test_pulse_train_at_a_voice_pitch_is_periodic_and_shot_noise_is_not():
    rng = np.random.default_rng(1)
    n = FS * 3
    burst = np.hanning(45) * np.sin(2 * np.pi * 5000 * np.arange(45) / FS)  # 1 ms burst in the band
    voiced = np.zeros(n)
    for i in range(0, n - 45, int(FS / 150)):  # glottal pulses at 150 Hz
        voiced[i : i + 45] += burst
    _, p_voiced = features(voiced * 0.1)
    shot = np.zeros(n)
    for i in rng.integers(0, n - 45, 1500 * 3):  # 1500 impacts per second at random times
        shot[i : i + 45] += burst * rng.lognormal(0, 0.5)
    r_shot, p_shot = features(shot * 0.05)
    assert np.median(p_voiced) > GRANULAR_DEFAULTS["p_max"] + 0.2  # a 6.7 ms period on 1 ms frames: ~0.7
    assert np.median(p_shot) < 0.3
    assert GRANULAR_DEFAULTS["r_min"] < np.median(r_shot) < GRANULAR_DEFAULTS["r_max"]


def test_periodicity_only_where_asked():
    x = np.random.default_rng(2).standard_normal(FS) * 0.05
    st = EnvelopeStream(FS)
    a, s = st.push_power(x.astype(np.float32))
    want = np.zeros(len(a) // 16, bool)
    want[10:20] = True
    r, p = window_features(a, s, st.frame_s, candidates=want)
    assert np.isfinite(p[10:20]).all() and np.isnan(p[:10]).all() and np.isnan(p[20:]).all()
    _, p2 = window_features(a, s, st.frame_s, candidates=want, r_range=(0.0, 0.5))  # Gaussian r = 0.8: none
    assert np.isnan(p2).all()


def test_power_frames_are_the_mean_square():
    x = np.random.default_rng(3).standard_normal(FS).astype(np.float32) * 0.1
    st = EnvelopeStream(FS)
    a, s = st.push_power(x)
    y = EnvelopeStream(FS).filter(x).astype(np.float64) / st.decimation
    hop = st.hop_d
    ref = np.mean(y[: len(s) * hop].reshape(-1, hop) ** 2, axis=1)
    assert s == pytest.approx(ref, rel=1e-5)
    assert np.array_equal(a, EnvelopeStream(FS).push(x))


def test_lab_sources_have_their_levels(tmp_path):
    n = FS * 3
    assert np.std(fan(n, FS, seed=1)) == pytest.approx(1.0, rel=1e-3)
    imp = impacts([0.5, 1.5], n, FS, kinds=["step", "door"])
    assert np.max(np.abs(imp)) == pytest.approx(1.0, rel=1e-3)
    assert np.abs(imp[: int(0.49 * FS)]).max() == 0  # nothing before the first impact
    sp = speech("the balance reads twelve grams", sample_rate=FS, cache_dir=tmp_path)
    assert active_rms(sp, FS) == pytest.approx(1.0, rel=1e-3)
    assert len(list(tmp_path.glob("speech_*.wav"))) == 1
    speech("the balance reads twelve grams", sample_rate=FS, cache_dir=tmp_path)  # cached: no second file
    assert len(list(tmp_path.glob("speech_*.wav"))) == 1


def test_automatic_gain_pumps_the_quiet_up():
    rng = np.random.default_rng(4)
    x = rng.standard_normal(FS * 4) * 1e-3  # -60 dBFS
    x[FS : 2 * FS] *= 100.0  # a loud second at -20 dBFS
    y, gain_db = automatic_gain(x, FS, target_db=-20.0, max_gain_db=30.0)
    assert gain_db.max() == pytest.approx(30.0)  # the quiet start gets the most gain
    loud = y[int(1.2 * FS) : int(1.9 * FS)]
    assert 20 * np.log10(np.std(loud)) == pytest.approx(-20.0, abs=1.5)  # held at the target
