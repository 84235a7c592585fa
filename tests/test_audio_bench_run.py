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
