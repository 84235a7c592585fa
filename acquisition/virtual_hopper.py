"""A seeded stochastic hopper behind the virtual bench (the devices know nothing of it).

The model plugs into the virtual devices' callbacks (Bluesky style: the devices only
fire, weigh and record; the physics lives here):

- :meth:`HopperModel.on_fire` (virtual hammer): a strike on a clogged hopper breaks the
  clog with probability ``p_break``; the flow then lasts an exponential time whose mean
  :func:`mean_duration_s` peaks where the obstacle's gap to the wall is near the geometric
  optimum (the paper's experimental s_pk for a rod, DESIGN §6) and collapses when the obstacle plugs the
  outlet. A strike on a flowing hopper leaves it flowing (the remaining time is drawn again:
  the exponential is memoryless), which cuts the previous discharge: it is right-censored.
- :meth:`HopperModel.balance_source` (virtual balance): grains land ``fall_s`` after they
  leave, at the Beverloo rate (:func:`beverloo_rate_g_per_s`); the reading is unstable (and
  jitters) while grains land and for ``settle_s`` after.
- :meth:`HopperModel.audio_source` (virtual microphone): collision noise while grains flow
  plus each strike's ring, rendered by :mod:`hopperlab.audio.synth`.

Everything the model decides is kept as ground truth (:meth:`HopperModel.ground_truth`), so
tests compare what the bench measured with what really happened.
"""

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from hopperlab.analysis.geometry import PAPER_S_PK_D, gap

__all__ = [
    "MODEL_DEFAULTS",
    "HopperModel",
    "StrikeTruth",
    "beverloo_rate_g_per_s",
    "mean_duration_s",
]

_G = 9.81

#: The hopper model's parameters and their defaults, the one home of what a ``[simulate]`` table
#: leaves out (:mod:`hopperlab.acquisition.config`) and of :class:`HopperModel`'s and
#: :func:`mean_duration_s`'s keywords. Times in seconds, gaps and heights in grain diameters, the
#: sound's rate in Hz; the peak sits at the paper's experimental s_pk.
MODEL_DEFAULTS = {"p_break": 0.85, "tau_inf_s": 0.1, "peak_gain": 2.5, "s_pk_d": PAPER_S_PK_D["experiment"][0],
                  "s_width_d": 0.6, "h_plug_d": 0.7, "settle_s": 0.04, "fall_s": 0.02, "ring_decay_s": 0.008,
                  "samplerate": 8000}
_M = MODEL_DEFAULTS


def beverloo_rate_g_per_s(outlet_d, grain_diameter_mm, density_kg_m3, *, C=0.58, k=1.5, packing=0.6):
    """Beverloo mass flow rate W = C ρ_b √g (a − k d)^{5/2} of a circular outlet [g/s].

    Parameters
    ----------
    outlet_d : float
        Outlet diameter a [grain diameters].
    grain_diameter_mm : float
    density_kg_m3 : float
        Grain material density; the bulk density is ``packing`` times it.
    C, k : float
        Beverloo constants (C ≈ 0.58, k ≈ 1.5 for glass spheres).

    Examples
    --------
    >>> round(beverloo_rate_g_per_s(3.2, 2.5, 2500), 2)
    3.21
    """
    d_m = grain_diameter_mm * 1e-3
    width_m = max(outlet_d - k, 0.0) * d_m
    return C * packing * density_kg_m3 * math.sqrt(_G) * width_m ** 2.5 * 1e3


def mean_duration_s(geometry, tau_inf_s, *, peak_gain=_M["peak_gain"], s_pk_d=_M["s_pk_d"], s_width_d=_M["s_width_d"],
                    h_plug_d=_M["h_plug_d"]):
    """Mean discharge duration ⟨τ⟩ of the model for an obstacle position [s].

    ⟨τ⟩ = τ∞ · (1 − exp(−h/h_plug)) · (1 + (gain − 1) exp(−(s − s_pk)²/2w²)), with s the
    gap from the obstacle to the cone wall (:func:`hopperlab.analysis.geometry.gap`); no
    obstacle gives τ∞.

    Parameters
    ----------
    geometry : dict
        The ``run.json`` geometry (``outlet_d``, ``obstacle``, ``obstacle_diameter_d``,
        ``obstacle_height_d``).
    tau_inf_s : float
        Mean duration without obstacle [s].
    peak_gain : float
        ⟨τ⟩/τ∞ at the optimum (before plugging).
    s_pk_d, s_width_d : float
        Gap of the optimum and width of the peak [d].
    h_plug_d : float
        Height scale below which the obstacle plugs the outlet [d].
    """
    obstacle = geometry.get("obstacle", "none")
    if obstacle == "none":
        return float(tau_inf_s)
    h = float(geometry["obstacle_height_d"])
    s = float(gap(obstacle, h, geometry["outlet_d"], geometry["obstacle_diameter_d"]))
    plug = 1.0 - math.exp(-max(h, 0.0) / h_plug_d)
    peak = 1.0 + (peak_gain - 1.0) * math.exp(-0.5 * ((s - s_pk_d) / s_width_d) ** 2)
    return float(tau_inf_s * plug * peak)


@dataclass
class StrikeTruth:
    """What really happened after one strike (host monotonic times, seconds).

    ``flowing``: grains flowed after the strike (the clog broke, or the flow was already
    running); ``broke``: the strike itself released a clog. ``flow_end_s`` is when the flow
    stopped (may be after the next strike: then ``clogged`` is False, the discharge was cut).
    ``mass_g``/``duration_s`` count only the part before the next strike (or the run end).
    """

    seq: int
    strike_s: float
    broke: bool
    flowing: bool
    flow_start_s: float
    flow_end_s: float
    duration_s: float
    mass_g: float
    clogged: bool


class HopperModel:
    """Seeded stochastic hopper; thread-safe (each virtual device calls from its own thread).

    Parameters
    ----------
    geometry, grain : dict
        ``run.json`` sections (DESIGN §3).
    seed : int
    p_break : float
        Probability that a strike breaks a clog.
    tau_inf_s : float
        Mean flow duration without obstacle [s]; see :func:`mean_duration_s` for the others.
    flow_rate_g_per_s : float, optional
        Mass flow rate while flowing; default :func:`beverloo_rate_g_per_s`.
    settle_s, fall_s : float
        Balance settling time after the last grain lands, and grain fall time [s].
    resolution_g : float
        Balance resolution: an unstable reading jitters by a few of it.
    column_mass_g : float, optional
        Mass in the column when full: the flow stops if the column runs empty.
    samplerate, channels : int
        Audio stream format of :meth:`audio_source`.
    clock : callable
        Host clock (``time.monotonic``), the time base of the hammer's ``host_time``.
    clock_offset_s : float
        Shift of the sound relative to the host clock (to test the alignment check).
    pan_mass_g : float
        Mass already on the balance pan at the start (a resumed run keeps its grains).
    ring_decay_s : float
        Decay time of the hammer's ring [s]; short, as the virtual bench runs time-compressed
        (the lab's ring, ~30 ms, is short against its flows of seconds).
    """

    def __init__(self, geometry, grain, *, seed=0, p_break=_M["p_break"], tau_inf_s=_M["tau_inf_s"],
                 peak_gain=_M["peak_gain"], s_pk_d=_M["s_pk_d"], s_width_d=_M["s_width_d"], h_plug_d=_M["h_plug_d"],
                 flow_rate_g_per_s=None, settle_s=_M["settle_s"], fall_s=_M["fall_s"], resolution_g=0.01,
                 column_mass_g=None, samplerate=_M["samplerate"], channels=1, clock=time.monotonic, clock_offset_s=0.0,
                 pan_mass_g=0.0, ring_decay_s=_M["ring_decay_s"]):
        self.geometry = dict(geometry)
        self.grain = dict(grain)
        self.p_break = float(p_break)
        self.mean_duration_s = mean_duration_s(self.geometry, tau_inf_s, peak_gain=peak_gain, s_pk_d=s_pk_d,
                                               s_width_d=s_width_d, h_plug_d=h_plug_d)
        if flow_rate_g_per_s is None:
            flow_rate_g_per_s = beverloo_rate_g_per_s(self.geometry["outlet_d"], self.grain["diameter_mm"],
                                                      self.grain["density_kg_m3"])
        self.flow_rate_g_per_s = float(flow_rate_g_per_s)
        self.settle_s = float(settle_s)
        self.fall_s = float(fall_s)
        self.resolution_g = float(resolution_g)
        self.column_capacity_g = None if column_mass_g is None else float(column_mass_g)
        self.samplerate = int(samplerate)
        self.channels = int(channels)
        self.clock = clock
        self.clock_offset_s = float(clock_offset_s)
        self._rng = np.random.default_rng(seed)
        self._audio_seed = int(seed)
        self.ring_decay_s = float(ring_decay_s)
        self._lock = threading.Lock()
        self._flows = []  # [start, end] host times, disjoint, in order
        self._strikes = []  # (seq, host_time, broke)
        self._pan_base_g = -float(pan_mass_g)  # landed mass removed from the pan by refills
        self._column_base_g = 0.0  # discharged mass at the last refill
        self._audio_origin = None  # host time of audio frame 0
        self._rendered_to = -math.inf  # host time of the end of the audio rendered so far
        self._origin_given = False

    @classmethod
    def from_config(cls, config, *, session=0, pan_mass_g=0.0):
        """The model of a bench config's ``[simulate]`` section, for one session of a run.

        Parameters
        ----------
        config : BenchConfig
            Its ``[simulate]`` hopper model and seed, ``[geometry]``, ``[grain]``, the balance
            resolution and the microphone's rate and channels.
        session : int
            The run's session (0, then one more per ``--resume``): each session draws from its own
            seed, ``[simulate] seed`` × 1000 + ``session``.
        pan_mass_g : float
            Mass already on the balance pan [g] (a resumed virtual bench keeps its grains).
        """
        sim = config.simulate
        return cls(config.geometry, config.grain, seed=sim["seed"] * 1000 + int(session), p_break=sim["p_break"],
                   tau_inf_s=sim["tau_inf_s"], peak_gain=sim["peak_gain"], s_pk_d=sim["s_pk_d"],
                   s_width_d=sim["s_width_d"], h_plug_d=sim["h_plug_d"], flow_rate_g_per_s=sim["flow_rate_g_per_s"],
                   settle_s=sim["settle_s"], fall_s=sim["fall_s"], resolution_g=config.balance["resolution_g"],
                   column_mass_g=sim["column_mass_g"], samplerate=config.microphone["samplerate"],
                   channels=config.microphone["channels"], clock_offset_s=sim["clock_offset_s"],
                   ring_decay_s=sim["ring_decay_s"], pan_mass_g=pan_mass_g)

    # -- hammer ------------------------------------------------------------------------
    def on_fire(self, seq, pulse_ms, host_time):
        """Virtual hammer callback: a strike at ``host_time`` (host monotonic seconds).

        A strike the model hears of after the microphone has already rendered past ``host_time``
        happens, for the model, at the end of what was rendered: its ring and flow are then in the
        sound, and the truth says what the sound holds. (A loaded CI machine once ran the hammer's
        thread later than the microphone's latency: the truth claimed a flow whose first 0.12 s the
        recording did not have.)
        """
        with self._lock:
            t = max(float(host_time), self._rendered_to)
            flowing = bool(self._flows) and self._flows[-1][1] > t
            broke = False
            if flowing or self._rng.random() < self.p_break:
                broke = not flowing
                end = t + self._rng.exponential(self.mean_duration_s)
                end = self._limit_to_column(t, end)
                if flowing:
                    self._flows[-1][1] = end
                elif end > t:
                    self._flows.append([t, end])
            self._strikes.append((int(seq), t, broke))

    def _limit_to_column(self, t, end):
        if self.column_capacity_g is None:
            return end
        left_g = self.column_capacity_g - (self._discharged_g(t) - self._column_base_g)
        return min(end, t + max(left_g, 0.0) / self.flow_rate_g_per_s)

    def refill(self):
        """The operator empties the balance pan into the hopper: pan back to zero, column full."""
        with self._lock:
            now = self.clock()
            self._pan_base_g = self._landed_g(now)
            self._column_base_g = self._discharged_g(now)

    # -- balance -----------------------------------------------------------------------
    def _overlap(self, a, b, shift=0.0):
        return sum(max(0.0, min(b, e + shift) - max(a, s + shift)) for s, e in self._flows)

    def _discharged_g(self, t):
        return self.flow_rate_g_per_s * self._overlap(-math.inf, t)

    def _landed_g(self, t):
        return self.flow_rate_g_per_s * self._overlap(-math.inf, t, self.fall_s)

    def balance_source(self):
        """Virtual balance callback: ``(mass_g, stable)`` on the pan now (the balance rounds it)."""
        with self._lock:
            t = self.clock()
            mass = self._landed_g(t) - self._pan_base_g
            stable = self._overlap(t - self.settle_s, t, self.fall_s) == 0.0
            if not stable:
                mass += self._rng.normal(0.0, 5 * self.resolution_g)
        return mass, stable

    def column_mass_g(self):
        """Mass still in the column now [g] (None if the capacity is not modelled)."""
        if self.column_capacity_g is None:
            return None
        with self._lock:
            return self.column_capacity_g - (self._discharged_g(self.clock()) - self._column_base_g)

    # -- microphone --------------------------------------------------------------------
    def set_audio_origin(self, host_time):
        """Host time of audio frame 0 (if the microphone knows it)."""
        self._audio_origin = float(host_time)
        self._origin_given = True

    def audio_source(self, frame0, n):
        """Virtual microphone callback: frames ``frame0 .. frame0+n`` as float32 (n, channels).

        Rendered by :class:`hopperlab.audio.synth.Scene` (grain collisions while flowing, a
        ring at each strike, hum and noise). Without :meth:`set_audio_origin`, the origin is
        inferred from the calls: a block is delivered once recorded, so frame ``frame0 + n``
        is at the earliest "now".
        """
        from hopperlab.audio.synth import Scene

        if not self._origin_given:
            # A block is never delivered early: the earliest delivery seen is the best origin.
            seen = self.clock() - (frame0 + n) / self.samplerate
            if self._audio_origin is None or seen < self._audio_origin:
                self._audio_origin = seen
        shift = self.clock_offset_s - self._audio_origin  # host time -> audio time
        with self._lock:
            self._rendered_to = max(self._rendered_to, (frame0 + n) / self.samplerate - shift)
            flows = [(max(s + shift, 0.0), e + shift) for s, e in self._flows if e + shift > 0]
            strikes = [t + shift for _, t, _ in self._strikes if t + shift >= 0]
        scene = Scene(tuple((a, b) for a, b in flows if b > a), tuple(strikes), self.samplerate, self._audio_seed,
                      duration_s=(frame0 + n) / self.samplerate, ring_decay_s=self.ring_decay_s)
        mono = scene.render(frame0, frame0 + n)
        return np.repeat(mono[:, None], self.channels, axis=1)

    # -- truth -------------------------------------------------------------------------
    def ground_truth(self, end_s=None):
        """Per-strike truth, in strike order.

        Parameters
        ----------
        end_s : float, optional
            Host time the run ended (cuts the last discharge); default now.

        Returns
        -------
        list of StrikeTruth
        """
        with self._lock:
            end_s = self.clock() if end_s is None else float(end_s)
            out = []
            for i, (seq, t, broke) in enumerate(self._strikes):
                t_next = self._strikes[i + 1][1] if i + 1 < len(self._strikes) else end_s
                flow = next(([s, e] for s, e in self._flows if s <= t < e), None)
                if flow is None:
                    out.append(StrikeTruth(seq, t, False, False, math.nan, math.nan, 0.0, 0.0, True))
                    continue
                cut = min(flow[1], t_next)
                out.append(StrikeTruth(seq, t, broke, True, t, flow[1], cut - t,
                                       self.flow_rate_g_per_s * (cut - t), flow[1] <= t_next))
            return out
