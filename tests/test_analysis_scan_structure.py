"""Where a scan's clogs form (issue 12's report section) on hand-built scan points with known answers."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hopperlab.analysis.geometry import gap
from hopperlab.rundir.discharges import load_run
from hopperlab.analysis.scan_structure import fig5c_points, structure_section, structure_table
from hopperlab.rundir.structure import read_structure
from hopperlab.analysis.stats import share
from hopperlab.errors import InputError

from helpers import build_twin_point


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    root = tmp_path_factory.mktemp("scan")
    ref = build_twin_point(root, None, on_obstacle=0, load=0.0, arch_z=1.2, masses=[100.0, 200.0, 300.0, 400.0])
    points = [build_twin_point(root, 2.6, on_obstacle=4, load=0.5, arch_z=1.2, masses=[50.0, 60.0, 70.0, 80.0]),
              build_twin_point(root, 3.2, on_obstacle=2, load=0.25, arch_z=1.2, masses=[400.0, 500.0, 600.0, 700.0]),
              build_twin_point(root, 4.0, on_obstacle=0, load=0.1, arch_z=4.5, masses=[200.0, 250.0, 300.0, 350.0])]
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


@settings(max_examples=300, deadline=None)
@given(n=st.integers(1, 5000), data=st.data(), confidence=st.sampled_from([0.68, 0.9, 0.95, 0.99]))
def test_the_wilson_interval_holds_its_share(n, data, confidence):
    """Low <= k/n <= high within [0, 1] for every k and n: 0 of n starts at 0 and n of n ends at 1
    exactly (the report draws error bars from the differences; round-off once made them negative)."""
    k = data.draw(st.integers(0, n))
    s = share(k, n, confidence)
    assert 0.0 <= s.ci_low <= s.value == k / n <= s.ci_high <= 1.0
    assert (s.ci_low == 0.0) == (k == 0) and (s.ci_high == 1.0) == (k == n)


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
    assert "P(m/m∞) at h_pk (h = 3.20 d)" in notes and "P(m/m∞) far from h_pk (h = 4.00 d)" in notes
    # an unresolved peak is not called h_pk in the distributions either (its figures name the highest point)
    section, _ = structure_section(runs, load_run(ref), 3.2, tmp_path / "unresolved", resolved=False)
    notes = "\n".join(section.notes)
    assert "h_pk" not in notes and "P(m/m∞) at the highest point (h = 3.20 d)" in notes
    assert "P(m/m∞) far from it (h = 4.00 d)" in notes and "not resolved" in section.text


def test_a_point_without_reduced_structure_is_a_clear_error(tmp_path):
    with pytest.raises(InputError, match="no reduced clog structure"):
        read_structure(tmp_path)


def test_compare_shows_the_structure_of_a_reduced_twin_scan(scan, tmp_path):
    """`compare` on twin points that carry their reduced clog structure adds Fig. 5(c) and the
    obstacle's load to the report, with the table the section computed (issue 12)."""
    import pandas as pd

    from hopperlab.analysis.compare import compare_runs

    root, ref, points = scan
    result = compare_runs([str(p) for p in points], [str(ref)], "obstacle_height_d", tmp_path / "rep", n_boot=20)
    html = (tmp_path / "rep" / "report.html").read_text()
    assert "Where the twin&#x27;s clogs form" in html or "Where the twin's clogs form" in html
    table = pd.read_csv(tmp_path / "rep" / "structure" / "structure.csv")
    assert table["obstacle_load"].tolist() == pytest.approx([0.5, 0.25, 0.1])
    assert {"fig5c.png", "obstacle_load.png", "mass_distributions.png"} <= {
        p.rsplit("/", 1)[-1] for p in result["figures"]}
    # m/m∞ = 0.26, 2.2, 1.1: the maximum is at h = 3.2 d, where the fig5c middle column is
    assert result["peaks"].query("quantity == 'mass'")["h_pk_d"].iloc[0] == pytest.approx(3.2, abs=0.3)


def test_compare_leaves_the_structure_out_without_reduced_points(scan, tmp_path):
    import shutil

    from hopperlab.analysis.compare import compare_runs

    root, ref, points = scan
    copies = []
    for p in points:
        shutil.copytree(p, tmp_path / p.name, ignore=shutil.ignore_patterns("analysis"))
        copies.append(str(tmp_path / p.name))
    compare_runs(copies, [str(ref)], "obstacle_height_d", tmp_path / "rep", n_boot=20)
    assert not (tmp_path / "rep" / "structure").exists()
    assert "Where the twin" not in (tmp_path / "rep" / "report.html").read_text()


def test_mass_distributions_count_cut_flows_as_at_risk(tmp_path):
    """Exponential masses (mean 1) cut between 1.5 and 2.5 as a capped run cuts them: the check
    reports the cut flows, the censored mean is the true one and k = 1 lies in its interval."""
    import numpy as np

    from hopperlab.analysis.scan_structure import plot_mass_distributions

    rng = np.random.default_rng(5)
    m, cap = rng.exponential(1.0, 400), rng.uniform(1.5, 2.5, 400)
    checks = plot_mass_distributions({"at h_pk": (np.minimum(m, cap), m < cap)}, tmp_path / "p.png")
    c = checks["at h_pk"]
    assert c["n"] == 400 and c["censored"] == int(np.sum(m >= cap)) > 20
    assert c["mean"] == pytest.approx(1.0, rel=0.12) and c["exponential"] is True
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
