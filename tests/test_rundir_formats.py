"""The run directory's formats (hopperlab.rundir): append-only logs survive a torn last line,
corrupt files are one clear InputError naming the file, tables round-trip through their one
writer and reader, and every shipped run directory reads back under its format."""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hopperlab.errors import InputError
from hopperlab.rundir.benchlogs import (BALANCE_COLUMNS, HAMMER_COLUMNS, open_bench_log, read_bench_log, read_rows,
                                        segment_path, segment_paths)
from hopperlab.rundir.discharges import load_run
from hopperlab.rundir.meta import read_rig_json
from hopperlab.rundir.rigtables import (HCLOG_FILES, HCLOG_HEIGHT_COLUMNS, IMAGE_COLUMNS, read_hclog_tables,
                                        read_image_rows, write_hclog_tables)
from hopperlab.rundir.snapshots import read_snapshot, snapshot_path, write_snapshot

from helpers import build_twin_point, twin_geometry

ROOT = Path(__file__).resolve().parents[1]


def test_a_bench_log_continues_after_a_torn_last_line(tmp_path):
    with open_bench_log(tmp_path, "hammer.csv") as log:
        log.write({"strike": 0, "seq": 1, "host_time_s": 10.5, "status": "ok"})
    with open(tmp_path / "hammer.csv", "a", encoding="utf-8") as fh:
        fh.write("2,11.7,")  # a crash in the middle of the second row
    rows = read_bench_log(tmp_path, "hammer.csv")
    assert [(r["strike"], r["host_time_s"]) for r in rows] == [("0", "10.5")]
    with open_bench_log(tmp_path, "hammer.csv") as log:  # resume: the torn line is cut, not glued to
        log.write({"strike": 1, "seq": 2, "host_time_s": 12.0, "status": "retried"})
    rows = read_rows(tmp_path / "hammer.csv", HAMMER_COLUMNS)
    assert [(r["strike"], r["status"]) for r in rows] == [("0", "ok"), ("1", "retried")]
    assert list(rows[0]) == HAMMER_COLUMNS


def test_bench_log_errors_name_the_file(tmp_path):
    with pytest.raises(InputError, match=r"balance.csv: no such file \(not a bench run directory\?\)"):
        read_bench_log(tmp_path, "balance.csv")
    (tmp_path / "balance.csv").write_text("host_time_s,mass_g\n1.0,2.0\n")
    with pytest.raises(InputError, match="balance.csv: line 1: missing column"
                                         r"\(s\) audio_time_s, stable, purpose, raw"):
        read_bench_log(tmp_path, "balance.csv")
    (tmp_path / "balance.csv").write_bytes(b"host_time_s\n\xff\xfe\n")
    with pytest.raises(InputError, match="balance.csv: not a text CSV file"):
        read_bench_log(tmp_path, "balance.csv")
    assert read_rows(tmp_path / "clock.csv") == []  # a log not written yet has no rows
    (tmp_path / "clock.csv").write_text("host_time_s,stre")  # created, header torn by a crash
    assert read_rows(tmp_path / "clock.csv", BALANCE_COLUMNS) == []


def test_audio_segments_are_found_in_order(tmp_path):
    for i in (10, 2, 0):
        segment_path(tmp_path, i).write_bytes(b"")
    (tmp_path / "audio_x.wav").write_bytes(b"")  # not a segment
    assert [p.name for p in segment_paths(tmp_path)] == ["audio_0000.wav", "audio_0002.wav", "audio_0010.wav"]


def test_images_csv_skips_a_torn_row_and_refuses_a_foreign_table(tmp_path):
    rows = ",".join(IMAGE_COLUMNS) + "\n0,0,1.0,0,images/h1.00d/h1.00d_0000.png,5.0,,100,100,1.2,ok,1,\n1,0,1.0"
    (tmp_path / "images.csv").write_text(rows)
    (row,) = read_image_rows(tmp_path)
    assert row["file"] == "images/h1.00d/h1.00d_0000.png" and row["tip_height_d"] == "1.2"
    (tmp_path / "images.csv").write_text("index,file\n0,a.png\n")
    with pytest.raises(InputError, match="images.csv: line 1: missing column"):
        read_image_rows(tmp_path)
    with pytest.raises(InputError, match="no such file"):
        read_image_rows(tmp_path / "nothing")


def test_hclog_tables_round_trip_and_check_their_columns(tmp_path):
    heights = [{"obstacle_height_d": 1.0, "n_images": 3, "n_measured": 2, "mean_h_clog_d": 1.25, "ci_low_d": 0.5,
                "ci_high_d": 2.0, "std_d": None}]
    images = [{"file": "a.png", "obstacle_height_d": 1.0, "image": 0, "stage_um": 10.0, "tip_height_d": 1.2,
               "h_clog_d": 1.0, "error": None}]
    paths = write_hclog_tables({"heights": heights, "images": images, "histograms": []}, tmp_path)
    assert sorted(p.name for p in paths.values()) == sorted(name for name, _ in HCLOG_FILES.values())
    t = read_hclog_tables(tmp_path)
    assert list(t["heights"].columns) == HCLOG_HEIGHT_COLUMNS
    # a table written before ci_level was recorded still reads, without it
    older = pd.read_csv(tmp_path / "hclog_by_height.csv").drop(columns=["ci_level"])
    older.to_csv(tmp_path / "hclog_by_height.csv", index=False)
    assert "ci_level" not in read_hclog_tables(tmp_path)["heights"]
    write_hclog_tables({"heights": heights, "images": images, "histograms": []}, tmp_path)
    assert t["heights"]["mean_h_clog_d"].tolist() == [1.25] and np.isnan(t["heights"]["std_d"].iloc[0])
    assert t["images"]["h_clog_d"].tolist() == [1.0] and len(t["histograms"]) == 0
    (tmp_path / "p_hclog_by_height.csv").unlink()
    assert read_hclog_tables(tmp_path)["histograms"] is None  # optional
    (tmp_path / "hclog_images.csv").write_text("file,h_clog_d\na.png,1.0\n")
    with pytest.raises(InputError, match="hclog_images.csv: missing column.*obstacle_height_d"):
        read_hclog_tables(tmp_path)
    (tmp_path / "hclog_by_height.csv").unlink()
    with pytest.raises(InputError, match=r"hclog_by_height.csv: no such file \(run .* first\)"):
        read_hclog_tables(tmp_path)


def test_rig_json_errors(tmp_path):
    with pytest.raises(InputError, match="rig.json: no such file"):
        read_rig_json(tmp_path)
    (tmp_path / "rig.json").write_text("{")
    with pytest.raises(InputError, match="rig.json: not valid JSON"):
        read_rig_json(tmp_path)
    (tmp_path / "rig.json").write_text("[1]")
    with pytest.raises(InputError, match="rig.json: expected a JSON object"):
        read_rig_json(tmp_path)
    (tmp_path / "rig.json").write_text(json.dumps({"geometry": {"outlet_d": 5}}))
    with pytest.raises(InputError, match="missing geometry.obstacle_diameter_d"):
        read_rig_json(tmp_path)
    (tmp_path / "rig.json").write_text(json.dumps({"kind": "imaging-rig", "geometry": {"obstacle_diameter_d": 0.5}}))
    assert read_rig_json(tmp_path / "rig.json")["geometry"]["obstacle_diameter_d"] == 0.5


def test_a_torn_snapshot_is_an_input_error(tmp_path):
    path = snapshot_path(tmp_path, 3)
    write_snapshot(path, index=3, time_tau=12.5, geometry=twin_geometry(None),
                   id=np.arange(2), x=np.zeros((2, 3)), radius=np.full(2, 0.5), v=np.zeros((2, 3)),
                   pair_id=np.array([[0, 1]]), pair_fn=np.ones((1, 3)), pair_ft=np.zeros((1, 3)),
                   wall_id=np.array([0]), wall_part=np.array([0]), wall_f=np.ones((1, 3)))
    snap = read_snapshot(path)
    assert snap["index"] == 3 and snap["time_tau"] == 12.5 and snap["geometry"] == twin_geometry(None)
    assert [p.name for p in tmp_path.joinpath("snapshots").iterdir()] == ["clog_00003.npz"]  # no temp file left
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="clog_00003.npz: not a readable .npz snapshot"):
        read_snapshot(path)
    path.write_bytes(b"")
    with pytest.raises(InputError, match="not a readable .npz snapshot"):
        read_snapshot(path)


# -- what a snapshot holds -----------------------------------------------------------------------
HYPO = dict(deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _raw(path):
    """Every entry of a snapshot file as ``numpy.load`` gives it."""
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def _save_raw(path, entries):
    """Write entries as they are, past :func:`write_snapshot` (which would not write most damage)."""
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **entries)


def _geo_text(**change):
    geo = twin_geometry(3.2)
    for key, value in change.items():
        if value is _DROP:
            geo.pop(key)
        else:
            geo[key] = value
    return np.array(json.dumps(geo))


_DROP = object()
# name -> (change of clog 2 of build_twin_point, which has 6 grains, no grain contact, 3 wall contacts; the message)
DAMAGED_SNAPSHOTS = {
    "x_two_columns": (lambda e: e.update(x=e["x"][:, :2]), "array 'x' has shape (6, 2), expected (N, 3)"),
    "radius_short": (lambda e: e.update(radius=e["radius"][:4]),
                     "array 'radius' has 4 rows but 'id' has 6: both hold one row per grain"),
    "x_z_infinite": (lambda e: e["x"].__setitem__((slice(None), 2), np.inf),
                     "array 'x' holds a non-finite value at row 0 ([0.9, 0.0, inf])"),
    "v_nan": (lambda e: e["v"].__setitem__((3, 1), np.nan), "array 'v' holds a non-finite value at row 3"),
    "no_grains": (lambda e: e.update(id=e["id"][:0], x=e["x"][:0], radius=e["radius"][:0], v=e["v"][:0],
                                     wall_id=e["wall_id"][:0], wall_part=e["wall_part"][:0], wall_f=e["wall_f"][:0]),
                  "holds no grains; a clog snapshot holds every grain of the run"),
    "radius_zero": (lambda e: e["radius"].__setitem__(2, 0.0), "array 'radius' must be > 0, got 0.0 at row 2"),
    "id_twice": (lambda e: e["id"].__setitem__(1, 1), "array 'id' names a grain twice"),
    "id_float": (lambda e: e.update(id=e["id"].astype(float)), "array 'id' must hold integers, got float64"),
    "x_text": (lambda e: e.update(x=e["x"].astype(str)), "array 'x' must hold numbers"),
    "wall_id_stray": (lambda e: e["wall_id"].__setitem__(0, 99), "array 'wall_id' names grain 99, which is not in 'id'"),
    "pair_id_stray": (lambda e: e.update(pair_id=np.array([[1, 70]]), pair_fn=np.zeros((1, 3)), pair_ft=np.zeros((1, 3))),
                      "array 'pair_id' names grain 70, which is not in 'id'"),
    "pair_fn_columns": (lambda e: e.update(pair_fn=np.zeros((0, 2))), "array 'pair_fn' has shape (0, 2), expected (P, 3)"),
    "wall_part_unknown": (lambda e: e["wall_part"].__setitem__(1, 7),
                          "array 'wall_part' holds 7; expected 0 (cone), 1 (cylinder), 2 (obstacle)"),
    "wall_f_missing": (lambda e: e.pop("wall_f"), "missing array 'wall_f'"),
    "index_missing": (lambda e: e.pop("index"), "missing 'index'"),
    "index_fraction": (lambda e: e.update(index=np.array(2.5)), "'index' must be an integer"),
    "time_infinite": (lambda e: e.update(time_tau=np.array(np.inf)), "'time_tau' must be a finite number"),
    "version_2": (lambda e: e.update(version=np.array(2)), "snapshot version 2; this hopperlab reads version 1"),
    "geometry_not_json": (lambda e: e.update(geometry=np.array("not json {")), "geometry is not valid JSON"),
    "geometry_list": (lambda e: e.update(geometry=np.array("[1, 2]")), "geometry must be a JSON object, got list"),
    "outlet_missing": (lambda e: e.update(geometry=_geo_text(outlet_d=_DROP)), "geometry.outlet_d: required key missing"),
    "outlet_text": (lambda e: e.update(geometry=_geo_text(outlet_d="3")),
                    "geometry.outlet_d must be a finite number, got '3'"),
    "outlet_negative": (lambda e: e.update(geometry=_geo_text(outlet_d=-3.0)), "geometry.outlet_d must be > 0, got -3.0"),
    "obstacle_cube": (lambda e: e.update(geometry=_geo_text(obstacle="cube")),
                      "geometry.obstacle must be one of none, rod, sphere, got 'cube'"),
    "obstacle_height_missing": (lambda e: e.update(geometry=_geo_text(obstacle_height_d=_DROP)),
                                "geometry.obstacle_height_d is required with obstacle = 'sphere'"),
    "obstacle_missing": (lambda e: e.update(geometry=_geo_text(obstacle=_DROP)), "geometry.obstacle: required key missing"),
    "cylinder_missing": (lambda e: e.update(geometry=_geo_text(cylinder_radius_d=_DROP)),
                         "geometry.cylinder_radius_d: required key missing"),
    "cylinder_huge": (lambda e: e.update(geometry=_geo_text(cylinder_radius_d=500.0)),
                      "geometry.cylinder_radius_d must be <= 100"),
}


@pytest.fixture(scope="module")
def twin_point(tmp_path_factory):
    """build_twin_point's run (sphere at h = 3.2 d): four clog snapshots of known structure."""
    return build_twin_point(tmp_path_factory.mktemp("twin"), 3.2, on_obstacle=2, load=0.25, arch_z=1.2,
                            masses=[1.0, 2.0, 3.0, 4.0], analyze=False)


def test_the_twin_points_snapshots_read_as_written(twin_point):
    snap = read_snapshot(snapshot_path(twin_point, 2))
    assert snap["index"] == 2 and snap["time_tau"] == 2.0 and snap["version"] == 1
    assert snap["geometry"] == twin_geometry(3.2)
    assert snap["x"].shape == (6, 3) and snap["x"][:3, 2].tolist() == [1.2, 1.3, 1.25]
    assert snap["wall_id"].tolist() == [1, 4, 5] and snap["wall_part"].tolist() == [2, 0, 0]


@pytest.mark.parametrize("name", sorted(DAMAGED_SNAPSHOTS))
def test_a_snapshot_holding_what_no_clog_can_is_refused(tmp_path, twin_point, name):
    change, message = DAMAGED_SNAPSHOTS[name]
    entries = _raw(snapshot_path(twin_point, 2))
    change(entries)
    path = tmp_path / "clog_00002.npz"
    _save_raw(path, entries)
    with pytest.raises(InputError) as caught:
        read_snapshot(path)
    text = str(caught.value)
    assert text.startswith(f"{path}: ") and message in text and "\n" not in text, text


def _sound_snapshot(n, p, w, seed):
    """A snapshot of ``n`` grains in the hopper, ``p`` grain contacts and ``w`` wall contacts."""
    rng = np.random.default_rng(seed)
    ids = rng.permutation(10 * n)[:n] + 1
    return {"id": ids, "x": rng.uniform([-2, -2, 0], [2, 2, 6], size=(n, 3)),
            "radius": rng.uniform(0.4, 0.6, size=n), "v": rng.normal(size=(n, 3)),
            "pair_id": rng.choice(ids, size=(p, 2)), "pair_fn": rng.normal(size=(p, 3)),
            "pair_ft": rng.normal(size=(p, 3)), "wall_id": rng.choice(ids, size=w),
            "wall_part": rng.integers(0, 3, size=w), "wall_f": rng.normal(size=(w, 3))}


ARRAY_DAMAGE = st.sampled_from(["missing", "columns", "rows", "nonfinite", "dtype"])


@settings(max_examples=60, **HYPO)
@given(n=st.integers(1, 30), p=st.integers(0, 20), w=st.integers(0, 10), seed=st.integers(0, 2**16),
       key=st.sampled_from(["id", "x", "radius", "v", "pair_id", "pair_fn", "pair_ft", "wall_id", "wall_part",
                            "wall_f"]),
       how=ARRAY_DAMAGE, row=st.integers(0, 10**6), bad=st.sampled_from([np.nan, np.inf, -np.inf]))
def test_any_damaged_array_is_one_line_naming_the_snapshot(tmp_path, n, p, w, seed, key, how, row, bad):
    """A sound snapshot reads back exactly; one array damaged in any way is an InputError
    naming the file and that array, never another exception."""
    arrays = _sound_snapshot(n, p, w, seed)
    path = tmp_path / "clog_00001.npz"
    write_snapshot(path, index=1, time_tau=0.5, geometry=twin_geometry(2.6), **arrays)
    back = read_snapshot(path)
    assert back["geometry"] == twin_geometry(2.6) and all(np.array_equal(back[k], v) for k, v in arrays.items())
    a = arrays[key]
    if how == "missing":
        del arrays[key]
    elif how == "columns":
        arrays[key] = a[:, None] if a.ndim == 1 else np.concatenate([a, a[:, :1]], axis=1)
    elif how == "rows":
        arrays[key] = np.concatenate([a, a[:1] if len(a) else np.zeros((1, *a.shape[1:]), a.dtype)])
    elif how == "dtype":
        arrays[key] = a.astype(float if a.dtype.kind in "iu" else str)
    elif len(a) and a.dtype.kind == "f":
        a = a.copy()
        a.reshape(-1)[row % a.size] = bad
        arrays[key] = a
    else:
        return  # no float to make non-finite (an id array, or no rows)
    entries = _raw(path)
    entries.pop(key)
    _save_raw(path, {**entries, **arrays})
    with pytest.raises(InputError) as caught:
        read_snapshot(path)
    text = str(caught.value)
    assert text.startswith(f"{path}: ") and "\n" not in text, text
    assert repr(key) in text or (how == "rows" and "both hold one row per" in text), text



@settings(max_examples=80, **HYPO)
@given(n=st.integers(1, 30), seed=st.integers(0, 2**16), row=st.integers(0, 10**6), axis=st.integers(0, 2),
       value=st.floats(-1e300, 1e300, allow_nan=False))
def test_a_grain_outside_the_twins_box_is_refused(tmp_path, n, seed, row, axis, value):
    """Finite but absurd positions (1e200 d) used to read as a clog whose every arch height is null.
    A centre outside the twin's box (|x|, |y| <= R + 1 d, -4 d <= z <= 1e4 d) is now one line naming
    the grain; anywhere inside reads back exactly."""
    arrays = _sound_snapshot(n, 0, 0, seed)
    k = row % n
    arrays["x"][k, axis] = value
    path = tmp_path / "clog_00001.npz"
    write_snapshot(path, index=1, time_tau=0.5, geometry=twin_geometry(2.6), **arrays)
    inside = abs(value) <= 6.0 if axis < 2 else -4.0 <= value <= 1e4  # twin_geometry: R = 5 d
    if inside:
        assert read_snapshot(path)["x"][k, axis] == value
        return
    with pytest.raises(InputError) as caught:
        read_snapshot(path)
    text = str(caught.value)
    assert text.startswith(f"{path}: array 'x' puts grain {int(arrays['id'][k])} at ") and "\n" not in text
    assert "outside the twin's box (|x|, |y| <= 6 d, -4 d <= z <= 10000 d)" in text

JSON_VALUES = st.recursive(st.none() | st.booleans() | st.integers(-10, 10) | st.floats(allow_nan=True)
                           | st.text(max_size=6), lambda inner: st.lists(inner, max_size=3)
                           | st.dictionaries(st.text(max_size=4), inner, max_size=3), max_leaves=6)


def _value(numbers):
    """Mostly numbers in a range (the hoppers worth reading and their near misses), else any JSON or no key."""
    return st.one_of(numbers, numbers, numbers, JSON_VALUES, st.just(_DROP))


GEOMETRY_VALUES = {
    "outlet_d": _value(st.floats(-5, 60)), "cylinder_radius_d": _value(st.floats(-1, 200)),
    "cone_half_angle_deg": _value(st.floats(-10, 100)),
    "obstacle": _value(st.sampled_from(["none", "rod", "sphere", "cube", "", "Sphere"])),
    "obstacle_diameter_d": _value(st.floats(-1, 6)), "obstacle_height_d": _value(st.floats(-1, 8))}


@settings(max_examples=150, **HYPO)
@given(change=st.dictionaries(st.sampled_from(sorted(GEOMETRY_VALUES)), st.just(None), max_size=3)
       .flatmap(lambda keys: st.fixed_dictionaries({k: GEOMETRY_VALUES[k] for k in keys})),
       whole=st.one_of(st.none(), st.none(), st.none(), JSON_VALUES))
def test_a_snapshot_geometry_is_a_hopper_or_refused(tmp_path, twin_point, change, whole):
    """Whatever JSON the geometry holds, the snapshot is refused in one line naming it, or it is a
    hopper the analyses run on (the arch of the twin point's clog 2 at 1.25 d, if over the outlet)."""
    from hopperlab.analysis.clog_structure import clog_location, density_rz, wall_layers

    entries = _raw(snapshot_path(twin_point, 2))
    entries["geometry"] = np.array(json.dumps(whole)) if whole is not None else _geo_text(**change)
    path = tmp_path / "clog_00002.npz"
    _save_raw(path, entries)
    try:
        snap = read_snapshot(path)
    except InputError as exc:
        assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc), exc
        return
    geo = snap["geometry"]
    h = clog_location(snap)["h_clog_d"]
    assert (h == pytest.approx(1.25)) if geo["outlet_d"] / 2 > 0.9 else math.isnan(h)  # arch grains at r = 0.9 d
    wall_layers([snap])
    density_rz([snap], geo["cylinder_radius_d"], 4.0)


SHIPPED_RUNS = sorted({p.parent for base in ("data_samples", "bench/studies/results")
                       for p in (ROOT / base).rglob("run.json")})


def test_the_shipped_run_directories_are_found():
    """The bench scan (16 runs), the twin scan (13 points), and every study replica that has written its
    table, as the studies' own index.csv files list them (they grow from session to session)."""
    import csv

    studies = 0
    for index in (ROOT / "bench" / "studies" / "results").glob("*/index.csv"):
        rows = list(csv.DictReader(index.read_text().splitlines()))
        studies += sum((index.parent / r["dir"] / "run.json").exists() for r in rows)
    scans = [p for p in SHIPPED_RUNS if p.is_relative_to(ROOT / "data_samples")]
    assert len(scans) == 16 + 13 and studies > 0 and len(SHIPPED_RUNS) == len(scans) + studies


@pytest.mark.parametrize("run", SHIPPED_RUNS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_shipped_run_reads_under_its_format(run):
    loaded = load_run(run)
    assert loaded.meta["kind"] in ("bench", "virtual-bench", "sim") and len(loaded.discharges) > 0
    assert loaded.discharges["index"].is_unique


@pytest.fixture(scope="module")
def reduced_point(tmp_path_factory, twin_point):
    """twin_point's reduced structure (analysis/), the files' bytes as written."""
    from hopperlab.analysis.clog_structure import analyze_clog_structure

    run = tmp_path_factory.mktemp("reduced") / "run"
    analyze_clog_structure(twin_point, out_dir=run / "analysis", figures=False)
    return run


@settings(max_examples=120, **HYPO)
@given(name=st.sampled_from(["clog_structure.json", "clogs.csv", "density_rz.npz"]), cut=st.floats(0, 1, exclude_max=True),
       edit=st.sampled_from(["cut", "drop_row", "garble"]), row=st.integers(0, 10**6), seed=st.integers(0, 2**16))
def test_a_damaged_reduced_structure_is_one_line_naming_it(tmp_path, reduced_point, name, cut, edit, row, seed):
    """Any of its three files cut short, a clog row lost, or a byte changed: the reader refuses it in
    one line naming the analysis directory or the file, or reads exactly what was written."""
    import shutil

    from hopperlab.rundir.structure import read_structure

    run = tmp_path / f"run{seed}"
    shutil.rmtree(run, ignore_errors=True)
    shutil.copytree(reduced_point, run)
    whole = read_structure(reduced_point)
    path = run / "analysis" / name
    data = path.read_bytes()
    if edit == "cut":
        data = data[:int(cut * len(data))]
    elif edit == "drop_row" and name == "clogs.csv":
        lines = data.decode().splitlines(keepends=True)
        del lines[1 + row % (len(lines) - 1)]
        data = "".join(lines).encode()
    else:
        i = row % len(data)
        data = data[:i] + bytes([(data[i] + 1 + seed % 255) % 256]) + data[i + 1:]
    path.write_bytes(data)
    try:
        got = read_structure(run)
    except InputError as exc:
        assert len(str(exc).splitlines()) == 1 and str(run / "analysis") in str(exc)
        return
    # read: then it is what was written (a garbled byte inside compressed data the zip's CRC
    # missed would be a wrong map; one in the JSON's text a wrong summary)
    assert got["n_clogs"] == whole["n_clogs"] and len(got["clogs"]) == len(whole["clogs"])
    assert np.array_equal(got["phi"], whole["phi"]) and np.array_equal(got["sections"]["row"], whole["sections"]["row"])
    if name != "clog_structure.json":
        pd.testing.assert_frame_equal(got["clogs"], whole["clogs"])
