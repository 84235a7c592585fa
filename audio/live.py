"""The live view of a bench run: a poller of the run directory, a table, a PNG (docs/decisions/0020).

Data flow one way: devices -> run directory -> view. :class:`LiveRun` only *reads* the run
directory as the runner writes it (``run.json``, ``hammer.csv``, ``balance.csv``, ``clock.csv``
through :class:`~hopperlab.rundir.benchlogs.BenchLogTail`, ``log.txt``, the growing audio
segment, whose unfinalised WAV header :mod:`hopperlab.audio.reader` copes with); it never
talks to a device and writes nothing into the run. So the same view runs in a thread of
``hopperlab bench acquire --live`` and from a second terminal (``hopperlab bench watch RUN``),
and a crash of the view cannot touch the acquisition. It lives beside :mod:`hopperlab.audio.bench_run`
because it is a reduction of a bench run like that one (it drives the same audio detection and
takes its masses by the same rule), only incremental; acquisition imports no reduction.

Per strike (:class:`StrikeView`):

- τ: the flow after the strike, from the audio since it, by the bench's own detector
  (:func:`hopperlab.audio.detect_avalanches`) run on a window: the strike, the
  :data:`CONTEXT_STRIKES` strikes before it (so the window holds quiet and flow, from which the
  detector sets its levels) and the audio recorded since, up to the next strike. While the flow
  runs τ is provisional (``flowing``); it is final once the next strike has fired and its audio
  is on disk (cut there: censored) or the run has ended.
- heard: the strike's ring (:func:`hopperlab.audio.bench_run.clock_offset`) or a flow after it.
  A strike with neither raises the warning "microphone hears nothing" as soon as its attach
  window has been recorded, within the strike.
- m: the balance increment, with the rule of ``bench analyze`` (reading before the next strike,
  before any refill, minus the last reading before this one); stable or not. A strike after
  which the audio heard no flow but the pan gained more than ``UNHEARD_FLOW_STEPS`` resolution
  steps (:func:`hopperlab.audio.bench_run.is_unheard_flow`) shows τ as ``·``: a flow too short
  to hear, whose τ ``bench analyze`` leaves blank too.
- the balance check: m − Q̂·τ, with Q̂ the run's flow rate so far (median m/τ of its clean
  clogged flows). A balance whose reading moves without grains falling (drift, a touched pan)
  shows up here; beyond the tolerance (:meth:`LiveRun.drift_tolerance_g`), or an increment below
  −2 resolution steps (the pan cannot lose grains between refills), the warning
  "balance drifting" is raised at that strike.

Run-wide: strikes done of planned, faults so far (hammer and balance rows whose ``status`` is
not ``ok``, and ``log.txt`` lines that are not routine), the next refill (from the run's
``[refill]`` config and the readings), the audio level of the last second, and a warning when
no new audio frame arrived for :data:`STALL_S`.
"""

import math
import os
import re
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hopperlab.audio.bench_run import is_unheard_flow, strike_increment
from hopperlab.errors import InputError
from hopperlab.rundir.benchlogs import cell_float
from hopperlab.rundir.meta import virtual_audio_note

__all__ = ["LiveRun", "StrikeView", "LiveView", "LiveThread", "watch", "start_live", "check_png", "format_table",
           "strike_line", "write_png", "CONTEXT_STRIKES", "STALL_S", "SILENT_DBFS",
           "DRIFT_STEPS", "TAU_TOL_S"]

#: Strikes before the judged one that the detection window also holds (its levels need quiet and flow).
CONTEXT_STRIKES = 2
#: While a flow runs, τ is re-estimated after at most this much new audio [s] (bounds the cost).
REDETECT_S = 1.0
#: No new audio frame for this long [s, wall clock] while the run is running: the recording stalled.
STALL_S = 5.0
#: The last second's RMS below this [dB re full scale] is shown as silence.
SILENT_DBFS = -90.0
#: Balance check tolerance, in balance resolution steps (rounding of two readings, jitter).
DRIFT_STEPS = 5
#: How far the live τ may be from the truth [s] (the bench's check of ``bench analyze``), which
#: turns into Q̂·TAU_TOL_S grams in the balance check.
TAU_TOL_S = 0.05
#: Relative spread of the flow rate from flow to flow admitted by the balance check.
RATE_SPREAD = 0.15
_RING_WINDOW_S = 0.25  # clock_offset searches a strike's ring this far around it
_MIN_RATE_FLOWS = 3  # clean flows needed before Q̂ is used
_ROUTINE = re.compile(r"session \d+ (started|resumed|ended: complete)|audio: recording from|FIRE-SENT|"
                      r"refill: (pausing|resumed)|run complete")


@dataclass
class StrikeView:
    """What the view knows of one strike (times on the audio timebase, seconds)."""

    strike: int
    session: int
    status: str
    time_s: float
    tau_s: float = None  # None: not judged yet
    flowing: bool = False  # the flow was still audible at the end of the window (censored when final)
    tau_final: bool = False
    heard: str = None  # "ring", "flow", "ring+flow", "masked" (a flow hid the ring), "cut" (the recording
    # stopped before the ring could be heard), "nothing"; None: not judged yet
    mass_g: float = None
    stable: bool = None
    reading: str = None  # why the increment is doubtful (a reading failed, unstable...)
    residual_g: float = None  # m − Q̂·τ
    residual_ok: bool = None  # the balance check: False when this strike raised a warning
    unheard: bool = False  # heard no flow, but the balance says grains came out: τ unknown, as bench analyze
    _detected_at_s: float = field(default=-math.inf, repr=False)

    @property
    def done(self):
        """τ final and m known (or unknowable): the strike's row will not change."""
        return self.tau_final and (self.mass_g is not None or self.reading is not None)

    def as_dict(self):
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}


class LiveRun:
    """The state of a bench run directory, brought up to date by :meth:`poll`.

    Parameters
    ----------
    run_dir : path-like
        A directory written by ``hopperlab bench acquire`` (possibly still being written).
    clock : callable
        Wall clock [s] (``time.monotonic``): how long the audio has not grown.

    Attributes
    ----------
    strikes : list of StrikeView
    warnings : dict
        Name (``microphone``, ``balance``, ``audio``) -> message, for the conditions holding now.
    faults : dict
        ``hammer`` / ``balance``: rows whose status is not ``ok``; ``log``: log lines that are
        not routine; ``last``: the last of these lines.
    """

    def __init__(self, run_dir, *, clock=time.monotonic):
        from hopperlab.rundir.benchlogs import BenchLogTail

        self.dir = Path(run_dir)
        self.clock = clock
        self.meta = {}
        self.strikes = []
        self.balance = {}  # strike -> its balance rows
        self.warnings = {}
        self.faults = {"hammer": 0, "balance": 0, "log": 0, "last": None}
        self.audio_s = 0.0
        self.level_dbfs = None
        self.sample_rate = None
        self.polls = 0
        self.poll_s = []  # wall time of each poll [s]
        self._tails = {name: BenchLogTail(self.dir, name) for name in ("hammer.csv", "balance.csv", "clock.csv")}
        self._log_offset = 0
        self._clock_rows = []
        self._last_growth = (None, clock())  # (audio frames, wall time they were first seen)

    # -- reading ---------------------------------------------------------------------------
    @property
    def status(self):
        return self.meta.get("status")

    @property
    def planned(self):
        return self.meta.get("strikes_planned")

    @property
    def config(self):
        return self.meta.get("config") or {}

    @property
    def resolution_g(self):
        from hopperlab.acquisition.config import BALANCE_RESOLUTION_G

        return float(self.config.get("balance", {}).get("resolution_g") or BALANCE_RESOLUTION_G)

    def poll(self):
        """Read what the run directory gained since the last poll; return the strikes now done.

        Raises
        ------
        InputError
            Not a bench run directory, or one of its files is corrupt.
        """
        from hopperlab.rundir.meta import read_run_json

        t0 = time.perf_counter()
        if not (self.dir / "run.json").exists():
            raise InputError(f"{self.dir}: no run.json (not a bench run directory, or the run has not started)")
        self.meta = read_run_json(self.dir)
        if self.meta.get("kind") not in ("bench", "virtual-bench"):
            raise InputError(f"{self.dir}: holds a {self.meta.get('kind')} run, not a bench run")
        before = {s.strike for s in self.strikes if s.done}
        self._read_logs()
        infos = self._read_audio()
        self._judge(infos)
        self._check_balance()
        self.polls += 1
        self.poll_s.append(time.perf_counter() - t0)
        return [s for s in self.strikes if s.done and s.strike not in before]

    def _read_logs(self):
        self._clock_rows += self._tails["clock.csv"].read()
        del self._clock_rows[:-1000]  # the fallback fit needs the recent pairs only
        for r in self._tails["hammer.csv"].read():
            self.faults["hammer"] += r["status"] != "ok"
            t = cell_float(r["audio_time_s"])
            if math.isnan(t) and self._clock_rows:  # not placed by the runner: its session's clock
                from hopperlab.audio.bench_run import strike_audio_times

                try:
                    t = float(strike_audio_times([r], self._clock_rows, self._rate())[0])
                except InputError:  # no clock pair of its session: the strike stays unplaced
                    pass
            self.strikes.append(StrikeView(int(r["strike"]), int(r["session"] or 0), r["status"], t))
        self.strikes.sort(key=lambda s: s.strike)
        for r in self._tails["balance.csv"].read():
            self.faults["balance"] += r["status"] != "ok"
            self.balance.setdefault(int(r["strike"]), []).append(r)
        path = self.dir / "log.txt"
        if path.exists():
            with open(path, "rb") as fh:
                fh.seek(self._log_offset)
                data = fh.read()
            end = data.rfind(b"\n") + 1
            self._log_offset += end
            for line in data[:end].decode("utf-8", "replace").splitlines():
                msg = line.split(" ", 2)[-1] if " t=" in line else line.split(" ", 1)[-1]
                if msg and not _ROUTINE.match(msg):
                    self.faults["log"] += 1
                    self.faults["last"] = msg

    def _rate(self):
        return int(self.config.get("microphone", {}).get("samplerate") or 44100)

    def _read_audio(self):
        """Probe the segments (the last may be growing, its header behind); update level and stall."""
        from hopperlab.audio.reader import probe, read_window
        from hopperlab.rundir.benchlogs import segment_paths

        infos = []
        for p in segment_paths(self.dir / "audio"):
            try:
                infos.append(probe(p))
            except InputError:  # a segment just created holds no frame yet
                break
        frames = sum(i.frames for i in infos)
        if infos:
            self.sample_rate = infos[0].sample_rate
            self.audio_s = frames / self.sample_rate
            x = read_window(infos, max(0, frames - self.sample_rate), frames).astype(np.float64)
            rms = float(np.sqrt(np.mean(x ** 2))) if len(x) else 0.0
            self.level_dbfs = 20 * math.log10(rms) if rms > 0 else -math.inf
            if self.level_dbfs < SILENT_DBFS:
                self.warnings["audio"] = f"audio silent: the last second is at {self.level_dbfs:.0f} dBFS"
            else:
                self.warnings.pop("audio", None)
        now = self.clock()
        if frames != self._last_growth[0]:
            self._last_growth = (frames, now)
        elif self.status == "running" and now - self._last_growth[1] > STALL_S:
            self.warnings["audio"] = f"audio: no new frame for {now - self._last_growth[1]:.0f} s"
        return infos

    # -- judging ---------------------------------------------------------------------------
    def _spacing(self):
        t = [s.time_s for s in self.strikes if math.isfinite(s.time_s)]
        if len(t) > 1:
            return float(np.median(np.diff(t)))
        return float(self.config.get("run", {}).get("strike_period_s") or 20.0)

    def attach_s(self):
        """How long after a strike a flow may start and still be its own [s]: the rule of ``bench analyze``
        (the detector's default, at most :data:`~hopperlab.audio.bench_run.ATTACH_SPACING` × the strike
        spacing) on the configured strike period, so that it does not change as strikes come in."""
        import inspect

        from hopperlab.audio import detect_avalanches
        from hopperlab.audio.bench_run import ATTACH_SPACING

        default = inspect.signature(detect_avalanches).parameters["attach_s"].default
        period = self.config.get("run", {}).get("strike_period_s")
        return min(default, ATTACH_SPACING * (float(period) if period else self._spacing()))

    def _judge(self, infos):
        if not infos:
            return
        ended = self.status != "running"
        attach = self.attach_s()
        # a strike is judged on its own session's audio only (issue 15, point 1): cut where the next session starts
        starts = sorted((int(a["session"]), a["first_frame"] / self.sample_rate)
                        for a in self.meta.get("audio_sessions", []))
        session_end = {a: b[1] for a, b in zip((x[0] for x in starts), starts[1:])}
        for i, s in enumerate(self.strikes):
            if s.tau_final or not math.isfinite(s.time_s):
                continue
            nxt = self.strikes[i + 1].time_s if i + 1 < len(self.strikes) else None
            if s.session in session_end and (nxt is None or nxt > session_end[s.session]):
                nxt = session_end[s.session]
            end = self.audio_s if nxt is None else min(nxt, self.audio_s)
            final = (nxt is not None and self.audio_s >= nxt) or ended
            if end < s.time_s + max(attach, _RING_WINDOW_S) + 0.05 and not final:
                continue  # the strike's attach window is not recorded yet
            if not final and s.flowing is False and s.tau_s is not None:
                continue  # judged, and its flow had ended: only the next strike changes it
            if not final and end - s._detected_at_s < REDETECT_S:
                continue
            self._detect(s, i, end, infos, attach)
            s._detected_at_s = end
            s.tau_final = final
            if s.heard == "nothing":
                self.warnings["microphone"] = (f"microphone hears nothing: no ring and no flow after strike "
                                               f"{s.strike} (last second {self.level_dbfs:.0f} dBFS)")
            elif s is self._last_judged():
                self.warnings.pop("microphone", None)

    def _last_judged(self):
        judged = [s for s in self.strikes if s.heard is not None]
        return judged[-1] if judged else None

    def _detect(self, s, i, end, infos, attach):
        """τ, flowing and heard of strike ``s`` from the audio [window start, ``end``)."""
        import soundfile as sf

        from hopperlab.audio import detect_avalanches
        from hopperlab.audio.bench_run import clock_offset
        from hopperlab.audio.detect import window_grid_samples
        from hopperlab.audio.reader import read_window

        sr = self.sample_rate
        first = self.strikes[max(0, i - CONTEXT_STRIKES)].time_s
        grid = window_grid_samples(sr)  # on the whole recording's windows: judged as bench analyze judges
        w0 = max(0, int((min(first, s.time_s - 2 * attach) - 0.2) * sr) // grid * grid)
        w1 = int(end * sr)
        x = read_window(infos, w0, w1)
        strikes = [q.time_s - w0 / sr for q in self.strikes[max(0, i - CONTEXT_STRIKES): i + 1]
                   if math.isfinite(q.time_s) and q.time_s * sr > w0]
        tau, flowing = 0.0, False
        fd, tmp = tempfile.mkstemp(suffix=".wav", prefix="hopperlab-live-")
        os.close(fd)
        try:
            sf.write(tmp, x, sr, subtype="FLOAT")
            result = detect_avalanches(tmp, strikes=strikes, attach_s=attach)
            ev = next((e for e in result.events if e.get("strike_index") == len(strikes) - 1), None)
            if ev is not None:
                tau, flowing = float(ev["duration_s"]), not ev["clogged"]
        except InputError:  # too short a window to measure: judged again with more audio
            return
        finally:
            os.unlink(tmp)
        ring = math.isfinite(clock_offset(infos, [s.time_s], sr)[0])
        # a flow audible up to the ring search's background window hides the ring (clock_offset says NaN)
        masked = not ring and any(e["duration_s"] > 0 and e["end_s"] + w0 / sr > s.time_s - _RING_WINDOW_S - 0.1
                                  and e.get("strike_index") != len(strikes) - 1 for e in result.events)
        s.tau_s, s.flowing = tau, flowing and tau > 0
        s.heard = "+".join(w for w, yes in (("ring", ring), ("masked", masked), ("flow", tau > 0)) if yes) or (
            "cut" if end < s.time_s + _RING_WINDOW_S else "nothing")  # "cut": the session's recording stopped

    # -- balance ---------------------------------------------------------------------------
    def _increment(self, k):
        """(m [g] or None, stable or None, doubt or None) of strike ``k``, by ``bench analyze``'s rule
        (:func:`hopperlab.audio.bench_run.strike_increment`)."""
        if k + 1 not in self.balance:
            return None, None, ("the run ended before the reading after this strike" if self.status not in
                                (None, "running") else None)
        mass, base, end = strike_increment(k, self.balance, math.inf if self.planned is None else self.planned)
        if not math.isfinite(mass):
            return None, None, "a reading failed"
        stable = base["stable"] == "true" and end["stable"] == "true"
        return round(mass, 6), stable, None if stable else "unstable reading"

    def flow_rate_g_per_s(self, before):
        """Q̂: median m/τ of the clean clogged flows among ``before`` (None with fewer than three) [g/s]."""
        from hopperlab.audio.detect import RING_HEAD_S

        rates = [s.mass_g / s.tau_s for s in before
                 if s.tau_final and not s.flowing and s.tau_s and s.tau_s > RING_HEAD_S and s.mass_g is not None
                 and s.stable and s.reading is None and s.residual_ok]
        return float(np.median(rates[-20:])) if len(rates) >= _MIN_RATE_FLOWS else None

    def drift_tolerance_g(self, s, rate):
        """How far m may be from Q̂·τ for strike ``s`` without a warning [g].

        ``DRIFT_STEPS`` resolution steps, plus what the τ error does to Q̂·τ: :data:`TAU_TOL_S` for
        a heard flow, and for a strike that heard none the mass of a flow the audio may not hear
        (:data:`~hopperlab.audio.detect.HEARD_FLOW_S`, see ``bench analyze``), plus
        :data:`RATE_SPREAD` of Q̂·τ.
        """
        from hopperlab.audio.detect import HEARD_FLOW_S

        dt = TAU_TOL_S if s.tau_s > 0 else HEARD_FLOW_S
        return DRIFT_STEPS * self.resolution_g + rate * dt + RATE_SPREAD * rate * s.tau_s

    def _check_balance(self):
        for i, s in enumerate(self.strikes):
            if s.mass_g is None and s.reading is None:
                s.mass_g, s.stable, s.reading = self._increment(s.strike)
            if s.tau_final and s.tau_s == 0 and s.mass_g is not None and is_unheard_flow(s.mass_g, self.resolution_g):
                s.tau_s, s.unheard = None, True  # a flow too short to hear: bench analyze leaves its τ blank
            if s.residual_g is not None or s.mass_g is None or not s.tau_final or s.tau_s is None:
                continue
            rate = self.flow_rate_g_per_s(self.strikes[:i])
            s.residual_ok = True
            if s.mass_g < -2 * self.resolution_g:
                s.residual_ok = False
                self.warnings["balance"] = (f"balance drifting: the pan lost {-s.mass_g:.2f} g over strike "
                                            f"{s.strike} (grains cannot leave it between refills)")
            if rate is None:
                continue
            s.residual_g = s.mass_g - rate * s.tau_s
            if s.flowing or not s.stable:
                continue  # a censored flow's mass runs on after its audio was cut; an unstable reading jitters
            tol = self.drift_tolerance_g(s, rate)
            if abs(s.residual_g) > tol:
                s.residual_ok = False
                self.warnings["balance"] = (f"balance drifting: strike {s.strike} gained {s.mass_g:.2f} g where "
                                            f"the audio's {s.tau_s:.2f} s of flow at {rate:.2f} g/s say "
                                            f"{rate * s.tau_s:.2f} g (off by {s.residual_g:+.2f} g, tolerance "
                                            f"{tol:.2f} g)")
            elif s.residual_ok and "balance" in self.warnings and s is self._last_checked():
                self.warnings.pop("balance")

    def _last_checked(self):
        checked = [s for s in self.strikes if s.residual_ok is not None]
        return checked[-1] if checked else None

    # -- run-wide --------------------------------------------------------------------------
    def next_refill(self):
        """When the runner will next pause for a refill: ``(strike, why)`` or None (not configured)."""
        if self.status != "running" and self.planned is not None and len(self.strikes) >= self.planned:
            return None
        rf = self.config.get("refill", {})
        last = max([k for k, rows in self.balance.items() if any(r["purpose"] == "refill" for r in rows)], default=0)
        options = []
        if rf.get("every_strikes"):
            options.append((last + int(rf["every_strikes"]), f"every {int(rf['every_strikes'])} strikes"))
        below, full = rf.get("refill_below_g") or 0, rf.get("column_mass_g") or 0
        reads = [float(r["mass_g"]) for k in sorted(self.balance) if k >= last for r in self.balance[k]
                 if r["mass_g"] != "" and (k > last or r["purpose"] == "refill" or last == 0)]
        masses = [s.mass_g for s in self.strikes if s.mass_g is not None][-10:]
        if below and full and len(reads) >= 2 and masses and np.mean(masses) > 0:
            column = full - (reads[-1] - reads[0])
            k_now = max(self.balance)
            options.append((k_now + max(0, math.ceil((column - below) / np.mean(masses))),
                            f"column {column:.0f} g, refill below {below:g} g"))
        return min(options) if options else None

    def summary(self):
        """The state as a plain dict (``bench watch --format json``)."""
        return {"run": str(self.dir), "status": self.status, "strikes_done": len(self.strikes),
                "strikes_planned": self.planned, "audio_s": self.audio_s, "level_dbfs": self.level_dbfs,
                "faults": dict(self.faults), "warnings": dict(self.warnings),
                "next_refill": self.next_refill(), "flow_rate_g_per_s": self.flow_rate_g_per_s(self.strikes),
                "polls": self.polls, "poll_s": list(self.poll_s),
                "strikes": [s.as_dict() for s in self.strikes]}


# -- presentation -------------------------------------------------------------------------------
def _fmt(value, spec, none="·"):
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return none
    return format(value, spec)


def strike_cells(s):
    """The table cells of one strike: strike, t, τ, m, balance, m − Q̂τ, heard."""
    if s.unheard:
        tau = "·"
    elif s.tau_s is None:
        tau = "…"
    else:
        tau = _fmt(s.tau_s, ".3f") + ("+" if s.flowing else "") + ("" if s.tau_final else "…")
    balance = "failed" if s.reading == "a reading failed" else ("·" if s.stable is None else
                                                                 "stable" if s.stable else "unstable")
    return [str(s.strike), _fmt(s.time_s, ".1f"), tau, _fmt(s.mass_g, ".2f"), balance,
            _fmt(s.residual_g, "+.2f"), s.heard or "…"]


HEADER = ["strike", "t [s]", "τ [s]", "m [g]", "balance", "m-Qτ [g]", "heard"]


def format_table(run, rows=12):
    """The live table (text lines) of a :class:`LiveRun`: a head line, the last ``rows`` strikes (None: all),
    faults, warnings."""
    nr = run.next_refill()
    q = run.flow_rate_g_per_s(run.strikes)
    head = (f"{run.dir.name}: {run.status or '?'}, strikes {len(run.strikes)}/{run.planned or '?'}, "
            f"audio {run.audio_s:.1f} s at {_fmt(run.level_dbfs, '.0f', '?')} dBFS, "
            f"Q {_fmt(q, '.2f', '?')} g/s, next refill: "
            + ("none" if nr is None else f"before strike {nr[0]} ({nr[1]})"))
    cells = [HEADER] + [strike_cells(s) for s in (run.strikes if rows is None else run.strikes[-rows:])]
    widths = [max(len(c[j]) for c in cells) for j in range(len(HEADER))]
    lines = [head] + ["  ".join(c[j].rjust(widths[j]) for j in range(len(HEADER))) for c in cells]
    virtual = virtual_audio_note(run.meta) if run.meta else None
    if virtual:
        lines.insert(1, f"note: {virtual}")
    f = run.faults
    lines.append(f"faults: {f['hammer']} strike(s) not ok, {f['balance']} reading(s) not ok, {f['log']} log line(s)"
                 + (f" (last: {f['last']})" if f["last"] else ""))
    lines += [f"WARNING {msg}" for msg in run.warnings.values()] or ["warnings: none"]
    return lines


def strike_line(s):
    """One plain line for a strike that is done (the view when stderr is not a terminal)."""
    c = dict(zip(HEADER, strike_cells(s)))
    return (f"live: strike {c['strike']} at {c['t [s]']} s: τ {c['τ [s]']} s, m {c['m [g]']} g ({c['balance']}), "
            f"m-Qτ {c['m-Qτ [g]']} g, heard {c['heard']}")


def write_png(run, path):
    """m and τ per strike as a PNG, replaced atomically (temp + rename: a viewer never sees half a file)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from hopperlab.fileio import atomic_write

    fig = Figure(figsize=(8, 5), constrained_layout=True)
    FigureCanvasAgg(fig)
    ax_t, ax_m = fig.subplots(2, 1, sharex=True)
    k = np.array([s.strike for s in run.strikes], float)
    tau = np.array([np.nan if s.tau_s is None else s.tau_s for s in run.strikes], float)
    cens = np.array([s.flowing for s in run.strikes], bool)
    m = np.array([np.nan if s.mass_g is None else s.mass_g for s in run.strikes], float)
    ax_t.plot(k[~cens], tau[~cens], "o", color="C0", label="clogged")
    ax_t.plot(k[cens], tau[cens], "o", mfc="none", color="C0", label="still flowing / censored")
    ax_t.set_ylabel("τ [s] (audio)")
    ax_t.legend(loc="best", fontsize=8)
    ax_m.plot(k, m, "s", color="C1", label="m (balance)")
    q = run.flow_rate_g_per_s(run.strikes)
    if q is not None:
        ax_m.plot(k, q * tau, "_", color="0.3", ms=10, label=f"Q̂·τ (Q̂ = {q:.2f} g/s)")
    ax_m.set_ylabel("m [g]")
    ax_m.set_xlabel("strike")
    ax_m.legend(loc="best", fontsize=8)
    warn = "; ".join(run.warnings.values())
    fig.suptitle(f"{run.dir.name}: strike {len(run.strikes)}/{run.planned or '?'} ({run.status})"
                 + (f"\nWARNING {warn}" if warn else ""), fontsize=9, color="C3" if warn else "black")
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    atomic_write(path, buf.getvalue())


class LiveView:
    """Shows a :class:`LiveRun` on a stream: the table redrawn in place on a terminal, else one line
    per strike done and one per new warning; optionally the PNG, rewritten when a strike is done."""

    def __init__(self, run, *, stream=None, table=None, png=None, text=True):
        self.run = run
        self.text = text
        self.stream = sys.stderr if stream is None else stream
        self.table = self.stream.isatty() if table is None else table
        self.png = png
        self._drawn = 0
        self._said = {}
        self.png_s = []  # wall time of each PNG write [s]

    def update(self):
        """Poll the run and show what changed; returns the strikes now done."""
        done = self.run.poll()
        if not self.text:
            pass
        elif self.table:
            lines = format_table(self.run)
            up = f"\x1b[{self._drawn}F" if self._drawn else ""
            self.stream.write(up + "".join(f"\x1b[2K{line}\n" for line in lines))
            self._drawn = len(lines)
        else:
            for s in done:
                self.stream.write(strike_line(s) + "\n")
            for name, msg in self.run.warnings.items():
                if self._said.get(name) != msg:
                    self.stream.write(f"live: WARNING {msg}\n")
            self._said = dict(self.run.warnings)
        self.stream.flush()
        if self.png is not None and (done or not self.run.polls - 1):
            t0 = time.perf_counter()
            write_png(self.run, self.png)
            self.png_s.append(time.perf_counter() - t0)
        return done


class LiveThread(threading.Thread):
    """A :class:`LiveView` polling every ``interval_s`` in a thread, for ``bench acquire --live``.

    It waits for ``run.json`` to be written by this acquisition (modified after ``since``, wall
    clock), so an old run in the directory is never shown; an error of the view is shown once and
    ends the view, never the acquisition.
    """

    def __init__(self, run_dir, view_kwargs, *, interval_s=1.0, since=None):
        super().__init__(name="live-view", daemon=True)
        self.run_dir = Path(run_dir)
        self.view_kwargs = view_kwargs
        self.interval_s = interval_s
        self.since = time.time() if since is None else since
        self.view = None
        self._halt = threading.Event()

    def _run_began(self):
        p = self.run_dir / "run.json"
        return p.exists() and p.stat().st_mtime >= self.since - 1.0

    def run(self):
        try:
            while not self._halt.is_set():
                if self.view is None and self._run_began():
                    self.view = LiveView(LiveRun(self.run_dir), **self.view_kwargs)
                if self.view is not None:
                    self.view.update()
                self._halt.wait(self.interval_s)
            if self.view is not None:
                self.view.update()  # the end of the run
        except Exception as exc:  # the view must never stop the acquisition
            print(f"hopperlab: live view stopped: {exc}", file=sys.stderr, flush=True)

    def stop(self):
        """Last poll, then end (returns when the thread has)."""
        self._halt.set()
        self.join()


def check_png(run_dir, png):
    """Refuse a PNG path that cannot be written or lies inside the run directory (the view writes nothing
    there). An existing PNG image is replaced (a live figure is rewritten at every strike by design, and
    a previous view's is what a watch started again replaces); any other existing file is refused."""
    from hopperlab.fileio import check_outputs

    if png is None:
        return
    if Path(run_dir).resolve() in Path(png).resolve().parents:
        raise InputError(f"{png}: inside the run directory; the live view writes nothing into a run")
    check_outputs([png], force=True)
    if Path(png).is_file():
        with open(png, "rb") as fh:
            if fh.read(len(_PNG_SIGNATURE)) != _PNG_SIGNATURE:
                raise InputError(f"{png}: exists and is not a PNG image; the live figure replaces only a figure "
                                 "(give another file name)")


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"  # the first 8 bytes of every PNG file


def start_live(run_dir, *, table=False, png=None, interval_s=1.0):
    """The live view of ``bench acquire --live``: a started :class:`LiveThread` (call its ``stop()``).

    ``table``: the table on stderr if it is a terminal, else one line per strike; False: the figure only.
    """
    check_png(run_dir, png)
    view = {"table": bool(table) and sys.stderr.isatty(), "png": png, "text": bool(table)}
    live = LiveThread(run_dir, view, interval_s=interval_s)
    live.start()
    return live


def watch(run_dir, *, png=None, once=False, interval_s=1.0, stream=None, table=None, text=True):
    """Follow a bench run directory until its session ends (``once``: one poll); returns the :class:`LiveRun`.

    Parameters
    ----------
    png : path-like, optional
        The live figure (:func:`write_png`).
    once : bool
        Read the run once and return (nothing shown: the caller prints :func:`format_table`).
    interval_s : float
        Seconds between polls.
    stream, table, text
        As :class:`LiveView`.
    """
    view = LiveView(LiveRun(run_dir), stream=stream, table=table, png=png, text=text and not once)
    view.update()
    while not once and view.run.status == "running":
        time.sleep(interval_s)
        view.update()
    return view.run
