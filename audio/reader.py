"""Reading recordings block by block: one or several files played back to back as one stream.

Anything libsndfile reads is accepted (WAV, FLAC, OGG, AIFF...). 16-bit PCM is read as
``int16`` (the native samples: the cheapest read, and exact integer filtering downstream),
every other encoding as ``float32`` in full-scale units (±1.0).

A WAV whose header was never finalised (a recorder killed mid-run leaves the ``data``
chunk size at 0, or at a stale value with samples after it) is read by a small RIFF reader
here, up to its last complete frame; libsndfile would see zero frames.
"""

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hopperlab.errors import InputError

__all__ = ["SegmentInfo", "probe", "probe_all", "holds_no_frames", "stream_dtype", "full_scale", "to_mono",
           "segment_blocks", "read_window", "check_channel", "check_sample_rate"]

# WAVE format tags understood by the raw reader.
_PCM, _FLOAT, _EXTENSIBLE = 1, 3, 0xFFFE


@dataclass(frozen=True)
class SegmentInfo:
    """What one file holds.

    Attributes
    ----------
    path : Path
    sample_rate : int
        Frames per second [Hz].
    channels : int
    frames : int
        Complete frames readable.
    subtype : str
        libsndfile subtype (``PCM_16``, ``FLOAT``...).
    raw : tuple or None
        ``(data_offset, numpy dtype, bytes_per_sample)`` when the file is read by the RIFF
        reader (unfinalised WAV header), else None.
    declared_frames : int or None
        The frames a WAV header promises when the file holds fewer (cut short, e.g. by a copy
        that stopped): the frames present are read, and the caller says so.
    """

    path: Path
    sample_rate: int
    channels: int
    frames: int
    subtype: str
    raw: tuple = None
    declared_frames: int = None

    @property
    def duration_s(self):
        return self.frames / self.sample_rate


def _riff_layout(path):
    """Parse a RIFF/WAVE header; return None if the file is not a WAV with a data chunk.

    Returns ``(fmt, data_offset, declared_size, size_on_disk, riff_complete)`` where ``fmt``
    is ``(tag, channels, rate, block_align, bits)`` and ``riff_complete`` tells whether the
    RIFF size in the header covers the whole file (a finalised file).
    """
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(12)
        if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"WAVE":
            return None
        riff_complete = struct.unpack("<I", head[4:8])[0] + 8 in (size, size - 1)
        fmt = None
        pos = 12
        while pos + 8 <= size:
            fh.seek(pos)
            cid, csize = struct.unpack("<4sI", fh.read(8))
            if cid == b"fmt ":
                body = fh.read(min(csize, 40))
                if len(body) < 16:
                    return None
                tag, channels, rate, _, block_align, bits = struct.unpack("<HHIIHH", body[:16])
                if tag == _EXTENSIBLE and len(body) >= 26:
                    tag = struct.unpack("<H", body[24:26])[0]
                fmt = (tag, channels, rate, block_align, bits)
            elif cid == b"data":
                return (fmt, pos + 8, csize, size - pos - 8, riff_complete) if fmt else None
            pos += 8 + csize + (csize & 1)
    return None


def _looks_like_chunk(path, offset, remaining):
    """True if the bytes at ``offset`` start a plausible RIFF chunk (id of 4 printable chars)."""
    if remaining < 8:
        return False
    with open(path, "rb") as fh:
        fh.seek(offset)
        cid, csize = struct.unpack("<4sI", fh.read(8))
    return all(32 <= b < 127 for b in cid) and csize <= remaining - 8


def _raw_dtype(tag, bits):
    if tag == _PCM and bits == 16:
        return np.dtype("<i2"), "PCM_16"
    if tag == _PCM and bits == 32:
        return np.dtype("<i4"), "PCM_32"
    if tag == _PCM and bits == 8:
        return np.dtype("u1"), "PCM_U8"
    if tag == _FLOAT and bits == 32:
        return np.dtype("<f4"), "FLOAT"
    if tag == _FLOAT and bits == 64:
        return np.dtype("<f8"), "DOUBLE"
    return None, None


def _unfinalised_wav(path):
    """SegmentInfo for a WAV whose data chunk size does not cover the samples on disk, else None."""
    layout = _riff_layout(path)
    if layout is None:
        return None
    (tag, channels, rate, block_align, bits), offset, declared, on_disk, riff_complete = layout
    if declared == 0xFFFFFFFF or declared >= on_disk:
        return None  # libsndfile reads these (to the end of the file) itself
    tail = offset + declared + (declared & 1)
    if riff_complete or _looks_like_chunk(path, tail, on_disk - declared - (declared & 1)):
        return None  # a finalised file, maybe with chunks after the data
    if on_disk - declared < max(block_align, 1):
        return None  # only a pad byte or a partial frame after the data
    dtype, subtype = _raw_dtype(tag, bits)
    if dtype is None or channels < 1 or block_align != channels * dtype.itemsize or rate <= 0:
        raise InputError(
            f"{path}: WAV header not finalised and its encoding (format {tag}, {bits} bit) "
            "is not one the recovery reader handles (8/16/32-bit PCM, 32/64-bit float)"
        )
    return SegmentInfo(path, rate, channels, on_disk // block_align, subtype, (offset, dtype, dtype.itemsize))


def _declared_frames(path, frames):
    """Frames a WAV header declares if more than ``frames`` are promised, else None."""
    layout = _riff_layout(path)
    if layout is None or layout[0] is None:
        return None
    (_, _, _, block_align, _), _, declared, _, _ = layout
    if declared == 0xFFFFFFFF or block_align <= 0 or declared // block_align <= frames:
        return None
    return declared // block_align


def holds_no_frames(path):
    """True for a file of 0 bytes or a WAV whose data chunk holds no complete frame: what a recorder
    killed as it opened a segment leaves (:func:`probe` refuses both as recordings)."""
    path = Path(path)
    if not path.is_file():
        return False
    if path.stat().st_size == 0:
        return True
    layout = _riff_layout(path)
    if layout is None or layout[0] is None:
        return False
    (_, _, _, block_align, _), _, _, on_disk, _ = layout
    return on_disk < max(block_align, 1)


def probe(path):
    """Describe one recording file; raise InputError if it is not readable audio.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    SegmentInfo
    """
    import soundfile as sf

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a directory, expected an audio file")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: empty file (0 bytes)")
    info = _unfinalised_wav(path)
    if info is None:
        try:
            si = sf.info(str(path))
        except (sf.LibsndfileError, RuntimeError, TypeError) as exc:
            raise InputError(f"{path}: not a readable audio file ({_short(exc)})") from None
        info = SegmentInfo(path, int(si.samplerate), int(si.channels), int(si.frames), si.subtype,
                           declared_frames=_declared_frames(path, int(si.frames)))
    if info.frames <= 0:
        raise InputError(f"{path}: no audio frames (empty or truncated recording)")
    return info


def _short(exc):
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def probe_all(paths):
    """Probe every segment; they must share sample rate and channel count.

    Returns
    -------
    list of SegmentInfo
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    seen = set()
    for p in paths:  # segments play one after the other: one given twice would be heard twice
        key = Path(p).resolve()
        if key in seen:
            raise InputError(f"{p}: given twice; each segment of a recording is given once, in order")
        seen.add(key)
    infos = [probe(p) for p in paths]
    if not infos:
        raise InputError("no recording given")
    first = infos[0]
    for info in infos[1:]:
        if (info.sample_rate, info.channels) != (first.sample_rate, first.channels):
            raise InputError(
                f"{info.path}: {info.sample_rate} Hz, {info.channels} channel(s) does not match "
                f"{first.path} ({first.sample_rate} Hz, {first.channels} channel(s)); "
                "segments of one recording must share both"
            )
    return infos


def stream_dtype(infos):
    """``int16`` if every segment is 16-bit PCM (exact integer arithmetic downstream), else ``float32``."""
    ok = all(i.subtype == "PCM_16" and (i.raw is None or i.raw[1] == np.dtype("<i2")) for i in infos)
    return np.dtype(np.int16) if ok else np.dtype(np.float32)


def full_scale(dtype):
    """Factor from samples of ``dtype`` (as read by :func:`segment_blocks`) to full-scale units."""
    return 1.0 / 32768 if np.dtype(dtype) == np.int16 else 1.0


def to_mono(block, channel):
    """(frames, channels) or (frames,) block -> (frames,) samples of one channel or the channel sum.

    int16 input gives int16 (one channel) or int32 (sum: exact); float32 gives float32.
    For ``"mix"`` divide by the channel count to get the mean.
    """
    if block.ndim == 1:
        return block
    if channel != "mix":
        return block[:, channel]
    # Column sums rather than block.sum(axis=1): reducing a 2-wide axis is slow.
    out = block[:, 0].astype(np.int32 if block.dtype == np.int16 else np.float32)
    for c in range(1, block.shape[1]):
        out += block[:, c]
    return out


def _raw_blocks(info, blocksize, start, stop, dtype):
    offset, raw_dtype, width = info.raw
    frame_bytes = width * info.channels
    with open(info.path, "rb") as fh:
        pos = start
        while pos < stop:
            n = min(blocksize, stop - pos)
            fh.seek(offset + pos * frame_bytes)
            data = fh.read(n * frame_bytes)
            n = len(data) // frame_bytes
            if n == 0:
                return
            block = np.frombuffer(data[: n * frame_bytes], dtype=raw_dtype)
            if dtype != raw_dtype:
                if raw_dtype.kind == "u":
                    block = (block.astype(np.float32) - 128) / 128
                elif raw_dtype.kind == "i":
                    block = block.astype(np.float32) / 2 ** (8 * raw_dtype.itemsize - 1)
                block = block.astype(dtype)
            yield block.reshape(n, info.channels) if info.channels > 1 else block
            pos += n


def segment_blocks(info, dtype, blocksize, start=0, stop=None):
    """Yield blocks of one segment, frames [start, stop), as ``dtype`` (int16 or float32).

    float32 blocks are in full-scale units; int16 blocks are the file's integer samples.
    """
    import soundfile as sf

    dtype = np.dtype(dtype)
    stop = info.frames if stop is None else min(stop, info.frames)
    if info.raw is not None:
        yield from _raw_blocks(info, blocksize, start, stop, dtype)
        return
    try:
        with sf.SoundFile(str(info.path)) as snd:
            if start:
                snd.seek(start)
            pos = start
            while pos < stop:
                block = snd.read(min(blocksize, stop - pos), dtype=dtype.name, always_2d=False)
                if len(block) == 0:
                    return
                yield block
                pos += len(block)
    except (sf.LibsndfileError, RuntimeError) as exc:
        raise InputError(f"{info.path}: read error ({_short(exc)}); the file is corrupt or truncated") from None


def read_window(infos, start_frame, stop_frame, channel="mix", blocksize=1 << 19):
    """Frames [start_frame, stop_frame) of the concatenated segments, float32 full scale, mono
    (the chosen channel, or the mean of all)."""
    out = []
    base = 0
    div = infos[0].channels if channel == "mix" and infos[0].channels > 1 else 1
    for info in infos:
        lo, hi = max(start_frame - base, 0), min(stop_frame - base, info.frames)
        if lo < hi:
            out.extend(to_mono(b, channel) / np.float32(div) for b in segment_blocks(info, np.float32, blocksize, lo, hi))
        base += info.frames
    return np.concatenate(out).astype(np.float32) if out else np.zeros(0, np.float32)


def check_sample_rate(info):
    """Refuse a recording sampled below :data:`hopperlab.audio.envelope.MIN_SAMPLE_RATE_HZ`
    (InputError naming the file)."""
    from hopperlab.audio.envelope import MIN_SAMPLE_RATE_HZ

    if info.sample_rate < MIN_SAMPLE_RATE_HZ:
        raise InputError(f"{info.path}: sampled at {info.sample_rate} Hz; the audio analysis needs at least "
                         f"{MIN_SAMPLE_RATE_HZ} Hz (the lab records at 44100 Hz)")


def check_channel(channel, info):
    """Validate a channel choice against a segment; raise InputError naming the bad value."""
    if channel == "mix":
        return
    if isinstance(channel, bool) or not isinstance(channel, (int, np.integer)):
        raise InputError(f"channel must be an integer or 'mix', got {channel!r}")
    if not 0 <= channel < info.channels:
        raise InputError(
            f"{info.path}: channel {channel} out of range: the file has {info.channels} "
            f"channel(s) (0..{info.channels - 1}) or use 'mix'"
        )
