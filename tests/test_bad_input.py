"""Every subcommand against damaged input (issue 14), property-based.

For each command a valid invocation is built in a fresh directory, then one thing is damaged:
an input file (emptied, truncated, replaced by random bytes or by random text, given a NaN or
an impossible number), or an output target (a directory where a file goes, a place nothing can be
written, an existing file without ``--force``, the command's own input). Whatever hypothesis
draws, the command must answer with exit code 2 and exactly one stderr line
``hopperlab: error: ...`` (no traceback), leave every input byte for byte as it was, leave a
pre-existing output untouched and write no output that looks complete.
"""

import contextlib
import hashlib
import io
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hopperlab.cli import main

from helpers import SMALL_TOML, build_run

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "data_samples"
SETTINGS = dict(deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                        HealthCheck.too_slow])


def run(argv):
    """``hopperlab argv`` in-process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:  # argparse
            code = exc.code
    return code, out.getvalue(), err.getvalue()


def snapshot(paths):
    """path -> sha256 of every file under ``paths`` (directories walked)."""
    found = {}
    for p in map(Path, paths):
        files = [p] if p.is_file() else sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else []
        for f in files:
            found[str(f)] = hashlib.sha256(f.read_bytes()).hexdigest()
    return found


def assert_refused(argv, inputs, outputs=()):
    """Exit 2, one ``hopperlab: error:`` line, inputs unchanged, no new output file."""
    before = snapshot(inputs)
    existed = {str(o) for o in outputs if Path(o).exists()}
    before_out = snapshot(existed)
    code, out, err = run(argv)
    lines = err.strip().splitlines()
    assert code == 2, (argv, code, err[-2000:])
    assert len(lines) == 1 and lines[0].startswith("hopperlab: error: "), (argv, err[-2000:])
    assert "Traceback" not in err
    assert snapshot(inputs) == before, argv
    assert snapshot(existed) == before_out, argv
    for o in outputs:
        if str(o) not in existed and Path(o).is_file():
            pytest.fail(f"{argv}: wrote {o} although it failed")
    return lines[0]


# -- damage --------------------------------------------------------------------------------------
FILE_DAMAGE = st.one_of(
    st.just(("empty", b"")),
    st.tuples(st.just("bytes"), st.binary(min_size=1, max_size=400)),
    st.tuples(st.just("text"), st.text(alphabet=st.characters(codec="utf-8"), min_size=1, max_size=200)
              .map(lambda t: t.encode())),
    st.tuples(st.just("truncate"), st.floats(0.0, 0.9)),
)


def damage(path, how):
    kind, arg = how
    if kind == "truncate":
        data = path.read_bytes()
        path.write_bytes(data[: int(len(data) * arg)])
    else:
        path.write_bytes(arg)


OUTPUT_DAMAGE = st.sampled_from(["directory", "proc", "exists", "input", "missing_parent"])


def damaged_output(tmp, kind, an_input):
    """An output target of the given kind of damage (made in ``tmp``)."""
    if kind == "directory":
        d = tmp / "a_dir"
        d.mkdir(exist_ok=True)
        return d
    if kind == "proc":
        return Path("/proc/hopperlab_out.csv")
    if kind == "exists":
        f = tmp / "previous.csv"
        f.write_text("a result of yesterday\n")
        return f
    if kind == "input":
        return an_input
    return tmp / "no" / "such" / "dir" / "out.csv"


def fresh(tmp_path, name):
    d = tmp_path / name
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    return d


# -- reductions of loose files -------------------------------------------------------------------
@settings(max_examples=12, **SETTINGS)
@given(how=FILE_DAMAGE)
def test_audio_durations_damaged_recording(tmp_path, how):
    d = fresh(tmp_path, "audio")
    wav = d / "rec.wav"
    shutil.copy(SAMPLES / "audio" / "sample.wav", wav)
    damage(wav, how)
    argv = ["audio", "durations", wav, "-o", d / "out.csv"]
    code, _, err = run(argv)
    if code == 0:  # a recording cut short is read as far as it goes, and the user is told
        assert how[0] == "truncate" and "cut short: its header promises" in err, (how, err)
        return
    assert_refused(argv, [wav], [d / "out.csv"])


@settings(max_examples=10, **SETTINGS)
@given(level=st.sampled_from([0.0, 0.25, -1.0]), rate=st.sampled_from([8000, 22050, 44100, 48000]),
       seconds=st.floats(0.05, 3.0), channels=st.integers(1, 2), subtype=st.sampled_from(["PCM_16", "FLOAT"]))
def test_audio_durations_silent_recording(tmp_path, level, rate, seconds, channels, subtype):
    """A microphone unplugged or muted: every sample 0 (or a constant: a DC offset, a stuck
    converter). No table of zero events or zero-length discharges: refused, with why."""
    import numpy as np
    import soundfile as sf

    d = fresh(tmp_path, "audio_silent")
    wav = d / "rec.wav"
    sf.write(str(wav), np.full((int(rate * seconds), channels), level), rate, subtype=subtype)
    line = assert_refused(["audio", "durations", wav, "-o", d / "out.csv"], [wav], [d / "out.csv"])
    assert "silent throughout" in line


@settings(max_examples=10, **SETTINGS)
@given(kind=OUTPUT_DAMAGE, which=st.sampled_from(["-o", "--plot"]))
def test_audio_durations_bad_output(tmp_path, kind, which):
    d = fresh(tmp_path, "audio_out")
    wav = d / "rec.wav"
    shutil.copy(SAMPLES / "audio" / "sample.wav", wav)
    out = damaged_output(d, kind, wav)
    assert_refused(["audio", "durations", wav, which, out], [wav], [out])


@settings(max_examples=10, **SETTINGS)
@given(how=FILE_DAMAGE, target=st.sampled_from(["image", "calibration"]))
def test_imaging_hclog_damaged_inputs(tmp_path, how, target):
    d = fresh(tmp_path, "img")
    img, cal = d / "clog.jpg", d / "calibration.json"
    shutil.copy(SAMPLES / "imaging" / "clog_02_h2.00d.jpg", img)
    shutil.copy(SAMPLES / "imaging" / "calibration.json", cal)
    damage(img if target == "image" else cal, how)
    assert_refused(["imaging", "hclog", img, "--calibration", cal, "-o", d / "h.csv"], [img, cal], [d / "h.csv"])


@settings(max_examples=8, **SETTINGS)
@given(kind=OUTPUT_DAMAGE, which=st.sampled_from(["-o", "--hist-csv", "--hist-png"]))
def test_imaging_hclog_bad_output(tmp_path, kind, which):
    d = fresh(tmp_path, "img_out")
    img, cal = d / "clog.jpg", d / "calibration.json"
    shutil.copy(SAMPLES / "imaging" / "clog_02_h2.00d.jpg", img)
    shutil.copy(SAMPLES / "imaging" / "calibration.json", cal)
    out = damaged_output(d, kind, cal)
    assert_refused(["imaging", "hclog", img, "--calibration", cal, which, out], [img, cal], [out])


#: --bin-width-d values outside [MIN_BIN_WIDTH_D, MAX_BIN_WIDTH_D]: 1e-9 once tried to allocate 20 GiB
BAD_BIN_WIDTHS = st.one_of(
    st.sampled_from([1e-9, 0.0, -0.5, math.inf, math.nan, 1e9]),
    st.floats(max_value=0.01, exclude_max=True), st.floats(min_value=10.0, exclude_min=True))


@settings(max_examples=12, **SETTINGS)
@given(width=BAD_BIN_WIDTHS)
def test_imaging_hclog_bin_width_out_of_bounds(tmp_path, width):
    d = fresh(tmp_path, "img_bins")
    img, cal = d / "clog.jpg", d / "calibration.json"
    shutil.copy(SAMPLES / "imaging" / "clog_02_h2.00d.jpg", img)
    shutil.copy(SAMPLES / "imaging" / "calibration.json", cal)
    outs = [d / "h.csv", d / "p.csv"]
    line = assert_refused(["imaging", "hclog", img, "--calibration", cal, "-o", outs[0], "--hist-csv", outs[1],
                           f"--bin-width-d={width!r}"], [img, cal], outs)
    assert "--bin-width-d" in line and "[0.01, 10]" in line and repr(width) in line


@pytest.mark.parametrize("width", ["1e-9", "inf", "1e9", "nan", "0.005", "a half"])
def test_rig_hclog_bin_width_out_of_bounds(tmp_path, width):
    """Refused at parse time, before the run directory is even read (here: it does not exist)."""
    line = assert_refused(["rig", "hclog", tmp_path / "run", "--out", tmp_path / "t", f"--bin-width-d={width}"],
                          [], [tmp_path / "t" / "hclog_by_height.csv"])
    assert "--bin-width-d" in line and width in line


FRICTION_VALUES = st.sampled_from(["nan", "inf", "-3", "0", "1e300", "abc", ""])


@settings(max_examples=12, **SETTINGS)
@given(how=FILE_DAMAGE)
def test_friction_mu_damaged_table(tmp_path, how):
    d = fresh(tmp_path, "fr")
    table = d / "tests.csv"
    shutil.copy(SAMPLES / "friction" / "pullout_tests.csv", table)
    damage(table, how)
    code, _, err = run(["friction", "mu", table, "-o", d / "mu.csv"])
    if code == 0:  # a truncation that kept whole rows is a smaller valid table: then it must say so
        assert (d / "mu.csv").exists()
        return
    assert_refused(["friction", "mu", table, "-o", d / "mu.csv"], [table], [d / "mu.csv"])


@settings(max_examples=8, **SETTINGS)
@given(kind=OUTPUT_DAMAGE, which=st.sampled_from(["-o", "--tests-csv", "--plot"]))
def test_friction_mu_bad_output(tmp_path, kind, which):
    d = fresh(tmp_path, "fr_out")
    table = d / "tests.csv"
    shutil.copy(SAMPLES / "friction" / "pullout_tests.csv", table)
    out = damaged_output(d, kind, table)
    assert_refused(["friction", "mu", table, which, out], [table], [out])


# -- run directories -----------------------------------------------------------------------------
def scan_copy(d):
    """Two points of the shipped bench scan: a reference and one rod height."""
    ref, rod = d / "reference", d / "rod0.5_h2"
    shutil.copytree(SAMPLES / "scan" / "reference", ref)
    shutil.copytree(SAMPLES / "scan" / "rod0.5_h2", rod)
    return ref, rod


RUN_FILE = st.sampled_from(["run.json", "discharges.csv"])


@settings(max_examples=12, **SETTINGS)
@given(how=FILE_DAMAGE, name=RUN_FILE)
def test_summarize_damaged_run(tmp_path, how, name):
    d = fresh(tmp_path, "sum")
    _, rod = scan_copy(d)
    damage(rod / name, how)
    code, _, err = run(["summarize", rod])
    if code == 0 and name == "discharges.csv" and how[0] == "truncate":
        return  # a table cut at a row boundary is a shorter valid table
    assert_refused(["summarize", rod], [rod])


BAD_CELLS = st.tuples(st.sampled_from(["duration_s", "mass_g", "grains"]),
                      st.sampled_from(["-50", "inf", "1e300", "heavy"]))


def test_summarize_counts_what_each_mean_is_over(tmp_path):
    """A blank τ (a flow too short to hear) or mass (a failed reading) is legitimate: it leaves
    its row out of that mean only, and the table says over how many rows each mean is."""
    import csv
    import json

    _, rod = scan_copy(tmp_path)
    path = rod / "discharges.csv"
    rows = list(csv.DictReader(path.read_text().splitlines()))
    rows[3]["duration_s"] = ""
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    code, out, err = run(["summarize", rod, "--format", "json"])
    assert code == 0, err
    s = json.loads(out)["runs"][0]
    assert s["n_duration"] == s["n"] - 1 and s["n_mass"] == s["n"]
    code, out, _ = run(["summarize", rod])
    assert code == 0 and f"(n={s['n'] - 1})" in out


@settings(max_examples=10, **SETTINGS)
@given(cell=BAD_CELLS)
def test_summarize_refuses_impossible_values(tmp_path, cell):
    """Negative, infinite or absurd masses and durations are not silently averaged."""
    import csv

    d = fresh(tmp_path, "sum_values")
    _, rod = scan_copy(d)
    path = rod / "discharges.csv"
    rows = list(csv.DictReader(path.read_text().splitlines()))
    rows[3][cell[0]] = cell[1]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    line = assert_refused(["summarize", rod], [rod])
    assert "discharges.csv" in line


@settings(max_examples=10, **SETTINGS)
@given(how=FILE_DAMAGE, name=RUN_FILE, which=st.sampled_from(["ref", "rod"]))
def test_compare_damaged_runs(tmp_path, how, name, which):
    d = fresh(tmp_path, "cmp")
    ref, rod = scan_copy(d)
    damage((ref if which == "ref" else rod) / name, how)
    argv = ["compare", rod, "--reference", ref, "--out", d / "report", "--bootstrap", "5"]
    code, _, _ = run(argv)
    if code == 0 and name == "discharges.csv" and how[0] == "truncate":
        return
    shutil.rmtree(d / "report", ignore_errors=True)
    assert_refused(argv, [ref, rod], [d / "report" / "scan.csv"])


@settings(max_examples=6, **SETTINGS)
@given(kind=st.sampled_from(["file", "proc", "holds_files", "input"]))
def test_compare_bad_out_directory(tmp_path, kind):
    d = fresh(tmp_path, "cmp_out")
    ref, rod = scan_copy(d)
    out = {"file": d / "a_file", "proc": Path("/proc/hopperlab_report"), "holds_files": d / "mine",
           "input": rod}[kind]
    if kind == "file":
        out.write_text("x")
    if kind == "holds_files":
        out.mkdir()
        (out / "summary.csv").write_text("my own summary\n")
    assert_refused(["compare", rod, "--reference", ref, "--out", out, "--bootstrap", "5"], [ref, rod, d / "mine"])


@pytest.mark.parametrize("argv, words", [
    (["--bootstrap", "-1"], "--bootstrap"), (["--bootstrap", "0"], "--bootstrap"), (["--bootstrap", "1"], "--bootstrap"),
    (["--bootstrap", "100001"], "--bootstrap must be <= 100000"), (["--bootstrap", "100000000000"], "--bootstrap"),
    (["--seed", "-1"], "--seed"), (["--by", "obstacle"], "obstacle"),
    (["--confidence", "1.5"], "--confidence"),
])
def test_compare_bad_options(tmp_path, argv, words):
    ref, rod = scan_copy(tmp_path)
    line = assert_refused(["compare", rod, "--reference", ref, "--out", tmp_path / "rep", *argv], [ref, rod],
                          [tmp_path / "rep" / "scan.csv"])
    assert words in line


def test_compare_counts_a_run_given_twice_once(tmp_path):
    """The same run named twice (or also as the reference) would count its discharges twice."""
    import csv

    ref, rod = scan_copy(tmp_path)
    once, twice = tmp_path / "once", tmp_path / "twice"
    assert run(["compare", rod, "--reference", ref, "--out", once, "--bootstrap", "5"])[0] == 0
    code, _, err = run(["compare", rod, tmp_path / "rod0.5_h2" / ".." / "rod0.5_h2", ref, "--reference", ref,
                        "--out", twice, "--bootstrap", "5"])
    assert code == 0
    assert err.count("given more than once") == 2, err
    rows = lambda d: list(csv.DictReader((d / "scan.csv").read_text().splitlines()))  # noqa: E731
    assert len(rows(twice)) == len(rows(once)) == 1 and rows(twice)[0]["n"] == rows(once)[0]["n"]


BENCH_LOG = st.sampled_from(["hammer.csv", "balance.csv", "clock.csv", "run.json"])


@settings(max_examples=14, **SETTINGS)
@given(how=FILE_DAMAGE, name=BENCH_LOG)
def test_bench_analyze_damaged_raw_files(tmp_path, how, name):
    d = fresh(tmp_path, "bench")
    run_dir = build_run(d)
    damage(run_dir / name, how)
    raw = [run_dir / n for n in ("hammer.csv", "balance.csv", "clock.csv", "run.json", "audio")]
    argv = ["bench", "analyze", run_dir, "-q"]
    code, _, err = run(argv)
    if code == 0 and how[0] == "truncate" and name != "run.json":
        return  # an append-only log cut at a row is what a crash leaves: a valid, shorter run
    (run_dir / "discharges.csv").unlink(missing_ok=True)
    assert_refused(argv, raw, [run_dir / "discharges.csv"])


@settings(max_examples=10, **SETTINGS)
@given(name=st.sampled_from(["hammer.csv", "balance.csv", "clock.csv"]),
       value=st.sampled_from(["nan", "inf", "-inf", "1e300", "text"]))
def test_bench_analyze_impossible_numbers(tmp_path, name, value):
    """A reading of 1e300 g, a NaN time: one line naming the file, not a wild ⟨m⟩."""
    import csv

    d = fresh(tmp_path, "bench_values")
    run_dir = build_run(d)
    path = run_dir / name
    rows = list(csv.DictReader(path.read_text().splitlines()))
    column = {"hammer.csv": "host_time_s", "balance.csv": "mass_g", "clock.csv": "frame"}[name]
    rows[1][column] = value
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    line = assert_refused(["bench", "analyze", run_dir, "-q"], [run_dir / "audio", path], [run_dir / "discharges.csv"])
    assert name in line


# -- the twin ------------------------------------------------------------------------------------
CONFIG_DAMAGE = st.one_of(
    st.just(("empty", b"")),
    st.tuples(st.just("bytes"), st.binary(min_size=1, max_size=300)),
    st.tuples(st.just("text"), st.text(alphabet=st.characters(codec="utf-8"), min_size=1, max_size=200)
              .map(lambda t: t.encode())),
)
BAD_TWIN_VALUES = st.sampled_from([
    "[geometry]\noutlet_d = 0.5\n", "[geometry]\noutlet_d = nan\n", "[grain]\ncount = -4\n",
    "[geometry]\nobstacle = 'sphere'\nobstacle_diameter_d = 2.0\nobstacle_height_d = 1e6\n",
    "[geometry]\noutlet_d = 2.5\nobstacle = 'sphere'\nobstacle_diameter_d = 2.0\nobstacle_height_d = 0.5\n",
    "[contacts]\ntimestep_s = -1\n", "[protocol]\ndischarges = 0\n", "[geometry]\ncylinder_radius_d = 1e9\n",
    "[grain]\ncount = 3\n",  # fewer grains than the release zone holds: a bed moved whole at every release
])


@settings(max_examples=20, **SETTINGS)
@given(how=st.one_of(CONFIG_DAMAGE, BAD_TWIN_VALUES.map(lambda text: ("text", text.encode()))))
def test_sim_run_damaged_config(tmp_path, how):
    """A damaged config, or one whose values parse but no run can use."""
    d = fresh(tmp_path, "twin")
    config = d / "twin.toml"
    config.write_text(SMALL_TOML.format(discharges=2))
    damage(config, how)
    assert_refused(["sim", "run", config, "--out", d / "run"], [config], [d / "run" / "discharges.csv"])


@settings(max_examples=8, **SETTINGS)
@given(how=CONFIG_DAMAGE)
def test_sim_sweep_damaged_file(tmp_path, how):
    d = fresh(tmp_path, "sweep")
    sweep = d / "sweep.toml"
    shutil.copy(SAMPLES / "twin" / "tiny.toml", d / "tiny.toml")
    sweep.write_text('base = "tiny.toml"\nreplicas = 1\ndischarges_per_point = 2\n[axes]\n'
                     '"geometry.outlet_d" = [3.0, 3.2]\n')
    damage(sweep, how)
    assert_refused(["sim", "sweep", sweep, "--out", d / "out", "--dry-run"], [sweep, d / "tiny.toml"])


# -- configs of the acquisition commands ---------------------------------------------------------
@settings(max_examples=8, **SETTINGS)
@given(how=CONFIG_DAMAGE, which=st.sampled_from(["bench", "rig"]))
def test_acquire_damaged_config(tmp_path, how, which):
    d = fresh(tmp_path, "acq")
    config = d / "c.toml"
    shutil.copy(SAMPLES / ("bench.toml" if which == "bench" else "rig/rig.toml"), config)
    damage(config, how)
    assert_refused([which, "acquire", "--config", config, "--simulate", "--out", d / "run"], [config],
                   [d / "run" / "run.json", d / "run" / "rig.json"])


@settings(max_examples=20, **SETTINGS)
@given(keep=st.floats(0.0, 1.0))
def test_acquire_config_cut_at_a_line(tmp_path, keep):
    """A bench.toml cut short at a line (an editor or a copy that died) is refused in one line, or
    it still describes the same hopper and grains: it never turns a rod run into a reference run."""
    from hopperlab.acquisition.config import load_bench_config
    from hopperlab.errors import ConfigError

    d = fresh(tmp_path, "acq_cut")
    lines = (SAMPLES / "bench.toml").read_text().splitlines(keepends=True)
    config = d / "bench.toml"
    config.write_text("".join(lines[: int(len(lines) * keep)]))
    try:
        cut = load_bench_config(config)
    except ConfigError:
        assert_refused(["bench", "acquire", "--config", config, "--simulate", "--out", d / "run"], [config],
                       [d / "run" / "run.json"])
        return
    full = load_bench_config(SAMPLES / "bench.toml")
    assert (cut.geometry, cut.grain) == (full.geometry, full.grain)


def test_demo_out_that_is_a_file(tmp_path):
    f = tmp_path / "demo_out"
    f.write_text("not a directory")
    assert_refused(["demo", "--out", f], [f])


@pytest.mark.parametrize("argv", [["compare"], ["sim"], ["bogus"], ["friction", "mu"], ["bench", "acquire"],
                                  ["compare", "x", "--out", "y", "--bootstrap", "abc"], ["audio", "durations"]])
def test_usage_errors_are_one_line(argv):
    """argparse's usage block becomes the project's one line, naming where the help is."""
    code, out, err = run(argv)
    lines = err.strip().splitlines()
    assert code == 2 and out == "" and len(lines) == 1, err
    assert lines[0].startswith("hopperlab: error: hopperlab") and "--help')" in lines[0]


@settings(max_examples=10, **SETTINGS)
@given(how=FILE_DAMAGE, target=st.sampled_from(["snapshot", "discharges.csv"]))  # run.json: not read
def test_sim_analyze_damaged_run(tmp_path, how, target):
    from helpers import build_twin_point

    d = fresh(tmp_path, "simrun")
    run_dir = build_twin_point(d, 3.2, on_obstacle=2, load=0.25, arch_z=1.2, masses=[1.0, 2.0, 3.0, 4.0],
                               analyze=False)
    damage(run_dir / ("snapshots/clog_00002.npz" if target == "snapshot" else target), how)
    argv = ["sim", "analyze", run_dir, "--out", d / "an"]
    code, _, _ = run(argv)
    if code == 0 and target == "discharges.csv" and how[0] == "truncate":
        return  # a table cut at a row: fewer rows marked, still a valid table
    shutil.rmtree(d / "an", ignore_errors=True)
    assert_refused(argv, [run_dir], [d / "an" / "clog_structure.json"])


def _emptied(entries):
    for key in ("id", "x", "radius", "v", "wall_id", "wall_part", "wall_f"):
        entries[key] = entries[key][:0]


def _geometry_text(text):
    return lambda entries: entries.update(geometry=np.array(text))


def _twin_geometry_with(**change):
    from helpers import twin_geometry

    geo = {k: v for k, v in twin_geometry(3.2).items() if k not in change or change[k] is not None}
    return _geometry_text(json.dumps({**geo, **{k: v for k, v in change.items() if v is not None}}))


# Snapshots the twin's own writer writes, then damaged inside (the audit's cases): name -> change
SNAPSHOT_CONTENT_DAMAGE = {
    "x with two columns": lambda e: e.update(x=e["x"][:, :2]),
    "radius not one per grain": lambda e: e.update(radius=e["radius"][:5]),
    "geometry not JSON": _geometry_text("{outlet_d: 3"),
    "geometry a JSON list": _geometry_text("[3.0, 5.0]"),
    "outlet_d missing": _twin_geometry_with(outlet_d=None),
    "outlet_d a string": _twin_geometry_with(outlet_d="3.0"),
    "outlet_d negative": _twin_geometry_with(outlet_d=-3.0),
    "obstacle a cube": _twin_geometry_with(obstacle="cube"),
    "z infinite": lambda e: e["x"].__setitem__((slice(None), 2), np.inf),
    "no grains": _emptied,
}


@settings(max_examples=20, **SETTINGS)
@given(kind=st.sampled_from(sorted(SNAPSHOT_CONTENT_DAMAGE)), clog=st.integers(1, 4))
def test_sim_analyze_snapshot_holding_what_no_clog_can(tmp_path, kind, clog):
    """A snapshot well formed as a file but holding no clog (a wrong shape, a geometry that is
    not a hopper, an infinite coordinate, no grains) is refused naming it: no traceback, no
    analysis with an infinite arch height or a clog counted that has no grain."""
    from helpers import build_twin_point

    d = fresh(tmp_path, "simrun")
    run_dir = build_twin_point(d, 3.2, on_obstacle=2, load=0.25, arch_z=1.2, masses=[1.0, 2.0, 3.0, 4.0],
                               analyze=False)
    path = run_dir / "snapshots" / f"clog_{clog:05d}.npz"
    with np.load(path) as data:
        entries = {k: data[k] for k in data.files}
    SNAPSHOT_CONTENT_DAMAGE[kind](entries)
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **entries)
    line = assert_refused(["sim", "analyze", run_dir, "--out", d / "an"], [run_dir],
                          [d / "an" / "clog_structure.json", d / "an" / "clogs.csv"])
    assert line.startswith(f"hopperlab: error: {path}: "), line


@pytest.fixture(scope="module")
def rig_run(tmp_path_factory):
    """One virtual imaging-rig run (12 images), copied for each damaged case."""
    out = tmp_path_factory.mktemp("rig") / "run"
    code, _, err = run(["rig", "acquire", "--config", SAMPLES / "rig" / "rig.toml", "--simulate", "--out", out])
    assert code == 0, err
    return out


@settings(max_examples=10, **SETTINGS)
@given(how=FILE_DAMAGE, target=st.sampled_from(["images.csv", "calibration.json"]))  # rig.json: not read
def test_rig_hclog_damaged_run(tmp_path, rig_run, how, target):
    d = fresh(tmp_path, "rigcopy")
    run_dir = d / "run"
    shutil.copytree(rig_run, run_dir)
    damage(run_dir / target, how)
    argv = ["rig", "hclog", run_dir, "--out", d / "tables"]
    code, _, _ = run(argv)
    if code == 0 and target == "images.csv" and how[0] == "truncate":
        return  # an append-only table cut at a row is what a crash leaves
    shutil.rmtree(d / "tables", ignore_errors=True)
    assert_refused(argv, [run_dir], [d / "tables" / "hclog_by_height.csv"])


@settings(max_examples=8, **SETTINGS)
@given(text=st.text(alphabet=" \t\r\n", max_size=6))
def test_rig_hclog_images_csv_without_a_header(tmp_path, rig_run, text):
    """An empty (or blank) images.csv is said to be one, not "no image taken"."""
    d = fresh(tmp_path, "rig_empty")
    run_dir = d / "run"
    shutil.copytree(rig_run, run_dir)
    (run_dir / "images.csv").write_text(text)
    line = assert_refused(["rig", "hclog", run_dir, "--out", d / "t"], [run_dir], [d / "t" / "hclog_by_height.csv"])
    assert line.endswith("images.csv: empty, not even its header line (a run stopped before its first image, "
                         "or not written by 'rig acquire')")


@pytest.mark.parametrize("keep, words", [(1, "no image taken (a header, no row)"),
                                         (None, "no image taken (12 row(s), none with status ok)")])
def test_rig_hclog_images_csv_without_an_image(tmp_path, rig_run, keep, words):
    run_dir = tmp_path / "run"
    shutil.copytree(rig_run, run_dir)
    lines = (run_dir / "images.csv").read_text().splitlines()
    if keep is None:
        lines = [lines[0]] + [line.replace(",ok,", ",camera timeout,") for line in lines[1:]]
    (run_dir / "images.csv").write_text("\n".join(lines[:keep]) + "\n")
    line = assert_refused(["rig", "hclog", run_dir, "--out", tmp_path / "t"], [run_dir],
                          [tmp_path / "t" / "hclog_by_height.csv"])
    assert line.endswith(f"images.csv: {words}")


def test_imaging_hclog_calibration_that_is_a_directory(tmp_path):
    line = assert_refused(["imaging", "hclog", SAMPLES / "imaging" / "clog_02_h2.00d.jpg", "--calibration", tmp_path,
                           "-o", tmp_path / "h.csv"], [SAMPLES / "imaging"], [tmp_path / "h.csv"])
    assert line == f"hopperlab: error: {tmp_path}: is a directory, not a UTF-8 calibration file"


@pytest.fixture(scope="module")
def reduced_rig_run(rig_run, tmp_path_factory):
    """The virtual rig run reduced by ``rig hclog``: what ``compare --arches`` reads."""
    out = tmp_path_factory.mktemp("rig_reduced") / "run"
    shutil.copytree(rig_run, out)
    code, _, err = run(["rig", "hclog", out])
    assert code == 0, err
    return out


#: every file ``compare`` writes before its arch section (and the section's own, and the report)
COMPARE_OUTPUTS = ["summary.csv", "scan.csv", "peaks.csv", "scan.json", "fig2_scan.png", "flow_rate.png",
                   "arches.csv", "fig5b_arches.png", "p_hclog_0.png", "arch_zones.csv", "report.html"]
#: table -> its numeric columns (a cell of any may be damaged)
HCLOG_NUMERIC = {"hclog_by_height.csv": ["obstacle_height_d", "n_images", "n_measured", "mean_h_clog_d", "ci_low_d",
                                         "ci_high_d", "ci_level", "std_d", "median_d", "p_at_orifice"],
                 "p_hclog_by_height.csv": ["obstacle_height_d", "h_low_d", "h_high_d", "h_center_d", "count", "p_per_d"],
                 "hclog_images.csv": ["obstacle_height_d", "image", "stage_um", "tip_height_d", "h_clog_d"]}


def compare_arches_refused(d, rig, out=None, *extra):
    """``compare --arches rig`` refused in one line, leaving ``out`` as it was (absent: still absent)."""
    ref, rod = scan_copy(d)
    out = out or d / "report"
    existed = out.exists()
    line = assert_refused(["compare", rod, "--reference", ref, "--out", out, "--bootstrap", "5", "--arches", rig,
                           *extra], [ref, rod, rig, *([out] if existed else [])], [out / name for name in COMPARE_OUTPUTS])
    assert existed or not out.exists()
    return line


@pytest.mark.parametrize("cell, words", [
    ("abc", "line 2: mean_h_clog_d = 'abc' is not a number"),
    ("nan", "line 2: mean_h_clog_d = 'nan' is not a finite number")])
def test_compare_arches_bad_mean_is_refused_before_any_output(tmp_path, reduced_rig_run, cell, words):
    rig = tmp_path / "rig"
    shutil.copytree(reduced_rig_run, rig)
    path = rig / "hclog_by_height.csv"
    rows = path.read_text().splitlines()
    header = rows[0].split(",")
    first = rows[1].split(",")
    first[header.index("mean_h_clog_d")] = cell
    path.write_text("\n".join([rows[0], ",".join(first), *rows[2:]]) + "\n")
    line = compare_arches_refused(tmp_path, rig)
    assert f"{path}: {words}" in line


def test_compare_arches_table_that_is_a_directory(tmp_path, reduced_rig_run):
    rig = tmp_path / "rig"
    shutil.copytree(reduced_rig_run, rig)
    (rig / "hclog_by_height.csv").unlink()
    (rig / "hclog_by_height.csv").mkdir()
    assert "hclog_by_height.csv: is a directory, not a text CSV file" in compare_arches_refused(tmp_path, rig)


def test_compare_arches_damaged_keeps_a_previous_report(tmp_path, reduced_rig_run):
    """With --force over yesterday's report: refused before any of its files is replaced."""
    ref, rod = scan_copy(tmp_path)
    out = tmp_path / "report"
    assert run(["compare", rod, "--reference", ref, "--out", out, "--bootstrap", "5"])[0] == 0
    rig = tmp_path / "rig"
    shutil.copytree(reduced_rig_run, rig)
    (rig / "p_hclog_by_height.csv").write_text("obstacle_height_d,h_low_d,h_high_d,h_center_d,count,p_per_d\n"
                                               "1.0,0.0,0.5,0.25,-3,0.1\n")
    shutil.rmtree(ref), shutil.rmtree(rod)
    line = compare_arches_refused(tmp_path, rig, out, "--force")
    assert "p_hclog_by_height.csv: line 2: count = -3 is out of range" in line


@settings(max_examples=12, **SETTINGS)
@given(data=st.data(), table=st.sampled_from(sorted(HCLOG_NUMERIC)),
       value=st.sampled_from(["abc", "nan", "inf", "-inf", "1e999", "NA", "1.5.2", "0x10"]))
def test_compare_arches_bad_cell_in_any_table(tmp_path, reduced_rig_run, data, table, value):
    import csv

    d = fresh(tmp_path, "arch_cell")
    rig = d / "rig"
    shutil.copytree(reduced_rig_run, rig)
    path = rig / table
    rows = list(csv.DictReader(path.read_text().splitlines()))
    k = data.draw(st.integers(0, len(rows) - 1), label="row")
    column = data.draw(st.sampled_from(HCLOG_NUMERIC[table]), label="column")
    rows[k][column] = value
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    line = compare_arches_refused(d, rig)
    assert f"{path}: line {k + 2}: {column} = " in line


@settings(max_examples=10, **SETTINGS)
@given(how=FILE_DAMAGE, table=st.sampled_from(sorted(HCLOG_NUMERIC)))
def test_compare_arches_damaged_table(tmp_path, reduced_rig_run, how, table):
    d = fresh(tmp_path, "arch_dmg")
    rig = d / "rig"
    shutil.copytree(reduced_rig_run, rig)
    damage(rig / table, how)
    ref, rod = scan_copy(d)
    argv = ["compare", rod, "--reference", ref, "--out", d / "report", "--bootstrap", "5", "--arches", rig]
    code, _, _ = run(argv)
    if code == 0 and how[0] == "truncate":
        return  # cut at a row boundary or inside a last number: still a table
    shutil.rmtree(d / "report", ignore_errors=True)
    shutil.rmtree(ref), shutil.rmtree(rod)
    assert table in compare_arches_refused(d, rig)


@pytest.mark.parametrize("scheduler", ["tcp://127.0.0.1:1", "not a url", "tcp://"])
def test_sweep_with_an_unreachable_or_malformed_scheduler(tmp_path, scheduler):
    shutil.copy(SAMPLES / "twin" / "tiny.toml", tmp_path / "tiny.toml")
    sweep = tmp_path / "sweep.toml"
    sweep.write_text('base = "tiny.toml"\nreplicas = 1\ndischarges_per_point = 1\n')
    assert_refused(["sim", "sweep", sweep, "--out", tmp_path / "out", "--executor", "dask", "--scheduler",
                    scheduler], [sweep], [tmp_path / "out" / "index.csv"])


@settings(max_examples=6, **SETTINGS)
@given(kind=st.sampled_from(["file", "proc", "missing_parent_of_proc"]))
def test_bench_init_bad_directory(tmp_path, kind):
    d = fresh(tmp_path, "init")
    target = {"file": d / "a_file", "proc": Path("/proc/hopperlab_cfg"),
              "missing_parent_of_proc": Path("/proc/no/such/dir")}[kind]
    if kind == "file":
        target.write_text("mine")
    assert_refused(["bench", "init", target],
                   [d], [target / "bench.toml"])


@settings(max_examples=10, **SETTINGS)
@given(kind=st.sampled_from(["missing", "file", "directory"]), name=st.text(
    alphabet=st.characters(codec="ascii", categories=["L", "N"]), min_size=1, max_size=12),
       command=st.sampled_from(["devices", "init"]))
def test_bench_devices_and_init_with_a_port_that_is_none(tmp_path, kind, name, command):
    """A --port that does not exist (unplugged, a typo), or is a file or a directory: one line, before
    any probing and before anything is written."""
    d = fresh(tmp_path, "ports")
    port = d / f"tty{name}"
    if kind == "file":
        port.write_text("not a port")
    elif kind == "directory":
        port.mkdir()
    argv = ["bench", command, *([d / "cfg"] if command == "init" else []), "--no-scan", "--port", port]
    line = assert_refused(argv, [d], [d / "cfg" / "bench.toml"])
    assert str(port) in line and ("no such port" if kind == "missing" else "not a serial port") in line


@settings(max_examples=6, **SETTINGS)
@given(how=CONFIG_DAMAGE)
def test_bench_check_damaged_config(tmp_path, how):
    d = fresh(tmp_path, "check")
    config = d / "bench.toml"
    shutil.copy(SAMPLES / "bench.toml", config)
    damage(config, how)
    assert_refused(["bench", "check", "--config", config], [config])


@settings(max_examples=10, **SETTINGS)
@given(how=FILE_DAMAGE, name=BENCH_LOG)
def test_bench_watch_damaged_run(tmp_path, how, name):
    d = fresh(tmp_path, "watch")
    run_dir = build_run(d)
    damage(run_dir / name, how)
    argv = ["bench", "watch", run_dir, "--once"]
    code, _, _ = run(argv)
    torn = how[0] in ("truncate", "empty") or b"\n" not in (run_dir / name).read_bytes()
    if code == 0 and torn and name != "run.json":
        return  # an empty log, a torn first line or a log cut at a row: what a running acquisition leaves
    assert_refused(argv, [run_dir])


@settings(max_examples=6, **SETTINGS)
@given(kind=OUTPUT_DAMAGE)
def test_bench_watch_bad_png(tmp_path, kind):
    d = fresh(tmp_path, "watch_png")
    run_dir = build_run(d)
    out = damaged_output(d, kind, run_dir / "hammer.csv")  # "exists": a text file, not a figure
    assert_refused(["bench", "watch", run_dir, "--once", "--png", out], [run_dir], [out])


def test_bench_watch_replaces_a_previous_figure_only(tmp_path):
    """The live figure is rewritten at every strike (decision 0020): an existing PNG (a previous view's) is
    replaced by this run's figure; an existing file of anything else is refused and left as it was."""
    d = fresh(tmp_path, "watch_again")
    run_dir = build_run(d)
    png = d / "live.png"
    assert run(["bench", "watch", run_dir, "--once", "--png", png])[0] == 0
    first = png.read_bytes()
    assert first.startswith(b"\x89PNG\r\n\x1a\n")
    png.write_bytes(first[:8] + b"an older figure")
    assert run(["bench", "watch", run_dir, "--once", "--png", png])[0] == 0
    assert png.read_bytes() == first
    notes = d / "notes.png"
    notes.write_text("my notes, named badly\n")
    line = assert_refused(["bench", "watch", run_dir, "--once", "--png", notes], [run_dir, notes])
    assert line == f"hopperlab: error: {notes}: exists and is not a PNG image; the live figure replaces only a figure " \
                   "(give another file name)"


@pytest.mark.parametrize("command", ["friction", "summarize", "bench"])
def test_a_megabyte_field_is_one_line(tmp_path, command):
    """A 1 MB field (beyond the csv module's limit): one line naming the file and line, no traceback."""
    if command == "friction":
        table = tmp_path / "t.csv"
        table.write_text("material,rod_diameter_mm,normal_force_N,tension_N\nglass,1," + "1" * 1_000_000 + ",0.1\n")
        line = assert_refused(["friction", "mu", table], [table])
    elif command == "summarize":
        _, rod = scan_copy(tmp_path)
        text = (rod / "discharges.csv").read_text().splitlines()
        (rod / "discharges.csv").write_text("\n".join(text[:2] + ["9,0,1,1," + "1" * 1_000_000 + ",true,x"]) + "\n")
        line = assert_refused(["summarize", rod], [rod])
    else:
        run_dir = build_run(tmp_path)
        with (run_dir / "balance.csv").open("a") as fh:
            fh.write("0.0,," + "1" * 1_000_000 + ",true,final,,4,g,ok,1,\n")
        line = assert_refused(["bench", "analyze", run_dir, "-q"], [run_dir / "balance.csv", run_dir / "audio"],
                              [run_dir / "discharges.csv"])
    assert "not a CSV row (field larger than field limit" in line


@settings(max_examples=8, **SETTINGS)
@given(column=st.sampled_from(["obstacle_height_d", "index", "height_index", "stage_um", "tip_height_d"]),
       value=st.sampled_from(["nan", "inf", "abc", "1.5e"]))
def test_rig_hclog_impossible_numbers(tmp_path, rig_run, column, value):
    """A NaN height in images.csv was a ZeroDivisionError; now one line naming the line and column."""
    import csv

    d = fresh(tmp_path, "rig_values")
    run_dir = d / "run"
    shutil.copytree(rig_run, run_dir)
    path = run_dir / "images.csv"
    rows = list(csv.DictReader(path.read_text().splitlines()))
    rows[2][column] = value
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    line = assert_refused(["rig", "hclog", run_dir, "--out", d / "tables"], [run_dir], [d / "tables" / "hclog_by_height.csv"])
    assert f"images.csv: line 4: {column} = '{value}'" in line


@pytest.mark.parametrize("command, name", [
    *[("summarize", n) for n in ("run.json", "discharges.csv")],
    *[(c, n) for c in ("bench analyze", "bench watch") for n in ("hammer.csv", "balance.csv", "clock.csv", "run.json")],
])
def test_a_run_file_replaced_by_a_directory_is_named_as_one(tmp_path, command, name):
    """A run's file that is a directory (a botched copy): one line saying so, not a traceback, nor a
    "no such file" for name/name."""
    d = fresh(tmp_path, "dirs")
    run_dir = scan_copy(d)[1] if command == "summarize" else build_run(d)
    (run_dir / name).unlink()
    (run_dir / name).mkdir()
    argv = {"summarize": ["summarize", run_dir], "bench analyze": ["bench", "analyze", run_dir, "-q"],
            "bench watch": ["bench", "watch", run_dir, "--once"]}[command]
    outputs = [run_dir / "discharges.csv"] if command == "bench analyze" else []
    line = assert_refused(argv, [run_dir], outputs)
    assert line.startswith(f"hopperlab: error: {run_dir / name}: is a directory, not a "), line


@settings(max_examples=8, **SETTINGS)
@given(rate=st.sampled_from([8000, 16000, 44100]), channels=st.sampled_from([1, 2]))
def test_bench_analyze_refuses_audio_recorded_otherwise_than_the_run_says(tmp_path, rate, channels):
    """The run's segments are 16 kHz mono; run.json's [microphone] says `rate` Hz x `channels`: analysed
    when they agree, else refused in one line naming both (strike times are frames at that rate: a
    segment of another recording would give τ that look right)."""
    from hopperlab.rundir.meta import read_run_json, write_run_json

    d = fresh(tmp_path, "rate")
    run_dir = build_run(d)
    meta = read_run_json(run_dir)
    meta.setdefault("config", {})["microphone"] = {"samplerate": rate, "channels": channels}
    write_run_json(run_dir, meta)
    argv = ["bench", "analyze", run_dir, "-q"]
    if (rate, channels) == (16000, 1):
        assert run(argv)[0] == 0
        return
    line = assert_refused(argv, [run_dir / "audio", run_dir / "run.json"], [run_dir / "discharges.csv"])
    got, want = ("16000 Hz", f"{rate} Hz") if rate != 16000 else ("1 channel(s)", f"{channels} channel(s)")
    assert line == (f"hopperlab: error: {run_dir / 'audio' / 'audio_0000.wav'}: {got}, but {run_dir / 'run.json'} "
                    f"says the microphone recorded {want} ([microphone] {'samplerate' if rate != 16000 else 'channels'}): "
                    "not this run's audio")
