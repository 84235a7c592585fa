"""The shortest flow after a strike that ``bench analyze``'s detector hears, measured on synthetic sound.

A flow that starts at its strike lies under the hammer's ring; the detector judges it on the
granular windows after the ring (:data:`hopperlab.audio.detect.RING_HEAD_S`, then at least
:data:`~hopperlab.audio.detect.SHORT_MIN_WINDOWS` windows of
:data:`~hopperlab.audio.detect.WINDOW_HOP_S`). Which short flows pass depends on where the flow's
edges fall on the 16 ms window grid and on the sound's own randomness, so the limit is a probability,
measured here: for each flow duration, seeded recordings (four strikes, the judged flow after the
third one, at a sub-frame phase of the grid, between flows of 0.5-0.6 s that set the levels) are
reduced by :func:`hopperlab.audio.detect_avalanches` as ``bench analyze`` runs it, and a flow counts
as heard when its τ is within 50 ms of the truth (the end-to-end tests' tolerance).

Two scenes: the virtual bench's (8 kHz, 8 ms ring, ``[simulate]`` defaults) and a lab-like one
(44.1 kHz, the synthesiser's 30 ms ring). Printed: one CSV row per scene and duration with the share
heard and its trials; the shortest duration from which every trial was heard.

Usage: ``python bench/audio_resolution.py [--seeds 24] [--durations 0.14:0.30:0.02]``
"""

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from hopperlab.acquisition.virtual_hopper import MODEL_DEFAULTS
from hopperlab.audio.synth import Scene

SCENES = {"virtual bench": {"sample_rate": MODEL_DEFAULTS["samplerate"], "ring_decay_s": MODEL_DEFAULTS["ring_decay_s"]},
          "lab-like": {"sample_rate": 44100, "ring_decay_s": Scene.ring_decay_s}}
PHASES = (0, 3, 5, 11)  # sub-frame offsets of the judged strike [samples]
TOL_S = 0.05


def heard(scene, duration_s, seed, phase, workdir):
    """Whether the detector hears a flow of ``duration_s`` after a strike (True/False)."""
    import soundfile as sf

    from hopperlab.audio import detect_avalanches

    sr = scene["sample_rate"]
    strikes = [1.0, 3.0, 5.0 + phase / sr, 7.0]
    flows = [(1.0, 1.6), (3.0, 3.5), (strikes[2], strikes[2] + duration_s), (7.0, 7.55)]
    sc = Scene(flows, strikes, sr, seed=seed, duration_s=8.5, ring_decay_s=scene["ring_decay_s"])
    path = Path(workdir) / "flow.wav"
    sf.write(path, sc.render(0, int(8.5 * sr)), sr, subtype="PCM_16")
    result = detect_avalanches(path, strikes=strikes, attach_s=0.98)
    ev = next(e for e in result.events if e.get("strike_index") == 2)
    return abs(ev["duration_s"] - duration_s) <= TOL_S


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=24)
    ap.add_argument("--durations", default="0.14:0.30:0.02", help="first:last:step [s]")
    args = ap.parse_args(argv)
    a, b, step = (float(v) for v in args.durations.split(":"))
    durations = np.round(np.arange(a, b + step / 2, step), 4)
    print("scene,duration_s,heard_share,trials")
    with tempfile.TemporaryDirectory() as tmp:
        for name, scene in SCENES.items():
            shares = []
            for i, d in enumerate(durations):
                got = [heard(scene, d, 1000 * s + i, ph, tmp) for s in range(args.seeds) for ph in PHASES]
                shares.append(float(np.mean(got)))
                print(f"{name},{d:.3f},{shares[-1]:.3f},{len(got)}", flush=True)
                print(f"audio_resolution: {name} {i + 1}/{len(durations)}", file=sys.stderr, flush=True)
            always = [d for j, d in enumerate(durations) if all(s == 1.0 for s in shares[j:])]
            print(f"# {name}: every trial heard from {always[0]:.3f} s on" if always else
                  f"# {name}: no duration up to {durations[-1]:.3f} s was heard in every trial")


if __name__ == "__main__":
    main()
