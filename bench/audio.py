"""Benchmark of ``hopperlab audio durations`` on a generated 1-hour 44.1 kHz 16-bit mono WAV.

Prints, all measured in this run, each timed step in its own fresh process (times are taken
inside the process, after the libraries are imported; the whole-process wall times, with
interpreter start and imports, are printed too):

- the time soundfile alone needs to read the file in blocks (float32, the same block size),
  and, for reference, as int16 (the native samples) and float64 (soundfile's default);
- the time of the whole durations run (read, envelope, levels, pulses, CSV written) and its
  ratio to the float32 read (the target: at most 2x), with its peak RSS (target < 250 MB);
- a whole-signal baseline as a MATLAB port would do it (whole file in memory, zero-phase
  Butterworth band-pass, Hilbert envelope, moving average, fixed threshold) and the
  speed-up of the streaming run over it, with the baseline's peak RSS;
- how many of the known avalanches each found (start and duration within 40 ms);
- the noisy lab (issue 18): two-minute sessions with speech (espeak-ng), a fan, footsteps and
  a door, a second hopper, clipping and an automatic gain (:func:`hopperlab.audio.labnoise.lab_session`),
  and side by side on the same files our accuracy and that of a plain implementation of the
  paper's method (Supplement, "Audio signal processing": moving filter F, |F(S1)|, upper peak
  envelope, one threshold), its threshold set once for the rig on a clean session.

Usage: ``python bench/audio.py [--minutes 60] [--repeats 3] [--workdir DIR] [--baseline-seconds S]
[--noisy-seeds N]``
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TOL_S = 0.04

READ = r"""
import sys, time, resource, soundfile as sf
path, dtype, bs = sys.argv[1], sys.argv[2], int(sys.argv[3])
t = time.perf_counter()
n = 0
for b in sf.blocks(path, blocksize=bs, dtype=dtype):
    n += len(b)
dt = time.perf_counter() - t
print(dt, n, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""

OURS = r"""
import sys, time, resource
import numpy, soundfile, tqdm                              # the libraries the run uses
from hopperlab.audio.cli import durations
t = time.perf_counter()
res, _ = durations(sys.argv[1], strikes=sys.argv[2] if sys.argv[2] != "-" else None, output=sys.argv[3],
                   blocksize=int(sys.argv[4]))
dt = time.perf_counter() - t
print(dt, len(res.events), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""

BASELINE = r"""
import sys, time, resource, json
import numpy as np, soundfile as sf
from scipy.signal import butter, sosfiltfilt, hilbert
from scipy.ndimage import uniform_filter1d
path, seconds = sys.argv[1], float(sys.argv[2])
t = time.perf_counter()
info = sf.info(path)
stop = int(seconds * info.samplerate) if seconds > 0 else info.frames
x, fs = sf.read(path, frames=stop)                      # whole signal, float64
y = sosfiltfilt(butter(4, [1000, 8000], "bandpass", fs=fs, output="sos"), x)
env = np.abs(hilbert(y))                                 # upper envelope, whole array
env = uniform_filter1d(env, int(0.01 * fs))
db = 20 * np.log10(env + 1e-12)
floor = np.percentile(db, 10)
on = db > floor + 10                                     # fixed threshold, no hysteresis
d = np.diff(np.concatenate([[0], on.view(np.int8), [0]]))
starts, ends = np.flatnonzero(d == 1) / fs, np.flatnonzero(d == -1) / fs
dt = time.perf_counter() - t
print(json.dumps({"time_s": dt, "rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "audio_s": stop / fs, "events": [[float(a), float(b)] for a, b in zip(starts, ends)]}))
"""


WALL = {}  # code -> list of whole-process wall times (interpreter start, imports, work)

PAPER_SHORT = 3  # F: moving mean over 3 samples (smooths the hiss) ...
PAPER_LONG = 45  # ... minus the moving mean over 45 samples (removes DC and hum): a moving band-pass
PAPER_PEAK_S = (0.01, 0.02, 0.05)  # upper peak envelope: maxima this far apart, joined by straight lines
PAPER_LEVEL = (0.3, 0.5, 0.7)  # the threshold's place between outside and inside medians, in dB
PAPER_MIN_S = 0.05  # pulses of S_th shorter than this are not avalanches


def paper_envelope(x, fs, peak_s):
    """S2 = Env_upper(|F(S1)|) of the paper's Supplement, plainly: F = moving mean over 3
    samples minus moving mean over 45 (a moving band-pass of about 1-10 kHz at 44.1 kHz),
    rectified, and the upper envelope through the largest value of each ``peak_s`` block."""
    from scipy.ndimage import uniform_filter1d

    x = np.asarray(x, np.float64)
    f = np.abs(uniform_filter1d(x, PAPER_SHORT) - uniform_filter1d(x, PAPER_LONG))
    step = max(1, int(peak_s * fs))
    n = len(f) // step * step
    peaks = np.arange(0, n, step) + np.argmax(f[:n].reshape(-1, step), axis=1)
    return np.interp(np.arange(len(f)), peaks, f[peaks])


def paper_pulses(env, fs, threshold):
    """S_th: the runs of S2 above one threshold, as (start_s, end_s), shorter ones dropped."""
    on = env > threshold
    d = np.diff(np.concatenate([[0], on.view(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    keep = (ends - starts) >= PAPER_MIN_S * fs
    return [(a / fs, b / fs) for a, b in zip(starts[keep], ends[keep])]


def paper_calibrate(clean):
    """The rig's settings, chosen once on a clean session as a lab would by eye: the peak
    spacing and the one threshold (between the envelope's medians outside and inside the
    flows, in dB) that find the most flows with the fewest false pulses."""
    fs, flows = clean["sample_rate"], clean["flows"]
    best = None
    for peak_s in PAPER_PEAK_S:
        env = paper_envelope(clean["samples"], fs, peak_s)
        inside = np.zeros(len(env), bool)
        for a, b in flows:
            inside[int(a * fs) : int(b * fs)] = True
        lo, hi = np.log(np.median(env[~inside])), np.log(np.median(env[inside]))
        for frac in PAPER_LEVEL:
            thr = float(np.exp(lo + frac * (hi - lo)))
            f, x = match(paper_pulses(env, fs, thr), flows)
            if best is None or f - x > best[0]:
                best = (f - x, peak_s, thr, frac)
    return {"peak_s": best[1], "threshold": best[2], "level_frac": best[3]}


NOISY_CASES = (
    ("clean", {}),
    ("speech -24 dB", {"speech_re_flow_db": -24}),
    ("speech -18 dB", {"speech_re_flow_db": -18}),
    ("speech -12 dB", {"speech_re_flow_db": -12}),
    ("speech -6 dB", {"speech_re_flow_db": -6}),
    ("speech 0 dB", {"speech_re_flow_db": 0}),
    ("fan -12 dB", {"fan_re_flow_db": -12}),
    ("fan -6 dB", {"fan_re_flow_db": -6}),
    ("speech+fan -12 dB", {"speech_re_flow_db": -12, "fan_re_flow_db": -12}),
    ("footsteps, door", {"footsteps": True}),
    ("2nd hopper -20 dB", {"neighbour_re_flow_db": -20}),
    ("clipped (+20 dB)", {"gain_db": 20}),
    ("automatic gain", {"agc": True}),
    ("AGC + speech -12", {"agc": True, "speech_re_flow_db": -12}),
)


def noisy_comparison(work, seeds, only=None):
    """Accuracy on the noisy lab sessions: ours (without and with strikes) and the paper's method.

    ``only``: names of the cases to run (substrings); default all of :data:`NOISY_CASES`."""
    import soundfile as sf

    from hopperlab.audio import detect_avalanches
    from hopperlab.audio.labnoise import lab_session

    cache = work / "speech"
    clean = lab_session(seed=0, cache_dir=cache)
    fs = clean["sample_rate"]
    rig = paper_calibrate(clean)
    print(f"  paper's method set on a clean session: peak envelope over {rig['peak_s'] * 1000:.0f} ms, threshold "
          f"{20 * np.log10(rig['threshold']):.1f} dBFS ({rig['level_frac']:.1f} of the way from background to flow, "
          "in dB)")
    rows = []
    for name, kw in NOISY_CASES:
        if only and not any(word.strip() in name for word in only):
            continue
        tot = {"n": 0, "ours": [0, 0], "strikes": [0, 0], "paper": [0, 0], "verdicts": []}
        for seed in range(1, seeds + 1):
            s = lab_session(seed=seed, cache_dir=cache, **kw)
            path = work / "noisy.wav"
            sf.write(str(path), s["samples"], fs, subtype="PCM_16")
            res = detect_avalanches(path)
            res_s = detect_avalanches(path, strikes=s["strikes"])
            paper = paper_pulses(paper_envelope(s["samples"], fs, rig["peak_s"]), fs, rig["threshold"])
            tot["n"] += len(s["flows"])
            for key, events in (("ours", [(e["start_s"], e["end_s"]) for e in res.events]),
                                ("paper", paper)):
                f, x = match(events, s["flows"])
                tot[key][0] += f
                tot[key][1] += x
            dis = [e for e in res_s.events if e["kind"] == "discharge"]
            ok = sum(1 for e, (a, b) in zip(dis, s["flows"]) if abs(e["end_s"] - b) <= TOL_S)
            tot["strikes"][0] += ok
            tot["strikes"][1] += sum(1 for e in res_s.events if e["kind"] != "discharge") + len(dis) - len(s["flows"])
            tot["verdicts"].append(f"{res.quality['verdict']} {res.quality['contrast_db']:.0f} dB "
                                   f"{100 * res.quality['non_granular_share']:.0f}%")
        rows.append((name, tot))
        print(f"  {name:18s} ours {tot['ours'][0]:3d}/{tot['n']} found, {tot['ours'][1]:3d} false | "
              f"ours+strikes {tot['strikes'][0]:3d}/{tot['n']} ends, {tot['strikes'][1]:3d} other | "
              f"paper {tot['paper'][0]:3d}/{tot['n']} found, {tot['paper'][1]:3d} false | "
              f"quality: {'; '.join(tot['verdicts'])}", flush=True)
    path = work / "noisy.wav"
    if path.exists():
        path.unlink()
    return rows, rig


def run(code, *args):
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, check=True)
    WALL.setdefault((code, args[1] if code is READ else args[1] == "-"), []).append(time.perf_counter() - t)
    return out.stdout.strip().splitlines()[-1]


def mem_available_bytes():
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def match(events, truth, strikes=None):
    """Truth flows found with start and duration within TOL_S; false events (no truth)."""
    found, used = 0, set()
    for a, b in truth:
        for j, (s, e) in enumerate(events):
            if j in used:
                continue
            if abs(s - a) <= TOL_S and abs((e - s) - (b - a)) <= TOL_S:
                found += 1
                used.add(j)
                break
    false = sum(1 for j, (s, e) in enumerate(events) if j not in used and e > s)
    return found, false


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--rate", type=int, default=44100)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--blocksize", type=int, default=1 << 16)
    ap.add_argument("--workdir", default=None, help="keep the generated files here (default: a temp dir)")
    ap.add_argument("--noisy-seeds", type=int, default=2,
                    help="two-minute noisy sessions per case (issue 18 comparison; 0 = skip)")
    ap.add_argument("--noisy-cases", default=None,
                    help="only the noisy cases whose name contains one of these comma-separated words")
    ap.add_argument("--baseline-seconds", type=float, default=600.0,
                    help="run the whole-signal baseline on the first S seconds (0 = the whole file; it needs "
                         "~10 float64 copies of the signal: 13 GB for an hour) and scale its time linearly "
                         "(FFT cost grows faster than linearly, so this understates the speed-up)")
    args = ap.parse_args()

    from hopperlab.audio.synth import Scene, session_plan, write_wav

    work = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="hopperlab-bench-audio-"))
    work.mkdir(parents=True, exist_ok=True)
    wav = work / f"session_{args.minutes:g}min.wav"
    hammer = work / "hammer.csv"
    duration = args.minutes * 60
    flows, strikes = session_plan(duration, seed=7)
    levels = np.random.default_rng(11).uniform(-46.0, -26.0, len(flows))  # flow levels over 20 dB
    scene = Scene(flows, strikes, args.rate, seed=7, duration_s=duration, flow_db=levels)
    if not wav.exists():
        print(f"generating {wav} ({duration:.0f} s, {args.rate} Hz, PCM_16, {len(flows)} flows, "
              f"{len(strikes) - len(flows)} failed strikes) ...", file=sys.stderr)
        t = time.perf_counter()
        write_wav(wav, scene, progress=True)
        print(f"generated in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    hammer.write_text("seq,audio_time_s,status\n" + "".join(f"{i},{t!r},ok\n" for i, t in enumerate(strikes)))
    size_mb = wav.stat().st_size / 1e6

    run(READ, wav, "float32", args.blocksize)  # warm the page cache
    reads, reads16, reads64, ours, ours_s = [], [], [], [], []
    rss = rss_s = 0
    out_csv = work / "durations.csv"
    for _ in range(args.repeats):
        reads.append(float(run(READ, wav, "float32", args.blocksize).split()[0]))
        dt, n_events, kb = run(OURS, wav, "-", out_csv, args.blocksize).split()
        ours.append(float(dt))
        rss = max(rss, int(kb))
        reads16.append(float(run(READ, wav, "int16", args.blocksize).split()[0]))
        dt, n_events_s, kb = run(OURS, wav, hammer, work / "durations_strikes.csv", args.blocksize).split()
        ours_s.append(float(dt))
        rss_s = max(rss_s, int(kb))
        reads64.append(float(run(READ, wav, "float64", args.blocksize).split()[0]))

    import csv

    def load(path):
        with open(path) as fh:
            return [(float(r["start_s"]), float(r["end_s"])) for r in csv.DictReader(fh)]

    found, false = match(load(out_csv), flows)
    with open(work / "durations_strikes.csv") as fh:
        rows = list(csv.DictReader(fh))
    zero = sum(1 for r in rows if r["strike_index"] != "" and float(r["duration_s"]) == 0.0)
    found_s, false_s = match([(float(r["start_s"]), float(r["end_s"])) for r in rows], flows)

    base_s = args.baseline_seconds
    need = 8 * 16 * args.rate * (base_s or duration)  # ~16 float64 copies of the signal at peak
    avail = mem_available_bytes()
    if avail is not None and need > 0.6 * avail:
        base_s = max(60.0, 0.6 * avail / (8 * 16 * args.rate))
        print(f"note: {avail / 1e9:.1f} GB available; the whole-signal baseline runs on the first {base_s:.0f} s "
              "and its time is scaled to the whole file", file=sys.stderr)
    base = json.loads(run(BASELINE, wav, base_s))
    scale = duration / base["audio_s"]
    base_time = base["time_s"] * scale
    b_found, b_false = match([tuple(e) for e in base["events"]], [f for f in flows if f[1] <= base["audio_s"]])
    b_truth = sum(1 for f in flows if f[1] <= base["audio_s"])

    med = statistics.median
    print(f"file: {wav.name}: {duration:.0f} s, {args.rate} Hz, 16-bit mono, {size_mb:.0f} MB; "
          f"{len(flows)} flows (levels {levels.min():.0f}..{levels.max():.0f} dBFS), {len(strikes)} strikes "
          f"({len(strikes) - len(flows)} failed); machine load {os.getloadavg()[0]:.2f}; "
          f"{args.repeats} interleaved repeats: best (min) and median")
    print(f"soundfile block read (float32, {args.blocksize}-frame blocks): best {min(reads):.2f} s, median "
          f"{med(reads):.2f} s   [int16: {min(reads16):.2f} s, float64: {min(reads64):.2f} s]")
    for name, times, kb in (("no strikes", ours, rss), ("--strikes ", ours_s, rss_s)):
        print(f"durations ({name}): best {min(times):.2f} s, median {med(times):.2f} s; ratio vs float32 read: "
              f"best {min(times) / min(reads):.2f}x, median {med(times) / med(reads):.2f}x (target <= 2); "
              f"vs int16 read {min(times) / min(reads16):.2f}x; peak RSS {kb / 1024:.0f} MB (target < 250)")
    print(f"  accuracy, no strikes: {found}/{len(flows)} flows within {TOL_S * 1000:.0f} ms, {false} false events")
    print(f"  accuracy, strikes:    {found_s}/{len(flows)} flows within {TOL_S * 1000:.0f} ms, {false_s} false events, "
          f"{zero}/{len(strikes) - len(flows)} failed strikes as zero-duration")
    print(f"whole-signal Hilbert baseline: {base['time_s']:.2f} s on {base['audio_s']:.0f} s of audio"
          f"{f' (scaled: {base_time:.1f} s for the whole file)' if scale != 1 else ''}; peak RSS "
          f"{base['rss_kb'] / 1024:.0f} MB; {b_found}/{b_truth} flows within {TOL_S * 1000:.0f} ms, "
          f"{b_false} false events")
    print(f"speed-up of the streaming durations run over the baseline: {base_time / min(ours):.1f}x")
    w_read, w_ours = min(WALL[(READ, "float32")]), min(WALL[(OURS, True)])
    print(f"whole processes (python start + imports + work), best: read {w_read:.2f} s, durations {w_ours:.2f} s, "
          f"ratio {w_ours / w_read:.2f}x")
    if args.noisy_seeds > 0:
        print(f"noisy lab, {args.noisy_seeds} two-minute session(s) per case, 11 flows each; found = start and "
              f"duration within {TOL_S * 1000:.0f} ms; with strikes: discharge ends within {TOL_S * 1000:.0f} ms, "
              "other = events that are not a strike's discharge; paper = plain moving filter, |F|, upper peak "
              "envelope, one threshold set on a clean session:")
        noisy_comparison(work, args.noisy_seeds, args.noisy_cases.split(",") if args.noisy_cases else None)
    if not args.workdir:
        import shutil

        shutil.rmtree(work)


if __name__ == "__main__":
    main()
