"""Fig. 5b in the report: a virtual imaging-rig run, reduced, drawn by ``compare --arches``."""

import pandas as pd
import pytest


@pytest.mark.slow
def test_compare_draws_arch_heights_from_a_rig_run(cli, data_samples, tmp_path):
    rig = tmp_path / "rig"
    r = cli("rig", "acquire", "--config", data_samples / "rig" / "rig.toml", "--simulate", "--out", rig)
    assert r.returncode == 0, r.stderr
    r = cli("rig", "hclog", rig, "--confidence", "0.9")
    assert r.returncode == 0, r.stderr
    scan = data_samples / "scan"
    out = tmp_path / "report"
    r = cli("compare", *sorted(p for p in scan.iterdir() if p.is_dir()), "--reference", scan / "reference",
            "--out", out, "--bootstrap", "20", "--arches", rig)
    assert r.returncode == 0, r.stderr
    arches = pd.read_csv(out / "arches.csv")
    by_height = pd.read_csv(rig / "hclog_by_height.csv")
    assert list(arches["mean_h_clog_d"]) == list(by_height["mean_h_clog_d"])
    assert (arches["obstacle_diameter_d"] == 0.5).all()
    # Against the virtual rig's truth: rig.toml images three heights four times; every image is measured
    # within the method's accuracy on the virtual camera (10 px/d, 5 px mean filter: < 0.3 d seen 0.18).
    truth = pd.read_csv(rig / "virtual_truth.csv")
    measured = pd.read_csv(rig / "hclog_images.csv").merge(truth, on="file", suffixes=("", "_true"))
    assert len(truth) == len(measured) == 3 * 4 and measured["error"].isna().all()
    assert (measured["h_clog_d"] - measured["h_clog_d_true"]).abs().max() < 0.3
    assert list(arches["mean_h_clog_d"]) == pytest.approx(list(measured.groupby("obstacle_height_d")["h_clog_d"].mean()))
    html = (out / "report.html").read_text()
    assert "Fig. 5b" in html and html.count("data:image/png;base64,") == 6
    # the figure names the level rig hclog drew its intervals at
    assert (by_height["ci_level"] == 0.9).all() and "against the rod-tip height h (90 % t-intervals)" in html


def test_the_arch_figure_says_when_a_tables_level_is_unknown():
    """A table reduced before ``ci_level`` was recorded still reads; its level is not guessed."""
    from hopperlab.analysis.compare import _arch_interval_levels

    new = {"heights": pd.DataFrame({"mean_h_clog_d": [1.0], "ci_level": [0.95]})}
    old = {"heights": pd.DataFrame({"mean_h_clog_d": [1.0]})}
    assert _arch_interval_levels([new]) == "95 % t-intervals"
    assert _arch_interval_levels([new, old]) == (
        "t-intervals at 95 %; level not recorded for tables reduced before it was")
    assert _arch_interval_levels([old]) == "t-intervals; level not recorded for tables reduced before it was"


def test_compare_arches_needs_a_reduced_rig_run(cli, data_samples, tmp_path):
    scan = data_samples / "scan"
    r = cli("compare", scan / "rod0.5_h2", "--reference", scan / "reference", "--out", tmp_path / "o",
            "--arches", tmp_path)
    assert r.returncode == 2 and "rig.json: no such file" in r.stderr and r.stderr.count("\n") == 1
