"""`analyze` on a hand-built run directory whose every answer is known: synthetic audio with set
flows and strike rings, two sessions (a restart), a refill, and balance readings chosen by hand."""

import numpy as np
import pytest


from hopperlab.acquisition.analyze import reduce_bench_run, clock_offset
from hopperlab.acquisition.runner import BALANCE_COLUMNS, CLOCK_COLUMNS, HAMMER_COLUMNS
from hopperlab.analysis.rundir import new_run_meta, read_discharges, write_run_json
from hopperlab.audio.reader import probe_all
from hopperlab.audio.synth import Scene
from hopperlab.fileio import AppendCSV

SR = 16000
STRIKES = [1.0, 3.0, 5.0, 7.0]  # audio time; session 1 starts at 6 s
FLOWS = [(1.0, 1.5), (3.0, 3.8), (5.0, 6.0), (7.0, 7.6)]


def host_of(audio_t):
    return 100.0 + audio_t if audio_t < 6.0 else 200.0 + (audio_t - 6.0)


def build_run(tmp_path, offset_s=0.0):
    import soundfile as sf

    run = tmp_path / "run"
    (run / "audio").mkdir(parents=True)
    scene = Scene([(a + offset_s, b + offset_s) for a, b in FLOWS], [t + offset_s for t in STRIKES], SR, seed=3,
                  duration_s=9.0, ring_decay_s=0.01)
    sf.write(str(run / "audio" / "audio_0000.wav"), scene.render(0, 6 * SR), SR, subtype="PCM_16")
    sf.write(str(run / "audio" / "audio_0001.wav"), scene.render(6 * SR, 9 * SR), SR, subtype="PCM_16")
    meta = new_run_meta("bench", {"outlet_d": 3.2, "obstacle": "none"},
                        {"diameter_mm": 2.5, "density_kg_m3": 2500, "material": "glass"},
                        bench={"grain_mass_g": 0.02}, strikes_planned=4, status="complete", sessions=2,
                        audio_sessions=[{"session": 0, "first_frame": 0}, {"session": 1, "first_frame": 6 * SR}])
    write_run_json(run, meta)
    with AppendCSV(run / "clock.csv", CLOCK_COLUMNS) as clock:
        for t in (0.5 * i for i in range(18)):
            clock.write({"host_time_s": host_of(t), "stream_time_s": t, "frame": int(t * SR),
                         "session": int(t >= 6.0)})
    with AppendCSV(run / "hammer.csv", HAMMER_COLUMNS) as hammer:
        for k, t in enumerate(STRIKES):
            hammer.write({"strike": k, "seq": k + 1, "host_time_s": host_of(t), "audio_time_s": t, "pulse_ms": 40,
                          "status": "ok", "session": int(t >= 6.0)})
    readings = [  # (strike, purpose, mass, session)
        (0, "pre-strike", 10.00, 0), (1, "pre-strike", 10.48, 0), (2, "pre-strike", 11.12, 0),
        (2, "refill", 0.05, 0), (3, "pre-strike", 0.90, 0), (3, "resume", 1.00, 1), (4, "final", 1.55, 1)]
    with AppendCSV(run / "balance.csv", BALANCE_COLUMNS) as balance:
        for k, purpose, mass, session in readings:
            balance.write({"strike": k, "purpose": purpose, "mass_g": mass, "stable": True, "status": "ok",
                           "session": session, "host_time_s": 0.0})
    return run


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


def test_clock_offset_is_measured_and_applied(tmp_path):
    run = build_run(tmp_path, offset_s=0.025)  # the rings come 25 ms after the serial times
    infos = probe_all(sorted((run / "audio").glob("*.wav")))
    offsets = clock_offset(infos, np.array(STRIKES), SR)
    assert offsets == pytest.approx([0.025] * 4, abs=0.001)
    summary = reduce_bench_run(run)
    assert summary["clock"]["applied"] and summary["clock"]["offset_s"] == pytest.approx(0.025, abs=0.001)
    d = read_discharges(run)
    assert d["start_s"].tolist() == pytest.approx([t + 0.025 for t in STRIKES], abs=0.001)
