"""Microphone recorder: PortAudio callback -> queue -> writer thread -> crash-safe WAV segments.

>>> with Microphone(out_dir="run/audio", samplerate=44100) as mic:     # doctest: +SKIP
...     time.sleep(60)
...     mic.clock_pair()
(5123.004, 871.2213, 2646016)

The audio frame counter is the run's master timebase (DESIGN §5): frame ``f`` is at
``audio_time_s = f / samplerate`` counted from the first frame of the first segment,
and the segments are cut on exact frame boundaries so their concatenation is the
recording.  Each segment is a WAV file whose header libsndfile rewrites after every
block (``SFC_SET_UPDATE_HEADER_AUTO``), so a crash or ``kill -9`` leaves every
written block readable; the file is also fsync'ed every ``fsync_s``.

``sounddevice`` is imported only when a real device is opened.  A
:class:`~hopperlab.acquisition.virtual.microphone.VirtualMicrophone` passed as
``device`` drives the very same callback.
"""

import logging
import queue
import re
import threading
import time
from pathlib import Path

from hopperlab.errors import DeviceError
from hopperlab.rundir.benchlogs import segment_path, segment_paths

__all__ = ["Microphone", "MicrophoneError"]

log = logging.getLogger(__name__)

_SFC_SET_UPDATE_HEADER_AUTO = 0x1061  # libsndfile sndfile.h
_SF_TRUE = 1


class MicrophoneError(DeviceError):
    """The audio device cannot be opened, or recording failed (device lost, disk full)."""


class Microphone:
    """Record a sound card (or a virtual microphone) into WAV segments.

    Parameters
    ----------
    device : int, str, VirtualMicrophone or None
        PortAudio device (None: the default input), or a virtual microphone.
    samplerate : int
        Frames per second.
    channels : int
    blocksize : int
        Frames per callback.
    out_dir : path, optional
        Where segments ``{prefix}_0000.wav``, ... are written; None records nothing
        (the clock still runs).
    segment_s : float
        Segment length, seconds of audio (cut on exact frame counts).
    subtype : str
        libsndfile subtype of the WAV data (``PCM_24``, ``PCM_16``, ``FLOAT``).
    resume : bool
        Continue an existing recording in ``out_dir``: frames count on from the
        frames already there, and new segments are numbered after the last one.
    clock_sink : callable(host_time_s, stream_time_s, frame), optional
        Called from the writer thread at least every ``clock_every_s`` seconds
        with a simultaneous (host ``time.monotonic()``, stream time, frame) triple:
        what ``clock.csv`` records.
    fsync_s : float
        Seconds between fsyncs of the open segment.
    """

    def __init__(self, device=None, samplerate=44100, channels=1, blocksize=1024, *, out_dir=None,
                 segment_s=600.0, prefix="audio", subtype="PCM_24", resume=False, clock_sink=None,
                 clock_every_s=1.0, fsync_s=1.0):
        if int(samplerate) <= 0 or int(channels) <= 0 or int(blocksize) <= 0:
            raise MicrophoneError(f"microphone: samplerate, channels and blocksize must be positive, got "
                                  f"{samplerate}, {channels}, {blocksize}")
        if segment_s <= 0:
            raise MicrophoneError(f"microphone: segment_s must be positive, got {segment_s}")
        self.device = device
        self.samplerate = int(samplerate)
        self.channels = int(channels)
        self.blocksize = int(blocksize)
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.segment_frames = max(1, int(round(segment_s * self.samplerate)))
        self.prefix = prefix
        self.subtype = subtype
        self.resume = resume
        self.clock_sink = clock_sink
        self.clock_every_s = float(clock_every_s)
        self.fsync_s = float(fsync_s)

        self.frames = 0  # frames received by the callback (the master timebase)
        self.frames_written = 0
        self.overflows = 0  # callbacks flagged input overflow (frames lost by the driver)
        self.segments = []  # paths written, in order
        self.start_frame = 0
        self._queue = queue.Queue()
        self._lock = threading.Lock()
        self._clock = None
        self._stream = None
        self._writer = None
        self._error = None
        self._file = None
        self._file_frames = 0
        self._segment_index = 0

    # -- lifecycle -------------------------------------------------------------------
    def start(self):
        """Open the output, the stream and the writer thread; returns self."""
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            existing = segment_paths(self.out_dir, self.prefix)
            if existing and not self.resume:
                raise MicrophoneError(f"microphone: {self.out_dir} already holds {existing[0].name}...; "
                                      f"use resume=True to continue that recording")
            if existing:
                # Frames counted as the analysis reads them (hopperlab.audio.reader): a segment a crash
                # left with a stale header holds frames past its count, which libsndfile leaves out.
                from hopperlab.audio.reader import holds_no_frames, probe
                from hopperlab.errors import InputError

                for p in existing:
                    if holds_no_frames(p):  # killed as it opened this segment
                        continue
                    try:
                        info = probe(p)
                    except InputError as exc:
                        raise MicrophoneError(f"microphone: cannot resume: {exc}") from None
                    if info.sample_rate != self.samplerate or info.channels != self.channels:
                        raise MicrophoneError(f"microphone: {p} is {info.sample_rate} Hz x {info.channels}, "
                                              f"cannot resume at {self.samplerate} Hz x {self.channels}")
                    self.start_frame += info.frames
                self._segment_index = int(re.search(r"(\d+)\.wav$", existing[-1].name).group(1)) + 1
                self.segments = list(existing)
        self.frames = self.frames_written = self.start_frame
        self._writer = threading.Thread(target=self._write_loop, name="mic-writer", daemon=True)
        self._writer.start()
        try:
            self._stream = self._open_stream()
            self._stream.start()
        except Exception:
            self._queue.put(None)
            self._writer.join()
            raise
        return self

    def _open_stream(self):
        if hasattr(self.device, "open_stream"):
            return self.device.open_stream(self._callback, samplerate=self.samplerate, channels=self.channels,
                                           blocksize=self.blocksize)
        try:
            import sounddevice
        except (ImportError, OSError) as exc:
            raise MicrophoneError(f"microphone: sounddevice/PortAudio unavailable ({exc}); "
                                  f"install libportaudio2 and the 'mic' extra") from exc
        try:
            return sounddevice.InputStream(device=self.device, samplerate=self.samplerate, channels=self.channels,
                                           blocksize=self.blocksize, dtype="float32", callback=self._callback)
        except Exception as exc:  # PortAudioError, ValueError for a bad device
            raise MicrophoneError(f"microphone: cannot open input device {self.device!r}: {exc}") from exc

    def stop(self):
        """Stop the stream, write what is queued, close the segment; re-raise a writer error."""
        try:
            if self._stream is not None:
                stream, self._stream = self._stream, None
                try:
                    stream.stop()
                finally:
                    stream.close()
        finally:
            if self._writer is not None:
                self._queue.put(None)
                self._writer.join()
                self._writer = None
        self.check()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def check(self):
        """Raise :class:`MicrophoneError` if the writer thread has failed."""
        if self._error is not None:
            raise MicrophoneError(f"microphone: recording failed: {self._error}") from self._error

    # -- the audio callback (PortAudio's thread: no I/O, no locks held long) -------------
    def _callback(self, indata, frames, time_info, status):
        host = time.monotonic()
        frame0 = self.frames
        self.frames = frame0 + frames
        adc, now = time_info.inputBufferAdcTime, time_info.currentTime
        # The frame being captured "now": the block's first frame plus the capture latency.
        lag = round((now - adc) * self.samplerate) if adc > 0 else frames
        with self._lock:
            self._clock = (host, now, frame0 + lag)
        if status:
            self.overflows += 1
        self._queue.put((indata.copy(), bool(status)))

    def clock_pair(self):
        """Latest simultaneous (host_time_s, stream_time_s, frame), or None before the first block."""
        with self._lock:
            return self._clock

    @property
    def audio_time_s(self):
        """Seconds of audio received so far (the run's master clock)."""
        return self.frames / self.samplerate

    # -- writer thread --------------------------------------------------------------------
    def _write_loop(self):
        last_clock = last_sync = time.monotonic()
        try:
            while True:
                try:
                    item = self._queue.get(timeout=0.2)
                except queue.Empty:
                    item = ()
                if item is None:
                    break
                if item:
                    block, overflow = item
                    if overflow:
                        log.warning("microphone: input overflow before frame %d (frames lost by the driver)",
                                    self.frames_written)
                    self._write_block(block)
                now = time.monotonic()
                if self.clock_sink is not None and now - last_clock >= self.clock_every_s:
                    pair = self.clock_pair()
                    if pair is not None:
                        self.clock_sink(*pair)
                        last_clock = now
                if self._file is not None and now - last_sync >= self.fsync_s:
                    self._file.flush()
                    last_sync = now
            if self.clock_sink is not None and self.clock_pair() is not None:
                self.clock_sink(*self.clock_pair())
        except Exception as exc:
            self._error = exc
            log.error("microphone: writer failed: %s", exc)
            while self._queue.get() is not None:  # keep the callback's queue from growing forever
                pass
        finally:
            try:
                self._close_segment()
            except Exception as exc:
                self._error = self._error or exc

    def _write_block(self, block):
        if self.out_dir is None:
            self.frames_written += len(block)
            return
        while len(block):
            if self._file is None:
                self._open_segment()
            n = min(len(block), self.segment_frames - self._file_frames)
            self._file.write(block[:n])
            self._file_frames += n
            self.frames_written += n
            block = block[n:]
            if self._file_frames >= self.segment_frames:
                self._close_segment()

    def _open_segment(self):
        import soundfile

        path = segment_path(self.out_dir, self._segment_index, self.prefix)
        self._segment_index += 1
        f = soundfile.SoundFile(str(path), "w", samplerate=self.samplerate, channels=self.channels,
                                subtype=self.subtype, format="WAV")
        # Rewrite the RIFF/data sizes after every write: the file stays valid if we die.
        from soundfile import _ffi, _snd

        _snd.sf_command(f._file, _SFC_SET_UPDATE_HEADER_AUTO, _ffi.NULL, _SF_TRUE)
        self._file, self._file_frames = f, 0
        self.segments.append(path)

    def _close_segment(self):
        if self._file is not None:
            self._file.flush()
            self._file.close()
            self._file = None
