"""`analyze` on a hand-built run directory whose every answer is known: synthetic audio with set
flows and strike rings, two sessions (a restart), a refill, and balance readings chosen by hand."""

import numpy as np
import pytest


from hopperlab.acquisition.analyze import reduce_bench_run, clock_offset
from hopperlab.analysis.rundir import read_discharges
from hopperlab.audio.reader import probe_all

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
    from hopperlab.acquisition.analyze import format_report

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
