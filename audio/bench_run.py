"""``hopperlab bench analyze RUN``: raw bench data -> ``discharges.csv`` (DESIGN §3, §6).

The bench's reduction lives here, beside the audio detection it drives: it reads the raw logs
(:mod:`hopperlab.rundir.benchlogs`: strikes, balance reads, clock pairs, audio segments) and
writes the discharge table (:mod:`hopperlab.rundir.discharges`) and ``analysis.json``.

One row per strike:

- ``start_s``: the strike, in audio time (seconds from the first frame of the first
  segment); ``duration_s``: τ, the audible flow that follows the strike
  (:func:`hopperlab.audio.detect_avalanches` with the strikes), cut at the next strike or
  where the recording of that session stops (a crash, a Ctrl-C);
- ``clogged``: false when the flow was still audible at the cut (right-censored);
- ``mass_g``: m_i = reading before strike i+1 − reading before strike i (after a refill the
  refill reading is the baseline; after a restart the ``resume`` reading ends the previous
  discharge); ``grains`` = m_i / grain mass;
- a strike after which nothing flowed (the clog held) is kept with τ = 0 (a failed release,
  which the statistics leave out), so every strike is accounted for; ``note`` says why a
  row is flagged (unstable or missing reading, strike without reply, no flow...);
- a run without a microphone (``[microphone] device = "none"``) is reduced from the balance
  alone: ``start_s`` is the strike's host time from the first strike [s], τ is blank, a strike
  whose increment is at most :data:`UNHEARD_FLOW_STEPS` resolution steps is a failed release
  (τ = 0), a row whose end reading was unstable (grains still landing) is censored;
- a lab run whose microphone was virtual (``[microphone] device = "virtual"``: synthetic sound
  around the real strikes) is reduced like any other, and marked: ``source``
  ``bench:virtual-audio+balance`` on every row, ``virtual_audio`` (one line, the report's first)
  in the summary;
- a strike is judged on the audio of its own session only: where that session's recording
  stops (kill -9, Ctrl-C) less than the attach window (``attach_s``, the longest a flow may
  take to start after its strike) after the strike, or before it, the release cannot be
  told from a failed one: τ is left blank (out of ⟨τ⟩; ``n_unjudged``), the row is not
  clogged, its mass (ended by the restart's reading) is kept, and the next session's
  audio is never attached to it.

The audio/serial clock alignment is checked against the strikes' audible transients: the
offset (audio onset − serial strike time) is reported with its spread, and when at least
three rings were heard and the offset exceeds 2 ms the strike times are moved by it before
the flows are attributed (the audio frame counter is the master timebase, DESIGN §5).
"""

import json
import math
import sys
from pathlib import Path

import numpy as np

from hopperlab.errors import InputError
from hopperlab.rundir.benchlogs import cell_float, segment_path

__all__ = ["ATTACH_SPACING", "UNHEARD_FLOW_STEPS", "is_unheard_flow", "strike_increment", "reduce_bench_run", "reduce_bench_runs", "find_bench_runs", "strike_audio_times", "clock_offset",
           "format_report", "summary_json"]

_TRANSIENT_SEARCH_S = 0.25  # look for a strike's ring this far around its serial time
_CUT_TOL_S = 0.02  # a flow ending this close to the end of its session's recording was cut there
_MIN_TRANSIENTS = 3  # strike rings needed before the measured clock offset is applied
_APPLY_OFFSET_S = 0.002  # offsets below this are left alone
#: A strike the audio heard no flow after, with the balance gaining more than this many of its
#: resolution steps, was a discharge too short for the audio to resolve (a few granular windows,
#: partly under the ring): its mass counts and its τ is left blank, rather than a failed release
#: (τ = 0) whose grains would drop out of ⟨m⟩.
UNHEARD_FLOW_STEPS = 5
#: By default a flow attaches to a strike up to this share of the shortest strike spacing after it.
ATTACH_SPACING = 0.7


def is_unheard_flow(mass_g, resolution_g):
    """Whether a strike the audio heard no flow after still discharged (see :data:`UNHEARD_FLOW_STEPS`).

    ``mass_g``: the strike's increment; ``resolution_g``: the balance's resolution [g]. True means
    a flow too short for the audio: its mass counts, its τ is blank. False means a failed release.
    """
    # in whole steps: readings are multiples of the resolution, and 0.15 - 0.10 is 0.04999... in floats
    return round(mass_g / resolution_g, 6) > UNHEARD_FLOW_STEPS


def _session_fits(clock_rows, samplerate):
    """Per session: (host_time -> global frame) linear fit from clock.csv."""
    by = {}
    for r in clock_rows:
        by.setdefault(int(r["session"] or 0), []).append((cell_float(r["host_time_s"]), cell_float(r["frame"])))
    fits = {}
    for s, pairs in by.items():
        h, f = np.array(pairs, float).T
        if len(h) >= 3 and np.ptp(h) > 0.5:
            slope, icpt = np.polyfit(h - h[0], f, 1)
            fits[s] = (h[0], icpt, slope)
        else:
            fits[s] = (h[-1], f[-1], float(samplerate))
    return fits


def strike_audio_times(hammer_rows, clock_rows, samplerate):
    """Audio time [s] of every strike from its host time and its session's clock fit."""
    fits = _session_fits(clock_rows, samplerate)
    out = []
    for r in hammer_rows:
        s = int(r["session"] or 0)
        if s not in fits:
            raise InputError(f"hammer.csv: strike {r['strike']}: no clock.csv rows for session {s}")
        h0, f0, rate = fits[s]
        out.append((f0 + (cell_float(r["host_time_s"]) - h0) * rate) / samplerate)
    return np.array(out)


def clock_offset(infos, strike_times_s, samplerate):
    """Audio onset of each strike's ring minus its serial time [s] (NaN where none is found).

    The window ±0.25 s around the serial time is high-passed at 1 kHz (above hum and DC);
    the onset is the first sample exceeding eight times the RMS of the 0.1 s before the
    window and 0.02 full scale. Strikes heard over a running flow usually give NaN (the
    ring does not stand out), which is why the median over strikes is reported.
    """
    from scipy.signal import butter, sosfiltfilt

    from hopperlab.audio.reader import read_window

    sos = butter(4, 1000.0, "highpass", fs=samplerate, output="sos")
    total = sum(i.frames for i in infos)
    nb = int(0.1 * samplerate)
    offsets = []
    for t in strike_times_s:
        lo = int(round((t - _TRANSIENT_SEARCH_S) * samplerate)) - nb
        hi = int(round((t + _TRANSIENT_SEARCH_S) * samplerate))
        if lo < 0 or hi > total:
            offsets.append(math.nan)
            continue
        x = np.abs(sosfiltfilt(sos, read_window(infos, lo, hi).astype(float)))
        background = float(np.sqrt(np.mean(x[:nb] ** 2)))
        above = np.flatnonzero(x[nb:] > max(8 * background, 0.02))
        offsets.append((lo + nb + above[0]) / samplerate - t if len(above) else math.nan)
    return np.array(offsets)


def _balance_by_strike(balance_rows):
    by = {}
    for r in balance_rows:
        by.setdefault(int(r["strike"]), []).append(r)
    return by


def _mass(row):
    return cell_float(row["mass_g"]) if row is not None else math.nan


def _last_valid(rows):
    good = [r for r in rows if r["mass_g"] != ""]
    return good[-1] if good else (rows[-1] if rows else None)


def _reading_note(row, what):
    if row is None:
        return f"no {what} reading"
    if row["mass_g"] == "":
        return f"{what} reading failed"
    if row["stable"] == "false":
        return f"{what} reading unstable"
    return None


def strike_increment(k, by_strike, n_planned):
    """The balance increment of strike ``k``: (m_k [g], baseline row, end row).

    m_k is the end reading (the last valid one before strike k+1 and before any refill there; after
    the last planned strike, the final reading) minus the baseline (the last valid reading before
    strike k). ``by_strike``: strike -> its ``balance.csv`` rows, in order. m_k is NaN where either
    reading is missing or failed. The live view takes its masses by this same rule.
    """
    base = _last_valid(by_strike.get(k, []))
    nxt = by_strike.get(k + 1, [])
    first_refill = next((j for j, x in enumerate(nxt) if x["purpose"] == "refill"), len(nxt))
    end_row = _last_valid(nxt[:first_refill])  # the pan is emptied at a refill
    if k + 1 >= n_planned:
        end_row = _last_valid([x for x in by_strike.get(n_planned, []) if x["purpose"] == "final"]) or end_row
    return _mass(end_row) - _mass(base), base, end_row


def _strike_mass(k, by_strike, n_planned, notes, tolerance_g):
    """:func:`strike_increment`, with its doubts flagged in ``notes`` (a negative m_k within
    ``tolerance_g`` is balance noise)."""
    mass, base, end_row = strike_increment(k, by_strike, n_planned)
    for row, what in ((base, "baseline"), (end_row, "end")):
        note = _reading_note(row, what)
        if note:
            notes.append(note)
    if -tolerance_g <= mass < 0:
        notes.append("negative increment (balance noise); grains set to 0")
    return mass, base, end_row


def _row(k, start_s, duration, mass, clogged, grain_mass, source, notes):
    return {"index": k, "start_s": float(start_s), "duration_s": float(duration),
            "mass_g": round(mass, 6) if math.isfinite(mass) else math.nan,
            "grains": max(mass, 0.0) / grain_mass if grain_mass and math.isfinite(mass) else math.nan,
            "clogged": bool(clogged), "source": source, "excluded": False, "note": "; ".join(notes)}


#: Why a run with a microphone is reduced from its balance alone (every row's note says it).
SILENT_AUDIO = "the audio is silent throughout (microphone unplugged or muted?): balance only, τ unknown"


def _check_recorded_as_configured(infos, meta, run_dir):
    """The segments' sample rate and channel count are those the run's microphone recorded at
    (run.json's ``config.microphone``): a segment of another recording would place every strike at
    a wrong time (strike times are frames at that rate) and give τ that look right."""
    mic = meta.get("config", {}).get("microphone", {})
    for key, got in (("samplerate", infos[0].sample_rate), ("channels", infos[0].channels)):
        want = mic.get(key)
        if want is not None and got != want:
            unit = " Hz" if key == "samplerate" else " channel(s)"
            raise InputError(f"{infos[0].path}: {got}{unit}, but {run_dir / 'run.json'} says the microphone recorded "
                             f"{want}{unit} ([microphone] {key}): not this run's audio")


def _session_starts(infos, meta, run_dir):
    """Where each session's audio starts in the segments played back to back, checked.

    Strike times are frames the runner counted from ``audio_sessions[].first_frame``. When the
    runner also recorded the session's ``first_segment``, the session is anchored there: its strikes
    are placed from the frame where that segment starts, whatever the segments before it hold. Two
    things move that frame from the recorded one, and both are allowed and said: the segment before
    it cut short (a copy that stopped: its session's last seconds are missing, and a strike there is
    judged as after the recording stopped), and a header that was stale when the run resumed (an
    older runner counted its frames with libsndfile, which stops at the header's count; the recovery
    reader reads the frames after it too).

    Refused, because every later strike of its session would be placed too early with τ that look
    right: a missing segment, a segment cut short before the last of its session (or, in a run
    that did not record ``first_segment``, before the last), and a session whose recorded start
    is not at a segment boundary the files explain.

    Returns
    -------
    starts : dict
        Session -> ``(first_frame recorded, frame where its audio starts)``.
    notes : list of str
        What was allowed (cut segments, moved sessions), for the report.
    """
    numbers = [int(i.path.stem.rsplit("_", 1)[1]) for i in infos]
    gaps = sorted(set(range(numbers[-1] + 1)) - set(numbers))
    if gaps:
        raise InputError(f"{segment_path(run_dir / 'audio', gaps[0])}: missing (the recording has {len(infos)} of "
                         f"its {numbers[-1] + 1} segments): every strike after it would be placed too early; "
                         "restore it")
    sessions = sorted(meta.get("audio_sessions", []), key=lambda s: int(s.get("session", 0)))
    anchored = bool(sessions) and all(isinstance(s.get("first_segment"), int) and not isinstance(s["first_segment"], bool)
                                      for s in sessions)
    ends = np.cumsum([0] + [i.frames for i in infos])
    firsts = {s["first_segment"] for s in sessions} if anchored else set()
    notes = []
    for k, info in enumerate(infos):
        if info.declared_frames is None:
            continue
        missing = (info.declared_frames - info.frames) / info.sample_rate
        if k + 1 < len(infos) and (k + 1) not in firsts:
            raise InputError(f"{info.path}: cut short (its header promises {info.declared_frames} frames, the file "
                             f"holds {info.frames}) before the end of its session's recording: every later "
                             f"strike would be placed {missing:.3f} s too early; restore it")
        notes.append(f"{info.path.name} cut short: it holds {info.frames} of the {info.declared_frames} frames its "
                     f"header promises ({missing:.3f} s missing at the end of its session); a strike after them "
                     "has τ unknown")
    starts = {}
    for s in sessions:
        session, first = int(s.get("session", 0)), s.get("first_frame")
        if not anchored:
            if first is not None:
                starts[session] = (first, first)
            continue
        if not isinstance(first, int) or isinstance(first, bool) or first < 0:
            raise InputError(f"{run_dir / 'run.json'}: audio_sessions: session {session}'s first_frame must be a "
                             f"frame number >= 0, got {first!r}")
        k = s["first_segment"]
        # k == len(infos): a session killed before its first frame reached the disk starts where the audio ends
        at = int(ends[k]) if k <= len(infos) else None
        explained = at is not None and k > 0 and (infos[k - 1].declared_frames is not None
                                                  or (infos[k - 1].raw is not None and at > first))
        if at is None or (at != first and not explained):
            held = f"only {len(infos)} segment(s)" if at is None else f"{at} frames before it"
            raise InputError(f"{run_dir / 'run.json'}: session {session} started at frame {first} in segment {k}, "
                             f"but the audio holds {held}: a segment was cut, replaced or lost; the strikes "
                             "cannot be placed on this audio")
        if at != first:
            notes.append(f"session {session} placed from frame {at} of the audio, not {first}: "
                         + ("the segment before it is cut short" if infos[k - 1].declared_frames is not None else
                            "the segment before it held frames after its header's count when the run resumed"))
        starts[session] = (first, at)
    return starts, notes


def _balance_only(run_dir, meta, hammer, balance, resolution_g, why="balance-only run: no audio, τ unknown"):
    """The discharge table of a run without a microphone, or whose recording is silent: masses only
    (module docstring); ``why`` starts every row's note."""
    grain_mass = meta.get("bench", {}).get("grain_mass_g")
    by_strike = _balance_by_strike(balance)
    n_planned = int(meta.get("strikes_planned", int(hammer[-1]["strike"]) + 1))
    t0 = cell_float(hammer[0]["host_time_s"])
    rows, readings = [], []
    for r in hammer:
        k = int(r["strike"])
        notes = [why]
        if r["status"] not in ("ok", "retried"):
            notes.append(f"strike {r['status']}")
        mass, base, end_row = _strike_mass(k, by_strike, n_planned, notes, UNHEARD_FLOW_STEPS * resolution_g)
        duration = math.nan
        if not is_unheard_flow(mass, resolution_g) and math.isfinite(mass):  # nothing came out: the clog held
            duration = 0.0
            notes.append(f"no mass discharged (at most {UNHEARD_FLOW_STEPS} resolution steps): a failed release")
        clogged = end_row is not None and end_row["stable"] == "true"  # grains still landing: censored
        rows.append(_row(k, cell_float(r["host_time_s"]) - t0, duration, mass, clogged, grain_mass,
                         f"{meta['kind']}:balance", notes))
        readings.append((base, end_row))
    _blank_balance_glitches(rows, readings, UNHEARD_FLOW_STEPS * resolution_g)
    return {
        "params": {"run": str(run_dir), "detect": None, "balance_only": True},
        "balance_only": True, "audio_source": "none", "virtual_audio": None,
        "n_strikes": len(rows), "n_planned": n_planned,
        "n_flows": sum(math.isnan(r["duration_s"]) and math.isfinite(r["mass_g"]) for r in rows),
        "n_censored": sum(not r["clogged"] and r["duration_s"] != 0 for r in rows),
        "n_no_flow": sum(r["duration_s"] == 0 for r in rows), "n_unheard_flows": 0, "n_unjudged": 0,
        "n_unattributed_events": 0, "sample_rate": None, "audio_duration_s": None,
        "clock": {"offset_s": None, "spread_s": None, "n_transients": 0, "n_strikes": len(rows), "applied": False},
        "audio_quality": None, "n_noise_segments": 0, "discharges": rows,
    }


def _write_reduction(run_dir, summary):
    """``discharges.csv`` and ``analysis.json`` (the summary without its rows) into ``run_dir``."""
    from hopperlab.fileio import atomic_write_json
    from hopperlab.rundir.discharges import write_discharges

    write_discharges(run_dir, summary["discharges"])
    atomic_write_json(Path(run_dir) / "analysis.json", {k: v for k, v in summary.items() if k != "discharges"})


def reduce_bench_run(run_dir, *, write=True, progress=False, **detect_kwargs):
    """Join strikes, audio and balance of a bench run into its discharge table.

    Parameters
    ----------
    run_dir : path-like
        A run directory written by ``hopperlab bench acquire``.
    write : bool
        Write ``discharges.csv`` and ``analysis.json`` into the run directory.
    progress : bool
        tqdm bar on stderr while the audio is read.
    **detect_kwargs
        Passed to :func:`hopperlab.audio.detect_avalanches` (threshold, smoothing...). ``attach_s``
        None or absent: the detector's default, capped at :data:`ATTACH_SPACING` × the shortest strike
        spacing.

    Returns
    -------
    dict
        ``discharges`` (list of row dicts), ``clock`` (offset statistics), counts, ``params``.
    """
    from hopperlab.acquisition.config import BALANCE_RESOLUTION_G
    from hopperlab.audio import detect_avalanches
    from hopperlab.audio.reader import SegmentInfo, holds_no_frames, probe_all
    from hopperlab.rundir.benchlogs import read_bench_log, segment_paths
    from hopperlab.rundir.meta import audio_source, read_run_json, virtual_audio_note

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputError(f"{run_dir}: no such run directory")
    meta = read_run_json(run_dir)
    hammer = read_bench_log(run_dir, "hammer.csv")
    balance = read_bench_log(run_dir, "balance.csv")
    clock_rows = read_bench_log(run_dir, "clock.csv")
    segments = segment_paths(run_dir / "audio")
    balance_only = audio_source(meta) == "none"
    virtual_note = virtual_audio_note(meta)
    if not segments and not balance_only:
        raise InputError(f"{run_dir / 'audio'}: no WAV segments")
    if not hammer:
        raise InputError(f"{run_dir / 'hammer.csv'}: no strikes recorded")
    if not balance:
        raise InputError(f"{run_dir / 'balance.csv'}: no balance reading recorded; the masses cannot be measured")
    hammer.sort(key=lambda r: int(r["strike"]))
    strikes = [int(r["strike"]) for r in hammer]
    if len(set(strikes)) != len(strikes):
        raise InputError(f"{run_dir / 'hammer.csv'}: strike numbers repeat")
    resolution_g = float(meta.get("config", {}).get("balance", {}).get("resolution_g") or BALANCE_RESOLUTION_G)
    if balance_only:
        summary = _balance_only(run_dir, meta, hammer, balance, resolution_g)
        if write:
            _write_reduction(run_dir, summary)
        return summary
    if not clock_rows:
        raise InputError(f"{run_dir / 'clock.csv'}: no clock rows; the strikes cannot be placed on the audio")
    # A segment with no frames (a recorder killed as it opened it) holds no audio; it keeps its place
    # among the segments, which the sessions' first_segment counts.
    empty = {p for p in segments if holds_no_frames(p)}
    if len(empty) == len(segments):
        raise InputError(f"{run_dir / 'audio'}: no audio frames in any of its {len(segments)} segment(s)")
    infos = probe_all([p for p in segments if p not in empty])
    sr = infos[0].sample_rate
    _check_recorded_as_configured(infos, meta, run_dir)
    channels, full = infos[0].channels, iter(infos)
    placed = [SegmentInfo(p, sr, channels, 0, "empty") if p in empty else next(full) for p in segments]
    infos = [i for i in placed if i.frames > 0]
    session_starts, audio_notes = _session_starts(placed, meta, run_dir)
    audio_notes += [f"{p.name} holds no frames (a recorder stopped as it opened it)" for p in sorted(empty)]
    total_s = sum(i.frames for i in infos) / sr
    times = strike_audio_times(hammer, clock_rows, sr)
    # A session's strikes are counted from its recorded first frame; its audio starts where its first
    # segment does (the same frame unless a note says why not).
    moved = {s: (at - first) / sr for s, (first, at) in session_starts.items()}
    times = times + np.array([moved.get(int(r["session"] or 0), 0.0) for r in hammer])

    # Where each session's recording ends (a crash or a stop cuts the flow there).
    starts = sorted((s, at / sr) for s, (_, at) in session_starts.items())
    session_end = {s: (starts[i + 1][1] if i + 1 < len(starts) else total_s) for i, (s, _) in enumerate(starts)}
    stops = np.array([session_end.get(int(r["session"] or 0), total_s) for r in hammer])

    # The audio is the master timebase: strike times move onto the audible rings when they are off.
    offsets = clock_offset(infos, times, sr)
    good = offsets[np.isfinite(offsets)]
    clock = {"offset_s": float(np.median(good)) if len(good) else None,
             "spread_s": float(np.median(np.abs(good - np.median(good)))) if len(good) else None,
             "n_transients": int(len(good)), "n_strikes": len(times), "applied": False}
    if len(good) >= _MIN_TRANSIENTS and abs(clock["offset_s"]) > _APPLY_OFFSET_S:
        times = times + clock["offset_s"]
        clock["applied"] = True
    # A pulse starting up to attach_s after a strike is that strike's; keep it shorter than the
    # strike spacing, or the next strike's own ring-and-flow is claimed too (fast virtual bench).
    spacing = float(np.min(np.diff(times))) if len(times) > 1 else math.inf
    if detect_kwargs.get("attach_s") is None:
        import inspect

        default = inspect.signature(detect_avalanches).parameters["attach_s"].default
        detect_kwargs["attach_s"] = min(default, ATTACH_SPACING * spacing)
    # A strike is judged on its own session's audio only: one placed after that recording stopped
    # (killed before the last frames were written) is not given to the detector, whose audio
    # there is the next session's.
    heard = stops - times
    audible = np.flatnonzero(heard > 0)
    result = detect_avalanches([str(i.path) for i in infos], strikes=times[audible], progress=progress,
                               **detect_kwargs)
    if result.quality["verdict"] == "silent":
        # Neither flows nor rings were heard: read as audio, every strike would be a failed release
        # (τ = 0) and every discharge censored. The balance's masses still hold.
        summary = _balance_only(run_dir, meta, hammer, balance, resolution_g, why=SILENT_AUDIO)
        summary.update(params={"run": str(run_dir), "detect": result.params, "balance_only": True},
                       audio_source=audio_source(meta), virtual_audio=virtual_note, sample_rate=sr,
                       audio_duration_s=total_s, clock=clock, audio_quality=result.quality)
        if write:
            _write_reduction(run_dir, summary)
        return summary
    by_index = {int(audible[e["strike_index"]]): e for e in result.events if e.get("strike_index") is not None}
    unattributed = sum(e.get("strike_index") is None for e in result.events)
    judge_s = float(detect_kwargs["attach_s"])  # a flow may start this long after its strike

    grain_mass = meta.get("bench", {}).get("grain_mass_g")
    by_strike = _balance_by_strike(balance)
    n_planned = int(meta.get("strikes_planned", strikes[-1] + 1))
    rows, readings = [], []
    n_unjudged = 0
    # a lab run with a virtual microphone says so on every row: its τ are the model's, not measured
    source = f"{meta['kind']}:{'virtual-audio' if virtual_note else 'audio'}+balance"
    for i, (r, k, t) in enumerate(zip(hammer, strikes, times)):
        notes = []
        if r["status"] not in ("ok", "retried"):
            notes.append(f"strike {r['status']}")
        ev = by_index.get(i)
        duration, clogged = (math.nan, False) if ev is None else (ev["duration_s"], ev["clogged"])
        stop = stops[i]
        if heard[i] < judge_s:
            # Its session's recording stopped (crash, Ctrl-C) before a flow could be heard: neither a
            # failed release (τ = 0) nor a flow; τ is left blank, the mass (read on restart) kept.
            n_unjudged += 1
            duration, clogged = math.nan, False
            session = r["session"] or 0
            where = (f"{-heard[i]:.3f} s after the recording of session {session} stopped" if heard[i] <= 0
                     else f"{heard[i]:.3f} s before the recording of session {session} stopped")
            notes.append(f"strike {where}, within the {judge_s:.3g} s a flow needs to be heard: τ unknown "
                         "(left out of ⟨τ⟩), mass kept")
        elif ev is not None and duration > 0 and ev["end_s"] > stop - _CUT_TOL_S:
            duration, clogged = max(stop - t, 0.0), False  # the session's recording stopped mid-flow
        if duration == 0:  # the clog held: a failed release, kept in the table (τ = 0)
            notes.append("no flow after strike")
        elif duration > 0 and not clogged:
            notes.append("flow still audible at the next strike or where the recording stopped")
        mass, base, end_row = _strike_mass(k, by_strike, n_planned, notes, UNHEARD_FLOW_STEPS * resolution_g)
        if duration == 0 and is_unheard_flow(mass, resolution_g):
            duration = math.nan
            notes[notes.index("no flow after strike")] = (
                f"the balance gained {mass:.3g} g but the audio heard no flow: a discharge shorter than the "
                "audio resolves, τ left blank")
        # start_s on the run's own audio clock (hammer.csv's), not where a moved session sits in the files
        start = t - moved.get(int(r["session"] or 0), 0.0)
        rows.append(_row(k, start, duration, mass, clogged, grain_mass, source, notes))
        readings.append((base, end_row))
    _blank_balance_glitches(rows, readings, UNHEARD_FLOW_STEPS * resolution_g)

    summary = {
        "params": {"run": str(run_dir), "detect": result.params},
        "audio_source": audio_source(meta), "virtual_audio": virtual_note,
        "n_strikes": len(rows), "n_planned": n_planned,
        "n_flows": sum(r["duration_s"] > 0 and not r["excluded"] for r in rows),
        "n_censored": sum((not r["clogged"]) and r["duration_s"] > 0 and not r["excluded"] for r in rows),
        "n_no_flow": sum(r["duration_s"] == 0 for r in rows),
        "n_unheard_flows": sum(math.isnan(r["duration_s"]) and not r["excluded"] for r in rows) - n_unjudged,
        "n_unjudged": n_unjudged,
        "n_unattributed_events": unattributed,
        "sample_rate": sr, "audio_duration_s": total_s, "clock": clock,
        "audio_quality": result.quality, "n_noise_segments": len(result.noise),
        "audio_notes": audio_notes,
    }
    summary["discharges"] = rows
    if write:
        _write_reduction(run_dir, summary)
    return summary


def _blank_balance_glitches(rows, readings, tolerance_g):
    """Blank the masses a balance glitch makes (a reading that jumps away and back: −50 g then +50 g).

    A mass below −``tolerance_g`` cannot be a discharge. If the increment next to it, through the
    reading they share, comes back by at least half of it, that reading is the glitch and both
    masses are blank; otherwise only the negative one is. Blank masses leave ⟨m⟩ (τ is kept); the
    note names the reading.
    """
    blank = {}
    for j, row in enumerate(rows):
        m = row["mass_g"]
        if not (math.isfinite(m) and m < -tolerance_g):
            continue
        base, end = readings[j]
        if j + 1 < len(rows) and readings[j + 1][0] is end and rows[j + 1]["mass_g"] > -m / 2:
            blank.update({j: end, j + 1: end})
        elif j > 0 and readings[j - 1][1] is base and rows[j - 1]["mass_g"] > -m / 2:
            blank.update({j - 1: base, j: base})
        else:
            blank.setdefault(j, None)
    for j, reading in blank.items():
        what = (f"the reading {reading['mass_g']} g at host time {reading['host_time_s']} s jumps away and back"
                if reading is not None else f"an increment of {rows[j]['mass_g']:g} g")
        rows[j]["note"] = "; ".join(filter(None, [rows[j]["note"], f"balance glitch ({what}): mass left blank"]))
        rows[j]["mass_g"] = rows[j]["grains"] = math.nan


def find_bench_runs(paths, *, recursive=False):
    """Bench run directories in ``paths``: each path itself, or with ``recursive`` every directory
    below it holding ``run.json`` and ``hammer.csv`` (sorted).

    Raises
    ------
    InputError
        A path that does not exist; a path (not ``recursive``) that is no bench run; no run found.
    """
    found = []
    for p in map(Path, paths):
        if not p.is_dir():
            raise InputError(f"{p}: no such run directory")
        if recursive:
            found += sorted(d.parent for d in p.rglob("hammer.csv") if (d.parent / "run.json").exists())
        elif (p / "hammer.csv").exists() and (p / "run.json").exists():
            found.append(p)
        else:
            raise InputError(f"{p}: not a bench run directory (no run.json and hammer.csv; use --all for a "
                             "directory of runs)")
    if not found:
        raise InputError(f"no bench run (run.json + hammer.csv) under {', '.join(map(str, paths))}")
    return list(dict.fromkeys(found))


def reduce_bench_runs(paths, *, recursive=False, out=None, progress=True, **detect_kwargs):
    """Reprocess several bench runs with the same detection settings, one progress bar over runs.

    Each run's ``discharges.csv`` and ``analysis.json`` are written into the run directory, or with
    ``out`` into ``out/<the run's path below its root>/`` beside a copy of its ``run.json`` (so the
    copy is a run directory for ``compare``). Raw files (audio, hammer, balance, clock logs,
    ``run.json``) are only read.

    Parameters
    ----------
    paths : list of path-like
        Run directories, or with ``recursive`` directories to search.
    out : path-like, optional
    progress : bool
        tqdm bar over runs on stderr.
    **detect_kwargs
        As :func:`reduce_bench_run`.

    Returns
    -------
    list of dict
        One :func:`reduce_bench_run` summary per run, with ``out`` (where its table went).

    Raises
    ------
    InputError
        After trying every run, if any failed (naming each with its error); the others are written.
    """
    from tqdm import tqdm

    from hopperlab.rundir.meta import read_run_json, write_run_json

    runs = find_bench_runs(paths, recursive=recursive)
    roots = [Path(p) for p in paths]
    targets = []
    for run in runs:
        if out is None:
            targets.append(run)
            continue
        root = next((r for r in roots if run == r or r in run.parents), run)
        targets.append(Path(out) / (run.relative_to(root) if run != root else Path(run.name)))
    if len(set(targets)) != len(targets):
        raise InputError("two runs would write to the same place under --out (same directory names); "
                         "reprocess them separately")
    summaries, failed = [], []
    for run, target in tqdm(list(zip(runs, targets)), desc="analyze", unit="run", disable=not progress,
                            file=sys.stderr):
        try:
            summary = reduce_bench_run(run, write=out is None, progress=False, **dict(detect_kwargs))
        except InputError as exc:
            failed.append(f"{run} ({exc})")
            continue
        if out is not None:
            target.mkdir(parents=True, exist_ok=True)
            write_run_json(target, read_run_json(run))
            _write_reduction(target, summary)
        summary["out"] = str(target)
        summaries.append(summary)
    if failed:
        raise InputError(f"{len(failed)} of {len(runs)} runs could not be analysed: {'; '.join(failed)}")
    return summaries


def format_report(summary):
    """Human summary of :func:`reduce_bench_run` (a few lines)."""
    from hopperlab.analysis.stats import exponential_mean

    c = summary["clock"]
    discharged = [r for r in summary["discharges"] if not r["excluded"] and not r["duration_s"] == 0]
    flows = [r for r in discharged if r["duration_s"] > 0]
    tau = exponential_mean([r["duration_s"] for r in flows], [r["clogged"] for r in flows])
    with_mass = [r for r in discharged if math.isfinite(r["mass_g"])]
    mass = exponential_mean([r["mass_g"] for r in with_mass], [r["clogged"] for r in with_mass])
    fmt = lambda e, unit: "n/a" if e.value is None else f"{e.value:.3f} {unit} [{e.ci_low:.3f}, {e.ci_high:.3f}]"  # noqa: E731
    if summary.get("balance_only"):
        silent = (summary.get("audio_quality") or {}).get("verdict") == "silent"
        return "\n".join([
            (f"{SILENT_AUDIO}; no clock check" if silent else
             "balance-only run ([microphone] device = \"none\"): balance times and masses only, no τ, no clock check"),
            f"strikes: {summary['n_strikes']} of {summary['n_planned']} planned; discharges weighed: "
            f"{summary['n_flows']} ({summary['n_censored']} censored: grains still landing at the end reading), "
            f"no mass discharged: {summary['n_no_flow']}",
            f"<m> = {fmt(mass, 'g')} (censored exponential mean, 95% CI)"]) + "\n"
    lines = [summary["virtual_audio"]] if summary.get("virtual_audio") else []
    lines += [
        f"strikes: {summary['n_strikes']} of {summary['n_planned']} planned; flows: {summary['n_flows']} "
        f"({summary['n_censored']} censored), no flow: {summary['n_no_flow']}, "
        f"too short to hear (mass only): {summary.get('n_unheard_flows', 0)}, "
        f"cut by the end of a session's recording (mass only): {summary.get('n_unjudged', 0)}, "
        f"unattributed audio events: {summary['n_unattributed_events']}",
        f"<tau> = {fmt(tau, 's')}; <m> = {fmt(mass, 'g')} (censored exponential means, 95% CI)",
    ]
    lines += [f"audio: {note}" for note in summary.get("audio_notes") or []]
    q = summary.get("audio_quality") or {}
    if q:
        contrast = "n/a" if q.get("contrast_db") is None else f"{q['contrast_db']:.1f} dB"
        lines.append(f"audio quality: {q['verdict']} (flow-to-background contrast {contrast}, "
                     f"{100 * q['non_granular_share']:.1f}% of the recording loud non-granular sound)")
    if c["offset_s"] is None:
        lines.append("clock check: no strike transient found in the audio")
    else:
        lines.append(f"clock check: audio - serial = {c['offset_s'] * 1e3:+.1f} ms "
                     f"(spread {c['spread_s'] * 1e3:.1f} ms, {c['n_transients']}/{c['n_strikes']} strikes"
                     f"{'; strike times corrected by it' if c['applied'] else ''})")
    return "\n".join(lines) + "\n"


def summary_json(summary):
    """:func:`reduce_bench_run`'s result as JSON text (NaN written as null)."""
    from hopperlab.fileio import json_safe

    return json.dumps(json_safe(summary), indent=2, allow_nan=False)
