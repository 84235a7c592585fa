import json
import shutil

import pandas as pd
import pytest


def test_summarize_json_keys_and_values(cli, data_samples):
    ref = data_samples / "scan" / "reference"
    r = cli("summarize", ref, "--format", "json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    run = out["runs"][0]
    for key in ("run", "n", "n_clogged", "mean_mass_g", "mean_grains", "mean_duration_s",
                "flow_rate_g_per_s", "p_clog_per_grain"):
        assert key in run
    truth = json.loads((data_samples / "scan_truth.json").read_text())
    m = run["mean_mass_g"]
    assert m["ci_low"] < truth["m_inf_g"] < m["ci_high"]
    assert run["flow_rate_g_per_s"]["value"] == pytest.approx(truth["q_g_per_s"], rel=0.05)


def test_summarize_table(cli, data_samples):
    r = cli("summarize", data_samples / "scan" / "reference", data_samples / "scan" / "rod0.5_h2.5")
    assert r.returncode == 0
    lines = r.stdout.splitlines()
    assert lines[0].startswith("run") and len(lines) == 3


def test_summarize_table_names_the_level_of_its_intervals(hopperlab, data_samples):
    """``--confidence 0.8``: every estimate with its 80 % interval, the JSON's numbers, labelled 80 %."""
    import json

    ref = data_samples / "scan" / "reference"
    code, out, _ = hopperlab("summarize", ref, "--confidence", 0.8, "--format", "json")
    s = json.loads(out)["runs"][0]
    code, table, _ = hopperlab("summarize", ref, "--confidence", 0.8)
    assert code == 0 and "95%" not in table
    head, row = table.splitlines()
    assert "<m> g [80% CI]" in head and head.count("[80% CI]") == 5
    for key in ("mean_mass_g", "flow_rate_g_per_s", "p_clog_per_grain"):
        e = s[key]
        assert f"{e['value']:.3g} [{e['ci_low']:.3g}, {e['ci_high']:.3g}]" in row, key
    assert "[95% CI]" in hopperlab("summarize", ref)[1].splitlines()[0]


def test_malformed_csv_one_line_exit_2(cli, tmp_path, data_samples):
    run = tmp_path / "bad"
    shutil.copytree(data_samples / "scan" / "reference", run)
    text = (run / "discharges.csv").read_text().splitlines()
    text[5] = text[5].replace(",true,", ",perhaps,")
    (run / "discharges.csv").write_text("\n".join(text) + "\n")
    r = cli("summarize", run)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "line 6, column clogged" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("args", [["summarize", "/nonexistent/run"], ["compare", "/nonexistent", "--reference",
                                                                       "/nonexistent", "--out", "x"]])
def test_missing_run_exit_2(cli, args, tmp_path):
    r = cli(*args, cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.startswith("hopperlab: error:") and r.stderr.count("\n") == 1


def test_compare_recovers_known_peak(cli, data_samples, tmp_path):
    scan = data_samples / "scan"
    runs = sorted(p for p in scan.iterdir() if p.is_dir())
    r = cli("compare", *runs, "--reference", scan / "reference", "--by", "obstacle_height_d", "--out", tmp_path,
            "--bootstrap", "100")
    assert r.returncode == 0, r.stderr
    for name in ("scan.csv", "peaks.csv", "scan.json", "fig2_scan.png", "flow_rate.png", "fig4_peaks.png"):
        assert (tmp_path / name).stat().st_size > 0
    truth = json.loads((data_samples / "scan_truth.json").read_text())
    peaks = pd.read_csv(tmp_path / "peaks.csv")
    scan_df = pd.read_csv(tmp_path / "scan.csv")
    for rod_d in (0.5, 1.5):
        p = peaks[(peaks["obstacle_diameter_d"] == rod_d) & (peaks["quantity"] == "mass")].iloc[0]
        true_h = truth["runs"][f"rod{rod_d:g}_h{3.0 if rod_d == 1.5 else 2.5:g}"]["h_pk_d"]
        # located within a quarter of the scan spacing (0.5 d) of the model's optimum
        assert abs(p["h_pk_d"] - true_h) < 0.15
        assert p["s_pk_d"] == pytest.approx(truth["s_pk_d"], abs=0.1)
    # each normalised mean's interval covers the model truth for most points
    covered = 0
    for _, row in scan_df.iterrows():
        name = row["run"].split("/")[-1]
        true_ratio = truth["runs"][name]["mean_mass_g"] / truth["m_inf_g"]
        covered += row["m_norm_low"] <= true_ratio <= row["m_norm_high"]
    assert covered >= len(scan_df) - 2


def test_a_compare_stopped_half_way_leaves_no_old_report_beside_its_new_tables(hopperlab, data_samples, tmp_path,
                                                                               monkeypatch):
    """Into a --force'd directory, a compare interrupted at its figures writes no report.html: the
    previous run's page is gone before the new tables are written, and a whole run writes it again."""
    from hopperlab.analysis import figures

    scan = data_samples / "scan"
    runs = [scan / "reference", scan / "rod0.5_h2", scan / "rod0.5_h2.5", scan / "rod0.5_h3"]
    out = tmp_path / "report"
    assert hopperlab("compare", *runs, "--by", "obstacle_height_d", "--out", out, "--bootstrap", 100)[0] == 0
    assert (out / "report.html").is_file()

    def stop(*args, **kwargs):
        raise KeyboardInterrupt

    plot_scan = figures.plot_scan
    monkeypatch.setattr(figures, "plot_scan", stop)
    code, _, err = hopperlab("compare", *runs[:3], "--by", "obstacle_height_d", "--out", out, "--bootstrap", 100,
                             "--force")
    assert code == 130 and err.strip() == "hopperlab: interrupted"
    assert not (out / "report.html").exists()
    assert len(pd.read_csv(out / "scan.csv")) == 2  # the new tables are there, the page is not
    monkeypatch.setattr(figures, "plot_scan", plot_scan)
    assert hopperlab("compare", *runs, "--by", "obstacle_height_d", "--out", out, "--bootstrap", 100, "--force")[0] == 0
    assert (out / "report.html").is_file()


def test_compare_rejects_reference_with_obstacle(cli, data_samples, tmp_path):
    scan = data_samples / "scan"
    r = cli("compare", scan / "rod0.5_h1", "--reference", scan / "rod0.5_h2", "--out", tmp_path)
    assert r.returncode == 2 and "must have no obstacle" in r.stderr


def test_help_and_module_entry(cli):
    r = cli("--help")
    assert r.returncode == 0 and "summarize" in r.stdout and "compare" in r.stdout


def test_import_is_light():
    import subprocess
    import sys

    code = "import sys, hopperlab, hopperlab.cli; hopperlab.cli.build_parser(); " \
           "print(any(m in sys.modules for m in ('lammps', 'cv2', 'sounddevice', 'matplotlib')))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.stdout.strip() == "False", r.stderr


def test_sample_scan_script_is_reproducible(data_samples, tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, data_samples / "make_scan.py", "--out", tmp_path / "scan"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for run in (data_samples / "scan").iterdir():
        assert (tmp_path / "scan" / run.name / "discharges.csv").read_text() == (run / "discharges.csv").read_text()
    assert (tmp_path / "scan_truth.json").read_text() == (data_samples / "scan_truth.json").read_text()
