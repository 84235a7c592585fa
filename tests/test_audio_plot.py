"""The detection figure (hopperlab.audio.plot): issue 14's crash on the README's own example."""

from pathlib import Path

import numpy as np
import pytest

from hopperlab.audio.plot import _minmax

SAMPLE = Path(__file__).resolve().parent.parent / "data_samples" / "audio" / "sample.wav"


@pytest.mark.parametrize("n", [1, 7999, 8000, 8001, 12345, 20001, 64_000, 64_001, 1_000_003])
def test_minmax_columns_have_one_time_each(n):
    t = np.arange(n) * 0.5
    y = np.sin(np.arange(n) * 0.01).astype(np.float32)
    tt, lo, hi = _minmax(t, y)
    assert len(tt) == len(lo) == len(hi) <= max(n, 4000)
    assert np.all(lo <= hi)
    # the envelope keeps every sample's extremes: global min and max survive
    assert lo.min() == y.min() and hi.max() == y.max()
    assert tt[0] == t[0] and np.all(np.diff(tt) > 0)


def test_readme_example_with_default_window(hopperlab, tmp_path):
    # `hopperlab audio durations data_samples/audio/sample.wav --plot a.png` crashed (x and y sizes differ)
    png, table = tmp_path / "a.png", tmp_path / "t.csv"
    code, out, err = hopperlab("audio", "durations", SAMPLE, "--plot", png, "-o", table)
    assert code == 0, err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert table.read_text().startswith("start_s,")
