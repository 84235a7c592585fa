"""``hopperlab demo`` end to end on a reduced budget (the README's ``make demo`` runs the default)."""

import contextlib
import json
import os
import re
import signal
import subprocess
import sys

import pandas as pd
import pytest

from hopperlab.demo import MARKER, OUTPUTS, prepare_out_dir


def _check_demo_output(r, out):
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"report: {out / 'report' / 'report.html'}" in r.stdout
    # every virtual-bench run analysed: one discharge per strike
    runs = sorted((out / "bench").iterdir())
    assert len(runs) == 7
    for run in runs:
        table = pd.read_csv(run / "discharges.csv")
        assert len(table) == 12, run
    scan = pd.read_csv(out / "report" / "scan.csv")
    assert set(scan["kind_family"]) == {"experiment", "simulation"}
    html = (out / "report" / "report.html").read_text()
    n_img = html.count("data:image/png;base64,")
    assert n_img >= 8
    for title in ("paper Fig. 2", "Fig. 5b", "Live twin run", "Geometric model"):
        assert title in html
    # one line per mass peak, the report's own peaks.csv in words (no h_pk ± error for a plateau)
    from hopperlab.analysis.scan import describe_peak

    peaks = pd.read_csv(out / "report" / "peaks.csv")
    lines = {f"{p['kind_family']} {p['obstacle']} D={p['obstacle_diameter_d']:g}d: {describe_peak(p)}"
             for _, p in peaks[peaks["quantity"] == "mass"].iterrows()}
    assert {ln.split(":")[0] for ln in lines} == {"experiment rod D=0.5d", "simulation sphere D=2d"}
    assert lines <= set(r.stdout.splitlines()), r.stdout


def _progress_lines(stderr, desc, unit):
    """(done, total) of every plain progress line of one step, in order."""
    pat = rf"^hopperlab: {desc} (\d+)/(\d+) {unit} \(\d+%\), elapsed \d+:\d\d, ETA (?:\d+:\d\d|\?)"
    return [(int(a), int(b)) for a, b in re.findall(pat, stderr, flags=re.M)]


def _start_demo_and_kill_it_after_a_bench_run(out, *args):
    """Start ``hopperlab demo``; kill its process group once one virtual-bench run is done.

    Returns the stderr it wrote by then. The killed run has replaced the previous one's output and
    written a bench run into it; the rest of a whole second demo (~80 s) would repeat the first.
    """
    proc = subprocess.Popen([sys.executable, "-m", "hopperlab", "demo", "--out", str(out), *map(str, args)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    lines = []
    try:
        for line in proc.stderr:
            lines.append(line)
            if any(done >= 1 for done, _ in _progress_lines(line, "virtual bench", "runs")):
                break
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
        proc.stderr.close()
    return "".join(lines)


@pytest.mark.slow
def test_demo_then_a_second_run_into_one_directory(cli, tmp_path):
    """The small demo (12 strikes, one twin discharge), stderr a pipe; then a second run into its --out."""
    out = tmp_path / "demo"
    args = ("--strikes", "12", "--twin-discharges", "1")
    r = cli("demo", "--out", out, *args, timeout=900)
    _check_demo_output(r, out)
    # stderr is not a terminal: progress comes as plain lines (the bench step takes > 30 s of real time)
    bench = _progress_lines(r.stderr, "virtual bench", "runs")
    assert len(bench) >= 2 and bench[-1] == (7, 7), r.stderr
    assert [d for d, _ in bench] == sorted(d for d, _ in bench)
    assert "\r" not in r.stderr  # no bar redrawn into a log
    # the demo gives compare each reference once, and the shipped scan shares its reference's protocol
    assert "warning" not in r.stderr, r.stderr

    stale = out / "bench" / "reference" / "stale.txt"
    stale.write_text("left by the first run")
    mine = out / "my_notes.txt"
    mine.write_text("the user's, not the demo's")
    err = _start_demo_and_kill_it_after_a_bench_run(out, *args)
    assert "replacing the previous demo run" in err, err
    assert _progress_lines(err, "virtual bench", "runs")[-1][0] >= 1, err  # it benched into the replaced --out
    assert not stale.exists()  # the demo's own output was replaced...
    assert not any((out / name).exists() for name in ("rig", "twin_live", "report"))
    benched = [len(pd.read_csv(t)) for t in (out / "bench").glob("*/discharges.csv")]
    assert 12 in benched, benched  # ...and a run of the new one analysed in its place
    assert mine.read_text() == "the user's, not the demo's"  # ...and nothing else touched
    # the killed run had written its marker first: a third run recognises the directory as the demo's
    # (no "did not write" error) and clears what the killed run left
    prepare_out_dir(out)
    assert sorted(p.name for p in out.iterdir()) == sorted([MARKER, "my_notes.txt"])


def test_demo_refuses_a_directory_it_did_not_write(cli, tmp_path):
    out = tmp_path / "mine"
    (out / "bench").mkdir(parents=True)
    (out / "bench" / "precious.csv").write_text("1,2,3\n")
    r = cli("demo", "--out", out, "--strikes", "3", timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and r.stderr.startswith("hopperlab: error: ")
    assert "did not write" in r.stderr
    assert sorted(p.name for p in out.rglob("*")) == ["bench", "precious.csv"]  # nothing written, nothing removed


def test_prepare_out_dir_removes_only_what_its_marker_lists(tmp_path):
    out = tmp_path / "demo"
    assert prepare_out_dir(out) == []  # new directory: created, marker written
    assert json.loads((out / MARKER).read_text())["outputs"] == list(OUTPUTS)
    for name in ("bench", "report"):
        (out / name).mkdir()
        (out / name / "x.csv").write_text("x")
    (out / "rig").write_text("a file where a directory will go")
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (outside / "keep.csv").write_text("keep")
    (out / "twin_live").symlink_to(outside)
    (out / "notes.txt").write_text("mine")
    # a marker naming something the demo never writes is not obeyed for it
    (out / MARKER).write_text(json.dumps({"outputs": list(OUTPUTS) + ["notes.txt", ".."]}))
    assert sorted(prepare_out_dir(out)) == sorted(OUTPUTS)
    assert sorted(p.name for p in out.iterdir()) == sorted([MARKER, "notes.txt"])
    assert (outside / "keep.csv").read_text() == "keep"  # the link went, not what it pointed to
