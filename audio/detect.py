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
5. Edges are refined to the frame where the smoothed envelope crosses halfway (linear)
   between the noise floor and the pulse's level near that edge (undoing the smoothing's
   widening). Pulses shorter than ``min_duration_s`` are dropped.
6. With strikes: each strike opens a window up to the next strike. The pulse that starts
   within [t - 0.05 s, t + ``attach_s``] of strike t (or is still running at t) is its
   discharge: start = t, end = the pulse's end, cut at the next strike (then ``clogged`` is
   false: censored). A strike whose pulse is only a ring, or with no pulse, gives a
   zero-duration discharge. Pulses attached to no strike are reported with
   ``strike_index`` None (a spontaneous unclogging).
"""

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hopperlab.audio.envelope import EnvelopeStream, estimate_levels, smooth_db
from hopperlab.audio.reader import check_channel, full_scale, probe_all, segment_blocks, stream_dtype, to_mono
from hopperlab.errors import InputError
from hopperlab.fileio import read_text

__all__ = ["AvalancheResult", "detect_avalanches", "read_strikes", "EVENT_COLUMNS"]

EVENT_COLUMNS = ["start_s", "end_s", "duration_s", "clogged"]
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
    """

    events: list
    params: dict
    sample_rate: int
    duration_s: float
    envelope_db: np.ndarray = field(repr=False)
    frame_s: float = 0.001
    strikes_s: np.ndarray = None

    def to_dict(self):
        """The JSON document of DESIGN §4 (``events``, ``params``, ``sample_rate``, ``duration_s``)."""
        return {"events": self.events, "params": self.params, "sample_rate": self.sample_rate,
                "duration_s": self.duration_s}

    @property
    def columns(self):
        return EVENT_COLUMNS + (["strike_index"] if self.strikes_s is not None else [])


def read_strikes(path):
    """Strike times on the audio timebase from a bench ``hammer.csv`` (DESIGN §3).

    Rows with an empty ``audio_time_s`` (strike not placed on the audio clock) and rows whose
    ``status`` starts with ``ERR`` (the firmware refused: no strike) are skipped.

    Returns
    -------
    ndarray, float64
        Strike times [s], in file order (must be increasing).
    """
    path = Path(path)
    text = read_text(path, "a text CSV file")
    rows = csv.reader(text.splitlines())
    header = [h.strip() for h in next(rows, [])]
    if "audio_time_s" not in header:
        raise InputError(f"{path}: line 1: no 'audio_time_s' column (expected the bench's hammer.csv)")
    col = header.index("audio_time_s")
    status_col = header.index("status") if "status" in header else None
    times = []
    for lineno, fields in enumerate(rows, start=2):
        if not fields or all(not f.strip() for f in fields):
            continue
        if len(fields) != len(header):
            if lineno == len(text.splitlines()) and not text.endswith("\n"):
                break  # a torn last line left by a crash
            raise InputError(f"{path}: line {lineno}: expected {len(header)} fields, got {len(fields)}")
        if status_col is not None and fields[status_col].strip().upper().startswith("ERR"):
            continue
        value = fields[col].strip()
        if value == "":
            continue
        try:
            t = float(value)
        except ValueError:
            raise InputError(f"{path}: line {lineno}, column audio_time_s: expected a number, got {value!r}") from None
        if not math.isfinite(t) or t < 0:
            raise InputError(f"{path}: line {lineno}, column audio_time_s: expected a time >= 0, got {value!r}")
        if times and t <= times[-1]:
            raise InputError(f"{path}: line {lineno}, column audio_time_s: {t} is not after the previous strike {times[-1]}")
        times.append(t)
    return np.asarray(times, np.float64)


def _strike_times(strikes):
    if strikes is None:
        return None, None
    if isinstance(strikes, (str, Path)):
        return read_strikes(strikes), str(strikes)
    t = np.asarray(strikes, np.float64).ravel()
    if len(t) and (not np.all(np.isfinite(t)) or np.any(t < 0)):
        raise InputError("strikes: every strike time must be a finite number >= 0 s")
    if np.any(np.diff(t) <= 0):
        raise InputError("strikes: strike times must be strictly increasing")
    return t, "given"


def _envelope_frames(infos, channel, stream, dtype, blocksize, progress):
    """Run stage 1 over all segments; return the frame array (float32)."""
    from hopperlab.progress import progress as progress_bar

    total = sum(i.frames for i in infos)
    out = np.empty(total // stream.hop + 1, np.float32)  # filled in place: no list of chunks to join
    with progress_bar(total, unit="frame", unit_scale=True, desc="audio", enabled=progress, leave=False) as bar:
        for info in infos:
            seg_frames0 = stream.frames_out
            for block in segment_blocks(info, dtype, blocksize):
                frames = stream.push(to_mono(block, channel))
                if dtype.kind == "f" and len(frames) and not np.isfinite(frames).all():
                    k = stream.frames_out - len(frames) + int(np.argmin(np.isfinite(frames)))
                    t = (k - seg_frames0) * stream.frame_s
                    raise InputError(f"{info.path}: NaN or infinite sample near t = {t:.3f} s of this file")
                out[stream.frames_out - len(frames) : stream.frames_out] = frames
                bar.update(len(block))
    return out[: stream.frames_out]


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
    centre_hz=5000.0,
    hop_s=0.001,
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
        Automatic levels above the noise floor [dB] (see ``estimate_levels``).
    min_gap_s : float
        Pulses separated by less than this [s] are merged.
    min_duration_s : float
        Pulses shorter than this [s] (not attached to a strike) are dropped.
    ring_peak_s, ring_max_s, ring_tol_db : float
        Ring test: peak within ``ring_peak_s`` [s] of the onset, pulse shorter than
        ``ring_max_s`` [s], never more than ``ring_tol_db`` [dB] above its decay line.
    attach_s : float
        A pulse starting up to this long [s] after a strike belongs to that strike.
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
    check_channel(channel, infos[0])
    for name, value in (("smooth_s", smooth_s), ("min_gap_s", min_gap_s), ("min_duration_s", min_duration_s),
                        ("ring_peak_s", ring_peak_s), ("ring_max_s", ring_max_s), ("attach_s", attach_s)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise InputError(f"{name} must be a number >= 0 s, got {value!r}")
    for name, value in (("on_db", on_db), ("off_db", off_db), ("on_margin_db", on_margin_db),
                        ("off_margin_db", off_margin_db), ("min_contrast_db", min_contrast_db),
                        ("ring_tol_db", ring_tol_db)):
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
    frames = _envelope_frames(infos, channel, stream, dtype, int(blocksize), progress)
    fs = stream.frame_s
    width = 2 * int(round(smooth_s / fs / 2)) + 1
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

    pulses = []
    if on is not None:
        starts, ends = _hysteresis(db, on, off)
        starts, ends = _merge(starts, ends, int(round(min_gap_s / fs)))
        pk, mx = int(round(ring_peak_s / fs)), int(round(ring_max_s / fs))
        floor_lin = 10.0 ** (floor_db / 20)
        for a, b in zip(starts.tolist(), ends.tolist()):
            ring = _is_ring(db, a, b, off, pk, mx, ring_tol_db)
            a2, b2 = _refine(linear, floor_lin, a, b, width)
            pulses.append((a2, b2, ring))

    min_len = int(round(min_duration_s / fs))
    if strike_t is None:
        events = [
            _event(a * fs, b * fs, clogged=b < len(db))
            for a, b, ring in pulses
            if not ring and b - a >= min_len
        ]
    else:
        events = _attribute(pulses, strike_t, fs, len(db), duration, attach_s, min_len)

    params = {
        "method": "bandpass-rectify-mean envelope, Otsu levels, hysteresis, ring test",
        "files": [str(i.path) for i in infos],
        "segments": [{"file": str(i.path), "frames": i.frames, "subtype": i.subtype,
                      "recovered_header": i.raw is not None} for i in infos],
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
        "strike_early_s": STRIKE_EARLY_S,
        "strikes": strike_source,
        "strike_times_s": None if strike_t is None else strike_t.tolist(),
        "strikes_outside_recording": None if strike_t is None else int(np.sum(strike_t >= duration)),
        "blocksize": int(blocksize),
    }
    return AvalancheResult(events, params, infos[0].sample_rate, duration, db, fs, strike_t)


def _event(start, end, *, clogged, strike_index=None, with_strike=False):
    start, end = float(start), float(end)
    ev = {"start_s": round(start, 6), "end_s": round(end, 6), "duration_s": round(end - start, 6),
          "clogged": bool(clogged)}
    if with_strike:
        ev["strike_index"] = strike_index
    return ev


def _attribute(pulses, strike_t, fs, n_frames, duration, attach_s, min_len):
    """One discharge per strike (inside the recording) + unattached flows, in time order."""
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
        mine = [j for j in range(lo, hi) if a_s[j] < t_next - STRIKE_EARLY_S]
        if lo > 0 and b_s[lo - 1] > t + STRIKE_EARLY_S:
            mine.append(lo - 1)
        used[mine] = True
        ends = [b_s[j] for j in mine if not ring[j]]
        end = max(ends) if ends else t
        if end <= t:
            events.append(_event(t, t, clogged=True, strike_index=k, with_strike=True))
        else:
            cut = end >= t_next - fs / 2 or (k + 1 == len(inside) and end >= duration - fs)
            events.append(_event(t, min(end, t_next), clogged=not cut, strike_index=k, with_strike=True))
    for j, (a, b, is_ring) in enumerate(pulses):
        if not (used[j] or is_ring or b - a < min_len):
            # a flow no strike released (a spontaneous unclogging)
            events.append(_event(a_s[j], b_s[j], clogged=b < n_frames, with_strike=True))
    events.sort(key=lambda e: (e["start_s"], -1 if e["strike_index"] is None else e["strike_index"]))
    return events
