"""Where a scan's clogs form (issue 12's report section) on hand-built scan points with known answers."""

import numpy as np
import pytest

from hopperlab.analysis.clog_structure import analyze_clog_structure
from hopperlab.analysis.geometry import gap
from hopperlab.rundir.discharges import load_run, write_discharges
from hopperlab.rundir.meta import new_run_meta, write_run_json
from hopperlab.analysis.scan_structure import fig5c_points, read_structure, structure_section, structure_table
from hopperlab.rundir.snapshots import snapshot_path, write_snapshot
from hopperlab.analysis.stats import share
from hopperlab.errors import InputError

GRAIN = {"diameter_mm": 2.0, "density_kg_m3": 2500, "material": "glass"}
# Three arch grains over the outlet (r = 0.9 < a/2) and three beside it; six grains of weight 1.
OTHERS = [[3.0, 0.0, 3.0], [-3.0, 0.0, 3.0], [0.0, 3.0, 3.0]]


def geometry(h):
    base = {"outlet_d": 3.0, "cylinder_radius_d": 5.0, "cone_half_angle_deg": 30.0}
    if h is None:
        return {**base, "obstacle": "none", "obstacle_diameter_d": None, "obstacle_height_d": None}
    return {**base, "obstacle": "sphere", "obstacle_diameter_d": 2.0, "obstacle_height_d": h}


def make_point(root, h, *, on_obstacle, load, arch_z, masses):
    """A twin-like run: discharges (row 0 the excluded start-up) and clogs 1-4, in ``on_obstacle``
    of which arch grain 1 touches the obstacle; the obstacle pushes up ``load`` × the weight."""
    run = root / ("ref" if h is None else f"h{h:g}")
    geo = geometry(h)
    meta = new_run_meta("sim", {k: v for k, v in geo.items() if k != "cylinder_radius_d"}, GRAIN)
    meta["geometry"]["cylinder_radius_d"] = 5.0
    write_run_json(run, meta)
    rows = [{"index": i, "start_s": float(i), "duration_s": 1.0, "mass_g": m * 1e-5, "grains": float(m),
             "clogged": True, "source": "test", "excluded": i == 0} for i, m in enumerate([1.0] + masses)]
    write_discharges(run, rows)
    for i in range(1, 5):
        x = np.array([[0.9, 0.0, arch_z], [-0.9, 0.0, arch_z + 0.1], [0.0, 0.9, arch_z + 0.05]] + OTHERS)
        touching = i <= on_obstacle
        wall_id = [1, 4, 5] if touching else [4, 5, 6]
        wall_part = [2, 0, 0] if touching else [0, 0, 0]
        wall_f = np.zeros((3, 3))
        if touching and load:
            wall_f[0, 2] = 6 * load  # the obstacle's push; the cone's rest is irrelevant here
        if geo["obstacle"] == "sphere" and not touching and load:  # the load on a grain beside the arch
            wall_id, wall_part = [4, 5, 6], [2, 0, 0]  # grain 4 is not in the arch
            wall_f[0, 2] = 6 * load
        write_snapshot(snapshot_path(run, i), index=i, time_tau=float(i), geometry=geo, id=np.arange(1, 7), x=x,
                       radius=np.full(6, 0.5), v=np.zeros((6, 3)), pair_id=np.zeros((0, 2), int),
                       pair_fn=np.zeros((0, 3)), pair_ft=np.zeros((0, 3)), wall_id=np.array(wall_id),
                       wall_part=np.array(wall_part), wall_f=wall_f)
    analyze_clog_structure(run)
    return run


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    root = tmp_path_factory.mktemp("scan")
    ref = make_point(root, None, on_obstacle=0, load=0.0, arch_z=1.2, masses=[100.0, 200.0, 300.0, 400.0])
    points = [make_point(root, 2.6, on_obstacle=4, load=0.5, arch_z=1.2, masses=[50.0, 60.0, 70.0, 80.0]),
              make_point(root, 3.2, on_obstacle=2, load=0.25, arch_z=1.2, masses=[400.0, 500.0, 600.0, 700.0]),
              make_point(root, 4.0, on_obstacle=0, load=0.1, arch_z=4.5, masses=[200.0, 250.0, 300.0, 350.0])]
    return root, ref, points


def test_structure_table_has_the_planted_answers(scan):
    _, ref, points = scan
    table = structure_table([read_structure(p) for p in [ref] + points[::-1]])  # the reference is left out
    assert table["obstacle_height_d"].tolist() == [2.6, 3.2, 4.0]
    assert table["s_d"].tolist() == pytest.approx([gap("sphere", h, 3.0, 2.0) for h in (2.6, 3.2, 4.0)])
    assert table["n_clogs"].tolist() == [4, 4, 4]  # the start-up clog (row 0) is not among them
    assert table["obstacle_load"].tolist() == pytest.approx([0.5, 0.25, 0.1])
    for row, k in zip(table.itertuples(), (4, 2, 0)):
        expected = share(k, 4)
        assert (row.arch_on_obstacle, row.arch_on_obstacle_low, row.arch_on_obstacle_high) == pytest.approx(
            (expected.value, expected.ci_low, expected.ci_high))
    assert table["above"].tolist() == [0.0, 0.0, 1.0]  # only the last point's arches are above the equator
    assert table["mean_h_clog_d"].tolist() == pytest.approx([1.25, 1.25, 4.55])


def test_wilson_interval_known_values():
    assert share(0, 10).ci_high == pytest.approx(0.27753, abs=1e-5)
    assert (share(5, 10).ci_low, share(5, 10).ci_high) == pytest.approx((0.23659, 0.76341), abs=1e-5)
    assert share(3, 0).value is None
    with pytest.raises(ValueError):
        share(5, 4)


def test_fig5c_points_around_the_peak():
    assert fig5c_points([2.6, 3.2, 4.0], 3.1) == [0, 1, 2]
    assert fig5c_points([4.0, 2.6, 3.2], 3.1) == [1, 2, 0]  # unsorted heights: indices into the input
    assert fig5c_points([2.6, 3.2, 4.0], 2.0) == [0, 1]  # nothing below the lowest point
    assert fig5c_points([2.6, 3.2, 4.0], 9.0) == [1, 2]
    assert fig5c_points([2.6], float("nan")) == []


def test_structure_section_figures_and_numbers(scan, tmp_path):
    _, ref, points = scan
    runs = [load_run(p) for p in points]
    section, table = structure_section(runs, load_run(ref), 3.2, tmp_path / "rep")
    assert len(table) == 3 and (tmp_path / "rep" / "structure.csv").exists()
    assert [f[0].name for f in section.figures] == ["fig5c.png", "obstacle_load.png", "mass_distributions.png"]
    for png, _, _ in section.figures:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    notes = "\n".join(section.notes)
    # m∞ = (100 + 200 + 300 + 400) / 4 = 250: the reference's n, and the points' arch and load shares.
    assert "P(m/m∞) reference: n = 4" in notes
    assert "h = 2.60 d" in notes and "carries 50 % of the weight; the arch touches it in 100 %" in notes
    assert "h = 4.00 d" in notes and "carries 10 % of the weight; the arch touches it in 0 %" in notes


def test_a_point_without_reduced_structure_is_a_clear_error(tmp_path):
    with pytest.raises(InputError, match="no reduced clog structure"):
        read_structure(tmp_path)
