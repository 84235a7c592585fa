"""`hopperlab bench analyze` with other detection settings, and over a directory of runs, on the hand-built
run of helpers.build_run (synthetic audio whose flows are known)."""

import hashlib
import json
import shutil

import pytest

from hopperlab.rundir.discharges import load_run, read_discharges

from helpers import build_run


def _hashes(run):
    """Content hash of every raw file of a run (all but the tables analyze writes)."""
    return {p.relative_to(run).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(run.rglob("*")) if p.is_file() and p.name not in ("discharges.csv", "analysis.json")}


@pytest.fixture(scope="module")
def day(tmp_path_factory):
    """A day's directory with two copies of the hand-built run, one nested a level deeper."""
    root = tmp_path_factory.mktemp("day")
    run = build_run(root / "build")
    shutil.move(str(run), root / "day" / "run_a")
    (root / "day" / "sub").mkdir()
    shutil.copytree(root / "day" / "run_a", root / "day" / "sub" / "run_b")
    shutil.rmtree(root / "build")
    return root / "day"


def test_detection_options_reach_the_detector_and_are_echoed(hopperlab, day, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(day / "run_a", run)
    rc, out, err = hopperlab("bench", "analyze", run, "--format", "json", "-q")
    assert rc == 0, err
    default = json.loads(out)["params"]["detect"]
    # the defaults are those of `audio durations` (attach capped below the 2 s strike spacing: 1 s)
    assert (default["centre_hz_requested"], default["smooth_s"], default["min_gap_s"], default["min_duration_s"],
            default["attach_s"], default["blocksize"], default["threshold"]) == (5000.0, 0.01, 0.08, 0.05, 1.0,
                                                                                 65536, "auto")
    rc, out, err = hopperlab("bench", "analyze", run, "--format", "json", "-q", "--smooth-s", "0.02",
                             "--min-gap-s", "0.1", "--attach-s", "0.5", "--on-db", "-30", "--off-db", "-36", "--channel", "0")
    assert rc == 0, err
    p = json.loads(out)["params"]["detect"]
    assert (p["smooth_s"], p["min_gap_s"], p["attach_s"], p["on_db"], p["off_db"], p["channel"], p["threshold"]) == \
        (0.02, 0.1, 0.5, -30.0, -36.0, 0, "fixed")
    # the known flows (0.5, 0.8, 1.0, 0.6 s) are still found with these settings
    assert read_discharges(run)["duration_s"].tolist() == pytest.approx([0.5, 0.8, 1.0, 0.6], abs=0.03)


def test_a_threshold_above_the_flows_finds_none(hopperlab, day, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(day / "run_a", run)
    rc, out, err = hopperlab("bench", "analyze", run, "-q", "--on-db", "0", "--off-db", "-1")
    assert rc == 0, err
    d = read_discharges(run)
    # Nothing reaches full scale: the audio hears no flow after any strike. Where the balance
    # weighed grains, the discharge happened unheard (τ blank, mass kept); elsewhere τ = 0.
    weighed = d["mass_g"] > 0.05
    assert weighed.any() and d.loc[weighed, "duration_s"].isna().all()
    assert (d.loc[weighed, "note"].str.contains("audio heard no flow")).all()
    assert (d.loc[~weighed, "duration_s"] == 0).all()


def test_reprocess_a_directory_into_out_leaves_the_raw_files_alone(hopperlab, day, tmp_path):
    before = {name: _hashes(day / name) for name in ("run_a", "sub/run_b")}
    rc, out, err = hopperlab("bench", "analyze", day, "--all", "--out", tmp_path / "re", "--smooth-s", "0.02",
                             "--format", "json")
    assert rc == 0, err
    assert "analyze" in err and "2/2" in err  # the progress bar over runs, on stderr
    doc = json.loads(out)
    assert doc["params"]["options"]["smooth_s"] == 0.02 and len(doc["runs"]) == 2
    for name in ("run_a", "sub/run_b"):
        assert _hashes(day / name) == before[name]
        copy = load_run(tmp_path / "re" / name)  # a run directory compare can read
        assert copy.discharges["duration_s"].tolist() == pytest.approx([0.5, 0.8, 1.0, 0.6], abs=0.03)
        assert json.loads((tmp_path / "re" / name / "analysis.json").read_text())["params"]["detect"]["smooth_s"] == 0.02
        assert not (day / name / "discharges.csv").exists()


def test_reprocess_in_place_writes_each_table(hopperlab, day, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(day, root)
    before = _hashes(root)
    rc, out, err = hopperlab("bench", "analyze", root, "--all", "-q")
    assert rc == 0, err
    assert out.count("== ") == 2 and "strikes: 4 of 4 planned" in out
    assert _hashes(root) == before
    for name in ("run_a", "sub/run_b"):
        assert len(read_discharges(root / name)) == 4


def test_a_directory_without_runs_or_a_bad_run_is_one_error_line(hopperlab, day, tmp_path):
    (tmp_path / "empty").mkdir()
    rc, out, err = hopperlab("bench", "analyze", tmp_path / "empty", "--all")
    assert rc == 2 and err.startswith("hopperlab: error: no bench run") and err.count("\n") == 1
    rc, out, err = hopperlab("bench", "analyze", tmp_path / "empty", day / "run_a", "--out", tmp_path / "x")
    assert rc == 2 and "empty: not a bench run directory" in err and err.count("\n") == 1
    assert not (tmp_path / "x").exists()  # checked before anything is written
    root = tmp_path / "day"
    shutil.copytree(day, root)
    (root / "sub" / "run_b" / "audio" / "audio_0000.wav").write_bytes(b"not audio")
    rc, out, err = hopperlab("bench", "analyze", root, "--all", "-q", "--out", tmp_path / "re")
    assert rc == 2 and "1 of 2 runs could not be analysed" in err and "run_b" in err
    assert err.startswith("hopperlab: error:") and err.count("\n") == 1
    assert len(read_discharges(tmp_path / "re" / "run_a")) == 4  # the good run is written
    assert not (tmp_path / "re" / "sub").exists()
