"""Clog-structure analyses on synthetic snapshots with known answers."""

import math

import numpy as np
import pytest

from hopperlab.analysis.clog_structure import clog_location, cross_section, density_rz, layer_peaks, wall_layers
from hopperlab.errors import InputError
from hopperlab.rundir.snapshots import read_snapshot, snapshot_path, write_snapshot

GEO = {"outlet_d": 3.0, "cylinder_radius_d": 5.0, "cone_half_angle_deg": 30, "obstacle": "none",
       "obstacle_diameter_d": None, "obstacle_height_d": None}


def snap(x, geometry=GEO, index=1, radius=None, wall_id=(), wall_part=(), wall_f=None):
    x = np.asarray(x, float)
    n = len(x)
    return {"index": index, "time_tau": 0.0, "geometry": geometry, "id": np.arange(1, n + 1), "x": x,
            "radius": np.full(n, 0.5) if radius is None else np.asarray(radius), "v": np.zeros((n, 3)),
            "pair_id": np.zeros((0, 2), int), "pair_fn": np.zeros((0, 3)), "pair_ft": np.zeros((0, 3)),
            "wall_id": np.asarray(wall_id, int), "wall_part": np.asarray(wall_part, int),
            "wall_f": np.zeros((len(wall_id), 3)) if wall_f is None else np.asarray(wall_f, float)}


def test_density_of_a_uniform_cylinder():
    rng = np.random.default_rng(3)
    radius_cyl, height, n = 3.0, 4.0, 8000
    r = radius_cyl * np.sqrt(rng.uniform(size=n))
    th = rng.uniform(0, 2 * np.pi, size=n)
    x = np.column_stack([r * np.cos(th), r * np.sin(th), 1.0 + rng.uniform(0, height, size=n)])
    expected = n * (np.pi / 6) / (np.pi * radius_cyl**2 * height)  # 0.463 (points, not a packing)
    r_edges, z_edges, phi = density_rz([snap(x), snap(x)], r_max_d=4.0, z_max_d=7.0, bin_d=0.5)
    assert phi.shape == (8, 14)
    interior = phi[:5, 3:8]  # r < 2.5, 1.5 < z < 4.5: one radius away from the cylinder's faces
    assert interior.mean(axis=1) == pytest.approx(np.full(5, expected), rel=0.1)
    assert phi[7].max() == 0 and phi[:, 0].max() == 0  # nothing beyond r = 3.5 or below z = 0.5
    # All grain volume lies in the map: it is recovered exactly from the bins.
    shell = np.pi * (r_edges[1:] ** 2 - r_edges[:-1] ** 2)[:, None] * np.diff(z_edges)[None, :]
    assert (phi * shell).sum() == pytest.approx(n * np.pi / 6)


def test_wall_layers_find_the_planted_peaks():
    rng = np.random.default_rng(5)
    pts = []
    for t, count in ((1.0, 600), (1.86, 300)):
        z = rng.uniform(0.5, 5.0, size=count)
        r_wall = t - 0.5 + rng.normal(0, 0.02, size=count)
        r = (1.5 + z * math.tan(math.radians(30))) - r_wall / math.cos(math.radians(30))
        th = rng.uniform(0, 2 * np.pi, size=count)
        pts.append(np.column_stack([r * np.cos(th), r * np.sin(th), z]))
    centres, density = wall_layers([snap(np.concatenate(pts))])
    assert np.sum(density) * (centres[1] - centres[0]) == pytest.approx(1.0)
    assert layer_peaks(centres, density) == pytest.approx([1.0, 1.86], abs=0.03)


def test_clog_location_arch_height_and_obstacle_side():
    arch = [[-0.9, 0.0, 1.2], [0.9, 0.0, 1.3], [0.0, 0.9, 1.25]]
    above = [[0.0, 0.0, 2.4], [0.5, 0.5, 3.4], [3.0, 0.0, 3.0]]  # r = 3 is beside, not over the outlet
    res = clog_location(snap(arch + above))
    assert res["h_clog_d"] == pytest.approx(1.25)
    assert res["arch_grains"] == 3 and res["relative"] == "none"
    sphere = dict(GEO, obstacle="sphere", obstacle_diameter_d=1.0, obstacle_height_d=1.0)
    res = clog_location(snap(arch + above, geometry=sphere, wall_id=[1, 9], wall_part=[2, 0]))
    assert res["relative"] == "above" and res["touches_obstacle"] and res["obstacle_contacts"] == 1
    low = dict(sphere, obstacle_height_d=2.0)
    assert clog_location(snap(arch + above, geometry=low))["relative"] == "below"
    assert math.isnan(clog_location(snap([[3.0, 0.0, 3.0]]))["h_clog_d"])


def test_snapshot_round_trip_and_bad_file(tmp_path):
    s = snap([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]], index=7)
    arrays = {k: v for k, v in s.items() if k not in ("index", "time_tau", "geometry")}
    path = snapshot_path(tmp_path, 7)
    write_snapshot(path, index=7, time_tau=1.5, geometry=GEO, **arrays)
    back = read_snapshot(path)
    assert back["index"] == 7 and back["time_tau"] == 1.5 and back["geometry"] == GEO
    np.testing.assert_array_equal(back["x"], s["x"])
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="bad.npz"):
        read_snapshot(bad)
    with pytest.raises(InputError, match="no such snapshot"):
        read_snapshot(tmp_path / "absent.npz")


def test_obstacle_load_is_its_share_of_the_weight():
    """Four grains of weight 1 (d = 1) and one of weight 1/8 (d = 1/2): the obstacle pushes up
    1.5 m g on two of them, the cone 2.625 on the rest, so it carries 1.5 / 4.125 of the weight."""
    sphere = dict(GEO, obstacle="sphere", obstacle_diameter_d=2.0, obstacle_height_d=3.0)
    x = [[0.0, 1.2, 4.1], [1.4, 0.0, 3.5], [2.0, 1.0, 1.5], [-2.0, 0.0, 1.4], [0.0, -2.3, 1.0]]
    s = snap(x, geometry=sphere, radius=[0.5, 0.5, 0.5, 0.5, 0.25], wall_id=[1, 2, 3, 4, 5],
             wall_part=[2, 2, 0, 0, 0], wall_f=[[0, 0, 1.0], [0.3, 0, 0.5], [0, 0, 1.0], [0, 0, 1.0], [0, 0, 0.625]])
    assert clog_location(s)["obstacle_load"] == pytest.approx(1.5 / 4.125)
    assert clog_location(snap(x))["obstacle_load"] == 0.0  # no obstacle, no wall force on it
    cut = cross_section(s, half_width_d=0.5)  # grains 2 (y = 0), 4 (y = 0); not 1, 3, 5
    assert cut["x_d"].tolist() == [1.4, -2.0] and cut["z_d"].tolist() == [3.5, 1.4]
    assert cut["on_obstacle"].tolist() == [True, False] and cut["radius_d"].tolist() == [0.5, 0.5]


def _replica(root, arch_z, on_obstacle, drop=()):
    """A twin-like run with clogs 1-4 (helpers.build_twin_point), without the snapshots in ``drop``."""
    from helpers import build_twin_point

    run = build_twin_point(root, 3.2, on_obstacle=on_obstacle, load=0.25, arch_z=arch_z,
                           masses=[3.0, 5.0, 7.0, 9.0], analyze=False)
    for i in drop:
        snapshot_path(run, i).unlink()
    return run


def _assert_same_structure(got, want):
    import pandas as pd

    pd.testing.assert_frame_equal(got["clogs"].reset_index(drop=True), want["clogs"].reset_index(drop=True),
                                  check_dtype=False)
    assert got["n_clogs"] == want["n_clogs"]
    assert np.allclose(got["phi"], want["phi"], rtol=1e-12, atol=1e-15)
    assert np.allclose(got["wall_p"], want["wall_p"], rtol=1e-12) and got["wall_n"] == want["wall_n"]
    for k, v in want["sections"].items():
        assert np.array_equal(got["sections"][k], v), k


def test_pooled_reductions_equal_the_pool_of_every_snapshot(tmp_path):
    """Two replicas of one point, 4 clogs and 3 (arches at z = 1 d and 2 d): pooling their kept
    reductions, the raw snapshots gone, gives what pooling every snapshot gives, and the pooled
    mean arch height is the clog-weighted mean of the two."""
    import shutil

    from hopperlab.analysis.clog_structure import analyze_clog_structure
    from hopperlab.rundir.structure import read_structure

    a = _replica(tmp_path / "a", arch_z=1.0, on_obstacle=4)
    b = _replica(tmp_path / "b", arch_z=2.0, on_obstacle=1, drop=[4])
    whole = analyze_clog_structure([a, b], out_dir=tmp_path / "whole" / "analysis", figures=False)
    own = [analyze_clog_structure(run, figures=False)["summary"] for run in (a, b)]  # each replica's analysis/
    for run in (a, b):
        shutil.rmtree(run / "snapshots")
    kept = analyze_clog_structure([a, b], out_dir=tmp_path / "kept" / "analysis", figures=False)
    assert kept["summary"]["n_clogs"] == 7 and list(kept["clogs"]["replica"]) == [0] * 4 + [1] * 3
    assert own[0]["h_clog_d"]["mean"] == pytest.approx(1.05)  # the three arch grains' mean height
    assert kept["summary"]["h_clog_d"]["mean"] == pytest.approx(
        (4 * own[0]["h_clog_d"]["mean"] + 3 * own[1]["h_clog_d"]["mean"]) / 7)
    assert kept["summary"]["share_arch_on_obstacle"] == pytest.approx(5 / 7)
    assert {k: v for k, v in kept["summary"].items() if k != "params"} == {
        k: v for k, v in whole["summary"].items() if k != "params"}
    _assert_same_structure(read_structure(tmp_path / "kept"), read_structure(tmp_path / "whole"))


def test_a_replica_restored_without_its_snapshots_keeps_their_clogs(tmp_path):
    """A replica's structure kept when it had clogs 1-2; on a fresh machine its old snapshots are
    gone and it writes those of clogs 3-4: its structure is every clog's, as if no snapshot was lost."""
    import shutil

    from hopperlab.analysis.clog_structure import analyze_clog_structure, reduce_run, run_structure

    run = _replica(tmp_path, arch_z=1.5, on_obstacle=3)
    full = reduce_run(run)
    later = tmp_path / "later"
    later.mkdir()
    for i in (3, 4):
        shutil.move(snapshot_path(run, i), later)
    analyze_clog_structure(run, figures=False)  # the keep: clogs 1 and 2
    shutil.rmtree(run / "snapshots")
    (run / "snapshots").mkdir()
    for f in later.iterdir():
        shutil.move(f, run / "snapshots")
    got = run_structure(run)
    assert list(got["clogs"]["index"]) == [1, 2, 3, 4] and "replica" not in got["clogs"]
    _assert_same_structure(got, full)
    shutil.rmtree(run / "snapshots")
    assert list(run_structure(run)["clogs"]["index"]) == [1, 2]  # no snapshot left: the kept clogs


def test_reductions_of_other_bins_are_not_pooled(tmp_path):
    import shutil

    from hopperlab.analysis.clog_structure import analyze_clog_structure

    a = _replica(tmp_path / "a", arch_z=1.0, on_obstacle=1)
    b = _replica(tmp_path / "b", arch_z=1.0, on_obstacle=1)
    analyze_clog_structure(a, figures=False)
    analyze_clog_structure(b, figures=False, bin_d=0.5)
    for run in (a, b):
        shutil.rmtree(run / "snapshots")
    with pytest.raises(InputError, match="other bins"):
        analyze_clog_structure([a, b], out_dir=tmp_path / "pooled", figures=False)


def test_a_kept_clog_excluded_later_needs_its_snapshot_back(tmp_path):
    """Clog 2 is only in the kept reduction (its snapshot gone) and then marked excluded: an average
    cannot be taken apart, so the run is refused, naming the clog, rather than read with it."""
    import shutil

    from hopperlab.analysis.clog_structure import analyze_clog_structure, run_structure
    from hopperlab.rundir.discharges import read_discharges, write_discharges

    run = _replica(tmp_path, arch_z=1.5, on_obstacle=2)
    later = tmp_path / "later"
    later.mkdir()
    for i in (3, 4):
        shutil.move(snapshot_path(run, i), later)
    analyze_clog_structure(run, figures=False)
    for i in (1, 2):
        snapshot_path(run, i).unlink()
    for f in later.iterdir():
        shutil.move(f, run / "snapshots")
    table = read_discharges(run)
    table.loc[table["index"] == 2, "excluded"] = True
    write_discharges(run, table)
    with pytest.raises(InputError, match="clog 2 is excluded in discharges.csv, but only the reduction"):
        run_structure(run)
