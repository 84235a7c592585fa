"""What the live view (:mod:`hopperlab.audio.live`) costs while a bench run grows.

Two runs, both measured in this process:

- **lab-like**: a run directory grown as the lab's bench writes it (44.1 kHz 16-bit audio appended
  every second to a segment whose WAV header is never finalised, one strike every 20 s, flows of
  1-5 s, the logs appended row by row), polled once per second of audio as ``bench watch`` does.
  Printed: the poll time (median, 95th percentile, max), the view's CPU per strike and its share of
  the strike period (the real-time budget), the PNG time per strike;
- **baseline**: ``bench analyze`` of the same finished run (the whole reduction): what re-reducing
  the run at every strike would cost instead, and the ratio of the view's per-strike cost to it.

Usage: ``python bench/live_view.py [--strikes 30] [--period 20] [--workdir DIR]``
"""

import argparse
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _wav_header(sr):
    """A 16-bit mono WAV header whose data size says 0 (a recorder still writing)."""
    fmt = struct.pack("<HHIIHH", 1, 1, sr, 2 * sr, 2, 16)
    return b"RIFF" + struct.pack("<I", 36) + b"WAVE" + b"fmt " + struct.pack("<I", 16) + fmt + b"data" + struct.pack("<I", 0)


def grow_and_poll(root, strikes, period, sr=44100, seed=1):
    from hopperlab.audio.live import LiveRun, LiveView
    from hopperlab.audio.synth import Scene
    from hopperlab.rundir.benchlogs import open_bench_log
    from hopperlab.rundir.meta import new_run_meta, write_run_json

    rng = np.random.default_rng(seed)
    run = root / "run"
    (run / "audio").mkdir(parents=True)
    times = [2.0 + period * k for k in range(strikes)]
    taus = rng.uniform(1.0, 5.0, strikes)
    scene = Scene([(t, t + tau) for t, tau in zip(times, taus)], times, sr, seed=seed,
                  duration_s=times[-1] + period)
    pan = np.concatenate([[0.0], np.cumsum(20.0 * taus)])
    from hopperlab.analysis.geometry import Grain

    write_run_json(run, new_run_meta("bench", {"outlet_d": 3.2, "obstacle": "none"}, Grain().as_dict(),
                                     config={"balance": {"resolution_g": 0.01}, "microphone": {"samplerate": sr},
                                             "run": {"strike_period_s": period}},
                                     strikes_planned=strikes, status="running", sessions=1))
    wav = run / "audio" / "audio_0000.wav"
    wav.write_bytes(_wav_header(sr))
    hammer, balance = open_bench_log(run, "hammer.csv"), open_bench_log(run, "balance.csv")
    clock = open_bench_log(run, "clock.csv")
    view = LiveView(LiveRun(run), stream=open("/dev/null", "w"), table=False, png=root / "live.png")
    k = 0
    end = times[-1] + period
    polls = []
    for second in range(int(end)):
        x = scene.render(second * sr, (second + 1) * sr)
        with open(wav, "ab") as fh:
            fh.write((np.clip(x, -1, 1) * 32767).astype("<i2").tobytes())
        clock.write({"host_time_s": second + 1, "stream_time_s": second + 1, "frame": (second + 1) * sr, "session": 0})
        while k < strikes and times[k] - 3.0 <= second + 1:
            balance.write({"strike": k, "purpose": "pre-strike", "mass_g": round(pan[k], 2), "stable": True,
                           "status": "ok", "session": 0, "host_time_s": times[k] - 3.0})
            if times[k] <= second + 1:
                hammer.write({"strike": k, "seq": k + 1, "host_time_s": times[k], "audio_time_s": times[k],
                              "pulse_ms": 40, "status": "ok", "session": 0})
                k += 1
            else:
                break
        t0 = time.perf_counter()
        view.update()
        polls.append(time.perf_counter() - t0)
    balance.write({"strike": strikes, "purpose": "final", "mass_g": round(pan[-1], 2), "stable": True,
                   "status": "ok", "session": 0, "host_time_s": end})
    for log in (hammer, balance, clock):
        log.close()
    from hopperlab.rundir.meta import read_run_json

    meta = read_run_json(run)
    meta["status"] = "complete"
    write_run_json(run, meta)
    view.update()
    return run, view, polls, taus


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--strikes", type=int, default=30)
    ap.add_argument("--period", type=float, default=20.0)
    ap.add_argument("--workdir")
    args = ap.parse_args(argv)
    from hopperlab.audio.bench_run import reduce_bench_run

    with tempfile.TemporaryDirectory(dir=args.workdir) as tmp:
        run, view, polls, taus = grow_and_poll(Path(tmp), args.strikes, args.period)
        n = len(view.run.strikes)
        p = sorted(polls)
        total = sum(polls)
        print(f"lab-like run: {n} strikes every {args.period:g} s, {view.run.audio_s:.0f} s of 44.1 kHz audio, "
              f"{len(polls)} polls (one per second of audio)")
        print(f"  poll: median {statistics.median(p) * 1e3:.1f} ms, 95th percentile "
              f"{p[int(0.95 * (len(p) - 1))] * 1e3:.1f} ms, max {p[-1] * 1e3:.1f} ms")
        print(f"  view per strike: {total / n * 1e3:.0f} ms (poll wall time, PNG included), "
              f"{100 * total / n / args.period:.1f}% of the strike period")
        print(f"  PNG per strike: median {statistics.median(view.png_s) * 1e3:.0f} ms ({len(view.png_s)} written)")
        err = [abs(s.tau_s - t) for s, t in zip(view.run.strikes, taus)]
        print(f"  τ vs the scene's flows: max error {max(err) * 1e3:.1f} ms")
        t0 = time.perf_counter()
        reduce_bench_run(run, write=False)
        full = time.perf_counter() - t0
        print(f"baseline: bench analyze of the finished run: {full * 1e3:.0f} ms")
        print(f"ratio: view per strike / whole reduction of this {view.run.audio_s / 60:.0f}-minute run = "
              f"{total / n / full:.2f} (the view's cost per strike does not grow with the run; a reduction does)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
