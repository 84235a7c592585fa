import json

import pytest

from hopperlab.errors import InputError
from hopperlab.rundir.discharges import DischargeWriter, load_run, read_discharges, write_discharges
from hopperlab.rundir.meta import new_run_meta, run_param, write_run_json

GEOM = {"outlet_d": 3.0, "obstacle": "sphere", "obstacle_diameter_d": 2.0, "obstacle_height_d": 2.5}
GRAIN = {"diameter_mm": 1.0, "density_kg_m3": 2500.0, "material": "glass"}
HEADER = "index,start_s,duration_s,mass_g,grains,clogged,source\n"


def make_run(tmp_path, rows):
    write_run_json(tmp_path, new_run_meta("sim", GEOM, GRAIN, config={"mu": 0.5}))
    write_discharges(tmp_path, rows)
    return load_run(tmp_path)


def test_roundtrip_and_params(tmp_path):
    rows = [{"index": i, "start_s": 10.0 * i, "duration_s": 1.5, "mass_g": None, "grains": 100 + i,
             "clogged": i < 2, "source": "sim"} for i in range(3)]
    run = make_run(tmp_path, rows)
    df = run.discharges
    assert list(df["index"]) == [0, 1, 2]
    assert list(df["clogged"]) == [True, True, False]
    assert df["mass_g"].isna().all()
    assert run.param("obstacle_height_d") == 2.5
    assert run.param("mu") == 0.5
    assert run_param(run.meta, "config.mu") == 0.5
    assert json.loads((tmp_path / "run.json").read_text())["geometry"]["cone_half_angle_deg"] == 30


def test_rewritten_table_keeps_counts_integer(tmp_path):
    """A table read back (grains with a gap reads as float) and rewritten keeps "100", not "100.0"."""
    rows = [{"index": 0, "start_s": 0.0, "duration_s": 1.5, "mass_g": 2.0, "grains": 100, "clogged": True,
             "source": "sim"},
            {"index": 1, "start_s": 5.0, "duration_s": 2.5, "mass_g": 3.0, "grains": None, "clogged": False,
             "source": "sim"}]
    write_discharges(tmp_path, rows)
    table = read_discharges(tmp_path / "discharges.csv")
    write_discharges(tmp_path, table)
    lines = (tmp_path / "discharges.csv").read_text().splitlines()
    assert [line.split(",")[:7] for line in lines[1:]] == [["0", "0.0", "1.5", "2.0", "100", "true", "sim"],
                                                           ["1", "5.0", "2.5", "3.0", "", "false", "sim"]]


@pytest.mark.parametrize("body, message", [
    ("", "empty file"),
    ("index,start_s\n", "missing column"),
    (HEADER + "0,0,1.0,2.0,3,true,x\n1,0,abc,2.0,3,true,x\n", "line 3, column duration_s: expected a number"),
    (HEADER + "0,0,-1.0,2.0,3,true,x\n", "line 2, column duration_s: must be >= 0"),
    (HEADER + "0,0,1.0,2.0,3,maybe,x\n", "line 2, column clogged"),
    (HEADER + "0,0,1.0,2.0,3,true,x\n0,0,1.0,2.0,3,true,x\n", "duplicate index"),
    (HEADER + "0,0,1.0,2.0,3,true\n", "line 2: expected 7 fields"),
])
def test_malformed_discharges_named_precisely(tmp_path, body, message):
    p = tmp_path / "discharges.csv"
    p.write_text(body)
    with pytest.raises(InputError, match=message):
        read_discharges(p)


def test_bad_run_json(tmp_path):
    (tmp_path / "run.json").write_text('{"kind": "bench", "geometry": {"obstacle": "rod", "outlet_d": 3}, "grain": {}}')
    (tmp_path / "discharges.csv").write_text(HEADER)
    with pytest.raises(InputError, match=r"geometry\.obstacle_diameter_d is required"):
        load_run(tmp_path)
    (tmp_path / "run.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_run(tmp_path)


def test_discharge_writer_resumes_after_torn_line(tmp_path):
    with DischargeWriter(tmp_path) as w:
        for i in range(3):
            w.write(start_s=float(i), duration_s=1.0, mass_g=1.0, grains=10, clogged=True, source="sim")
    with open(tmp_path / "discharges.csv", "a") as fh:  # a crash mid-row
        fh.write("3,3.0,1.0,1.")
    w = DischargeWriter(tmp_path)
    assert w.next_index == 3
    w.write(start_s=3.0, duration_s=2.0, mass_g=1.0, grains=10, clogged=False, source="sim")
    w.close()
    df = read_discharges(tmp_path / "discharges.csv")
    assert list(df["index"]) == [0, 1, 2, 3]
    assert df["duration_s"].iloc[3] == 2.0 and not df["clogged"].iloc[3]


def test_a_recorded_obstacle_that_cuts_the_wall_is_refused(tmp_path):
    """A 50 d rod in a 3.2 d outlet cannot exist: reading such a run.json is an error, not a scan point."""
    from hopperlab.rundir.meta import new_run_meta
    from hopperlab.errors import InputError

    with pytest.raises(InputError, match="cuts the hopper wall"):
        new_run_meta("bench", {"outlet_d": 3.2, "obstacle": "rod", "obstacle_diameter_d": 50.0,
                               "obstacle_height_d": 2.0}, {})
