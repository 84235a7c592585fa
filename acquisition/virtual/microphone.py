"""Virtual microphone: a paced thread that calls the recorder's callback like PortAudio.

``source(frame0, n) -> float32 array (n, channels)`` renders the sound of frames
``frame0 .. frame0+n-1``; it is called block by block, in order, so a seeded source is
deterministic.  Frame ``f`` is sampled at host time ``t0 + f / samplerate``
(:meth:`VirtualMicrophone.host_time_of`), which is what lets the virtual hopper put a
strike's ring at the frame of the hammer's host timestamp.  Blocks are delivered in
real time, each after its last frame was "captured", with the ``(indata, frames,
time_info, status)`` arguments of a sounddevice callback; with ``latency_s`` each block
arrives that much later (a sound card's input latency: the recorder's clock pairs take it
into account from the block's capture time), which gives a source time to hear of an event
that happened during the block (a strike the hammer reports after its pulse). Stopping the
stream still delivers the blocks captured before the stop, so a latency delays the recording and
loses none of it.
"""

import threading
import time
from types import SimpleNamespace

import numpy as np

__all__ = ["VirtualMicrophone", "VirtualCallbackFlags"]


class VirtualCallbackFlags:
    """Stand-in for ``sounddevice.CallbackFlags``: truthy when a flag is set."""

    def __init__(self, input_overflow=False):
        self.input_overflow = input_overflow

    def __bool__(self):
        return bool(self.input_overflow)

    def __repr__(self):
        return f"VirtualCallbackFlags(input_overflow={self.input_overflow})"


class VirtualMicrophone:
    """A deterministic sound source behind the :class:`~hopperlab.acquisition.microphone.Microphone` callback.

    Parameters
    ----------
    source : callable(frame0, n) -> ndarray, shape (n, channels), float32
    samplerate, channels, blocksize : int
        Must match the Microphone's (checked when the stream opens).
    stream_epoch_s : float
        Stream clock at frame 0 (PortAudio's clock is not ``time.monotonic()``).
    latency_s : float
        Input latency [s]: a block is rendered and delivered this long after its last frame was
        sampled (0: at once).
    """

    def __init__(self, source, samplerate=44100, channels=1, blocksize=1024, *, stream_epoch_s=1000.0,
                 latency_s=0.0):
        self.source = source
        self.samplerate = int(samplerate)
        self.channels = int(channels)
        self.blocksize = int(blocksize)
        self.stream_epoch_s = float(stream_epoch_s)
        self.latency_s = float(latency_s)
        self.t0 = None  # host time of frame 0
        self.frames_delivered = 0
        self.frames_dropped = 0
        self._drop_blocks = 0
        self._lock = threading.Lock()

    # -- truth for tests and the hopper model ------------------------------------------
    def host_time_of(self, frame):
        """Host ``time.monotonic()`` at which ``frame`` was sampled."""
        return self.t0 + frame / self.samplerate

    def frame_at(self, host_time):
        """Source frame sampled at ``host_time``."""
        return (host_time - self.t0) * self.samplerate

    def inject_overflow(self, blocks=1):
        """Lose the next ``blocks`` blocks (never delivered) and flag the following one, like PortAudio."""
        with self._lock:
            self._drop_blocks += int(blocks)

    # -- the Microphone's hook -----------------------------------------------------------
    def open_stream(self, callback, *, samplerate, channels, blocksize):
        if (samplerate, channels, blocksize) != (self.samplerate, self.channels, self.blocksize):
            raise ValueError(f"virtual microphone is {self.samplerate} Hz x {self.channels} ch, blocks of "
                             f"{self.blocksize}; the recorder asked for {samplerate} Hz x {channels} ch, "
                             f"blocks of {blocksize}")
        return _VirtualStream(self, callback)


class _VirtualStream:
    """The InputStream-like object: start(), stop(), close(), time."""

    def __init__(self, mic, callback):
        self.mic = mic
        self.callback = callback
        self._stop = threading.Event()
        self._stopped_at = None  # host time the stream was stopped
        self._thread = None
        self.error = None

    @property
    def time(self):
        return self.mic.stream_epoch_s + (time.monotonic() - self.mic.t0)

    @property
    def active(self):
        return self._thread is not None and self._thread.is_alive()

    def start(self):
        self.mic.t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="virtual-mic", daemon=True)
        self._thread.start()

    def stop(self):
        self._halt()
        if self._thread is not None:
            self._thread.join(timeout=10)
        if self.error is not None:
            raise self.error

    def close(self):
        self._halt()

    def _halt(self):
        if self._stopped_at is None:
            self._stopped_at = time.monotonic()
        self._stop.set()

    def _run(self):
        mic, bs, sr = self.mic, self.mic.blocksize, self.mic.samplerate
        k = 0  # source block index
        overflow = False
        try:
            while True:
                captured = mic.t0 + (k + 1) * bs / sr  # host time of the block's last frame
                if self._stop.is_set():
                    # what was captured before the stop is still delivered (the latency delays the
                    # blocks, it does not lose the last ones)
                    if captured > self._stopped_at:
                        break
                else:
                    delay = captured + mic.latency_s - time.monotonic()
                    if delay > 0:
                        self._stop.wait(delay)
                        continue
                block = np.asarray(mic.source(k * bs, bs), dtype=np.float32)
                if block.shape != (bs, mic.channels):
                    raise ValueError(f"virtual microphone source returned shape {block.shape}, "
                                     f"expected {(bs, mic.channels)}")
                with mic._lock:
                    drop = mic._drop_blocks > 0
                    if drop:
                        mic._drop_blocks -= 1
                if drop:
                    mic.frames_dropped += bs
                    overflow = True
                else:
                    adc = mic.stream_epoch_s + k * bs / sr
                    info = SimpleNamespace(inputBufferAdcTime=adc, currentTime=self.time, outputBufferDacTime=0.0)
                    self.callback(block, bs, info, VirtualCallbackFlags(input_overflow=overflow))
                    overflow = False
                    mic.frames_delivered += bs
                k += 1
        except Exception as exc:  # surfaced by stop()
            self.error = exc
