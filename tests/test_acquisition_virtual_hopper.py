"""The virtual bench's hopper model: physics laws it is built on, checked on a fake clock."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hopperlab.acquisition.virtual_hopper import HopperModel, beverloo_rate_g_per_s, mean_duration_s
from hopperlab.analysis.geometry import gap

GRAIN = {"diameter_mm": 2.5, "density_kg_m3": 2500.0, "material": "glass"}


def rod(h):
    return {"outlet_d": 3.2, "obstacle": "rod", "obstacle_diameter_d": 0.5, "obstacle_height_d": h}


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_beverloo_rate_by_hand():
    # W = C * packing * rho * sqrt(g) * ((a - k) d)^2.5 = 0.58*0.6*2500*sqrt(9.81)*(1.7*2.5e-3 m)^2.5 kg/s
    expected = 0.58 * 0.6 * 2500 * math.sqrt(9.81) * (1.7 * 2.5e-3) ** 2.5 * 1e3
    assert beverloo_rate_g_per_s(3.2, 2.5, 2500) == pytest.approx(expected)
    assert beverloo_rate_g_per_s(1.4, 2.5, 2500) == 0.0  # outlet below k d: no flow


def test_mean_duration_peaks_at_the_optimal_gap():
    hs = np.linspace(0.0, 10.0, 2001)
    taus = [mean_duration_s(rod(h), 1.0, peak_gain=3.0, s_pk_d=2.4) for h in hs]
    h_best = hs[int(np.argmax(taus))]
    # the plugging factor shifts the maximum slightly above the gap optimum
    assert float(gap("rod", h_best, 3.2, 0.5)) == pytest.approx(2.4, abs=0.1)
    assert max(taus) == pytest.approx(3.0, rel=0.05)
    assert mean_duration_s(rod(40.0), 1.0) == pytest.approx(1.0, rel=1e-6)  # far above: tau_inf
    assert mean_duration_s({"outlet_d": 3.2, "obstacle": "none"}, 0.7) == 0.7
    assert mean_duration_s(rod(0.0), 1.0) == 0.0  # a tip on the outlet plugs it


def test_strike_statistics_follow_the_model():
    clock = FakeClock()
    m = HopperModel(rod(30.0), GRAIN, seed=3, p_break=0.7, tau_inf_s=0.2, clock=clock)
    n = 3000
    for seq in range(n):
        clock.t += 10.0  # every flow has ended long before the next strike
        m.on_fire(seq, 20, clock.t)
    truth = m.ground_truth(end_s=clock.t + 10.0)
    broke = np.array([t.broke for t in truth])
    taus = np.array([t.duration_s for t in truth])[broke]
    p = 0.7
    assert abs(broke.mean() - p) < 4 * math.sqrt(p * (1 - p) / n)
    assert abs(taus.mean() - 0.2) < 4 * 0.2 / math.sqrt(len(taus))
    assert all(t.clogged for t in truth)
    # exponential: the standard deviation equals the mean
    assert taus.std() == pytest.approx(taus.mean(), rel=0.1)
    masses = np.array([t.mass_g for t in truth])[broke]
    assert masses == pytest.approx(m.flow_rate_g_per_s * taus)


def test_strike_during_flow_censors_the_previous_discharge():
    clock = FakeClock()
    m = HopperModel(rod(30.0), GRAIN, seed=1, p_break=1.0, tau_inf_s=100.0, clock=clock)
    m.on_fire(0, 20, 100.0)
    m.on_fire(1, 20, 100.5)  # surely still flowing (mean 100 s)
    first, second = m.ground_truth(end_s=200.0)
    assert not first.clogged and first.duration_s == pytest.approx(0.5)
    assert second.flowing and not second.broke and second.flow_start_s == 100.5


def test_balance_sees_grains_land_and_settle():
    clock = FakeClock()
    m = HopperModel(rod(30.0), GRAIN, seed=2, p_break=1.0, tau_inf_s=0.5, fall_s=0.05, settle_s=0.1,
                    resolution_g=0.01, clock=clock)
    assert m.balance_source() == (0.0, True)
    m.on_fire(0, 20, clock.t)
    (truth,) = m.ground_truth(end_s=clock.t + 100)
    clock.t += truth.duration_s / 2
    _, stable = m.balance_source()
    assert not stable
    clock.t = truth.flow_end_s + 0.05 + 0.1 + 1e-6
    mass, stable = m.balance_source()
    assert stable and mass == pytest.approx(truth.mass_g)
    m.refill()
    assert m.balance_source() == (0.0, True)


def test_column_runs_empty():
    clock = FakeClock()
    m = HopperModel(rod(30.0), GRAIN, seed=2, p_break=1.0, tau_inf_s=1e6, column_mass_g=5.0, clock=clock)
    m.on_fire(0, 20, clock.t)
    (truth,) = m.ground_truth(end_s=clock.t + 1e7)
    assert truth.mass_g == pytest.approx(5.0)
    assert m.column_mass_g() == pytest.approx(5.0)


def test_audio_is_loud_while_flowing_and_rings_at_strikes():
    from scipy.signal import butter, sosfilt

    clock = FakeClock()
    sr = 8000
    m = HopperModel(rod(30.0), GRAIN, seed=5, p_break=1.0, tau_inf_s=1e6, samplerate=sr, clock=clock)
    m.set_audio_origin(100.0)
    m.on_fire(0, 20, 101.0)  # audio time 1.0 s: a ring, then flow for good
    x = np.concatenate([m.audio_source(i, 256)[:, 0] for i in range(0, 2 * sr, 256)])
    assert x.dtype == np.float32 and m.audio_source(0, 10).shape == (10, 1)
    band = sosfilt(butter(4, 1000, "highpass", fs=sr, output="sos"), x)  # the detector's band, above the hum
    quiet, flow = band[sr // 4: sr - 10], band[int(1.5 * sr):]
    assert flow.std() > 10 * quiet.std()
    onset = np.flatnonzero(np.abs(band) > 0.1)[0]
    assert abs(onset / sr - 1.0) < 0.002  # the ring starts at the strike
    assert np.abs(band[sr: sr + 80]).max() > 3 * flow.std()


def test_a_strike_told_after_its_audio_was_rendered_sounds_when_told_and_the_truth_says_so():
    from scipy.signal import butter, sosfilt

    clock = FakeClock()
    sr = 8000
    m = HopperModel(rod(30.0), GRAIN, seed=5, p_break=1.0, tau_inf_s=1e6, samplerate=sr, clock=clock)
    m.set_audio_origin(100.0)
    head = [m.audio_source(i, 400)[:, 0] for i in range(0, 12000, 400)]  # rendered up to audio time 1.5 s
    m.on_fire(0, 20, 101.0)  # the hammer's thread ran late: its strike at 1.0 s, already rendered as quiet
    (truth,) = m.ground_truth(end_s=110.0)
    assert truth.strike_s == pytest.approx(101.5) and truth.flow_start_s == pytest.approx(101.5)
    x = np.concatenate(head + [m.audio_source(i, 400)[:, 0] for i in range(12000, 2 * 12000, 400)])
    band = sosfilt(butter(4, 1000, "highpass", fs=sr, output="sos"), x)
    onset = np.flatnonzero(np.abs(band) > 0.1)[0]
    assert abs(onset / sr - 1.5) < 0.002  # the ring is where the truth puts the strike, not lost
    # a strike on time is left at its host time
    m.on_fire(1, 20, 103.5)
    assert m.ground_truth(end_s=110.0)[1].strike_s == 103.5


@settings(max_examples=20, deadline=None)
@given(events=st.lists(st.tuples(st.integers(1, 12), st.floats(-0.3, 0.05)), min_size=1, max_size=6),
       seed=st.integers(0, 2**16))
def test_whatever_the_order_of_rendering_and_strikes_the_recording_is_the_truths_sound(events, seed):
    """Blocks rendered while strikes arrive, each strike told up to 0.3 s after (or a little before) the
    audio reached it: the recording, block by block, equals what the model renders afterwards from its own
    truth, and no strike is placed before the audio it was told after (the sound and the truth agree)."""
    clock = FakeClock()
    sr, block = 8000, 200
    m = HopperModel(rod(30.0), GRAIN, seed=seed, p_break=0.8, tau_inf_s=0.15, samplerate=sr, clock=clock)
    m.set_audio_origin(100.0)
    recorded, frame, told = [], 0, []
    for k, (blocks, lag_s) in enumerate(events):
        for _ in range(blocks):
            recorded.append(m.audio_source(frame, block)[:, 0])
            frame += block
        horizon = 100.0 + frame / sr
        m.on_fire(k, 20, horizon + lag_s)
        told.append((horizon, horizon + lag_s))
    for _ in range(8):
        recorded.append(m.audio_source(frame, block)[:, 0])
        frame += block
    x = np.concatenate(recorded)
    assert np.array_equal(x, m.audio_source(0, frame)[:, 0])
    truth = m.ground_truth(end_s=100.0 + frame / sr)
    for t, (horizon, host) in zip(truth, told):
        assert t.strike_s == max(host, horizon)
