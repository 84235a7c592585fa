"""Pull-out tests -> μ per test and μ∞ per (material, rod): seeded data of known μ∞, bad rows, CLI."""

import csv
import io
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hopperlab.friction import STANDARD_GRAVITY, fit_friction, read_pullouts

SAMPLES = Path(__file__).resolve().parent.parent / "data_samples" / "friction"


def _rows(text):
    return list(csv.DictReader(io.StringIO(text)))


def _write(path, header, rows):
    path.write_text("\n".join([",".join(header)] + [",".join(map(str, r)) for r in rows]) + "\n")
    return path


def test_noise_free_line_is_recovered_exactly():
    loads = [2.0, 5.0, 10.0, 20.0]
    table = [{"material": "glass", "rod_diameter_mm": 2.0, "normal_force_N": f, "tension_N": 0.05 + 0.025 * f}
             for f in loads]
    tests, (g,) = fit_friction(table)
    assert [t["mu"] for t in tests] == pytest.approx([0.025 + 0.05 / f for f in loads], rel=1e-12)
    assert g["mu_inf"] == pytest.approx(0.025, rel=1e-12)
    assert g["F0_N"] == pytest.approx(0.05, rel=1e-10)
    assert g["r2"] == pytest.approx(1.0) and g["mu_inf_se"] == pytest.approx(0.0, abs=1e-12)
    assert g["n"] == 4 and g["n_loads"] == 4 and g["fit_error"] is None


def test_seeded_pullouts_recover_known_mu_inf():
    rng = np.random.default_rng(5)
    truth = {("glass", 1.0): (0.02, 0.04), ("glass", 3.0): (0.035, 0.06), ("carbon", 2.0): (0.012, 0.03)}
    table = []
    for (material, d), (mu, f0) in truth.items():
        for f in np.repeat(np.linspace(2.0, 30.0, 8), 3):
            table.append({"material": material, "rod_diameter_mm": d, "normal_force_N": f,
                          "tension_N": f0 + mu * f + rng.normal(scale=0.01)})
    _, groups = fit_friction(table)
    assert [(g["material"], g["rod_diameter_mm"]) for g in groups] == sorted(truth)
    for g in groups:
        mu, f0 = truth[(g["material"], g["rod_diameter_mm"])]
        assert abs(g["mu_inf"] - mu) < 3 * g["mu_inf_se"]
        assert abs(g["F0_N"] - f0) < 3 * g["F0_se_N"]
        assert g["mu_inf_ci_low"] < mu < g["mu_inf_ci_high"]
        # noise 0.01 N over 24 tests spanning 28 N: se of the slope ≈ 0.01 / (sqrt(24) * 9.2 N)
        assert g["mu_inf_se"] == pytest.approx(0.01 / (np.sqrt(24) * np.std(np.linspace(2, 30, 8))), rel=0.4)


def test_masses_are_converted_with_standard_gravity(tmp_path):
    p = _write(tmp_path / "m.csv", ["material", "rod_diameter_mm", "normal_mass_g", "tension_mass_g", "note"],
               [["glass", 2, 1000, 30, "a"], ["glass", 2, 2000, 55, "b"], ["glass", 2, 3000, 80, "c"]])
    rows, rejected = read_pullouts(p)
    assert rejected == []
    assert rows[0]["normal_force_N"] == pytest.approx(STANDARD_GRAVITY)
    assert rows[1]["tension_N"] == pytest.approx(0.055 * STANDARD_GRAVITY)
    assert rows[2]["note"] == "c" and rows[2]["line"] == 4
    _, (g,) = fit_friction(rows)
    assert g["mu_inf"] == pytest.approx(0.025)  # (55 - 30) g per 1000 g
    assert g["F0_N"] == pytest.approx(0.005 * STANDARD_GRAVITY)


def test_bad_rows_are_reported_with_line_numbers(tmp_path):
    p = _write(tmp_path / "bad.csv", ["material", "rod_diameter_mm", "normal_force_N", "tension_N"], [
        ["glass", 2, 5, 0.2],
        ["glass", 2, "abc", 0.2],
        ["glass", 2, -5, 0.2],
        ["glass", 2, 0, 0.2],
        ["glass", 2, 10],
        ["", 2, 10, 0.3],
        ["glass", 2, 10, ""],
        ["glass", 2, 20, 0.6],
    ])
    rows, rejected = read_pullouts(p)
    assert [r["line"] for r in rows] == [2, 9]
    reasons = {r["line"]: r["reason"] for r in rejected}
    assert sorted(reasons) == [3, 4, 5, 6, 7, 8]
    assert "not a number" in reasons[3] and "must be > 0" in reasons[4] and "must be > 0" in reasons[5]
    assert "expected 4 fields" in reasons[6] and "material is empty" in reasons[7] and "empty" in reasons[8]


def test_group_with_too_few_loads_says_why():
    table = [{"material": "carbon", "rod_diameter_mm": 1.0, "normal_force_N": f, "tension_N": 0.01 * f}
             for f in (5.0, 5.0, 10.0, 10.0)]
    tests, (g,) = fit_friction(table)
    assert g["mu_inf"] is None and g["mu_inf_se"] is None
    assert "2 distinct normal load" in g["fit_error"]
    assert g["mu_mean"] == pytest.approx(0.01) and len(tests) == 4


def test_a_plot_of_groups_without_a_fit_warns_nothing(hopperlab, tmp_path):
    """Every group at a single load (no mu_inf to draw): the figure is written and stderr holds the fit's
    one line, no matplotlib warning (no legend without a labelled curve)."""
    table = tmp_path / "one_load.csv"
    table.write_text("material,rod_diameter_mm,normal_mass_g,tension_mass_g\n"
                     + "".join(f"carbon,1.0,250,{9 + k * 0.1:.1f}\n" for k in range(4)))
    png = tmp_path / "f.png"
    rc, out, err = hopperlab("friction", "mu", table, "--plot", png)
    assert rc == 0 and png.stat().st_size > 0, err
    assert err.strip().splitlines() == ["hopperlab: carbon D=1 mm: no fit: only 1 distinct normal load(s); the "
                                        "asymptote needs at least 3"]  # what the fit says, and nothing else


def test_readme_sample_command(hopperlab, tmp_path):
    png = tmp_path / "friction.png"
    rc, out, err = hopperlab("friction", "mu", SAMPLES / "pullout_tests.csv", "--plot", png,
                             "--tests-csv", tmp_path / "tests.csv")
    assert rc == 0, err
    tests = _rows((tmp_path / "tests.csv").read_text())
    assert len(tests) == 96 and list(tests[0])[:6] == ["line", "material", "rod_diameter_mm", "normal_force_N",
                                                        "tension_N", "mu"]
    assert float(tests[0]["mu"]) == pytest.approx(8.8 / 250, rel=1e-9)  # first row: 8.8 g pulls against 250 g
    assert tests[0]["repeat"] == "1" and tests[0]["operator"] == "synthetic"
    groups = _rows(out)
    truth = {(r["material"], float(r["rod_diameter_mm"])): r for r in _rows((SAMPLES / "truth.csv").read_text())}
    assert len(groups) == len(truth)
    for g in groups:
        t = truth[(g["material"], float(g["rod_diameter_mm"]))]
        # tension masses are rounded to 0.1 g on top of the noise; 4 se covers both
        assert abs(float(g["mu_inf"]) - float(t["mu_inf"])) < 4 * float(g["mu_inf_se"])
        assert int(g["n"]) == 16 and g["fit_error"] == ""
    image = cv2.imread(str(png))
    assert image is not None and image.shape[1] > image.shape[0]


def test_json_output_keys(hopperlab, tmp_path):
    p = _write(tmp_path / "t.csv", ["material", "rod_diameter_mm", "normal_force_N", "tension_N", "operator"],
               [["glass", 2, f, 0.1 + 0.03 * f, "ab"] for f in (2, 4, 8)] + [["glass", 3, 2, "x", "ab"]])
    rc, out, err = hopperlab("friction", "mu", p, "--format", "json", "-o", tmp_path / "mu.json")
    assert rc == 0 and out == ""
    doc = json.loads((tmp_path / "mu.json").read_text())
    assert set(doc) >= {"params", "tests", "groups", "rejected"}
    assert doc["tests"][0]["operator"] == "ab" and doc["tests"][0]["mu"] == pytest.approx(0.03 + 0.1 / 2)
    (g,) = doc["groups"]
    assert {"material", "rod_diameter_mm", "mu_inf", "mu_inf_se", "F0_N", "n"} <= set(g)
    assert g["mu_inf"] == pytest.approx(0.03)
    assert doc["rejected"] == [{"line": 5, "reason": "tension_N is not a number: 'x'"}]
    assert "line 5" in err


@pytest.mark.parametrize("header, message", [
    (["material", "normal_force_N", "tension_N"], "missing column(s) rod_diameter_mm"),
    (["material", "rod_diameter_mm", "normal_force_N"], "tension_N (or tension_mass_g)"),
    (["material", "rod_diameter_mm", "normal_force_N", "normal_mass_g", "tension_N"], "not both"),
])
def test_bad_header_is_a_one_line_error(hopperlab, tmp_path, header, message):
    p = _write(tmp_path / "h.csv", header, [["glass"] + [1] * (len(header) - 1)])
    rc, out, err = hopperlab("friction", "mu", p)
    assert rc == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and message in err and "line 1" in err


def test_no_usable_row_exits_2(hopperlab, tmp_path):
    p = _write(tmp_path / "z.csv", ["material", "rod_diameter_mm", "normal_force_N", "tension_N"],
               [["glass", 2, 0, 1]])
    rc, _, err = hopperlab("friction", "mu", p)
    assert rc == 2 and "no usable pull-out row" in err and "line 2" in err


def test_readme_json_command_on_the_sample(hopperlab, tmp_path):
    rc, out, _ = hopperlab("friction", "mu", SAMPLES / "pullout_tests.csv", "--format", "json", "-o",
                           tmp_path / "mu.json")
    assert rc == 0 and out == ""
    doc = json.loads((tmp_path / "mu.json").read_text())
    assert len(doc["tests"]) == 96 and doc["rejected"] == []
    first = doc["tests"][0]
    assert first["operator"] == "synthetic" and first["line"] == 2
    assert first["normal_force_N"] == pytest.approx(0.25 * STANDARD_GRAVITY)
    assert first["mu"] == pytest.approx(first["tension_N"] / first["normal_force_N"])
    carbon = [g["mu_inf"] for g in doc["groups"] if g["material"] == "carbon"]
    glass = [g["mu_inf"] for g in doc["groups"] if g["material"] == "glass"]
    assert carbon == sorted(carbon) and glass == sorted(glass)  # μ∞ grows with D in the sample


def test_implausible_pullouts_are_not_silently_fitted(hopperlab, tmp_path):
    """Constant tension (no friction law), a tension above its load, grams under _N headers."""
    flat = [{"material": "glass", "rod_diameter_mm": 2.0, "normal_force_N": f, "tension_N": 0.3}
            for f in (2.0, 4.0, 6.0, 8.0, 10.0)]
    _, (g,) = fit_friction(flat)
    assert g["mu_inf"] is None and "does not grow with the normal load (slope 0)" in g["fit_error"]
    from hopperlab.friction.fit import fit_line

    assert np.isnan(fit_line([1, 2, 3], [5, 5, 5])["r2"])  # nothing to explain: r² undefined, not 1
    header = ["material", "rod_diameter_mm", "normal_force_N", "tension_N"]
    p = _write(tmp_path / "swap.csv", header, [["glass", 2, f, 0.02 * f] for f in (2, 4, 6, 8)] + [["glass", 2, 0.5, 5.0]])
    rows, rejected = read_pullouts(p)
    assert len(rows) == 4 and [r["line"] for r in rejected] == [6] and "exceeds 1 x the normal load" in rejected[0]["reason"]
    _, (g,) = fit_friction(rows)
    assert g["mu_inf"] == pytest.approx(0.02)  # the fit is the four good tests', not dragged negative
    grams = _write(tmp_path / "grams.csv", header, [["glass", 2, m, 0.02 * m] for m in (250, 500, 1000, 3000)])
    rc, out, err = hopperlab("friction", "mu", grams)
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert "line 2: normal_force_N = 250 N is not a plausible pull-out load" in err and "normal_mass_g" in err


@settings(max_examples=30, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(diameter=st.floats(min_value=1e-3, max_value=1e6, allow_nan=False), row=st.integers(0, 3))
def test_a_rod_wider_than_any_pullout_rod_refuses_the_table(hopperlab, tmp_path, diameter, row):
    """A diameter in micrometres under the _mm header (1500 for 1.5 mm) used to be fitted as its own
    rod. Above MAX_ROD_DIAMETER_MM the table is refused in one line; at or below it, it is fitted."""
    from hopperlab.friction.pullout import MAX_ROD_DIAMETER_MM

    header = ["material", "rod_diameter_mm", "normal_force_N", "tension_N"]
    rows = [["glass", 2.0, f, 0.02 * f] for f in (2, 4, 6, 8)]
    rows[row][1] = repr(diameter)
    path = _write(tmp_path / f"d{row}.csv", header, rows)
    out = tmp_path / f"mu{row}.csv"
    out.unlink(missing_ok=True)
    rc, _, err = hopperlab("friction", "mu", path, "-o", tmp_path / "groups.csv", "--force", "--tests-csv", out)
    if diameter > MAX_ROD_DIAMETER_MM:
        assert rc == 2 and len(err.strip().splitlines()) == 1 and not out.exists()
        assert f"line {row + 2}: rod_diameter_mm = {diameter:g} is not a plausible rod" in err
    else:
        assert rc == 0, err
        assert sorted(float(r["rod_diameter_mm"]) for r in _rows(out.read_text())) == sorted([2.0] * 3 + [diameter])
