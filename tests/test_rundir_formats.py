"""The run directory's formats (hopperlab.rundir): append-only logs survive a torn last line,
corrupt files are one clear InputError naming the file, tables round-trip through their one
writer and reader, and every shipped run directory reads back under its format."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hopperlab.errors import InputError
from hopperlab.rundir.benchlogs import (BALANCE_COLUMNS, HAMMER_COLUMNS, open_bench_log, read_bench_log, read_rows,
                                        segment_path, segment_paths)
from hopperlab.rundir.discharges import load_run
from hopperlab.rundir.meta import read_rig_json
from hopperlab.rundir.rigtables import (HCLOG_FILES, HCLOG_HEIGHT_COLUMNS, IMAGE_COLUMNS, read_hclog_tables,
                                        read_image_rows, write_hclog_tables)
from hopperlab.rundir.snapshots import read_snapshot, snapshot_path, write_snapshot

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
    write_snapshot(path, index=3, time_tau=12.5, geometry={"outlet_d": 3.0},
                   id=np.arange(2), x=np.zeros((2, 3)), radius=np.full(2, 0.5), v=np.zeros((2, 3)),
                   pair_id=np.array([[0, 1]]), pair_fn=np.ones((1, 3)), pair_ft=np.zeros((1, 3)),
                   wall_id=np.array([0]), wall_part=np.array([0]), wall_f=np.ones((1, 3)))
    snap = read_snapshot(path)
    assert snap["index"] == 3 and snap["time_tau"] == 12.5 and snap["geometry"] == {"outlet_d": 3.0}
    assert [p.name for p in tmp_path.joinpath("snapshots").iterdir()] == ["clog_00003.npz"]  # no temp file left
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="clog_00003.npz: not a readable .npz snapshot"):
        read_snapshot(path)
    path.write_bytes(b"")
    with pytest.raises(InputError, match="not a readable .npz snapshot"):
        read_snapshot(path)


SHIPPED_RUNS = sorted({p.parent for base in ("data_samples", "bench/studies/results")
                       for p in (ROOT / base).rglob("run.json")})


def test_the_shipped_run_directories_are_found():
    """The bench scan (16 runs), the twin scan (7), and every study replica that has written its
    table, as the studies' own index.csv files list them (they grow from session to session)."""
    import csv

    studies = 0
    for index in (ROOT / "bench" / "studies" / "results").glob("*/index.csv"):
        rows = list(csv.DictReader(index.read_text().splitlines()))
        studies += sum((index.parent / r["dir"] / "run.json").exists() for r in rows)
    scans = [p for p in SHIPPED_RUNS if p.is_relative_to(ROOT / "data_samples")]
    assert len(scans) == 16 + 7 and studies > 0 and len(SHIPPED_RUNS) == len(scans) + studies


@pytest.mark.parametrize("run", SHIPPED_RUNS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_shipped_run_reads_under_its_format(run):
    loaded = load_run(run)
    assert loaded.meta["kind"] in ("bench", "virtual-bench", "sim") and len(loaded.discharges) > 0
    assert loaded.discharges["index"].is_unique
