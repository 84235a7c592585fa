"""Reading recordings: formats, bad files, a recorder killed mid-run (hopperlab.audio.reader)."""

import struct

import numpy as np
import pytest
import soundfile as sf

from hopperlab.audio import detect_avalanches
from hopperlab.rundir.benchlogs import read_strike_times
from hopperlab.audio.reader import probe, probe_all, read_window
from hopperlab.audio.synth import Scene
from hopperlab.errors import InputError

FLOWS, STRIKES = [(0.51, 2.4), (4.02, 5.3)], [0.5, 3.0, 4.0]


@pytest.fixture(scope="module")
def samples():
    return Scene(FLOWS, STRIKES, 22050, seed=4, duration_s=6.0, flow_db=[-30.0, -40.0]).render()


@pytest.fixture(scope="module")
def wav_bytes(samples, tmp_path_factory):
    path = tmp_path_factory.mktemp("io") / "ok.wav"
    sf.write(str(path), samples, 22050, subtype="PCM_16")
    return path.read_bytes()


def data_offset(raw):
    """Offset of the data chunk's size field in a canonical WAV written by libsndfile."""
    i = raw.index(b"data")
    return i + 4


def test_unfinalised_header_is_read_to_last_complete_frame(tmp_path, wav_bytes):
    ok = tmp_path / "ok.wav"
    ok.write_bytes(wav_bytes)
    ref = detect_avalanches(ok, strikes=STRIKES)
    # a recorder killed mid-run: RIFF and data sizes never written (0), plus half a frame
    raw = bytearray(wav_bytes)
    raw[4:8] = struct.pack("<I", 0)
    off = data_offset(raw)
    raw[off : off + 4] = struct.pack("<I", 0)
    killed = tmp_path / "killed.wav"
    killed.write_bytes(bytes(raw) + b"\x01")
    assert sf.info(str(killed)).frames == 0  # what libsndfile alone would see
    info = probe(killed)
    assert info.frames == sf.info(str(ok)).frames and info.raw is not None
    res = detect_avalanches(killed, strikes=STRIKES)
    assert res.events == ref.events
    assert res.params["segments"][0]["recovered_header"] is True
    assert np.array_equal(read_window([info], 100, 5000), read_window(probe_all([ok]), 100, 5000))


WRITER = """
import sys, time, numpy as np, soundfile as sf
with sf.SoundFile(sys.argv[1], "w", samplerate=22050, channels=1, subtype="PCM_16") as f:
    for i in range(10000):
        f.write(np.full(2205, 0.01 * (i % 7), np.float32))
        f.flush()
        if i == 20:
            print("recording", flush=True)
        time.sleep(0.002)
"""


def test_recorder_killed_mid_run(tmp_path):
    import signal
    import subprocess
    import sys

    path = tmp_path / "killed.wav"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "recording"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    proc.stdout.close()
    size = path.stat().st_size
    info = probe(path)
    assert info.frames == (size - 44) // 2 >= 21 * 2205  # every complete frame on disk
    x = read_window([info], 0, info.frames)
    assert np.allclose(x[: 21 * 2205].reshape(21, 2205), (0.01 * (np.arange(21) % 7))[:, None], atol=1e-4)


def test_header_updated_part_way_still_reads_everything(tmp_path, wav_bytes):
    # a recorder that rewrites the header now and then: the size covers only the first part
    raw = bytearray(wav_bytes)
    off = data_offset(raw)
    (size,) = struct.unpack("<I", raw[off : off + 4])
    part = size // 3 // 2 * 2
    raw[off : off + 4] = struct.pack("<I", part)
    raw[4:8] = struct.pack("<I", off + 4 + part - 8)
    stale = tmp_path / "stale.wav"
    stale.write_bytes(bytes(raw))
    assert probe(stale).frames == size // 2


def test_finalised_wav_with_trailing_chunk_is_not_mistaken(tmp_path, wav_bytes):
    raw = bytearray(wav_bytes) + b"LIST" + struct.pack("<I", 4) + b"INFO"
    raw[4:8] = struct.pack("<I", len(raw) - 8)
    path = tmp_path / "list.wav"
    path.write_bytes(bytes(raw))
    info = probe(path)
    assert info.raw is None and info.frames == sf.info(str(path)).frames == (len(wav_bytes) - 44) // 2


def test_truncated_data_reads_what_is_there(tmp_path, wav_bytes, samples):
    cut = tmp_path / "cut.wav"
    n_keep = 22050 * 3
    cut.write_bytes(wav_bytes[: 44 + 2 * n_keep + 1])
    res = detect_avalanches(cut)
    assert res.duration_s == pytest.approx(3.0)
    (ev,) = res.events
    assert abs(ev["start_s"] - 0.51) < 0.04 and abs(ev["end_s"] - 2.4) < 0.04


@pytest.mark.parametrize(
    "content, message",
    [
        (b"", "empty file"),
        (b"this is not audio at all\n" * 10, "not a readable audio file"),
        (None, "no audio frames"),
        ("header", "not a readable audio file"),
    ],
)
def test_bad_files_are_one_line_errors(tmp_path, wav_bytes, content, message):
    path = tmp_path / "bad.wav"
    if content is None:
        content = wav_bytes[:44]  # a header and no samples
    elif content == "header":
        content = wav_bytes[:30]  # cut inside the header
    path.write_bytes(content)
    with pytest.raises(InputError, match=message) as err:
        detect_avalanches(path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        detect_avalanches(tmp_path / "nope.wav")
    with pytest.raises(InputError, match="is a directory"):
        detect_avalanches(tmp_path)


def test_nan_samples_are_an_error_naming_the_time(tmp_path, samples):
    x = samples.copy()
    x[22050 * 2 + 100] = np.nan
    path = tmp_path / "nan.wav"
    sf.write(str(path), x, 22050, subtype="FLOAT")
    with pytest.raises(InputError, match=r"NaN or infinite sample near t = 2\.00"):
        detect_avalanches(path)


@pytest.mark.parametrize("value", [np.inf, -np.inf])
def test_infinite_samples_are_the_same_one_line_without_a_warning(tmp_path, samples, value):
    """inf - inf in the filter is NaN: the error names the time, and numpy prints no RuntimeWarning first."""
    import warnings

    x = samples.copy()
    x[22050 * 3 + 7] = value
    path = tmp_path / "inf.wav"
    sf.write(str(path), x, 22050, subtype="FLOAT")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a warning would fail the test, not be printed
        with pytest.raises(InputError, match=r"NaN or infinite sample near t = 3\.00"):
            detect_avalanches(path)


def test_recording_shorter_than_the_analysis_window(tmp_path):
    path = tmp_path / "short.wav"
    sf.write(str(path), np.zeros(100, np.int16), 22050, subtype="PCM_16")
    with pytest.raises(InputError, match="shorter than the analysis window"):
        detect_avalanches(path)


def test_low_sample_rate_and_mismatched_segments(tmp_path, samples):
    low = tmp_path / "low.wav"
    sf.write(str(low), samples[:8000], 4000, subtype="PCM_16")
    with pytest.raises(InputError, match="needs at least 8000 Hz"):
        detect_avalanches(low)
    a, b = tmp_path / "a.wav", tmp_path / "b.wav"
    sf.write(str(a), samples, 22050, subtype="PCM_16")
    sf.write(str(b), samples, 44100, subtype="PCM_16")
    with pytest.raises(InputError, match="must share"):
        detect_avalanches([a, b])


@pytest.mark.parametrize("fmt, subtype", [("FLAC", "PCM_16"), ("WAV", "PCM_24"), ("OGG", "VORBIS")])
def test_other_formats(tmp_path, samples, fmt, subtype):
    path = tmp_path / f"rec.{fmt.lower()}"
    sf.write(str(path), samples, 22050, format=fmt, subtype=subtype)
    res = detect_avalanches(path)
    assert len(res.events) == 2
    for ev, (a, b) in zip(res.events, FLOWS):
        assert abs(ev["start_s"] - a) <= 0.04 and abs(ev["duration_s"] - (b - a)) <= 0.04
    assert res.params["arithmetic"] == ("int32 (exact)" if subtype == "PCM_16" else "float32")


def test_flac_16_bit_gives_the_same_frames_as_wav(tmp_path, samples):
    w, f = tmp_path / "r.wav", tmp_path / "r.flac"
    ints = np.round(samples * 32767).astype(np.int16)  # libsndfile scales floats differently per format
    sf.write(str(w), ints, 22050, subtype="PCM_16")
    sf.write(str(f), ints, 22050, subtype="PCM_16")
    assert np.array_equal(sf.read(str(f), dtype="int16")[0], ints)
    assert np.array_equal(detect_avalanches(w).envelope_db, detect_avalanches(f).envelope_db)


def test_hammer_csv_errors_name_the_line(tmp_path):
    p = tmp_path / "hammer.csv"
    p.write_text("seq,host_time_s,status\n0,1.0,ok\n")
    with pytest.raises(InputError, match="line 1: no 'audio_time_s' column"):
        read_strike_times(p)
    p.write_text("seq,audio_time_s,status\n0,1.0,ok\n1,abc,ok\n")
    with pytest.raises(InputError, match="line 3, column audio_time_s: expected a number"):
        read_strike_times(p)
    p.write_text("seq,audio_time_s,status\n0,2.0,ok\n1,1.0,ok\n")
    with pytest.raises(InputError, match="line 3.*not after the previous strike"):
        read_strike_times(p)
    p.write_text("seq,audio_time_s,status\n0,1.0,ok\n1,2.0,ok\n2,3.")  # torn last line (crash)
    assert read_strike_times(p).tolist() == [1.0, 2.0]


def test_truncated_flac_is_a_one_line_error(tmp_path, samples):
    full = tmp_path / "full.flac"
    sf.write(str(full), samples, 22050, subtype="PCM_16")
    cut = tmp_path / "cut.flac"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    with pytest.raises(InputError, match=r"cut\.flac: read error .*corrupt or truncated") as err:
        detect_avalanches(cut)
    assert "\n" not in str(err.value)


def test_empty_finalised_wav_with_trailing_chunk_has_no_frames(tmp_path, wav_bytes):
    raw = bytearray(wav_bytes[:44]) + b"LIST" + struct.pack("<I", 4) + b"INFO"
    raw[4:8] = struct.pack("<I", len(raw) - 8)
    raw[40:44] = struct.pack("<I", 0)
    path = tmp_path / "empty_list.wav"
    path.write_bytes(bytes(raw))
    with pytest.raises(InputError, match="no audio frames"):
        probe(path)
