"""The sounds of a real lab, to mix into a synthetic recording (tests and ``bench/audio.py``).

A lavalier microphone at the hopper also hears the lab. Each source here is rendered for a
whole (short) recording as float32 at the recording's rate, with a known level and known
times, so a test knows which sound is flow and which is not:

- :func:`speech`: a person talking at the bench, spoken by Debian's ``espeak-ng`` (voice,
  text and speed chosen by the caller), cached as a WAV in a directory;
- :func:`fan`: a fan or air handler: stationary broadband noise (white plus a low-passed part)
  with a motor hum and its harmonics;
- :func:`impacts`: footsteps and a door: isolated impacts (a low thud with a short broadband
  click; a door adds a ringing panel mode and a rattle);
- a second hopper further away: a :class:`~hopperlab.audio.synth.Scene` of its own
  (granular sound, other flows, no strikes), see :func:`mix`;
- :func:`automatic_gain`: a microphone preamplifier with automatic gain control;
- clipping: :func:`mix` with ``gain_db`` (everything is clipped to ±1 full scale).

Levels are RMS in dB re full scale (``*_db``) or relative to a flow's RMS (``*_re_flow_db``);
a speech level is the RMS over its voiced (non-silent) 20 ms frames.
"""

import hashlib
import shutil
import subprocess
from pathlib import Path

import numpy as np

from hopperlab.errors import InputError

__all__ = ["speech", "fan", "impacts", "automatic_gain", "mix", "lab_session", "active_rms", "ESPEAK", "SENTENCES", "VOICES"]

ESPEAK = "espeak-ng"  # Debian package espeak-ng (Makefile APT_PKGS)
_ACTIVE_FRAME_S = 0.02  # frames for the RMS over active speech
_ACTIVE_BELOW_DB = 30.0  # a speech frame this far below the loudest frame is a pause


def _db(level):
    return 10.0 ** (np.asarray(level, np.float64) / 20.0)


def active_rms(x, sample_rate):
    """RMS of ``x`` over its active 20 ms frames (within 30 dB of the loudest frame) [full scale]."""
    n = max(1, int(_ACTIVE_FRAME_S * sample_rate))
    m = len(x) // n
    if m == 0:
        return float(np.sqrt(np.mean(np.square(x, dtype=np.float64)))) if len(x) else 0.0
    p = np.mean(np.square(x[: m * n].reshape(m, n), dtype=np.float64), axis=1)
    if p.max() <= 0:
        return 0.0
    live = p[p >= p.max() * 10 ** (-_ACTIVE_BELOW_DB / 10)]
    return float(np.sqrt(live.mean()))


def speech(text, *, voice="en-us", words_per_minute=160, pitch=50, sample_rate=44100, cache_dir):
    """Speech spoken by ``espeak-ng``, resampled to ``sample_rate``, active RMS 1.

    Parameters
    ----------
    text : str
    voice : str
        An espeak-ng voice, optionally with a variant (``en-us``, ``en-gb+f3``, ``de+m2``...).
    words_per_minute : int
    pitch : int
        espeak-ng pitch 0-99.
    sample_rate : int
        [Hz] of the result.
    cache_dir : path-like
        Where the spoken WAVs are kept (one per text/voice/speed/pitch), so a test session
        speaks each sentence once.

    Returns
    -------
    ndarray, float32, shape (n,)
    """
    import soundfile as sf
    from scipy.signal import resample_poly

    if shutil.which(ESPEAK) is None:
        raise InputError(f"{ESPEAK} not found: install the Debian package espeak-ng (make apt)")
    key = hashlib.sha1(f"{text}|{voice}|{words_per_minute}|{pitch}".encode()).hexdigest()[:16]
    cache = Path(cache_dir)
    cache.mkdir(parents=True, exist_ok=True)
    wav = cache / f"speech_{key}.wav"
    if not wav.exists():
        tmp = wav.with_suffix(".tmp.wav")
        subprocess.run([ESPEAK, "-v", voice, "-s", str(int(words_per_minute)), "-p", str(int(pitch)),
                        "-w", str(tmp), text], check=True, capture_output=True)
        tmp.replace(wav)
    x, rate = sf.read(str(wav), dtype="float64")
    if x.ndim > 1:
        x = x.mean(axis=1)
    g = np.gcd(int(sample_rate), int(rate))
    y = resample_poly(x, int(sample_rate) // g, int(rate) // g)
    rms = active_rms(y, sample_rate)
    return (y / rms).astype(np.float32) if rms > 0 else y.astype(np.float32)


def fan(n, sample_rate, *, seed=0, hum_hz=100.0, hum_re_noise_db=0.0, low_share=0.7):
    """A fan: broadband noise (white + low-passed) with a motor hum; RMS 1 over ``n`` samples.

    Parameters
    ----------
    n : int
        Samples.
    sample_rate : int
        [Hz]
    seed : int
    hum_hz : float
        Hum fundamental [Hz] (harmonics 2, 3 at lower amplitude).
    hum_re_noise_db : float
        Hum RMS relative to the noise RMS [dB].
    low_share : float
        Share of the noise power in the low-passed part (a fan's noise falls with frequency).
    """
    rng = np.random.default_rng([seed, 41])
    white = rng.standard_normal(n)
    # one-pole low-pass at ~300 Hz for the rumble
    a = np.exp(-2 * np.pi * 300.0 / sample_rate)
    from scipy.signal import lfilter

    low = lfilter([1 - a], [1, -a], rng.standard_normal(n))
    low /= max(np.std(low), 1e-12)
    noise = np.sqrt(low_share) * low + np.sqrt(1 - low_share) * white
    t = np.arange(n) / sample_rate
    hum = sum(amp * np.sin(2 * np.pi * k * hum_hz * t + k) for k, amp in ((1, 1.0), (2, 0.5), (3, 0.3)))
    hum *= _db(hum_re_noise_db) / max(np.std(hum), 1e-12)
    out = noise + hum
    return (out / np.std(out)).astype(np.float32)


def impacts(times, n, sample_rate, *, kinds=None, seed=0):
    """Isolated impacts (footsteps, a door) at ``times`` [s]; each has peak amplitude 1.

    ``kinds[i]`` is ``"step"`` (a 60-150 Hz thud decaying in ~15 ms with a 1.5 ms broadband
    click) or ``"door"`` (a slam: a 2 ms click, a 120-250 Hz panel ringing for ~0.15 s and a
    latch rattle of a few clicks over 60 ms). Default: all steps.
    """
    rng = np.random.default_rng([seed, 42])
    out = np.zeros(n)
    kinds = ["step"] * len(times) if kinds is None else list(kinds)
    for t0, kind in zip(times, kinds):
        i0 = int(round(t0 * sample_rate))
        if kind == "door":
            span = int(0.4 * sample_rate)
        elif kind == "step":
            span = int(0.08 * sample_rate)
        else:
            raise InputError(f"impact kind must be 'step' or 'door', got {kind!r}")
        tau = np.arange(span) / sample_rate
        click_n = int((0.002 if kind == "door" else 0.0015) * sample_rate)
        click = np.zeros(span)
        click[:click_n] = rng.standard_normal(click_n) * np.hanning(click_n)
        if kind == "step":
            f = rng.uniform(60, 150)
            body = np.exp(-tau / 0.015) * np.sin(2 * np.pi * f * tau)
            x = body + 0.5 * click
        else:
            f = rng.uniform(120, 250)
            body = np.exp(-tau / 0.15) * np.sin(2 * np.pi * f * tau) + 0.4 * np.exp(-tau / 0.05) * np.sin(
                2 * np.pi * 2.7 * f * tau)
            rattle = np.zeros(span)
            for dt in np.sort(rng.uniform(0.01, 0.06, 4)):
                j = int(dt * sample_rate)
                rattle[j : j + click_n] += 0.3 * rng.standard_normal(click_n) * np.hanning(click_n)[: span - j]
            x = body + click + rattle
        x /= np.max(np.abs(x))
        hi = min(n, i0 + span)
        if hi > i0 >= 0:
            out[i0:hi] += x[: hi - i0]
    return out.astype(np.float32)


def automatic_gain(x, sample_rate, *, target_db=-20.0, max_gain_db=30.0, attack_s=0.01, release_s=1.0):
    """A preamplifier's automatic gain control: the gain follows the signal's level.

    The level is the RMS over 5 ms blocks, followed by a peak follower (fast ``attack_s``, slow
    ``release_s``); the gain brings that level to ``target_db`` [dB re full scale], at most
    ``max_gain_db`` of amplification, and is interpolated between blocks. In the quiet between
    flows the gain rises (the floor is pumped up), during a loud flow it falls.
    """
    block = max(1, int(0.005 * sample_rate))
    m = -(-len(x) // block)
    pad = np.zeros(m * block)
    pad[: len(x)] = x
    rms = np.sqrt(np.mean(pad.reshape(m, block) ** 2, axis=1)) + 1e-9
    up = np.exp(-block / sample_rate / attack_s)
    down = np.exp(-block / sample_rate / release_s)
    level = np.empty(m)
    lv = rms[0]
    for i, r in enumerate(rms):  # a peak follower is recursive; recordings in tests are short
        lv = up * lv + (1 - up) * r if r > lv else down * lv + (1 - down) * r
        level[i] = lv
    gain_db = np.minimum(max_gain_db, target_db - 20 * np.log10(level))
    centres = (np.arange(m) + 0.5) * block
    g = _db(np.interp(np.arange(len(x)), centres, gain_db))
    return (x * g).astype(np.float32), gain_db


def mix(scene, *, speech_parts=(), fan_re_flow_db=None, fan_seed=0, impact_times=(), impact_kinds=None,
        impact_re_flow_db=6.0, neighbour=None, neighbour_re_flow_db=-20.0, gain_db=0.0, agc=None):
    """Render ``scene`` with lab sounds mixed in; every level relative to the flow's RMS.

    Parameters
    ----------
    scene : Scene
        The hopper under the microphone (its ``flow_db`` is the reference level: the first
        flow's, or the only one).
    speech_parts : sequence of (start_s, ndarray, re_flow_db)
        Speech waveforms (active RMS 1, from :func:`speech`) starting at ``start_s``.
    fan_re_flow_db : float, optional
        Fan RMS relative to the flow [dB]; None: no fan.
    impact_times, impact_kinds : sequences
        Footsteps/doors (see :func:`impacts`); ``impact_re_flow_db``: their peak relative to
        the flow's RMS [dB].
    neighbour : Scene, optional
        A second hopper (its own flows, no strikes), scaled so its flow RMS stands
        ``neighbour_re_flow_db`` re this scene's flow.
    gain_db : float
        Gain applied before the ±1 clipping [dB] (> 0 with a loud flow: a clipped recording).
    agc : dict, optional
        Keyword arguments of :func:`automatic_gain` (applied before clipping); None: none.

    Returns
    -------
    ndarray, float32, shape (scene.n_frames,)
    """
    fs, n = scene.sample_rate, scene.n_frames
    flow_db = float(np.atleast_1d(np.asarray(scene.flow_db, np.float64))[0])
    ref = float(_db(flow_db))
    x = scene.render().astype(np.float64)
    for start, wave, rel in speech_parts:
        i0 = int(round(start * fs))
        hi = min(n, i0 + len(wave))
        if hi > i0:
            x[i0:hi] += wave[: hi - i0] * ref * float(_db(rel))
    if fan_re_flow_db is not None:
        x += fan(n, fs, seed=fan_seed) * ref * float(_db(fan_re_flow_db))
    if len(impact_times):
        x += impacts(impact_times, n, fs, kinds=impact_kinds, seed=fan_seed) * ref * float(_db(impact_re_flow_db))
    if neighbour is not None:
        if neighbour.sample_rate != fs or neighbour.n_frames != n:
            raise InputError("the neighbouring hopper's scene must have the same rate and length")
        other = neighbour.render().astype(np.float64)
        other_db = float(np.atleast_1d(np.asarray(neighbour.flow_db, np.float64))[0])
        x += other * float(_db(flow_db + neighbour_re_flow_db - other_db))
    if agc is not None:
        x, _ = automatic_gain(x, fs, **agc)
    x = x * float(_db(gain_db))
    return np.clip(x, -1.0, 1.0).astype(np.float32)


SENTENCES = (
    "Could you pass me the calipers please, the balance reads twelve point four grams.",
    "I think the second hopper is running again. Someone should switch off that fan.",
    "Shall we stop for lunch now, or after the next run of the rod series?",
    "Seventeen, eighteen, nineteen, twenty. And the hammer strikes again.",
    "The glass beads are too humid today, they stick to the funnel wall.",
    "Write down the obstacle height: four point five grain diameters, rod number two.",
)
VOICES = ("en-us", "en-gb+f3", "en-us+m3", "de+f2", "fr+m1", "en-gb-scotland+f1")


def lab_session(*, speech_re_flow_db=None, fan_re_flow_db=None, footsteps=False, neighbour_re_flow_db=None,
                gain_db=0.0, agc=False, seed=0, sample_rate=44100, n_flows=11, period_s=11.0,
                flow_db=-30.0, hopper=True, cache_dir=None):
    """A two-minute bench session (a strike every ``period_s``, one flow after each) in a noisy lab.

    Each strike releases a flow 5-30 ms later, 0.6-7 s long, at ``flow_db`` ± 2 dB RMS. The lab
    sounds are placed at random (seeded) times independent of the flows: speech (utterances of
    :data:`SENTENCES` in :data:`VOICES`, each at ``speech_re_flow_db`` ± 3 dB, about half the
    time), a fan, footsteps and a door, a second hopper (flows of its own, unrelated to the
    strikes), clipping (``gain_db``) and an automatic gain (``agc``). Levels re the flow [dB].
    ``hopper=False`` renders the same lab without the hopper (no flows, no strikes): the
    sounds are placed and levelled as with it.

    Returns
    -------
    dict
        ``samples`` (float32), ``sample_rate``, ``flows`` (list of (start_s, end_s)), ``strikes``,
        ``noise`` (list of (start_s, end_s, what) of the non-flow sounds placed), ``neighbour_flows``.
    """
    from hopperlab.audio.synth import Scene

    rng = np.random.default_rng([seed, 43])
    strikes = [round(1.0 + k * period_s, 4) for k in range(n_flows)]
    flows = []
    for t in strikes:
        a = t + rng.uniform(0.005, 0.03)
        flows.append((round(a, 4), round(a + rng.uniform(0.6, min(7.0, period_s - 2.5)), 4)))
    duration = strikes[-1] + period_s
    levels = flow_db + rng.uniform(-2.0, 2.0, n_flows)
    if hopper:
        scene = Scene(flows, strikes, sample_rate, seed=seed, duration_s=duration, flow_db=levels)
    else:
        scene = Scene((), (), sample_rate, seed=seed, duration_s=duration, flow_db=flow_db)
    noise, parts = [], []
    if speech_re_flow_db is not None:
        if cache_dir is None:
            raise InputError("lab_session: speech needs a cache_dir for the spoken sentences")
        t = rng.uniform(0.0, 3.0)
        k = 0
        while t < duration - 1.0:
            text = SENTENCES[int(rng.integers(len(SENTENCES)))]
            voice = VOICES[k % len(VOICES)]
            wave = speech(text, voice=voice, words_per_minute=int(rng.integers(140, 190)),
                          pitch=int(rng.integers(30, 70)), sample_rate=sample_rate, cache_dir=cache_dir)
            rel = speech_re_flow_db + rng.uniform(-3.0, 3.0)
            parts.append((t, wave, rel))
            noise.append((t, t + len(wave) / sample_rate, f"speech {voice} {rel:+.1f} dB"))
            t += len(wave) / sample_rate + rng.uniform(0.5, 6.0)
            k += 1
    impact_times, kinds = [], []
    if footsteps:
        t = rng.uniform(0.5, 2.0)
        while t < duration - 1.0:
            impact_times.append(t)
            kinds.append("door" if rng.random() < 0.1 else "step")
            t += rng.uniform(0.45, 0.7) if rng.random() < 0.8 else rng.uniform(3.0, 8.0)
        noise += [(t, t + 0.1, kind) for t, kind in zip(impact_times, kinds)]
    other, other_flows = None, []
    if neighbour_re_flow_db is not None:
        t = rng.uniform(2.0, 6.0)
        while t < duration - 1.0:
            other_flows.append((round(t, 4), round(min(duration - 0.5, t + rng.uniform(1.0, 6.0)), 4)))
            t = other_flows[-1][1] + rng.uniform(1.0, 8.0)
        other = Scene(other_flows, (), sample_rate, seed=seed + 1000, duration_s=duration, flow_db=-30.0,
                      hum_db=-200.0, noise_db=-200.0, dc=0.0)
        noise += [(a, b, "second hopper") for a, b in other_flows]
    x = mix(scene, speech_parts=parts, fan_re_flow_db=fan_re_flow_db, fan_seed=seed, impact_times=impact_times,
            impact_kinds=kinds or None, neighbour=other,
            neighbour_re_flow_db=-20.0 if neighbour_re_flow_db is None else neighbour_re_flow_db,
            gain_db=gain_db, agc=({"target_db": -20.0} if agc else None))
    if not hopper:
        flows, strikes = [], []
    return {"samples": x, "sample_rate": sample_rate, "flows": flows, "strikes": strikes,
            "noise": sorted(noise), "neighbour_flows": other_flows}
