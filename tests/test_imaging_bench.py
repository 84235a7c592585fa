"""``python bench/imaging.py`` runs and its fast path agrees with the per-ray Python loop."""

import re
from pathlib import Path

import cv2

from helpers import load_script

BENCH = Path(__file__).resolve().parent.parent / "bench" / "imaging.py"


def test_bench_runs_and_fast_path_matches_the_baseline(capsys):
    bench = load_script(BENCH)
    threads = cv2.getNumThreads()
    try:
        bench.main(["--images", "1", "--repeats", "1"])
    finally:
        cv2.setNumThreads(threads)
    out = capsys.readouterr().out
    assert "images/s" in out and "whole/decode" in out
    agree = float(re.search(r"h_clog agree to ([0-9.]+) d", out).group(1))
    assert agree <= 0.01
