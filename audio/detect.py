"""Recording -> avalanche (discharge) intervals: the paper's pulse train S_th, made robust.

Method (every parameter is echoed in :attr:`AvalancheResult.params`):

1. Envelope S2 (:mod:`hopperlab.audio.envelope`): moving-filter band-pass F (moving-sum
   decimation, lag difference twice; about 2.8-8.3 kHz at 44.1 kHz), rectify, 1 ms frames,
   centred moving average over ``smooth_s``, in dB re full scale.
2. Levels from the recording itself: Otsu split of the dB histogram -> noise floor and flow
   level; on level = floor + ``on_margin_db``, off level = floor + ``off_margin_db`` (see
   :func:`~hopperlab.audio.envelope.estimate_levels`). ``on_db`` / ``off_db`` override them.
3. Hysteresis: a pulse is a run of frames above the off level that reaches the on level.
   Pulses closer than ``min_gap_s`` are merged.
4. Hammer rings: a pulse that peaks within ``ring_peak_s`` of its start, lasts less than
   ``ring_max_s`` and whose level never rises more than ``ring_tol_db`` above the straight
   line (in dB) from its peak down to the off level at its end is a ring with no flow behind
   it (a ring decays; a flow holds its level until the clog). A ring followed by a flow is
   one pulse whose start is the ring's onset, so the ring lengthens it by at most the
   ring-to-flow delay.
5. What the sound is (``granular``, :mod:`hopperlab.audio.granular`): every 16 ms window gets
   its impulsiveness and periodicity; a pulse is flow only over runs of granular windows (at
   least :data:`MIN_RUN_WINDOWS`, share :data:`MIN_RUN_SHARE`, median periodicity below
   :data:`RUN_P_MEDIAN`) standing ``min_contrast_db`` above the sound within 1 s around them;
   the rest of a loud pulse is noise (speech, a door...), reported apart. A run is split where
   its level steps by more than ``step_db`` (a flow ends while a quieter granular source goes
   on). A pulse that starts with a ring is judged after the ring (at most 0.15 s).
6. Edges at a pulse's ends are refined to the frame where the smoothed envelope crosses
   halfway (linear) between the noise floor and the flow's level near that edge (undoing the
   smoothing's widening); edges inside a pulse (other sound beyond) to the least-squares change
   point between the two levels. Flows shorter than ``min_duration_s`` are dropped.
7. With strikes: each strike opens a window up to the next strike. The flow that starts
   within [t - 0.05 s, t + ``attach_s``] of strike t (or is still running at t) is its
   discharge (``kind`` "discharge"): start = t, end = the flow's end, cut at the next strike
   (then ``clogged`` is false: censored). A strike whose pulse is only a ring, or with no
   flow, gives a zero-duration discharge. Flows attached to no strike are ``kind``
   "spontaneous" with ``strike_index`` None (a spontaneous unclogging or another hopper):
   never a discharge.
8. Quality: per event ``level_db``, ``contrast_db``, ``granular_share``; per recording
   :attr:`AvalancheResult.quality` (see :func:`_recording_quality`).
"""

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hopperlab.audio.envelope import CENTRE_HZ, FRAME_S, SILENCE_DB, EnvelopeStream, estimate_levels, smooth_db
from hopperlab.audio.granular import GRANULAR_DEFAULTS, window_features
from hopperlab.audio.reader import check_channel, check_sample_rate, full_scale, probe_all, segment_blocks, stream_dtype, to_mono
from hopperlab.errors import InputError
from hopperlab.rundir.benchlogs import read_strike_times

__all__ = ["AvalancheResult", "detect_avalanches", "window_grid_samples", "EVENT_COLUMNS"]

EVENT_COLUMNS = ["start_s", "end_s", "duration_s", "clogged", "kind", "level_db", "contrast_db", "granular_share"]
STRIKE_EARLY_S = 0.05  # a pulse may start this much before its strike (clock jitter, smoothing)


@dataclass
class AvalancheResult:
    """What :func:`detect_avalanches` found.

    Attributes
    ----------
    events : list of dict
        ``start_s``, ``end_s``, ``duration_s`` [s], ``clogged`` (False = flow still running
        when cut by the next strike or the end of the recording), and ``strike_index`` when
        strikes were given.
    params : dict
        Every parameter used, including the levels estimated from the recording.
    sample_rate : int
        [Hz]
    duration_s : float
        Length of the analysed audio [s].
    envelope_db : ndarray
        Smoothed envelope, one value per frame [dB re full scale].
    frame_s : float
        Frame period [s]; frame k covers [k, k + 1) * frame_s.
    strikes_s : ndarray or None
    noise : list of dict
        Loud sound that is not granular flow (speech, a fan starting, a door...): ``start_s``,
        ``end_s``, ``duration_s``, ``level_db``, ``granular_share``. Never a discharge.
    quality : dict
        The recording's quality figure (see :func:`_recording_quality`): ``verdict``
        (good/fair/poor/no flow/silent), ``contrast_db``, ``non_granular_share``...
    granular_windows : ndarray of bool
        Per window of ``window_frames`` frames: classified as granular.
    window_frames : int
    """

    events: list
    params: dict
    sample_rate: int
    duration_s: float
    envelope_db: np.ndarray = field(repr=False)
    frame_s: float = FRAME_S
    strikes_s: np.ndarray = None
    noise: list = field(default_factory=list)
    quality: dict = field(default_factory=dict)
    granular_windows: np.ndarray = field(default=None, repr=False)
    window_frames: int = 16

    def to_dict(self):
        """The JSON document of DESIGN §4 (``events``, ``params``, ``sample_rate``, ``duration_s``),
        with ``noise`` (loud sound that is not flow) and ``quality`` (the recording's figure)."""
        return {"events": self.events, "noise": self.noise, "quality": self.quality, "params": self.params,
                "sample_rate": self.sample_rate, "duration_s": self.duration_s}

    @property
    def columns(self):
        return EVENT_COLUMNS + (["strike_index"] if self.strikes_s is not None else [])


def _strike_times(strikes):
    if strikes is None:
        return None, None
    if isinstance(strikes, (str, Path)):
        t = read_strike_times(strikes)
        if not len(t):  # else every flow would read "spontaneous", as if the file said no strike happened
            raise InputError(f"{strikes}: no strike placed on the audio (no row with an audio_time_s); "
                             "without --strikes every flow is found unattributed")
        return t, str(strikes)
    t = np.asarray(strikes, np.float64).ravel()
    if len(t) and (not np.all(np.isfinite(t)) or np.any(t < 0)):
        raise InputError("strikes: every strike time must be a finite number >= 0 s")
    if np.any(np.diff(t) <= 0):
        raise InputError("strikes: strike times must be strictly increasing")
    return t, "given"


def _envelope_frames(infos, channel, stream, dtype, blocksize, progress):
    """Run stage 1 over all segments; return the frames' mean |F| and mean F^2 (float32)."""
    from hopperlab.progress import progress as progress_bar

    total = sum(i.frames for i in infos)
    out = np.empty(total // stream.hop + 1, np.float32)  # filled in place: no list of chunks to join
    power = np.empty(total // stream.hop + 1, np.float32)
    with progress_bar(total, unit="frame", unit_scale=True, desc="audio", enabled=progress, leave=False) as bar:
        for info in infos:
            seg_frames0 = stream.frames_out
            for block in segment_blocks(info, dtype, blocksize):
                # inf - inf in the filter is NaN, not a warning on stderr: the check below names the sample
                with np.errstate(invalid="ignore", over="ignore"):
                    frames, sq = stream.push_power(to_mono(block, channel))
                if dtype.kind == "f" and len(frames) and not np.isfinite(frames).all():
                    k = stream.frames_out - len(frames) + int(np.argmin(np.isfinite(frames)))
                    t = (k - seg_frames0) * stream.frame_s
                    raise InputError(f"{info.path}: NaN or infinite sample near t = {t:.3f} s of this file")
                out[stream.frames_out - len(frames) : stream.frames_out] = frames
                power[stream.frames_out - len(frames) : stream.frames_out] = sq
                bar.update(len(block))
    return out[: stream.frames_out], power[: stream.frames_out]


def _runs(mask):
    """Start and end (exclusive) indices of the runs of True in a boolean array."""
    d = np.diff(np.concatenate([[0], mask.view(np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _hysteresis(db, on, off):
    starts, ends = _runs(db > off)
    if len(starts) == 0:
        return starts, ends
    keep = _run_max(db, starts, ends) >= on
    return starts[keep], ends[keep]


def _run_max(values, starts, ends):
    idx = np.empty(2 * len(starts), np.int64)
    idx[0::2], idx[1::2] = starts, ends
    if idx[-1] == len(values):
        values = np.append(values, -np.inf)
    return np.maximum.reduceat(values, idx)[0::2]


def _merge(starts, ends, min_gap):
    if len(starts) == 0:
        return starts, ends
    gaps = starts[1:] - ends[:-1]
    cut = np.flatnonzero(gaps >= min_gap)
    return starts[np.concatenate([[0], cut + 1])], ends[np.concatenate([cut, [len(ends) - 1]])]


def _is_ring(db, a, b, off, peak_frames, max_frames, tol_db):
    """True if pulse [a, b) is a lone decaying transient (a hammer ring with no flow)."""
    if b - a > max_frames:
        return False
    p = a + int(np.argmax(db[a : min(b, a + peak_frames)]))
    if b - p < 2:
        return True
    chord = db[p] + (off - db[p]) * (np.arange(p, b) - p) / (b - 1 - p)
    return bool(np.max(db[p:b] - chord) <= tol_db)


def _refine(linear, floor_lin, a, b, width):
    """Move the pulse edges to the half-level crossings of the smoothed envelope."""
    n = len(linear)
    lo = linear[a : min(n, a + width + 1)].max()
    thr = 0.5 * (lo + floor_lin)
    seg = linear[a : min(n, a + width + 1)]
    a2 = a + int(np.argmax(seg >= thr))
    hi = linear[max(0, b - width - 1) : b].max()
    thr = 0.5 * (hi + floor_lin)
    seg = linear[max(a2, b - width - 1) : b]
    above = np.flatnonzero(seg >= thr)
    b2 = max(a2, b - width - 1) + (int(above[-1]) + 1 if len(above) else len(seg))
    return a2, max(b2, a2 + 1)


def detect_avalanches(
    source,
    *,
    strikes=None,
    channel=None,
    centre_hz=CENTRE_HZ,
    hop_s=FRAME_S,
    smooth_s=0.01,
    on_db=None,
    off_db=None,
    on_margin_db=10.0,
    off_margin_db=4.0,
    min_contrast_db=8.0,
    min_gap_s=0.08,
    min_duration_s=0.05,
    ring_peak_s=0.06,
    ring_max_s=1.0,
    ring_tol_db=4.0,
    attach_s=1.0,
    granular=True,
    r_min=GRANULAR_DEFAULTS["r_min"],
    r_max=GRANULAR_DEFAULTS["r_max"],
    p_max=GRANULAR_DEFAULTS["p_max"],
    step_db=10.0,
    blocksize=1 << 16,
    progress=False,
):
    """Find the avalanches (discharges) in a recording.

    Parameters
    ----------
    source : path-like or sequence of path-like
        One recording, or segments played back to back as one contiguous recording
        (time counts from the first frame of the first segment).
    strikes : sequence of float or path-like, optional
        Strike times [s] on the audio timebase, or a ``hammer.csv`` (column ``audio_time_s``).
    channel : int, "mix" or None
        0-based channel to analyse; None or "mix" averages all channels.
    centre_hz : float
        Centre of the band-pass pre-filter F [Hz] (see :mod:`hopperlab.audio.envelope`).
    hop_s : float
        Envelope frame length [s].
    smooth_s : float
        Centred moving-average width of the envelope [s].
    on_db, off_db : float, optional
        Fixed hysteresis levels [dB re full scale of the envelope]; override the automatic ones.
    on_margin_db, off_margin_db, min_contrast_db : float
        Automatic levels above the noise floor [dB] (see ``estimate_levels``);
        ``min_contrast_db`` is also how far a flow must stand above the sound within 1 s
        around it (with ``granular``).
    min_gap_s : float
        Pulses separated by less than this [s] are merged.
    min_duration_s : float
        Pulses shorter than this [s] (not attached to a strike) are dropped.
    ring_peak_s, ring_max_s, ring_tol_db : float
        Ring test: peak within ``ring_peak_s`` [s] of the onset, pulse shorter than
        ``ring_max_s`` [s], never more than ``ring_tol_db`` [dB] above its decay line.
    attach_s : float
        A pulse starting up to this long [s] after a strike belongs to that strike (the
        physical delay from strike to flow; shorter is stricter).
    granular : bool
        Keep only sound that is granular flow (see :mod:`hopperlab.audio.granular`): a loud
        pulse is flow where its windows are impulsive (``r_min < r < r_max``) and not periodic
        (``p < p_max``) over at least three windows; other loud sound is reported in
        :attr:`AvalancheResult.noise`. False: every loud pulse that is not a ring is flow.
    r_min, r_max, p_max : float
        Bounds of the granular window test.
    step_db : float
        A flow is split where its level steps by more than this [dB] within 0.1 s (it ended
        and a quieter granular source goes on, or the reverse).
    blocksize : int
        Frames read per block (memory O(blocksize); the result does not depend on it).
    progress : bool
        Show progress on stderr (:func:`hopperlab.progress.progress`).

    Returns
    -------
    AvalancheResult
    """
    channel = "mix" if channel is None else channel
    paths = [source] if isinstance(source, (str, Path)) else list(source)
    infos = probe_all(paths)
    check_sample_rate(infos[0])
    check_channel(channel, infos[0])
    for name, value in (("smooth_s", smooth_s), ("min_gap_s", min_gap_s), ("min_duration_s", min_duration_s),
                        ("ring_peak_s", ring_peak_s), ("ring_max_s", ring_max_s), ("attach_s", attach_s)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise InputError(f"{name} must be a number >= 0 s, got {value!r}")
    for name, value in (("on_db", on_db), ("off_db", off_db), ("on_margin_db", on_margin_db),
                        ("off_margin_db", off_margin_db), ("min_contrast_db", min_contrast_db),
                        ("ring_tol_db", ring_tol_db), ("step_db", step_db), ("r_min", r_min), ("r_max", r_max),
                        ("p_max", p_max)):
        if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise InputError(f"{name} must be a finite number of dB, got {value!r}")
    if not 0 < off_margin_db <= on_margin_db:
        raise InputError(f"need 0 < off_margin_db <= on_margin_db, got {off_margin_db} and {on_margin_db}")
    if int(blocksize) < 1:
        raise InputError(f"blocksize must be >= 1 frame, got {blocksize}")
    strike_t, strike_source = _strike_times(strikes)

    dtype = stream_dtype(infos)
    mix = infos[0].channels if channel == "mix" else 1
    stream = EnvelopeStream(infos[0].sample_rate, centre_hz, hop_s, integer=dtype.kind == "i",
                            input_scale=full_scale(dtype) / mix)
    fs = stream.frame_s
    width = 2 * int(round(smooth_s / fs / 2)) + 1
    if width < 3:  # smooth_s up to one frame: no smoothing at all
        # Measured on the 9-flow synthetic session of tests/test_audio_detect.py (3 seeds): raw frames
        # find 12-13 flows; a moving average of 3 frames (1 ms at 44.1 kHz) to 20 ms finds the 9.
        raise InputError(f"smooth_s = {smooth_s:g} s is not longer than one envelope frame ({fs * 1e3:.4g} ms): the "
                         f"level steps of an unsmoothed envelope split one flow into several; use smooth_s > "
                         f"{fs:.4g} s (default 0.01)")
    frames, power = _envelope_frames(infos, channel, stream, dtype, int(blocksize), progress)
    total_frames = sum(i.frames for i in infos)
    duration = total_frames / infos[0].sample_rate
    if len(frames) < width:
        raise InputError(
            f"{infos[0].path}: {duration:.4f} s of audio is shorter than the analysis window "
            f"({width * fs:.3f} s); nothing can be measured"
        )
    linear, db = smooth_db(frames, width)
    levels = estimate_levels(db, on_margin_db=on_margin_db, off_margin_db=off_margin_db, min_contrast_db=min_contrast_db)
    auto_on, auto_off = levels["on_db"], levels["off_db"]
    on = auto_on if on_db is None else float(on_db)
    off = auto_off if off_db is None else float(off_db)
    if on is not None and off is None:
        off = on - (off_margin_db if auto_on is None else auto_on - auto_off)
    if off is not None and on is None:
        on = off + on_margin_db - off_margin_db
    if on is not None and off > on:
        raise InputError(f"off level {off:g} dB must not be above the on level {on:g} dB")
    floor_db = levels["noise_floor_db"] if levels["noise_floor_db"] is not None else (off if off is not None else 0.0)

    floor_lin = 10.0 ** (floor_db / 20)
    hop_w = _window_hop_frames(fs)
    gran = np.zeros(len(frames) // hop_w, bool)
    r_win = p_win = None
    pulses, flows, noise = [], [], []
    if on is not None:
        starts, ends = _hysteresis(db, on, off)
        starts, ends = _merge(starts, ends, int(round(min_gap_s / fs)))
        pk, mx = int(round(ring_peak_s / fs)), int(round(ring_max_s / fs))
        centres = np.arange(len(gran)) * hop_w + hop_w // 2
        loud = db[np.minimum(centres, len(db) - 1)] > off
        r_win, p_win = window_features(frames, power, fs, hop_frames=hop_w, span_r=int(round(0.032 / fs)),
                                       span_p=int(round(0.064 / fs)), candidates=loud, r_range=(r_min, r_max))
        with np.errstate(invalid="ignore"):
            gran = (r_win > r_min) & (r_win < r_max) & (p_win < p_max)
        seg = _Segmenter(db, linear, gran, p_win, p_max, hop_w, fs, floor_lin, width, pk, min_gap_s / fs, step_db,
                         int(round(min_duration_s / fs)), levels["flow_db"])
        for a, b in zip(starts.tolist(), ends.tolist()):
            ring = _is_ring(db, a, b, off, pk, mx, ring_tol_db)
            if ring or not granular:  # level only: every pulse that is not a ring is a flow
                a2, b2 = _refine(linear, floor_lin, a, b, width)
                if ring:
                    pulses.append((a2, b2, True))
                else:
                    flows.append((a2, b2, seg._share(a2, b2)))
                continue
            f, n = seg.split(a, b)
            flows += f
            noise += n
        if granular:  # the longer flows that stand out set the level the short ones must reach
            flows, faint = _stand_out(flows, db, fs, floor_db, min_contrast_db)
            flows, noise = _short_flows(flows, noise, db)
            flows, faint2 = _stand_out(flows, db, fs, floor_db, min_contrast_db)
            noise = sorted(noise + faint + faint2)
        pulses += [(a, b, False) for a, b, _ in flows]
        pulses.sort()
    share = {(a, b): g for a, b, g in flows}

    min_len = int(round(min_duration_s / fs))
    if strike_t is None:
        events = [
            _event(a * fs, b * fs, clogged=b < len(db), kind="flow")
            for a, b, ring in pulses
            if not ring and b - a >= min_len
        ]
    else:
        events = _attribute(pulses, strike_t, fs, len(db), duration, attach_s, min_len,
                            _steps_down(pulses, db, step_db))
    flow_mask = np.zeros(len(db), bool)
    for ev in events:
        if ev["duration_s"] > 0:
            flow_mask[int(round(ev["start_s"] / fs)) : int(round(ev["end_s"] / fs))] = True
    for ev in events:
        _event_quality(ev, db, fs, flow_mask, floor_db, share)
    noise_events = [_noise_event(a, b, g, db, fs) for a, b, g in noise if b - a >= min_len]
    quality = _recording_quality(events, noise_events, db, flow_mask, duration, floor_db, on)

    params = {
        "method": "bandpass-rectify-mean envelope, Otsu levels, hysteresis, ring test, granular windows",
        "files": [str(i.path) for i in infos],
        "segments": [{"file": str(i.path), "frames": i.frames, "subtype": i.subtype,
                      "recovered_header": i.raw is not None, "declared_frames": i.declared_frames}
                     for i in infos],
        "channels": infos[0].channels,
        "channel": channel,
        "filter": (f"{stream.decimation}-sample moving sum (decimation), then the lag-{stream.lag} "
                   "difference twice (band-pass)"),
        "centre_hz": stream.centre_hz,
        "centre_hz_requested": float(centre_hz),
        "band_hz": list(stream.band_hz),
        "decimation": stream.decimation,
        "lag": stream.lag,
        "arithmetic": "int32 (exact)" if dtype.kind == "i" else "float32",
        "hop_s": hop_s,
        "frame_s": fs,
        "smooth_s": smooth_s,
        "smooth_frames": width,
        "threshold": "fixed" if (on_db is not None or off_db is not None) else "auto",
        "on_db": on,
        "off_db": off,
        "auto_on_db": auto_on,
        "auto_off_db": auto_off,
        "on_margin_db": on_margin_db,
        "off_margin_db": off_margin_db,
        "min_contrast_db": min_contrast_db,
        **{k: levels[k] for k in ("noise_floor_db", "noise_spread_db", "flow_db", "contrast_db", "otsu_db")},
        "min_gap_s": min_gap_s,
        "min_duration_s": min_duration_s,
        "ring_peak_s": ring_peak_s,
        "ring_max_s": ring_max_s,
        "ring_tol_db": ring_tol_db,
        "rings_rejected": sum(1 for p in pulses if p[2]),
        "attach_s": attach_s,
        "granular": bool(granular),
        "r_min": r_min,
        "r_max": r_max,
        "p_max": p_max,
        "step_db": step_db,
        "window_hop_s": hop_w * fs,
        "min_run_windows": MIN_RUN_WINDOWS,
        "strike_early_s": STRIKE_EARLY_S,
        "strikes": strike_source,
        "strike_times_s": None if strike_t is None else strike_t.tolist(),
        "strikes_outside_recording": None if strike_t is None else int(np.sum(strike_t >= duration)),
        "blocksize": int(blocksize),
    }
    return AvalancheResult(events, params, infos[0].sample_rate, duration, db, fs, strike_t, noise_events, quality,
                           gran, hop_w)


WINDOW_HOP_S = 0.016  # hop of the granular-feature windows [s]
STEP_WINDOWS = 6  # windows either side of a level step (about 0.1 s)
MIN_RUN_WINDOWS = 10  # a flow holds this many granular windows in a row (0.16 s: continuity)
SHORT_MIN_WINDOWS = 3  # a pulse shorter than a run is judged on at least this many windows
SHORT_BELOW_FLOW_DB = 10.0  # ... and must be at most this far below the level of the longer flows [dB]
SHORT = "short"  # marks a short-pulse candidate in the segmenter's noise list
BRIDGE_WINDOWS = 2  # non-granular windows inside a granular run that do not break it
MIN_RUN_SHARE = 0.7  # share of granular windows in a run
RING_HEAD_S = 0.15  # a ring masks the flow behind it for at most this long [s]
HOLD_GAP_S = 0.5  # longest stretch inside one flow that may fail the window test at the flow's level
HOLD_DB = 6.0  # "at the flow's level": within this [dB] (its 10th percentile)
RUN_P_MEDIAN = 0.3  # a run's median periodicity (shot noise: 0.15-0.22; voiced speech 0.5-0.8)
#: The shortest flow after a strike that was heard every time [s]: judged after the ring (at most
#: RING_HEAD_S) on at least SHORT_MIN_WINDOWS windows, whose edges fall anywhere on the window grid.
#: Measured by ``bench/audio_resolution.py`` on the virtual bench's and a lab-like synthetic scene
#: (decision 0032): from 0.24 s on, 768 of 768 seeded flows heard; at 0.20-0.22 s 3-6 % unheard.
#: Shorter flows may go unheard: ``bench analyze`` leaves their τ blank when the balance weighed them.
HEARD_FLOW_S = 0.24


def _window_hop_frames(frame_s):
    """Envelope frames per granular-feature window hop (:data:`WINDOW_HOP_S` at frames of ``frame_s``)."""
    return max(1, int(round(WINDOW_HOP_S / frame_s)))


def window_grid_samples(sample_rate, *, centre_hz=CENTRE_HZ, hop_s=FRAME_S):
    """Samples per granular-feature window hop of :func:`detect_avalanches` at ``sample_rate`` [Hz].

    An excerpt of a recording that starts at a multiple of this many samples has the envelope frames
    and feature windows of the whole recording; one that starts elsewhere sees the same sound
    through windows shifted by a fraction of a hop, and a flow at the edge of the window test
    (a granular share near :data:`MIN_RUN_SHARE` over a run barely :data:`MIN_RUN_WINDOWS` long)
    can then be judged otherwise (the live view once called a 0.23 s flow noise this way).
    """
    stream = EnvelopeStream(sample_rate, centre_hz, hop_s)
    return stream.hop * _window_hop_frames(stream.frame_s)


class _Segmenter:
    """Split one loud pulse into flow segments (granular) and other sound (noise), by windows.

    A pulse that begins with a ring (a peak >= 10 dB above the rest of the pulse within
    ``peak_frames`` of its onset, and above the recording's flow level) is judged on what
    follows the ring (at most :data:`RING_HEAD_S` later); a flow starting under the ring starts
    at the pulse onset. Granular windows with gaps of up to :data:`BRIDGE_WINDOWS` form a run; a
    run is flow when it holds :data:`MIN_RUN_WINDOWS` granular windows, a share
    :data:`MIN_RUN_SHARE` of them and a median periodicity below :data:`RUN_P_MEDIAN`. A run is
    split where its level steps by more than ``step_db`` (one flow ends while another source,
    e.g. a second hopper 20 dB down, goes on); flow pieces closer than ``gap_frames`` at one
    level, or up to :data:`HOLD_GAP_S` apart with the sound between them at their level, are
    one flow. Edges: see :meth:`_edge`.
    """

    def __init__(self, db, linear, gran, p, p_max, hop, frame_s, floor_lin, width, peak_frames, gap_frames, step_db,
                 min_len, loud_db=None):
        self.db, self.linear, self.gran, self.hop = db, linear, gran, hop
        self.loud_db = loud_db  # a ring head peaks above this (the recording's flow level)
        self.head_max = int(round(RING_HEAD_S / frame_s))  # frames
        self.p, self.p_max = p, p_max
        self.floor_lin, self.width, self.peak, self.step_db = floor_lin, width, peak_frames, step_db
        self.gap_w = max(1, int(round(gap_frames / hop)))
        self.hold_w = int(round(HOLD_GAP_S / (hop * frame_s)))  # windows
        self.min_len = min_len

    def _head_end(self, a, b):
        db = self.db
        pk = a + int(np.argmax(db[a : min(b, a + self.peak)]))
        rest = db[min(b, pk + self.peak) : b]
        if len(rest) < self.hop:  # short: compare the peak with everything after it
            after = db[pk + 1 : b]
            ring = len(after) > 0 and db[pk] >= float(np.median(after)) + 10.0 and (
                self.loud_db is None or db[pk] >= self.loud_db)
            return (b, True) if ring else (a, False)
        tail = float(np.median(rest))
        if db[pk] < tail + 10.0 or (self.loud_db is not None and db[pk] < self.loud_db):
            return a, False
        below = np.flatnonzero(db[pk:b] <= tail + 3.0)
        end = pk + int(below[0]) if len(below) else b
        return min(end, pk + self.head_max), True

    def split(self, a, b):
        """Flow segments ``[(a, b, granular_share)]`` and noise segments of pulse [a, b)."""
        hop = self.hop
        head, ringed = self._head_end(a, b)
        j_lo = max(0, -(-(head - hop // 2) // hop))
        j_hi = min(len(self.gran), max(0, -(-(b - hop // 2) // hop)))
        g = self.gran[j_lo:j_hi]
        short = j_hi - j_lo < MIN_RUN_WINDOWS
        if ringed and (short or (j_hi - j_lo < 2 * MIN_RUN_WINDOWS and g.mean() >= 0.5)):
            # short after the ring: a ring with sound behind it (the ring test said so: the level
            # does not follow the ring's decay) that is granular or too short to judge is a flow
            a2, b2 = _refine(self.linear, self.floor_lin, a, b, self.width)
            return [(a2, b2, float(g.mean()) if len(g) else None)], []
        if not ringed and short and self._is_short_flow(j_lo, j_hi):
            # a short pulse without a ring, most of its windows granular: a flow if it is as loud
            # as the recording's established flows (decided by the caller, see _short_flows)
            a2, b2 = _refine(self.linear, self.floor_lin, a, b, self.width)
            return [], [(a2, b2, SHORT)]
        pieces = []
        for r0, r1 in _bridged_runs(self.gran[j_lo:j_hi], BRIDGE_WINDOWS, MIN_RUN_WINDOWS, MIN_RUN_SHARE):
            pieces += [q for q in self._level_steps(j_lo + r0, j_lo + r1) if self._is_flow_run(*q)]
        pieces = self._merge_close(pieces)
        flows, noise, cursor = [], [], a
        for k, (s0, s1) in enumerate(pieces):
            first, last = k == 0, k == len(pieces) - 1
            at_start = first and s0 * hop - head <= self.gap_w * hop
            at_end = last and b - s1 * hop <= self.gap_w * hop
            start = max(cursor, self._edge(s0, s1, a, b, rising=True, outer=at_start))
            end = max(start + 1, self._edge(s0, s1, max(a, start), b, rising=False, outer=at_end))
            if start - cursor >= self.min_len:
                noise.append((cursor, start, self._share(cursor, start)))
            flows.append((start, end, self._share(max(start, head), end)))
            cursor = end
        if b - cursor >= self.min_len:
            noise.append((cursor, b, self._share(cursor, b)))
        return flows, noise

    def _is_short_flow(self, j0, j1):
        """A pulse too short for a run: at least :data:`SHORT_MIN_WINDOWS` windows, half of them
        granular (a short pulse's edge windows read as periodic: no median test)."""
        g = self.gran[j0:j1]
        return bool(len(g) >= SHORT_MIN_WINDOWS and g.mean() >= 0.5)

    def _is_flow_run(self, j0, j1):
        """Enough granular windows, and a typical periodicity below the limit (not voiced)."""
        g = self.gran[j0:j1]
        if g.sum() < MIN_RUN_WINDOWS or g.mean() < MIN_RUN_SHARE:
            return False
        p = self.p[j0:j1]
        p = p[np.isfinite(p)]
        return bool(len(p) and np.median(p) < min(self.p_max, RUN_P_MEDIAN))

    def _merge_close(self, pieces):
        """Join flow pieces closer than the merge gap whose levels agree within step_db, and
        pieces up to :data:`HOLD_GAP_S` apart when the sound between them holds the flow's level
        within :data:`HOLD_DB` (a stretch the window test missed, e.g. clipped, in one flow)."""
        out = []
        for q in pieces:
            if out:
                gap = q[0] - out[-1][1]
                lv0, lv1 = self._win_level(*out[-1]), self._win_level(*q)
                close = gap <= self.gap_w and abs(lv0 - lv1) <= self.step_db
                # Pieces that touch (gap 0) were split by a level step: no sound between them holds anything.
                held = 0 < gap <= self.hold_w and abs(lv0 - lv1) <= HOLD_DB and \
                    self._win_level(out[-1][1], q[0], q=0.1) >= min(lv0, lv1) - HOLD_DB
                if close or held:
                    out[-1] = (out[-1][0], q[1])
                    continue
            out.append(q)
        return out

    def _win_level(self, j0, j1, q=0.5):
        """Quantile ``q`` of the level [dB] at the centres of windows [j0, j1)."""
        idx = np.minimum(np.arange(j0, j1) * self.hop + self.hop // 2, len(self.db) - 1)
        return float(np.quantile(self.db[idx], q))

    def _edge(self, s0, s1, a, b, *, rising, outer):
        """Start (rising) or end of the flow held by windows [s0, s1) of pulse [a, b), in frames.

        At a pulse's outer edge (quiet beyond): the outermost crossing of the level halfway
        (linear) between the flow's own level near that edge (median over windows 2-8 inside
        the run) and the floor; a ring before a flow then counts as the flow's start, as in
        :func:`_refine`. Inside a pulse (other sound beyond): the least-squares change point
        between two levels of the (linear) envelope near the coarse edge.
        """
        lin, h = self.linear, self.hop
        c = s0 * h if rising else min(b, s1 * h)
        # the flow's level: windows 2-8 inside the run (its edge windows may hold other sound)
        n_in = (s1 - s0) * h
        skip = min(2 * h, n_in // 4)
        if rising:
            inner = lin[c + skip : min(b, c + skip + min(6 * h, n_in // 2))]
        else:
            inner = lin[max(a, c - skip - min(6 * h, n_in // 2)) : max(a, c - skip)]
        if not len(inner):
            return c
        lv = float(np.median(inner))
        if rising:  # the coarse edge may be a few windows off either way
            lo, hi = (a if outer else max(a, c - 5 * h)), min(b, c + 5 * h)
            beyond = lin[max(a, lo - 3 * h) : lo]
        else:
            lo, hi = max(a, c - 5 * h), (b if outer else min(b, c + 5 * h))
            beyond = lin[hi : min(len(lin), hi + 3 * h)]
        bg = self.floor_lin if outer or not len(beyond) else float(np.median(beyond))
        if bg >= lv or hi <= lo:
            return c
        thr = 0.5 * (lv + bg)
        if outer:  # quiet beyond: the outermost crossing (as _refine)
            above = np.flatnonzero(lin[lo:hi] >= thr)
            if not len(above):
                return c
            return lo + int(above[0]) if rising else lo + int(above[-1]) + 1
        # other sound beyond: the change point of the envelope (linear, as the half-level
        # crossing) between the flow's side and the other side (least squares, two constant
        # levels) in the searched span: a dip of the flow or a peak of the other sound moves it little
        x = lin[lo:hi].astype(np.float64)
        n = len(x)
        m = max(2, self.width)
        if n < 2 * m:
            return c
        c1 = np.concatenate([[0.0], np.cumsum(x)])
        c2 = np.concatenate([[0.0], np.cumsum(x * x)])
        i = np.arange(m, n - m + 1)
        left = c2[i] - c1[i] ** 2 / i
        right = (c2[n] - c2[i]) - (c1[n] - c1[i]) ** 2 / (n - i)
        best = int(i[np.argmin(left + right)])
        m_left, m_right = c1[best] / best, (c1[n] - c1[best]) / (n - best)
        if (m_right > m_left) == rising:
            return lo + best
        if rising:  # louder just before the flow: a ring decaying into it; the flow starts at the ring
            above = np.flatnonzero(lin[lo:c] >= thr)
            return lo + int(above[0]) if len(above) else c
        return c

    def _share(self, a, b):
        hop = self.hop
        g = self.gran[max(0, -(-(a - hop // 2) // hop)) : min(len(self.gran), -(-(b - hop // 2) // hop))]
        return float(g.mean()) if len(g) else None

    def _level_steps(self, j0, j1):
        """Split windows [j0, j1) where the median level changes by more than step_db."""
        k = STEP_WINDOWS
        if j1 - j0 < 2 * k:
            return [(j0, j1)]
        lv = self.db[np.minimum(np.arange(j0, j1) * self.hop + self.hop // 2, len(self.db) - 1)]
        med = np.median(np.lib.stride_tricks.sliding_window_view(lv, k), axis=1)
        d = np.abs(med[k:] - med[:-k])  # d[i]: after (i+k .. i+2k) vs before (i .. i+k)
        i = int(np.argmax(d))
        if d[i] <= self.step_db:
            return [(j0, j1)]
        cut = j0 + i + k
        return self._level_steps(j0, cut) + self._level_steps(cut, j1)



def _short_flows(flows, noise, db):
    """Short granular pulses (little evidence) are flows when they are as loud as the
    recording's longer flows: within :data:`SHORT_BELOW_FLOW_DB` of their median level; the
    others, and all of them when there is no longer flow, are noise."""
    levels = [_level(db, a, b) for a, b, _ in flows]
    levels = [v for v in levels if v is not None]
    ref = float(np.median(levels)) if levels else None
    out_flows, out_noise = list(flows), []
    for a, b, g in noise:
        if g != SHORT:
            out_noise.append((a, b, g))
            continue
        level = _level(db, a, b)
        keep = ref is not None and level is not None and level >= ref - SHORT_BELOW_FLOW_DB
        (out_flows if keep else out_noise).append((a, b, None))
    return sorted(out_flows), out_noise


def _surroundings_db(db, a, b, fs, mask, floor_db):
    """Median level [dB] of the frames within 1 s either side of [a, b) outside ``mask``
    (50 ms next to the edges left out: the smoothing), or ``floor_db`` when there are none."""
    span, gap = int(round(1.0 / fs)), int(round(0.05 / fs))
    idx = np.r_[max(0, a - span) : max(0, a - gap), min(len(db), b + gap) : min(len(db), b + span)]
    idx = idx[~mask[idx]]
    around = db[idx][db[idx] > SILENCE_DB]
    return float(np.median(around)) if len(around) else floor_db


def _stand_out(flows, db, fs, floor_db, min_contrast_db):
    """Flows that stand ``min_contrast_db`` above the sound around them; the others (granular
    fragments inside speech or other noise, not trusted as flow) as noise."""
    mask = np.zeros(len(db), bool)
    for a, b, _ in flows:
        mask[a:b] = True
    keep, faint = [], []
    for a, b, g in flows:
        level = _level(db, a, b)
        bg = _surroundings_db(db, a, b, fs, mask, floor_db)
        (keep if level is not None and bg is not None and level - bg >= min_contrast_db else faint).append((a, b, g))
    return keep, faint


def _bridged_runs(g, gap, min_run, min_share):
    """Runs of True in g (window indices [r0, r1)) with gaps <= gap bridged; a run is kept when
    it holds >= min_run True windows and a share >= min_share of them."""
    g = np.asarray(g, bool)
    starts, ends = _runs(g)
    starts, ends = _merge(starts, ends, gap + 1)
    c = np.concatenate([[0], np.cumsum(g)])
    n_true = c[ends] - c[starts]
    keep = (n_true >= min_run) & (n_true >= min_share * (ends - starts))
    return list(zip(starts[keep].tolist(), ends[keep].tolist()))


def _level(db, a, b):
    seg = db[a:b]
    seg = seg[seg > SILENCE_DB]
    return float(np.median(seg)) if len(seg) else None


def _event_quality(ev, db, fs, flow_mask, floor_db, share):
    """Add ``level_db``, ``contrast_db`` (re the sound within 1 s around it) and ``granular_share``."""
    a, b = int(round(ev["start_s"] / fs)), int(round(ev["end_s"] / fs))
    if b <= a:
        ev.update(level_db=None, contrast_db=None, granular_share=None)
        return
    level = _level(db, a, b)
    bg = _surroundings_db(db, a, b, fs, flow_mask, floor_db)
    ev["level_db"] = None if level is None else round(level, 2)
    ev["contrast_db"] = None if level is None or bg is None else round(level - bg, 2)
    g = share.get((a, b))
    if g is None:  # the event was cut by a strike: share of the nearest flow segment
        g = next((v for (fa, fb), v in share.items() if fa <= b and fb >= a), None)
    ev["granular_share"] = None if g is None else round(g, 3)


def _noise_event(a, b, g, db, fs):
    level = _level(db, a, b)
    return {"start_s": round(a * fs, 6), "end_s": round(b * fs, 6), "duration_s": round((b - a) * fs, 6),
            "level_db": None if level is None else round(level, 2),
            "granular_share": None if g is None else round(g, 3)}


QUALITY_GOOD_DB = 12.0  # contrast above which a recording is "good"
QUALITY_POOR_DB = 6.0  # contrast below which a recording is "poor"
QUALITY_NOISE_SHARE = 0.25  # share of the time with loud non-granular sound above which "good" becomes "fair"


def _recording_quality(events, noise_events, db, flow_mask, duration, floor_db, on):
    """Flow-to-background contrast and the share of loud non-granular sound, with a verdict.

    ``contrast_db``: median level of the flows minus the 90th percentile of the level outside
    them (the loud part of everything else: speech, a fan, a neighbour, or the floor);
    ``non_granular_share``: share of the recording's time classified as loud sound that is not
    granular flow. Verdict: ``good`` (contrast >= 12 dB and share < 0.25), ``poor`` (contrast
    < 6 dB, or no flow found while loud sound is present), ``no flow``, else ``fair``; ``silent``
    when nothing at all is in the analysis band (every sample 0, or constant: a microphone
    unplugged or muted), whose background then is unknown (None), not the 0 dB of full scale.
    """
    if not np.any(db > SILENCE_DB):
        return {"verdict": "silent", "contrast_db": None, "flow_db": None, "background_db": None,
                "non_granular_share": 0.0, "granular_share_median": None, "n_noise_segments": 0}
    levels = [e["level_db"] for e in events if e.get("level_db") is not None and e["duration_s"] > 0]
    outside = db[::8][~flow_mask[::8]]  # every 8th frame: enough for a percentile, and cheap
    outside = outside[outside > SILENCE_DB]
    bg = float(np.percentile(outside, 90)) if len(outside) else floor_db
    flow = float(np.median(levels)) if levels else None
    contrast = None if flow is None or bg is None else flow - bg
    share = sum(n["duration_s"] for n in noise_events) / duration if duration > 0 else 0.0
    if contrast is None:
        verdict = "poor" if share > 0 else "no flow"
    elif contrast < QUALITY_POOR_DB:
        verdict = "poor"
    elif contrast >= QUALITY_GOOD_DB and share < QUALITY_NOISE_SHARE:
        verdict = "good"
    else:
        verdict = "fair"
    shares = [e["granular_share"] for e in events if e.get("granular_share") is not None]
    return {"verdict": verdict, "contrast_db": None if contrast is None else round(contrast, 2),
            "flow_db": None if flow is None else round(flow, 2), "background_db": None if bg is None else round(bg, 2),
            "non_granular_share": round(share, 4),
            "granular_share_median": round(float(np.median(shares)), 3) if shares else None,
            "n_noise_segments": len(noise_events)}


def _event(start, end, *, clogged, kind, strike_index=None, with_strike=False):
    start, end = float(start), float(end)
    ev = {"start_s": round(start, 6), "end_s": round(end, 6), "duration_s": round(end - start, 6),
          "clogged": bool(clogged), "kind": kind}
    if with_strike:
        ev["strike_index"] = strike_index
    return ev


def _steps_down(pulses, db, step_db):
    """Per pulse: True when it is a flow that continues the previous flow without a gap at a
    level more than ``step_db / 2`` lower (the quieter source left when a flow clogged)."""
    out = np.zeros(len(pulses), bool)
    prev = None
    for j, (a, b, ring) in enumerate(pulses):
        if ring:
            continue
        if prev is not None and a - prev[1] <= 1:
            lv, lv_prev = _level(db, a, b), _level(db, prev[0], prev[1])
            out[j] = lv is not None and lv_prev is not None and lv < lv_prev - step_db / 2
        prev = (a, b)
    return out


def _attribute(pulses, strike_t, fs, n_frames, duration, attach_s, min_len, steps_down=None):
    """One discharge per strike (inside the recording) + unattached flows, in time order.

    A flow flagged in ``steps_down`` (it continues a louder flow at a lower level) is never
    claimed by a strike: the strike's flow ended where the level stepped down."""
    steps_down = np.zeros(len(pulses), bool) if steps_down is None else steps_down
    inside = strike_t[strike_t < duration]
    a_s = np.array([p[0] for p in pulses], np.float64) * fs
    b_s = np.array([p[1] for p in pulses], np.float64) * fs
    ring = [p[2] for p in pulses]
    used = np.zeros(len(pulses), bool)
    events = []
    for k, t in enumerate(inside):
        t_next = inside[k + 1] if k + 1 < len(inside) else duration
        # pulses are disjoint and sorted: those starting near t, and the one before if still running
        lo = int(np.searchsorted(a_s, t - STRIKE_EARLY_S))
        hi = int(np.searchsorted(a_s, t + attach_s, side="right"))
        # a pulse that starts within the next strike's early window belongs to the next strike
        mine = [j for j in range(lo, hi) if a_s[j] < t_next - STRIKE_EARLY_S and not steps_down[j]]
        if lo > 0 and b_s[lo - 1] > t + STRIKE_EARLY_S:
            mine.append(lo - 1)
        used[mine] = True
        ends = [b_s[j] for j in mine if not ring[j]]
        end = max(ends) if ends else t
        if end <= t:
            events.append(_event(t, t, clogged=True, kind="discharge", strike_index=k, with_strike=True))
        else:
            cut = end >= t_next - fs / 2 or (k + 1 == len(inside) and end >= duration - fs)
            events.append(_event(t, min(end, t_next), clogged=not cut, kind="discharge", strike_index=k,
                                 with_strike=True))
    for j, (a, b, is_ring) in enumerate(pulses):
        if not (used[j] or is_ring or b - a < min_len):
            # a flow no strike released (a spontaneous unclogging)
            events.append(_event(a_s[j], b_s[j], clogged=b < n_frames, kind="spontaneous", with_strike=True))
    events.sort(key=lambda e: (e["start_s"], -1 if e["strike_index"] is None else e["strike_index"]))
    return events
