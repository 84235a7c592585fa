"""Synthetic hopper recordings with known avalanche intervals (tests, benchmark, virtual bench).

The sound of a session, built from what a microphone under a hopper hears:

- flow: dense random grain collisions (Poisson clicks, ``click_rate_hz``), each a
  Hann-windowed tone burst of 1.2-8 kHz (band-limited), amplitude slowly modulated
  (``modulation_depth`` at ~0.3-1 Hz); each flow has its own level (``flow_db``: RMS dBFS);
- hammer strikes: a loud ringing transient (three damped modes, ``ring_db`` peak dBFS,
  ``ring_decay_s`` time constant of the lowest mode); a strike with no flow interval
  starting after it is a failed strike (a ring alone);
- mains hum (``hum_hz`` and harmonics, ``hum_db``), a DC offset, white noise (``noise_db``).

Any frame range ``[i0, i1)`` can be rendered on its own: random numbers are drawn per fixed
chunk of ``CHUNK`` frames from a generator seeded by ``(seed, kind, chunk)``, so rendering
block by block gives the same samples as rendering all at once.
"""

from dataclasses import dataclass

import numpy as np

from hopperlab.errors import InputError

__all__ = ["Scene", "synthesize", "write_wav", "session_plan", "CHUNK"]

CHUNK = 8192  # frames per random-number chunk
_BANK = 32  # click templates
_CLICK_S = 0.0025  # click length [s]
_RING_MODES = ((1.0, 1.0, 1.0), (2.63, 0.6, 0.75), (4.71, 0.35, 0.55))  # (freq ratio, amplitude, decay ratio)
_HUM_HARMONICS = ((1, 1.0), (2, 0.5), (3, 0.35), (5, 0.2))


def _db(level):
    return 10.0 ** (np.asarray(level, np.float64) / 20.0)


@dataclass(frozen=True)
class Scene:
    """A synthetic recording: flows, strikes and background, rendered on demand.

    Parameters
    ----------
    flows : sequence of (float, float)
        Avalanche intervals (flow_start_s, flow_end_s) [s], non-overlapping.
    strikes : sequence of float
        Hammer strike times [s].
    sample_rate : int
        [Hz]
    seed : int
    duration_s : float, optional
        Length [s]; default: 1 s after the last flow or strike.
    flow_db : float or sequence of float
        RMS level of each flow [dB re full scale] (one value, or one per flow).
    ring_db : float
        Peak level of a hammer ring [dB re full scale].
    ring_hz : float
        Lowest ring mode [Hz].
    ring_decay_s : float
        Amplitude time constant of the lowest ring mode [s].
    hum_db, hum_hz : float
        Mains hum amplitude [dB re full scale] and fundamental [Hz].
    dc : float
        DC offset [full scale].
    noise_db : float
        White-noise RMS [dB re full scale].
    click_rate_hz : float
        Mean grain collisions per second during a flow.
    modulation_depth : float
        Relative amplitude modulation of the flow (0 = steady).
    """

    flows: tuple = ()
    strikes: tuple = ()
    sample_rate: int = 44100
    seed: int = 0
    duration_s: float = None
    flow_db: object = -30.0
    ring_db: float = -8.0
    ring_hz: float = 730.0
    ring_decay_s: float = 0.03
    hum_db: float = -30.0
    hum_hz: float = 50.0
    dc: float = 0.01
    noise_db: float = -62.0
    click_rate_hz: float = 1500.0
    modulation_depth: float = 0.3

    def __post_init__(self):
        flows = tuple((float(a), float(b)) for a, b in self.flows)
        for a, b in flows:
            if not 0 <= a < b:
                raise InputError(f"flow interval ({a}, {b}) must satisfy 0 <= start < end")
        if any(flows[i][1] > flows[i + 1][0] for i in range(len(flows) - 1)):
            raise InputError("flow intervals must be sorted and must not overlap")
        object.__setattr__(self, "flows", flows)
        object.__setattr__(self, "strikes", tuple(float(t) for t in self.strikes))
        if self.sample_rate < 8000:
            raise InputError(f"sample_rate must be >= 8000 Hz, got {self.sample_rate}")
        levels = np.broadcast_to(np.asarray(self.flow_db, np.float64), (len(flows),)).copy()
        object.__setattr__(self, "_levels", levels)
        if self.duration_s is None:
            last = max([b for _, b in flows] + list(self.strikes) + [0.0])
            object.__setattr__(self, "duration_s", last + 1.0)
        fs = self.sample_rate
        rng = np.random.default_rng([self.seed, 0])
        n = max(8, int(round(_CLICK_S * fs)))
        t = np.arange(n) / fs
        top = min(8000.0, 0.4 * fs)
        freqs = np.geomspace(1200.0, top, _BANK)
        bank = np.hanning(n + 2)[1:-1] * np.sin(2 * np.pi * freqs[:, None] * t + rng.uniform(0, 2 * np.pi, (_BANK, 1)))
        # E[click^2 summed over its samples] * rate / fs = mean power of a unit-amplitude flow
        amp_sq = np.exp(2 * 0.5**2)  # E[a^2] for lognormal(0, 0.5) amplitudes
        power = self.click_rate_hz / fs * amp_sq * np.mean(np.sum(bank**2, axis=1))
        object.__setattr__(self, "_bank", bank.astype(np.float32))
        object.__setattr__(self, "_unit", 1.0 / np.sqrt(power))
        phases = np.random.default_rng([self.seed, 3]).uniform(0, 2 * np.pi, max(1, len(flows)))
        object.__setattr__(self, "_mod_phase", phases)
        object.__setattr__(self, "_starts", np.array([int(round(a * fs)) for a, _ in flows], np.int64))
        object.__setattr__(self, "_ends", np.array([int(round(b * fs)) for _, b in flows], np.int64))
        strike_db = np.random.default_rng([self.seed, 4]).uniform(-3.0, 3.0, len(self.strikes))
        object.__setattr__(self, "_strike_db", strike_db)

    @property
    def n_frames(self):
        return int(round(self.duration_s * self.sample_rate))

    @property
    def truth(self):
        """The flow intervals as a list of dicts (``start_s``, ``end_s``, ``duration_s``)."""
        return [{"start_s": a, "end_s": b, "duration_s": b - a} for a, b in self.flows]

    def render(self, i0=0, i1=None):
        """Frames [i0, i1) as float32, mono, full-scale units (clipped to ±1)."""
        i1 = self.n_frames if i1 is None else i1
        if not 0 <= i0 <= i1:
            raise ValueError(f"bad frame range [{i0}, {i1})")
        n = i1 - i0
        fs = self.sample_rate
        t = (np.arange(i0, i1) / fs).astype(np.float64)
        out = self._clicks(i0, i1)
        out += self._rings(t)
        hum = np.zeros(n)
        for k, a in _HUM_HARMONICS:
            if k * self.hum_hz < fs / 2:
                hum += a * np.sin(2 * np.pi * k * self.hum_hz * t + k)
        out += _db(self.hum_db) * hum + self.dc
        out += self._noise(i0, i1)
        return np.clip(out, -1.0, 1.0).astype(np.float32)

    def blocks(self, blocksize=1 << 16):
        """Yield the whole recording block by block."""
        for i0 in range(0, self.n_frames, blocksize):
            yield self.render(i0, min(i0 + blocksize, self.n_frames))

    def _noise(self, i0, i1):
        sigma = float(_db(self.noise_db))
        out = np.empty(i1 - i0)
        for c in range(i0 // CHUNK, (i1 - 1) // CHUNK + 1 if i1 > i0 else i0 // CHUNK):
            z = np.random.default_rng([self.seed, 2, c]).standard_normal(CHUNK)
            lo, hi = max(i0, c * CHUNK), min(i1, (c + 1) * CHUNK)
            out[lo - i0 : hi - i0] = z[lo - c * CHUNK : hi - c * CHUNK]
        return out * sigma

    def _clicks(self, i0, i1):
        n = i1 - i0
        out = np.zeros(n)
        if not self.flows or n == 0:
            return out
        fs = self.sample_rate
        length = self._bank.shape[1]
        starts, ends = self._starts, self._ends
        lam = self.click_rate_hz * CHUNK / fs
        for c in range(max(0, (i0 - length) // CHUNK), (i1 - 1) // CHUNK + 1):
            c0 = c * CHUNK
            if c0 + CHUNK <= starts[0] or c0 >= ends[-1]:
                continue
            rng = np.random.default_rng([self.seed, 1, c])
            k = rng.poisson(lam)
            onset = c0 + rng.integers(0, CHUNK, k)
            kind = rng.integers(0, _BANK, k)
            amp = rng.lognormal(0.0, 0.5, k) * rng.choice([-1.0, 1.0], k)
            flow = np.searchsorted(starts, onset, side="right") - 1
            ok = (flow >= 0) & (onset < ends[np.maximum(flow, 0)])
            ok &= (onset + length > i0) & (onset < i1)
            if not ok.any():
                continue
            onset, kind, amp, flow = onset[ok], kind[ok], amp[ok], flow[ok]
            t = onset / fs
            mod = 1.0 + self.modulation_depth * np.sin(
                2 * np.pi * (0.3 + 0.07 * (flow % 10)) * t + self._mod_phase[flow])
            amp = amp * mod * _db(self._levels[flow]) * self._unit
            idx = onset[:, None] - i0 + np.arange(length)
            w = amp[:, None] * self._bank[kind]
            inside = (idx >= 0) & (idx < n)
            out += np.bincount(idx[inside], weights=w[inside], minlength=n)
        return out

    def _rings(self, t):
        out = np.zeros(len(t))
        if not self.strikes or len(t) == 0:
            return out
        fs = self.sample_rate
        span = 12 * self.ring_decay_s
        for s, lvl in zip(self.strikes, self._strike_db):
            if s + span <= t[0] or s > t[-1]:
                continue
            lo = int(np.searchsorted(t, s))
            hi = int(np.searchsorted(t, s + span))
            tau = t[lo:hi] - s
            ring = np.zeros(hi - lo)
            for ratio, a, d in _RING_MODES:
                f = self.ring_hz * ratio
                if f < 0.45 * fs:
                    ring += a * np.exp(-tau / (self.ring_decay_s * d)) * np.sin(2 * np.pi * f * tau)
            ring *= 1.0 - np.exp(-tau / 0.0003)  # 0.3 ms attack of the impact
            out[lo:hi] += _db(self.ring_db + lvl) / 1.6 * ring
        return out


def synthesize(flows, strikes=(), *, sample_rate=44100, seed=0, duration_s=None, start_frame=0, stop_frame=None,
               **levels):
    """Render a synthetic recording (see :class:`Scene` for the parameters).

    Parameters
    ----------
    flows : sequence of (float, float)
        Avalanche intervals [s].
    strikes : sequence of float
        Strike times [s].
    sample_rate : int
    seed : int
    duration_s : float, optional
    start_frame, stop_frame : int
        Render only frames [start_frame, stop_frame) (default: all); the samples are the
        same as the corresponding slice of the whole recording.
    **levels
        Other :class:`Scene` fields (``flow_db``, ``ring_db``, ``noise_db``, ...).

    Returns
    -------
    ndarray, shape (n,), float32
    """
    scene = Scene(flows, strikes, sample_rate, seed, duration_s, **levels)
    return scene.render(start_frame, stop_frame)


def write_wav(path, scene, *, subtype="PCM_16", blocksize=1 << 18, progress=False):
    """Write a :class:`Scene` to a WAV file block by block (bounded memory)."""
    import soundfile as sf

    from hopperlab.progress import progress as progress_bar

    with sf.SoundFile(str(path), "w", samplerate=scene.sample_rate, channels=1, subtype=subtype) as out:
        with progress_bar(scene.n_frames, unit="frame", unit_scale=True, desc="synth", enabled=progress) as bar:
            for block in scene.blocks(blocksize):
                out.write(block)
                bar.update(len(block))


def session_plan(duration_s, *, period_s=20.0, mean_flow_s=5.0, p_fail=0.15, seed=0):
    """A bench-like schedule: a strike every ``period_s``, flows of exponential length.

    Each strike releases a flow starting 5-30 ms after it (exponential duration, mean
    ``mean_flow_s``, at least 0.4 s, ending at least 1 s before the next strike), except
    a fraction ``p_fail`` of failed strikes with no flow.

    Returns
    -------
    flows : list of (float, float)
    strikes : list of float
    """
    rng = np.random.default_rng([seed, 5])
    strikes, flows = [], []
    t = 1.0
    while t + period_s <= duration_s:
        strikes.append(round(t, 4))
        if rng.random() >= p_fail:
            start = t + rng.uniform(0.005, 0.03)
            length = min(max(0.4, rng.exponential(mean_flow_s)), period_s - 1.0 - (start - t))
            flows.append((round(start, 4), round(start + length, 4)))
        t += period_s
    return flows, strikes


SAMPLE_FLOWS = ((1.012, 3.4), (11.02, 14.1), (16.008, 18.9))
SAMPLE_STRIKES = (1.0, 6.0, 11.0, 16.0)


def sample_scene():
    """The scene of ``data_samples/audio/sample.wav``: 20 s at 16 kHz, 4 strikes (the one at
    6 s fails), 3 flows at -30, -44 and -34 dBFS, hum and noise."""
    return Scene(SAMPLE_FLOWS, SAMPLE_STRIKES, 16000, seed=2024, duration_s=20.0, flow_db=(-30.0, -44.0, -34.0))


def write_sample(directory):
    """Write the sample recording, its ``hammer.csv`` (DESIGN §3 columns) and ``truth.csv``.

    ``python -m hopperlab.audio.synth DIR`` does the same from the shell.
    """
    from pathlib import Path

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    scene = sample_scene()
    write_wav(directory / "sample.wav", scene)
    lines = ["seq,host_time_s,audio_time_s,pulse_ms,board_on_us,board_off_us,status"]
    for i, t in enumerate(scene.strikes):
        on_us = 2_000_000 + int(t * 1e6)
        lines.append(f"{i},{1000.0 + t:.6f},{t:.6f},30,{on_us},{on_us + 30_000},ok")
    (directory / "hammer.csv").write_text("\n".join(lines) + "\n")
    rows = ["start_s,end_s,duration_s"] + [f"{a!r},{b!r},{round(b - a, 6)!r}" for a, b in scene.flows]
    (directory / "truth.csv").write_text("\n".join(rows) + "\n")
    return scene


if __name__ == "__main__":
    import sys

    write_sample(sys.argv[1] if len(sys.argv) > 1 else "data_samples/audio")
