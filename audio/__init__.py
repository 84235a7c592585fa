"""Audio: recordings -> avalanche (discharge) intervals τ_i (paper Supplement, "Audio signal processing").

- :func:`detect_avalanches`: one recording (or its segments back to back) -> events.
- :mod:`hopperlab.audio.granular`: is a window of sound granular flow (impulsive, not voiced)?
- :mod:`hopperlab.audio.synth`: synthetic recordings with known avalanche intervals;
  :mod:`hopperlab.audio.labnoise`: the lab's other sounds (speech, fan, steps, a second hopper).
- :mod:`hopperlab.audio.bench_run`: a bench run's raw logs and audio -> its ``discharges.csv``
  (``hopperlab bench analyze``); :mod:`hopperlab.audio.live`: the same, live, on a run still being
  written (``hopperlab bench watch``, ``bench acquire --live``).
- ``hopperlab audio durations``: the command line (:mod:`hopperlab.audio.cli`).

Importing this package loads numpy only; soundfile, tqdm and matplotlib are imported
when a function needs them.
"""

from hopperlab.audio.detect import AvalancheResult, detect_avalanches

__all__ = ["AvalancheResult", "detect_avalanches"]
