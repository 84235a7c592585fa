"""Microphone recorder driven through its sounddevice callback by the virtual microphone."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import soundfile

from hopperlab.acquisition.microphone import Microphone, MicrophoneError
from hopperlab.acquisition.virtual.microphone import VirtualMicrophone
from hopperlab.rundir.benchlogs import segment_paths

SR = 8000


def tone(f0, n, channels=2):
    """Known truth: a 440 Hz tone on channel 0 and a frame ramp on channel 1."""
    t = np.arange(f0, f0 + n)
    out = np.empty((n, channels), dtype=np.float32)
    out[:, 0] = 0.5 * np.sin(2 * np.pi * 440 * t / SR)
    if channels > 1:
        out[:, 1] = (t % 1000) / 1000.0 - 0.5
    return out


def _wait_frames(mic, n):
    while mic.frames_written < n:
        mic.check()
        time.sleep(0.01)


def read_all(out_dir):
    return np.concatenate([soundfile.read(str(p), dtype="float32", always_2d=True)[0]
                           for p in segment_paths(out_dir)])


def test_segments_are_exact_and_clock_pairs_map_frames(tmp_path):
    vm = VirtualMicrophone(tone, SR, 2, 256)
    pairs = []
    mic = Microphone(vm, SR, 2, 256, out_dir=tmp_path, segment_s=0.25, subtype="FLOAT",
                     clock_sink=lambda *p: pairs.append(p), clock_every_s=0.1)
    with mic:
        _wait_frames(mic, SR)  # one second of audio
    segs = segment_paths(tmp_path)
    assert [p.name for p in segs[:3]] == ["audio_0000.wav", "audio_0001.wav", "audio_0002.wav"]
    lengths = [soundfile.info(str(p)).frames for p in segs]
    assert all(n == 2000 for n in lengths[:-1]) and 0 < lengths[-1] <= 2000
    data = read_all(tmp_path)
    assert len(data) == mic.frames == mic.frames_written == vm.frames_delivered
    np.testing.assert_array_equal(data, tone(0, len(data)))
    assert len(pairs) >= 5
    err = np.array([frame - vm.frame_at(host) for host, stream, frame in pairs]) / SR
    assert np.median(np.abs(err)) < 1e-3 and np.max(np.abs(err)) < 0.1
    stream_err = np.array([(stream - vm.stream_epoch_s) - (host - vm.t0) for host, stream, frame in pairs])
    assert np.max(np.abs(stream_err)) < 0.1
    host, stream, frame = mic.clock_pair()
    assert frame == pytest.approx(vm.frame_at(host), abs=0.1 * SR)


def test_pcm24_quantisation_and_overflow_flag(tmp_path):
    vm = VirtualMicrophone(lambda f0, n: tone(f0, n, 1), SR, 1, 128)
    with Microphone(vm, SR, 1, 128, out_dir=tmp_path, segment_s=10.0) as mic:
        _wait_frames(mic, 1024)
        vm.inject_overflow(3)
        _wait_frames(mic, 3072)
    assert mic.overflows == 1 and vm.frames_dropped == 3 * 128
    data = read_all(tmp_path)[:, 0]
    assert len(data) == mic.frames_written == vm.frames_delivered
    # The first 1024 frames precede the overflow: they equal the source to 24-bit precision.
    assert np.max(np.abs(data[:1024] - tone(0, 1024, 1)[:, 0])) <= 2.0 ** -23
    assert soundfile.info(str(segment_paths(tmp_path)[0])).subtype == "PCM_24"


CHILD = textwrap.dedent("""
    import sys, time
    import numpy as np
    from hopperlab.acquisition.microphone import Microphone
    from hopperlab.acquisition.virtual.microphone import VirtualMicrophone
    SR = 8000
    def tone(f0, n):
        t = np.arange(f0, f0 + n)
        return (0.5 * np.sin(2 * np.pi * 440 * t / SR)).astype(np.float32)[:, None]
    mic = Microphone(VirtualMicrophone(tone, SR, 1, 200), SR, 1, 200, out_dir=sys.argv[1],
                     segment_s=0.3, subtype="FLOAT", resume=True, fsync_s=100.0).start()
    print("sounddevice imported:", "sounddevice" in sys.modules, "start", mic.start_frame, flush=True)
    while True:
        time.sleep(0.02)
        print(mic.frames_written, flush=True)
""")


def _run_child_and_kill(out_dir, min_frames):
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(out_dir)], stdout=subprocess.PIPE, text=True)
    header = proc.stdout.readline().split()
    written = 0
    for line in proc.stdout:
        written = int(line)
        if written >= min_frames:
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stdout.close()
    return header, written


def test_kill_9_leaves_readable_segments_and_resume_continues(tmp_path):
    header, written = _run_child_and_kill(tmp_path, 5000)
    assert header[:3] == ["sounddevice", "imported:", "False"] and header[4] == "0"
    data = read_all(tmp_path)  # every segment opens: headers are valid after SIGKILL
    assert len(data) >= written
    t = np.arange(len(data))
    np.testing.assert_array_equal(data[:, 0], (0.5 * np.sin(2 * np.pi * 440 * t / SR)).astype(np.float32))
    n_before, segs_before = len(data), len(segment_paths(tmp_path))

    header, written2 = _run_child_and_kill(tmp_path, n_before + 2000)
    assert int(header[4]) == n_before  # resumed: frames count on from what is on disk
    segs = segment_paths(tmp_path)
    assert len(segs) > segs_before and segs[segs_before].name == f"audio_{segs_before:04d}.wav"
    assert len(read_all(tmp_path)) >= written2


def test_refuses_to_overwrite_and_reports_device_errors(tmp_path):
    (tmp_path / "audio_0000.wav").write_bytes(b"")
    vm = VirtualMicrophone(tone, SR, 2, 256)
    with pytest.raises(MicrophoneError, match="use resume=True"):
        Microphone(vm, SR, 2, 256, out_dir=tmp_path).start()
    with pytest.raises(ValueError, match="the recorder asked for 44100 Hz"):
        Microphone(vm, 44100, 2, 256).start()
    with pytest.raises(MicrophoneError, match="must be positive"):
        Microphone(vm, 0)
    # The real PortAudio path: no such input device on this machine.
    with pytest.raises(MicrophoneError, match="cannot open input device 987654"):
        Microphone(987654, SR, 1, 256).start()


def test_source_errors_surface(tmp_path):
    vm = VirtualMicrophone(lambda f0, n: np.zeros((n + 1, 1), np.float32), SR, 1, 64)
    mic = Microphone(vm, SR, 1, 64).start()
    while mic._stream.error is None:  # the first block is due after 8 ms
        time.sleep(0.01)
    with pytest.raises(ValueError, match="returned shape"):
        mic.stop()


def test_writer_failure_stops_the_recording_loudly(tmp_path):
    def broken_sink(host, stream, frame):
        raise OSError(28, "No space left on device")

    vm = VirtualMicrophone(tone, SR, 2, 256)
    mic = Microphone(vm, SR, 2, 256, out_dir=tmp_path, clock_sink=broken_sink, clock_every_s=0.0).start()
    while mic._error is None:
        time.sleep(0.01)
    with pytest.raises(MicrophoneError, match="No space left on device"):
        mic.check()
    with pytest.raises(MicrophoneError):
        mic.stop()
    assert soundfile.info(str(segment_paths(tmp_path)[0])).frames == mic.frames_written


def test_resume_counts_the_frames_the_analysis_reads(tmp_path):
    """A crash between a block's write and its header's update leaves a header that counts fewer
    frames than the file holds, and one as it opened a segment leaves a header with none. Resuming
    counted frames with libsndfile, which stops at the header's count: the next session's strikes
    were then placed a block early on the audio the analysis reads. Now both count alike."""
    import struct

    from hopperlab.audio.reader import probe_all

    t = np.arange(4000)
    soundfile.write(str(tmp_path / "audio_0000.wav"), (0.5 * np.sin(t / 7.0)).astype(np.float32), SR,
                    subtype="FLOAT")
    data = bytearray((tmp_path / "audio_0000.wav").read_bytes())
    chunk = data.index(b"data")
    data[chunk + 4:chunk + 8] = struct.pack("<I", 4 * 3800)  # the header counts 3800 frames,
    data[4:8] = struct.pack("<I", chunk + 8 + 4 * 3800 - 8)  # and its RIFF size agrees: stale, not cut
    (tmp_path / "audio_0000.wav").write_bytes(bytes(data))
    with soundfile.SoundFile(str(tmp_path / "audio_0001.wav"), "w", samplerate=SR, channels=1, subtype="FLOAT",
                             format="WAV"):
        pass  # killed as it opened the next segment
    assert soundfile.info(str(tmp_path / "audio_0000.wav")).frames == 3800
    assert probe_all([tmp_path / "audio_0000.wav"])[0].frames == 4000
    mic = Microphone(VirtualMicrophone(lambda f0, n: tone(f0, n, 1), SR, 1, 200), SR, 1, 200, out_dir=tmp_path,
                     segment_s=0.3, subtype="FLOAT", resume=True)
    mic.start()
    try:
        assert mic.start_frame == 4000
        _wait_frames(mic, 4400)
    finally:
        mic.stop()
    assert segment_paths(tmp_path)[2].name == "audio_0002.wav"  # numbered after the empty one
