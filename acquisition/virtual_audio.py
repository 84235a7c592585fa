"""The sound of the virtual hopper on a virtual microphone: the virtual bench's, and the lab's
``[microphone] device = "virtual"`` (real hammer and balance on their serial ports).

:class:`VirtualAudio` joins a :class:`~hopperlab.acquisition.virtual_hopper.HopperModel` to a
:class:`~hopperlab.acquisition.virtual.microphone.VirtualMicrophone`: the microphone renders the
model's sound (:meth:`HopperModel.audio_source`, i.e. :class:`hopperlab.audio.synth.Scene`) with
frame 0 at the stream's start. On the virtual bench the virtual hammer tells the model of each
strike; with real serial devices the runner does (:meth:`VirtualAudio.on_strike`, from the
``hammer.csv`` row it has just written: the real strike's host timestamp), the model draws that
strike's release and flow from its seed, and the microphone, :data:`STRIKE_LATENCY_S` behind real
time, still renders the strike's ring and flow from the row's host time on. The model's truth
goes to ``virtual_truth.csv`` when the session ends (:meth:`VirtualAudio.close`), its masses left
empty: the grains were weighed by the real balance, the model decided only the sound.
"""

from hopperlab.acquisition.hammer import PULSE_MAX_MS

__all__ = ["STRIKE_LATENCY_S", "BENCH_LATENCY_S", "VirtualAudio"]

#: Input latency of the virtual microphone beside real serial devices [s]: a strike's row is
#: written once the hammer's DONE is back (the pulse, at most ``PULSE_MAX_MS``, plus the serial
#: round trip), so the block holding the strike's first frame must be rendered later than that.
STRIKE_LATENCY_S = PULSE_MAX_MS / 1000.0 + 0.15

#: Input latency of the virtual bench's microphone [s]. The virtual hammer tells the model of a
#: strike from its own thread, a moment after the pulse's host time; a block rendered before that
#: call holds no ring, and with the virtual bench's 8 ms ring decay and 32 ms blocks the ring is
#: then gone (a loaded CI machine once heard a strike as nothing this way). This much buffering
#: leaves the hammer thread that long to be scheduled; a sound card's input buffer holds as much.
#: A strike told later still is placed at the end of what was rendered (:meth:`HopperModel.on_fire`),
#: so the sound and the truth agree. The blocks still buffered when the recorder stops are delivered
#: then (none is lost).
BENCH_LATENCY_S = 0.1


class VirtualAudio:
    """A hopper model's sound on a virtual microphone, for one session of a run.

    Parameters
    ----------
    model : HopperModel
    samplerate, channels, blocksize : int
        The stream format (``[microphone]``).
    latency_s : float
        The microphone's input latency [s] (:data:`STRIKE_LATENCY_S` when the runner reports the
        strikes; :data:`BENCH_LATENCY_S` when the virtual hammer does, at the pulse).
    run_dir : path-like, optional
        Where :meth:`close` appends the model's truth (None: nowhere).
    session : int
        The run's session, for the truth rows.
    """

    def __init__(self, model, samplerate, channels, blocksize, *, latency_s=0.0, run_dir=None, session=0):
        from hopperlab.acquisition.virtual.microphone import VirtualMicrophone

        self.model = model
        self.run_dir = run_dir
        self.session = int(session)
        self.strikes = 0
        self.microphone = VirtualMicrophone(self._render, samplerate, channels, blocksize, latency_s=latency_s)
        self._closed = False

    @classmethod
    def from_config(cls, config, *, run_dir=None, session=0, latency_s=STRIKE_LATENCY_S):
        """The ``[microphone] device = "virtual"`` of a bench config: its ``[simulate]`` hopper model
        (seeded ``[simulate] seed`` × 1000 + ``session``) at the ``[microphone]`` rate and channels."""
        from hopperlab.acquisition.virtual_hopper import HopperModel

        c = config.microphone
        return cls(HopperModel.from_config(config, session=session), c["samplerate"], c["channels"],
                   c["blocksize"], latency_s=latency_s, run_dir=run_dir, session=session)

    def _render(self, frame0, n):
        if frame0 == 0:  # the stream has started: its frame 0 is at host time t0
            self.model.set_audio_origin(self.microphone.t0)
        return self.model.audio_source(frame0, n)

    def on_strike(self, row):
        """A strike the runner has written to ``hammer.csv``: the model gets it at the row's host time.

        A row ``interrupted`` before the board acknowledged (no ``seq``: the pulse may not have gone
        out) gets no sound; every other row's pulse went out.
        """
        if row.get("status") == "interrupted" and row.get("seq") is None:
            return
        self.model.on_fire(-1 if row.get("seq") is None else int(row["seq"]), int(row["pulse_ms"]),
                           float(row["host_time_s"]))
        self.strikes += 1

    def close(self):
        """End the session: the model's truth up to now appended to ``virtual_truth.csv`` (idempotent)."""
        from hopperlab.rundir.benchlogs import append_truth

        if self._closed or self.run_dir is None:
            return
        self._closed = True
        append_truth(self.run_dir, self.model.ground_truth(), self.session, masses=False)
