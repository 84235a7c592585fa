"""The bench runner: strike schedule, pre-strike balance reads, refills, audio, crash safety.

The procedure (:func:`run_bench`) knows the devices only by what they do (fire, read,
record), so the same code drives the real bench and the virtual one
(:func:`run_virtual_bench`). Everything leaves as rows appended and flushed when they
happen (DESIGN §3):

- ``hammer.csv``: one row per strike that was fired (``strike`` is the run's numbering,
  kept across ``--resume``; ``seq`` is the board's counter, which restarts when the
  board resets).
- ``balance.csv``: one row per balance read; ``strike`` is the strike the read precedes,
  ``purpose`` is ``pre-strike``, ``resume`` (first read after a restart), ``refill`` (after
  the operator refilled the column and emptied the pan) or ``final``.
- ``clock.csv``: (host monotonic time, audio stream time, audio frame) at least every
  second; frames count from the first frame of the first audio segment, across sessions.
- ``audio/``: WAV segments; ``log.txt``: what happened, faults included; ``run.json``.

The devices come from a :class:`~hopperlab.acquisition.bench_devices.BenchDevices`; the run
directory's life (no overwrite, resume, ``status`` in ``run.json``, ``log.txt``, Ctrl-C and
SIGTERM) is the session engine's (:mod:`hopperlab.acquisition.session`), shared with the
imaging rig. A session that dies (``kill -9``) leaves every completed row; ``resume=True``
continues at the next strike. A strike whose FIRE was sent but whose reply was never recorded is
written on resume with status ``interrupted`` (it may or may not have hit the hopper;
``analyze`` decides from the audio). Ctrl-C or SIGTERM during a strike writes that row at
once, before the session ends: with the board's ``seq`` and on-time when its ``OK FIRE`` had
been read (the pulse went out), with the host's send time otherwise.
"""

import itertools
import threading
import time
from pathlib import Path

from hopperlab.acquisition.bench_devices import BenchDevices
from hopperlab.acquisition.session import Session
from hopperlab.errors import ConfigError, DeviceError
from hopperlab.rundir.benchlogs import BALANCE_COLUMNS, CLOCK_COLUMNS, HAMMER_COLUMNS, read_rows

__all__ = [
    "IDENTITY_KEYS",
    "run_bench",
]

#: The ``bench.toml`` keys that make a run what it is (None: the whole section). ``--resume`` with
#: any of them changed is refused, naming it: the strikes of one run must be alike. Ports may change
#: (a re-plugged adapter gets another name), and so may ``[run] strikes`` (a run may be extended),
#: the retries, the refill rule and the notes. A virtual run adds its hopper model (``[simulate]``
#: but its seed, faults and operator delay).
IDENTITY_KEYS = {
    "geometry": None,
    "grain": None,
    "run": ("strike_period_s", "pulse_ms"),
    "balance": ("protocol", "resolution_g", "read_lead_s"),
    "microphone": ("device", "samplerate", "channels"),
    "metadata": ("rod_material", "clamping"),
}
_VIRTUAL_FREE_KEYS = ("seed", "faults", "operator_delay_s")


class _Clock:
    """Host time -> audio time, from the microphone's latest (host, frame) pair."""

    def __init__(self, samplerate):
        self.samplerate = samplerate
        self.ref = None  # (host_time, frame) latest pair

    def update(self, host_time, frame):
        self.ref = (host_time, frame)

    def audio_time(self, host_time):
        if self.ref is None:
            return None
        h, f = self.ref
        return (f + (host_time - h) * self.samplerate) / self.samplerate


def _sleep_until(t):
    while True:
        dt = t - time.monotonic()
        if dt <= 0:
            return
        time.sleep(min(dt, 0.05))


class _BenchSession(Session):
    """The bench procedure over the session engine: strikes, pre-strike reads, refills, audio."""

    meta_file = "run.json"
    holds = ("run.json", "hammer.csv")
    subdirs = ("audio",)
    label = "run"
    unit = ("strike", "strikes")

    def __init__(self, config, run_dir, devices, *, kind, resume, progress, echo):
        self.c = config
        self.devices = devices
        self.hammer = None
        self.balance = None
        self.mic = None
        self._clock_lock = threading.Lock()
        super().__init__(run_dir, kind, resume=resume, progress=progress, echo=echo)

    # -- run directory -----------------------------------------------------------------
    def read_meta(self):
        from hopperlab.rundir.meta import read_run_json

        return read_run_json(self.dir)

    def write_meta(self):
        from hopperlab.rundir.meta import write_run_json

        write_run_json(self.dir, self.meta)

    def new_meta(self):
        from hopperlab.rundir.meta import audio_source, new_run_meta

        c = self.c
        meta = new_run_meta(self.kind, c.geometry, c.grain, config=c.as_dict(),
                            bench={"rod_material": c.metadata["rod_material"], "clamping": c.metadata["clamping"],
                                   "operator": c.metadata["operator"], "notes": c.metadata["notes"],
                                   "grain_mass_g": c.grain_mass_g},
                            sessions=0, status="running", strikes_planned=c.run["strikes"])
        meta["audio_source"] = audio_source(meta)
        return meta

    def check_resume(self, meta):
        meta["strikes_planned"] = self.c.run["strikes"]

    #: What a start writes before its first strike or reading (besides ``log.txt``, which is kept).
    _START_FILES = ("run.json", "hammer.csv", "balance.csv", "clock.csv", "virtual_truth.csv")

    def replace_empty_start(self):
        """A start that ended (``stopped``, ``interrupted``) with no strike and no balance reading
        recorded leaves a directory a new start may use: its files go (its audio holds no strike),
        ``log.txt`` keeps its story. A run still ``running`` (perhaps alive) is never touched."""
        from hopperlab.errors import InputError
        from hopperlab.rundir.benchlogs import segment_paths

        try:
            meta = self.read_meta()
            if read_rows(self.dir / "hammer.csv") or read_rows(self.dir / "balance.csv"):
                return None
        except InputError:
            return None
        status = meta.get("status")
        if status not in ("stopped", "interrupted"):
            return None
        for name in self._START_FILES:
            (self.dir / name).unlink(missing_ok=True)
        for wav in segment_paths(self.dir / "audio"):
            wav.unlink()
        why = f": {meta['stop_reason']}" if meta.get("stop_reason") else ""
        return (f"the previous start recorded no strike and no reading ({status}{why}); "
                "its files were removed and this start replaces it")

    def plan(self):
        hammer_rows = read_rows(self.dir / "hammer.csv")
        done = {int(r["strike"]) for r in hammer_rows}
        self.next_strike = max(done) + 1 if done else 0
        n = self.c.run["strikes"]
        if self.resume and not (self.meta.get("status") == "complete" and self.next_strike >= n):
            # (a complete run with nothing left of the plan is refused by the engine)
            self._check_identity()
            if self.next_strike > n:
                raise ConfigError(f"{self.dir}: [run] strikes = {n} in {self.c.source}, but {self.next_strike} "
                                  "strikes are already recorded; resume with at least that many")
        self.interrupted_fire = self._unrecorded_fire(self.next_strike) if self.resume else None
        balance_rows = read_rows(self.dir / "balance.csv")
        self._init_refill_state(balance_rows)
        # readings and failed readings: [in the run, this session]; failures in a row at the end
        failed = [r["status"] == "failed" for r in balance_rows]
        self.reads, self.failed = [len(failed), 0], [sum(failed), 0]
        self.failed_in_row = sum(1 for _ in itertools.takewhile(bool, reversed(failed)))
        self.strikes_on_disk = len(hammer_rows)
        return self.next_strike, self.c.run["strikes"]

    def _check_identity(self):
        """Refuse (ConfigError, one line) a resume whose config changes an :data:`IDENTITY_KEYS` value."""
        old, new = self.meta.get("config") or {}, self.c.as_dict()
        keys = dict(IDENTITY_KEYS)
        if self.kind.startswith("virtual-"):
            keys["simulate"] = tuple(k for k in new["simulate"] if k not in _VIRTUAL_FREE_KEYS)
        diffs = []
        for section, names in keys.items():
            was, now = old.get(section), new.get(section) or {}
            if not isinstance(was, dict):
                continue  # a run written before this section existed
            for key in sorted(set(was) | set(now)) if names is None else names:
                if key in was and was.get(key) != now.get(key):
                    diffs.append(f"[{section}] {key} was {was.get(key)!r}, now {now.get(key)!r}")
        if diffs:
            more = f" (and {len(diffs) - 1} more)" if len(diffs) > 1 else ""
            raise ConfigError(f"{self.dir}: {self.c.source} changes the run: {diffs[0]}{more}; resume with the "
                              "run's own config, or start a new run with another --out")

    def open_files(self):
        self.hammer_csv = self.table("hammer.csv", HAMMER_COLUMNS)
        self.balance_csv = self.table("balance.csv", BALANCE_COLUMNS)
        self.clock_csv = self.table("clock.csv", CLOCK_COLUMNS)

    def _unrecorded_fire(self, strike):
        """The host time of a FIRE for ``strike`` that was sent but never got a row, else None."""
        found = None
        path = self.dir / "log.txt"
        if path.exists():
            with open(path, encoding="utf-8", errors="replace") as fh:
                for line in fh:
                    if f"FIRE-SENT strike={strike} " in line:
                        found = float(line.split(" t=", 1)[1].split()[0])
                    elif f"FIRE-FAILED strike={strike} " in line:
                        found = None  # the session stopped knowing the pulse never went out
        return found

    def _previous_audio_time(self, host_time):
        """Audio time of a host time of the previous session, from its last clock.csv row."""
        rows = [r for r in read_rows(self.dir / "clock.csv") if r["session"] == str(self.session - 1)]
        if not rows:
            return None
        h, f = float(rows[-1]["host_time_s"]), int(rows[-1]["frame"])
        return (f + (host_time - h) * self.c.microphone["samplerate"]) / self.c.microphone["samplerate"]

    def _init_refill_state(self, balance_rows):
        self.fill_reading = None  # balance mass when the column was last full
        self.last_refill_strike = 0
        for r in balance_rows:
            if r["mass_g"] == "":
                continue
            if r["purpose"] == "refill" or self.fill_reading is None:
                self.fill_reading = float(r["mass_g"])
                if r["purpose"] == "refill":
                    self.last_refill_strike = int(r["strike"])

    # -- clock and audio ---------------------------------------------------------------
    def _start_audio(self):
        from hopperlab.rundir.meta import NO_MICROPHONE, VIRTUAL_MICROPHONE

        self.clock = _Clock(self.c.microphone["samplerate"])
        if self.c.microphone["device"] == NO_MICROPHONE:
            self.log("audio: none ([microphone] device = \"none\"): a balance-only run, no τ will be measured")
            return
        if self.c.microphone["device"] == VIRTUAL_MICROPHONE:
            self.log("audio: virtual ([microphone] device = \"virtual\"): the sound is synthesized around the real "
                     "strikes by the [simulate] hopper model; its τ are not measurements")
        self.mic = self.devices.open_microphone(self.dir / "audio", self.session > 0, self._on_clock,
                                                session=self.session)
        first = int(self.mic.start_frame)
        self.meta.setdefault("audio_sessions", []).append(
            {"session": self.session, "first_frame": first, "first_segment": len(self.mic.segments)})
        self.write_meta()
        self.log(f"audio: recording from frame {first} (segment {len(self.mic.segments)})")
        deadline = time.monotonic() + 5.0
        while self.clock.ref is None:
            pair = self.mic.clock_pair()
            if pair is not None:
                self._on_clock(*pair)
                break
            if time.monotonic() > deadline:
                raise DeviceError("microphone: no audio frames within 5 s")
            time.sleep(0.005)

    def _on_clock(self, host, stream, frame):
        """The microphone's (host, stream time, frame) triple: mapping updated, clock.csv row."""
        with self._clock_lock:
            self.clock.update(host, frame)
            self.clock_csv.write({"host_time_s": host, "stream_time_s": stream, "frame": frame,
                                  "session": self.session})

    # -- devices with retry ------------------------------------------------------------
    def _open(self, which):
        """Open a device, waiting (with back-off) up to reopen_timeout_s for its port."""
        r = self.c.retry
        deadline = time.monotonic() + r["reopen_timeout_s"]
        delay = r["backoff_s"]
        while True:
            try:
                dev = self.devices.open_hammer() if which == "hammer" else self.devices.open_balance()
                setattr(self, which, dev)
                return dev
            except (DeviceError, OSError) as exc:
                if time.monotonic() + delay > deadline:
                    raise DeviceError(f"{which}: cannot open its port ({exc}); gave up after "
                                      f"{r['reopen_timeout_s']:g} s") from None
                self.log(f"{which}: open failed ({exc}); retrying in {delay:.2f} s")
                time.sleep(delay)
                delay = min(delay * 2, r["backoff_max_s"])

    def _close(self, which):
        dev = getattr(self, which)
        setattr(self, which, None)
        if dev is not None:
            try:
                dev.__exit__(None, None, None)
            except (DeviceError, OSError) as exc:
                self.log(f"{which}: error while closing ({exc})")

    # -- balance -----------------------------------------------------------------------
    def read_balance(self, purpose, strike, deadline=None):
        """One balance read, its row written; returns the Reading or None.

        A stable reading within ``stable_timeout_s``; else the last unstable one, marked so.
        Silence and garbage are retried with back-off; with a ``deadline`` (the strike's time,
        monotonic s) every attempt ends by it, so a dead balance never holds a strike back.
        The row then says ``failed``. A port that vanished and does not come back stops the
        run, and so does a balance that keeps failing (:meth:`_count_reading`).
        """
        from hopperlab.acquisition.balance import BalanceDisconnected, BalanceError, BalanceTimeout

        r = self.c.retry
        stable_timeout = self.c.balance["stable_timeout_s"]
        delay = r["backoff_s"]
        problems = []
        reading, status = None, "ok"
        for attempt in range(r["attempts"]):
            timeout = stable_timeout if deadline is None else min(stable_timeout, deadline - time.monotonic())
            if timeout <= 0:
                problems.append("no time left before the strike")
                break
            try:
                if self.balance is None:
                    self._open("balance")
                reading = self.balance.read_stable(timeout)
                break
            except BalanceTimeout as exc:
                if exc.last is not None:
                    reading, status = exc.last, "unstable"
                    problems.append(f"no stable reading within {timeout:g} s")
                    break
                problems.append("no answer")
                self.log(f"balance: {purpose} read for strike {strike}: {exc}; attempt {attempt + 1}")
            except BalanceDisconnected as exc:
                self._close("balance")
                raise DeviceError(f"balance: port gone and not back ({exc}); the run is saved, "
                                  "continue it with --resume") from None
            except BalanceError as exc:  # garbage, overload
                problems.append(type(exc).__name__.replace("Balance", "").lower())
                self.log(f"balance: {purpose} read for strike {strike}: {exc}; attempt {attempt + 1}")
            except (DeviceError, OSError) as exc:
                problems.append(f"port ({exc})")
                self._close("balance")
                self.log(f"balance: port problem ({exc}); will reopen")
            if deadline is not None and time.monotonic() + delay > deadline:
                break
            time.sleep(delay)
            delay = min(delay * 2, r["backoff_max_s"])
        if reading is None:
            status = "failed"
        elif problems and status == "ok":
            status = "retried"
        host = reading.host_time if reading is not None else time.monotonic()
        row = {"host_time_s": host, "audio_time_s": self.clock.audio_time(host), "purpose": purpose,
               "strike": strike, "status": status, "session": self.session,
               "note": "; ".join(problems)[:300] or None}
        if reading is not None:
            row.update(mass_g=reading.mass_g, stable=bool(reading.stable), raw=reading.raw, unit=reading.unit)
            if self.fill_reading is None:  # the column is full at the start of a run
                self.fill_reading = reading.mass_g
        self.balance_csv.write(row)
        if status != "ok":
            self.log(f"balance: {purpose} read for strike {strike}: {status}"
                     + (f" ({reading.mass_g} g)" if reading is not None else ""))
        self._count_reading(status == "failed")
        return reading

    def _count_reading(self, failed):
        """Count a reading; stop the run (DeviceError) when the balance keeps failing: more than
        ``[balance] max_failed_in_row`` in a row, or more than ``max_failed_share`` of this
        session's readings (judged from :data:`~hopperlab.acquisition.config.FAILED_SHARE_MIN_READS` on)."""
        from hopperlab.acquisition.config import FAILED_SHARE_MIN_READS

        self.reads = [n + 1 for n in self.reads]
        if failed:
            self.failed = [n + 1 for n in self.failed]
            self.failed_in_row += 1
        else:
            self.failed_in_row = 0
        b = self.c.balance
        why = None
        if b["max_failed_in_row"] and self.failed_in_row >= b["max_failed_in_row"]:
            why = f"{self.failed_in_row} readings in a row failed ([balance] max_failed_in_row = {b['max_failed_in_row']})"
        elif failed and self.reads[1] >= FAILED_SHARE_MIN_READS and self.failed[1] > b["max_failed_share"] * self.reads[1]:
            why = (f"{self.failed[1]} of this session's {self.reads[1]} readings failed ([balance] max_failed_share = "
                   f"{b['max_failed_share']:g})")
        if why:
            raise DeviceError(f"balance: {why}: no answer or garbage, check its cable and settings; "
                              "the run is saved, continue it with --resume")

    def summary(self):
        fired = len(read_rows(self.dir / "hammer.csv")) - self.strikes_on_disk
        return (f"summary: {fired} strike(s) this session; balance readings failed: {self.failed[1]} of "
                f"{self.reads[1]} this session, {self.failed[0]} of {self.reads[0]} in the run")

    # -- hammer ------------------------------------------------------------------------
    def fire(self, strike):
        """Fire one strike with retries; returns the row written to hammer.csv.

        A refused pulse (COOLDOWN, BUSY, ERR SYNTAX, line noise) is retried after the wait the
        board asks for or a back-off; a lost reply is retried only when the board says it did
        not fire (STATUS); when it did, the strike is written as ``unconfirmed`` with the
        host's send time. A port that vanished is reopened by the driver; if it does not come
        back the run stops.
        """
        from hopperlab.acquisition.hammer import (HammerBusy, HammerCooldown, HammerDisconnected,
                                                  HammerRangeError, HammerTimeout)

        r = self.c.retry
        pulse = self.c.run["pulse_ms"]
        delay = r["backoff_s"]
        problems = []
        for attempt in range(1, r["attempts"] + 1):
            sent = None
            try:
                if self.hammer is None:
                    self._open("hammer")
                sent = time.monotonic()
                self.log(f"FIRE-SENT strike={strike} pulse_ms={pulse}", host_time=sent, echo=False)
                s = self.hammer.fire(pulse)
            except KeyboardInterrupt:  # Ctrl-C or SIGTERM while the strike is in flight: write it first
                if sent is not None:
                    self._write_interrupted(strike, sent, attempt, problems)
                raise
            except HammerRangeError as exc:
                raise DeviceError(f"hammer refused the pulse width: {exc}") from None
            except HammerCooldown as exc:
                problems.append("cooldown")
                wait = delay if exc.ms_left is None else exc.ms_left / 1000.0 + 0.005
                self.log(f"hammer: COOLDOWN on strike {strike}; waiting {wait:.3f} s")
                time.sleep(wait)
                continue
            except HammerBusy:
                problems.append("busy")
                self.log(f"hammer: BUSY on strike {strike}; waiting")
                time.sleep(max(pulse / 1000.0, delay))
                continue
            except HammerTimeout as exc:
                problems.append("no reply")
                self.log(f"hammer: {exc}; attempt {attempt}")
                if exc.fired:
                    host = exc.host_sent if exc.host_sent is not None else sent
                    return self._write_strike(strike, exc.seq, host, None, None, None, "unconfirmed",
                                              attempt, problems + ["board counted the pulse (STATUS)"])
            except HammerDisconnected as exc:
                problems.append("port lost")
                self.log(f"hammer: {exc}")
                if not exc.reconnected:
                    if exc.host_sent is not None:  # the FIRE went out: the strike may have rung, keep it
                        self._write_interrupted(strike, exc.host_sent, attempt, problems, cause="port lost")
                    self._close("hammer")
                    raise DeviceError(f"hammer: port gone and not back ({exc}); the run is saved, "
                                      "continue it with --resume") from None
                problems.append("pulse outcome unknown when the port vanished")
            except (DeviceError, OSError) as exc:  # ERR SYNTAX, line noise, board reset
                problems.append(type(exc).__name__)
                self.log(f"hammer: {exc}; attempt {attempt}")
            else:
                status = "ok" if not problems else "retried"
                return self._write_strike(strike, s.seq, s.host_on, s.host_off, s.board_on_us, s.board_off_us,
                                          status, attempt, problems)
            time.sleep(delay)
            delay = min(delay * 2, r["backoff_max_s"])
        self.log(f"FIRE-FAILED strike={strike} ", echo=False)
        raise DeviceError(f"hammer: strike {strike} failed after {r['attempts']} attempts "
                          f"({', '.join(problems)}); the run is saved, continue it with --resume")

    def _write_interrupted(self, strike, sent, attempt, problems, cause="interrupted"):
        """The row of a strike whose :meth:`fire` was cut short (``cause``: Ctrl-C or SIGTERM, or the
        port lost for good): acknowledged (OK FIRE read, the pulse went out) or not (it may or may
        not have; ``bench analyze`` decides from the audio)."""
        flight = getattr(self.hammer, "in_flight", None)
        if flight is not None:
            seq, on_us, host_on = flight
            why = f"{cause} after OK FIRE, before DONE: the pulse went out"
        else:
            seq, on_us, host_on = None, None, sent
            why = f"{cause} after FIRE was sent, before its reply: the pulse may not have gone out"
        self._write_strike(strike, seq, host_on, None, on_us, None, "interrupted", attempt, problems + [why])

    def _write_strike(self, strike, seq, host_on, host_off, on_us, off_us, status, attempts, problems):
        row = {"seq": seq, "host_time_s": host_on, "audio_time_s": self.clock.audio_time(host_on),
               "pulse_ms": self.c.run["pulse_ms"], "board_on_us": on_us, "board_off_us": off_us,
               "status": status, "strike": strike, "host_off_s": host_off, "session": self.session,
               "attempts": attempts, "note": "; ".join(problems)[:300] or None}
        self.hammer_csv.write(row)
        self.devices.strike_fired(row)
        if status != "ok":
            self.log(f"hammer: strike {strike} {status} after {attempts} attempt(s)")
        return row

    # -- refill ------------------------------------------------------------------------
    def _refill_due(self, strike, reading):
        rf = self.c.refill
        if rf["every_strikes"] and strike - self.last_refill_strike >= rf["every_strikes"]:
            return f"{strike - self.last_refill_strike} strikes since the last refill"
        if rf["refill_below_g"] and reading is not None and self.fill_reading is not None:
            column = rf["column_mass_g"] - (reading.mass_g - self.fill_reading)
            if column < rf["refill_below_g"]:
                return f"column down to {column:.1f} g (< {rf['refill_below_g']:g} g)"
        return None

    def _refill(self, strike, why):
        self.log(f"refill: pausing before strike {strike}: {why}")
        self.devices.operator(f"REFILL before strike {strike} ({why}): refill the hopper and empty the balance pan.")
        reading = self.read_balance("refill", strike)
        if reading is not None:
            self.fill_reading = reading.mass_g
        self.last_refill_strike = strike
        self.log(f"refill: resumed (balance {reading.mass_g if reading else 'unread'} g)")

    # -- procedure ---------------------------------------------------------------------
    def open_devices(self):
        self._start_audio()
        self._open("hammer")
        self._open("balance")

    def procedure(self, bar):
        rc = self.c.run
        n = rc["strikes"]
        period = rc["strike_period_s"]
        lead = self.c.balance["read_lead_s"]
        if self.interrupted_fire is not None:
            strike = self.next_strike
            self.hammer_csv.write({"host_time_s": self.interrupted_fire,
                                   "audio_time_s": self._previous_audio_time(self.interrupted_fire),
                                   "pulse_ms": rc["pulse_ms"], "status": "interrupted",
                                   "strike": strike, "session": self.session - 1,
                                   "note": "FIRE sent before the previous session died; reply never recorded"})
            self.log(f"resume: strike {strike} was being fired when the last session died; "
                     "recorded as interrupted")
            self.next_strike += 1
            bar.update(1)
        if self.session > 0 and self.next_strike < n:
            self.read_balance("resume", self.next_strike)
        t_strike = time.monotonic() + max(rc["first_strike_delay_s"], lead)
        for strike in range(self.next_strike, n):
            _sleep_until(t_strike - lead)
            # the reading gives up at the strike's time: a dead balance must not push strikes late
            reading = self.read_balance("pre-strike", strike, deadline=t_strike)
            why = self._refill_due(strike, reading)
            if why:
                self._refill(strike, why)
                t_strike = time.monotonic() + max(rc["first_strike_delay_s"], lead)
                _sleep_until(t_strike)
            else:
                _sleep_until(t_strike)
            row = self.fire(strike)
            bar.update(1)
            if self.mic is not None:
                self.mic.check()  # a failed recording stops the run (MicrophoneError)
            t_strike = max(row["host_time_s"] + period, time.monotonic() + lead)
        if not any(r["purpose"] == "final" for r in read_rows(self.dir / "balance.csv")):
            _sleep_until(time.monotonic() + rc["final_read_delay_s"])
            self.read_balance("final", n)
            _sleep_until(time.monotonic() + rc["audio_tail_s"])

    def close_devices(self, status):
        for which in ("hammer", "balance"):
            self._close(which)
        if self.mic is not None:
            try:
                self.mic.stop()
            except (DeviceError, OSError) as exc:
                self.log(f"microphone: {exc}")
        self.devices.close()


def run_bench(config, out_dir, devices=None, *, resume=False, progress=False, kind="bench", echo=None):
    """Acquire a run: N strikes with pre-strike balance reads, audio all along.

    Parameters
    ----------
    config : BenchConfig
    out_dir : path-like
        The run directory (created; must not hold a run unless ``resume``).
    devices : BenchDevices, optional
        How to open the devices (default: the real drivers on the configured ports).
    resume : bool
        Continue the run in ``out_dir`` at its next strike.
    progress : bool
        Progress on stderr (:func:`hopperlab.progress.progress`).
    kind : {"bench", "virtual-bench"}
    echo : callable, optional
        Also receives every log message (e.g. print to stderr).

    Returns
    -------
    pathlib.Path
        The run directory.

    Raises
    ------
    DeviceError
        An unrecoverable device fault; everything recorded so far is saved.
    InputError, ConfigError
        ``out_dir`` holds a run and ``resume`` is false; nothing to resume; the run is
        complete; it is of another ``kind`` (:class:`~hopperlab.acquisition.session.Session`).
    """
    devices = BenchDevices(config) if devices is None else devices
    _BenchSession(config, out_dir, devices, kind=kind, resume=resume, progress=progress, echo=echo).run()
    return Path(out_dir)
