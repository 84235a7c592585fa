"""The virtual bench: virtual devices on pseudo-terminals + the hopper model, run by the real runner.

The hammer, balance and microphone of :mod:`hopperlab.acquisition.virtual` speak the real
protocols, so :func:`run_virtual_bench` exercises the real drivers and the same
:func:`~hopperlab.acquisition.runner.run_bench` as the lab. The
:class:`~hopperlab.acquisition.virtual_hopper.HopperModel` plugs into their callbacks;
its ground truth is written to ``virtual_truth.csv`` (one row per strike, run numbering)
when the session ends.

Faults (``[[simulate.faults]]`` or the ``faults`` argument) are armed when the strike
before ``at_strike`` has fired (at start for ``at_strike`` 0): they hit the pre-strike
read and the FIRE of strike ``at_strike``. A port vanishes 0.1 s after that pulse (once
its replies are out) and comes back ``duration_s`` later (never if negative).
"""

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from hopperlab.acquisition.config import Fault, simulated
from hopperlab.acquisition.virtual_hopper import HopperModel
from hopperlab.acquisition.bench_devices import CLOCK_EVERY_S, BenchDevices
from hopperlab.acquisition.runner import run_bench
from hopperlab.rundir.benchlogs import append_truth, read_rows

__all__ = ["VirtualBench", "VirtualBenchResult", "run_virtual_bench"]

# config fault kind -> virtual device fault name
_HAMMER_FAULTS = {"no-ack": "ignore", "drop-reply": "drop_reply", "cooldown": "cooldown", "busy": "busy",
                  "nak": "nak", "garbage": "garbage", "brownout": "brownout"}
_BALANCE_FAULTS = {"silence": "silence", "garbage": "garbage", "unstable": "unstable", "error": "error",
                   "overload": "overload"}


@dataclass
class VirtualBenchResult:
    """What :func:`run_virtual_bench` returns: the run directory and the model's ground truth."""

    run_dir: Path
    truth: list = field(repr=False)
    model: HopperModel = field(repr=False)
    faults_fired: list = field(default_factory=list)


class VirtualBench(BenchDevices):
    """Virtual hammer, balance and microphone around one :class:`HopperModel`."""

    def __init__(self, config, model, *, faults=(), first_strike=0):
        from hopperlab.acquisition.virtual.balance import VirtualBalance
        from hopperlab.acquisition.virtual.hammer import VirtualHammer

        super().__init__(config)
        sim = config.simulate
        self.model = model
        self.faults = [f if isinstance(f, Fault) else Fault(**f) for f in faults]
        self.faults_fired = []
        self._fires = first_strike
        self._timers = []
        self._closed = False
        self.hammer_dev = VirtualHammer(on_fire=self._on_fire, min_gap_ms=sim["hammer_min_gap_ms"],
                                        boot_delay_s=0.02).start()
        self.balance_dev = VirtualBalance(config.balance["protocol"], model.balance_source,
                                          resolution_g=config.balance["resolution_g"]).start()
        self._arm(first_strike)

    # -- faults ------------------------------------------------------------------------
    def _on_fire(self, seq, pulse_ms, host_time):
        self.model.on_fire(seq, pulse_ms, host_time)
        self._fires += 1
        self._arm(self._fires)

    def _arm(self, strike):
        for f in self.faults:
            if f.at_strike != strike:
                continue
            self.faults_fired.append(f)
            dev = self.hammer_dev if f.device == "hammer" else self.balance_dev
            if f.kind == "vanish":
                # after the pulse that armed it has ended and been answered
                self._later(0.1 if strike else 0.0, dev.unplug)
                if f.duration_s >= 0:
                    self._later((0.1 if strike else 0.0) + f.duration_s, dev.replug)
            elif f.device == "hammer":
                dev.inject(_HAMMER_FAULTS[f.kind], f.count)
            else:
                dev.inject(_BALANCE_FAULTS[f.kind], f.count)

    def _later(self, delay_s, fn):
        timer = threading.Timer(delay_s, fn)
        timer.daemon = True
        timer.start()
        self._timers.append(timer)

    # -- BenchDevices ------------------------------------------------------------------
    def open_hammer(self):
        from hopperlab.acquisition.hammer import Hammer

        c, r = self.config.hammer, self.config.retry
        return Hammer(self.hammer_dev.port, ready_timeout=c["ready_timeout_s"], timeout=c["reply_timeout_s"],
                      reconnect_timeout=r["reopen_timeout_s"]).open()

    def open_balance(self):
        from hopperlab.acquisition.balance import Balance

        return Balance(self.balance_dev.port, protocol=self.config.balance["protocol"], reply_timeout=0.1,
                       poll_s=0.01, probe=False, reconnect_timeout=self.config.retry["reopen_timeout_s"]).open()

    def open_microphone(self, audio_dir, resume, clock_sink, session=0):
        from hopperlab.acquisition.microphone import Microphone
        from hopperlab.acquisition.virtual_audio import BENCH_LATENCY_S, VirtualAudio

        c = self.config.microphone
        vmic = VirtualAudio(self.model, c["samplerate"], c["channels"], c["blocksize"],
                            latency_s=BENCH_LATENCY_S).microphone
        self.microphone_dev = vmic
        return Microphone(vmic, c["samplerate"], c["channels"], c["blocksize"], out_dir=audio_dir,
                          segment_s=c["segment_s"], resume=resume, clock_sink=clock_sink,
                          clock_every_s=CLOCK_EVERY_S).start()

    def operator(self, message):
        time.sleep(self.config.simulate["operator_delay_s"])
        self.model.refill()

    def close(self):
        """Stop the virtual devices (idempotent)."""
        for t in self._timers:
            t.cancel()
        if not self._closed:
            self._closed = True
            for dev in (self.hammer_dev, self.balance_dev):
                dev.close()


def _last_pan_mass(run_dir):
    for r in reversed(read_rows(Path(run_dir) / "balance.csv")):
        if r["mass_g"] != "" and r["stable"] == "true":
            return float(r["mass_g"])
    return 0.0


def run_virtual_bench(config, out_dir, *, resume=False, progress=False, echo=None, faults=None, seed=None,
                      obstacle_height_d=None, strikes=None, simulate=None):
    """Run the bench procedure on the virtual bench.

    Parameters
    ----------
    config : BenchConfig or path-like
        A validated config or a ``bench.toml`` path; its ``[simulate]`` section sets the
        time base, the hopper model and the faults.
    out_dir : path-like
        Run directory (``run.json`` kind "virtual-bench").
    resume : bool
        Continue the run in ``out_dir`` (the pan keeps its last stable mass).
    faults : list of Fault or dict, optional
        Replace the config's faults.
    seed, obstacle_height_d, strikes : optional
        Overrides of ``[simulate] seed``, ``[metadata] obstacle_height_d``, ``[run] strikes``
        (a height scan calls this once per height).
    simulate : dict, optional
        Other ``[simulate]`` keys to override (``tau_inf_s``, ``p_break``, ``clock_offset_s``...).

    Returns
    -------
    VirtualBenchResult
        ``truth`` holds this session's :class:`StrikeTruth` list (also appended to
        ``virtual_truth.csv`` with the run's strike numbers).
    """
    from hopperlab.acquisition.config import load_bench_config

    if not hasattr(config, "simulate"):
        config = load_bench_config(config)
    over = {"simulate": dict(simulate or {})}
    if seed is not None:
        over["simulate"]["seed"] = int(seed)
    if obstacle_height_d is not None:
        over["geometry"] = {"obstacle_height_d": float(obstacle_height_d)}
    if strikes is not None:
        over["run"] = {"strikes": int(strikes)}
    config = config.with_overrides(**over)
    config = simulated(config)
    out_dir = Path(out_dir)
    done = read_rows(out_dir / "hammer.csv") if resume else []
    first = max((int(r["strike"]) for r in done), default=-1) + 1
    session = len({r["session"] for r in read_rows(out_dir / "clock.csv")}) if resume else 0
    model = HopperModel.from_config(config, session=session, pan_mass_g=_last_pan_mass(out_dir) if resume else 0.0)
    bench = VirtualBench(config, model, faults=config.faults if faults is None else faults, first_strike=first)
    try:
        run_bench(config, out_dir, bench, resume=resume, progress=progress, kind="virtual-bench", echo=echo)
    finally:
        bench.close()
        truth = model.ground_truth()
        if out_dir.is_dir() and truth:  # no strike: the run was refused, or stopped first; nothing to add
            append_truth(out_dir, truth, session)
    return VirtualBenchResult(out_dir, truth, model, bench.faults_fired)
