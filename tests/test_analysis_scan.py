"""Scans on hand-built run directories whose answers are known: which reference normalises which run,
when a peak is resolved, secondary maxima, per-point Weibull shapes, the model and the new panels."""

import json
import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings, strategies as st

from hopperlab.analysis.compare import compare_runs
from hopperlab.analysis.geometry import gap_sphere, h_model, h_model_tangent
from hopperlab.rundir.discharges import load_run, write_discharges
from hopperlab.rundir.meta import new_run_meta, write_run_json
from hopperlab.analysis.scan import (h_model_table, locate_peak, match_reference, peak_resolution, peak_table, scan_table,
                                     secondary_maximum)
from hopperlab.errors import InputError

CONTACTS = {"preset": "paper", "mu": 0.5, "mu_wall": 0.5, "mu_obstacle": 0.5, "kn_N_m": 7e4, "kt_N_m": 9e4,
            "gamma_n_per_s": 8e5, "gamma_t_per_s": 4e5, "timestep_s": 3.2e-6}


def sim_run(path, masses, *, h=None, D=2.0, a=3.0, mu=0.5, clogged=None, release=8.0, rate=2.0, seed=None, **contacts):
    """A twin run directory: one discharge per mass [g] (τ = m / rate, rate in g/s), all clogged unless told."""
    c = {**CONTACTS, "mu": mu, "mu_wall": mu, "mu_obstacle": mu, **contacts}
    geometry = {"outlet_d": a, "obstacle": "none" if h is None else "sphere", "cylinder_radius_d": 5.0}
    if h is not None:
        geometry.update(obstacle_diameter_d=D, obstacle_height_d=h)
    config = {"geometry": dict(geometry), "grains": {"count": 1000, "diameter_mm": 2.5, "density_kg_m3": 2500.0,
                                                     "material": "glass", "polydispersity": 0.0},
              "contacts": c, "protocol": {"release_height_d": release, **({} if seed is None else {"seed": seed})}}
    meta = new_run_meta("sim", geometry, {"diameter_mm": 2.5, "density_kg_m3": 2500.0, "material": "glass"},
                        config=config, units={"tau_s": 0.016})
    path.mkdir(parents=True)
    write_run_json(path, meta)
    m = np.asarray(masses, float)
    ok = np.ones(m.size, bool) if clogged is None else np.asarray(clogged, bool)
    write_discharges(path, [{"index": i, "start_s": 10.0 * i, "duration_s": m[i] / rate, "mass_g": m[i],
                             "grains": m[i] / 0.02, "clogged": bool(ok[i]), "source": "sim"} for i in range(m.size)])
    return path


def bench_run(path, masses, *, h=None, D=0.5, a=3.2, material="glass"):
    geometry = {"outlet_d": a, "obstacle": "none" if h is None else "rod"}
    if h is not None:
        geometry.update(obstacle_diameter_d=D, obstacle_height_d=h)
    meta = new_run_meta("virtual-bench", geometry, {"diameter_mm": 2.5, "density_kg_m3": 2500.0, "material": material},
                        rod_material="glass")
    path.mkdir(parents=True)
    write_run_json(path, meta)
    write_discharges(path, [{"index": i, "start_s": 20.0 * i, "duration_s": m / 2.0, "mass_g": m, "grains": m / 0.02,
                             "clogged": True, "source": "virtual-bench"} for i, m in enumerate(masses)])
    return path


@pytest.fixture
def two_mu(tmp_path):
    """μ = 0.1 and μ = 0.5 families, each with its own reference; ⟨m⟩ known exactly (nothing censored)."""
    refs = [sim_run(tmp_path / "ref_mu0.1", [4.0] * 50, mu=0.1), sim_run(tmp_path / "ref_mu0.5", [2.0] * 50, mu=0.5)]
    runs = []
    for mu, means in ((0.1, [4.0, 12.0, 8.0]), (0.5, [2.0, 3.0, 5.0])):
        for h, m in zip((2.0, 3.0, 4.0), means):
            runs.append(sim_run(tmp_path / f"mu{mu:g}_h{h:g}", [m] * 50, h=h, mu=mu))
    return refs, runs


def test_each_mu_family_is_normalised_by_its_own_reference(two_mu):
    refs, runs = (list(map(load_run, x)) for x in two_mu)
    table = scan_table(runs, refs[::-1], "obstacle_height_d")  # order of the references must not matter
    by = {(r["mu"], r["obstacle_height_d"]): r for r in table.to_dict("records")}
    assert by[(0.1, 3.0)]["m_norm"] == pytest.approx(3.0) and by[(0.1, 4.0)]["m_norm"] == pytest.approx(2.0)
    assert by[(0.5, 3.0)]["m_norm"] == pytest.approx(1.5) and by[(0.5, 4.0)]["m_norm"] == pytest.approx(2.5)
    assert by[(0.1, 2.0)]["reference"].endswith("ref_mu0.1") and by[(0.5, 2.0)]["reference"].endswith("ref_mu0.5")
    assert (table["reference_mismatch"] == "").all() and table["group"].nunique() == 2
    peaks = peak_table(runs, refs, "obstacle_height_d", n_boot=20)
    mass = peaks[peaks["quantity"] == "mass"].set_index("mu")
    assert mass.loc[0.1, "h_pk_d"] == pytest.approx(3.0 + 1 / 6)  # parabola through (2, 1), (3, 3), (4, 2)
    assert mass.loc[0.5, "h_pk_d"] == 4.0  # maximum at the scan's end: not a resolved peak
    assert mass.loc[0.1, "resolved"] and not mass.loc[0.5, "resolved"]
    assert "last point" in mass.loc[0.5, "resolution"]


def test_no_matching_reference_is_an_error_naming_what_differs(two_mu, tmp_path):
    refs, runs = (list(map(load_run, x)) for x in two_mu)
    with pytest.raises(InputError, match=r"contacts\.mu 0\.1 \(run\) vs 0\.5 \(reference\)"):
        match_reference(runs[0], [refs[1]], explicit=[])
    other = load_run(sim_run(tmp_path / "kn", [3.0] * 5, h=3.0, mu=0.5, kn_N_m=1400.0))  # same preset name
    with pytest.raises(InputError, match=r"contacts\.kn_N_m 1400 \(run\) vs 70000 \(reference\)"):
        match_reference(other, refs, explicit=[])
    twin = load_run(sim_run(tmp_path / "twin", [2.0] * 5, mu=0.5))
    with pytest.raises(InputError, match="several references match"):
        match_reference(runs[3], refs + [twin], explicit=[])


def test_compare_without_reference_option_matches_or_fails_in_one_line(hopperlab, two_mu, tmp_path):
    refs, runs = two_mu
    rc, out, err = hopperlab("compare", *runs, *refs, "--out", tmp_path / "ok", "--bootstrap", "20")
    assert rc == 0, err
    scan = pd.read_csv(tmp_path / "ok" / "scan.csv")
    assert set(scan.groupby("mu")["reference"].agg(lambda s: s.str.split("/").str[-1].unique()[0])) == \
        {"ref_mu0.1", "ref_mu0.5"}
    rc, out, err = hopperlab("compare", *runs, refs[1], "--out", tmp_path / "bad")
    assert rc == 2 and err.startswith("hopperlab: error:") and err.count("\n") == 1
    assert "contacts.mu 0.1 (run) vs 0.5 (reference)" in err and not (tmp_path / "bad").exists()


def test_explicit_reference_of_another_outlet_warns_and_says_so_in_scan_csv(hopperlab, tmp_path):
    ref = bench_run(tmp_path / "ref_a5", [2.0] * 30, a=5.0)
    runs = [bench_run(tmp_path / f"h{h:g}", [m] * 30, h=h) for h, m in ((1.0, 2.0), (2.0, 6.0), (3.0, 3.0))]
    rc, out, err = hopperlab("compare", *runs, "--reference", ref, "--out", tmp_path / "rep", "--bootstrap", "20")
    assert rc == 0, err
    warning = [line for line in err.splitlines() if line.startswith("hopperlab: warning:")]
    assert len(warning) == 1 and "outlet_d" in warning[0] and "3.2 (run) vs 5 (reference)" in warning[0]
    scan = pd.read_csv(tmp_path / "rep" / "scan.csv")
    assert scan["reference"].str.endswith("ref_a5").all()
    assert scan["reference_mismatch"].str.contains("outlet_d 3.2 \\(run\\) vs 5 \\(reference\\)").all()
    assert "outlet_d 3.2 (run) vs 5 (reference)" in (tmp_path / "rep" / "report.html").read_text()


def test_peak_resolution_by_hand():
    # z of 3 against 1 with 100 clogs each: ln 3 / √0.02 = 7.77
    r = peak_resolution([1, 2, 3], [1.0, 3.0, 1.0], [100, 100, 100])
    assert r["resolved"] and r["z_left"] == pytest.approx(math.log(3) / math.sqrt(0.02))
    # the same shape with 4 clogs a point: z = ln 3 / √0.5 = 1.55 < 1.96
    r = peak_resolution([1, 2, 3], [1.0, 3.0, 1.0], [4, 4, 4])
    assert not r["resolved"] and "significantly lower" in r["reason"]
    # resolved by z, but the bootstrap h_pk (16-84 %) spans 0.68 x 3 = 2.04 d, wider than 0.6 d
    r = peak_resolution([0, 1, 2, 3, 4], [1, 2, 3, 2, 1], [400] * 5, boot_x=np.linspace(0.5, 3.5, 101))
    assert not r["resolved"] and r["width"] == pytest.approx(0.68 * 3) and "spans 2.04 d > 0.6 d" in r["reason"]
    r = peak_resolution([0, 1, 2, 3, 4], [1, 2, 3, 2, 1], [400] * 5, boot_x=np.linspace(1.8, 2.2, 101))
    assert r["resolved"] and r["width"] == pytest.approx(0.68 * 0.4)


def test_a_plateau_between_a_plug_and_a_tail_is_not_a_peak():
    """Drops far from the maximum (the plugged point, the far tail) do not make a plateau a peak:
    the drop must show within the maximum's two nearest points on each side."""
    x = [2.0, 2.6, 2.9, 3.2, 3.5, 3.8, 5.0]
    y = [0.1, 1.4, 1.4, 1.41, 1.4, 1.4, 0.5]
    r = peak_resolution(x, y, [1000] * 7)
    assert not r["resolved"] and r["z_left"] == pytest.approx(math.log(1.41 / 1.4) / math.sqrt(0.002))
    assert "none of the 2 nearest points below it is significantly lower" in r["reason"]
    assert "none of the 2 nearest points above it" in r["reason"]
    # with every point its neighbourhood (the rule this replaced), the far drops alone resolve it
    wide = peak_resolution(x, y, [1000] * 7, near=len(x))
    assert wide["resolved"] and wide["z_left"] == pytest.approx(math.log(14.1) / math.sqrt(0.002))


def test_flat_scan_says_not_resolved(tmp_path):
    rng = np.random.default_rng(5)
    ref = load_run(sim_run(tmp_path / "ref", rng.exponential(2.0, 40)))
    runs = [load_run(sim_run(tmp_path / f"h{h:g}", rng.exponential(2.0, 40), h=h)) for h in (2, 3, 4, 5, 6, 7)]
    peaks = peak_table(runs, [ref], n_boot=100)
    assert len(peaks) == 2 and not peaks["resolved"].any()
    assert (peaks["n_min"] == 40).all() and (peaks["n_max"] == 40).all()
    out = compare_runs([r.path for r in runs], [ref.path], "obstacle_height_d", tmp_path / "rep", n_boot=50)
    assert "plateau / not resolved at n = 40 discharges a point" in (tmp_path / "rep" / "report.html").read_text()
    assert not out["peaks"]["resolved"].any()


def test_the_basic_interval_on_a_log_scale_stays_positive_where_the_linear_one_does_not():
    """Resamples spread symmetrically in ln y about ŷ = 2 (ln q = ln ŷ ± 0.95 at 2.5/97.5 %): the
    interval formed on ln y is (ŷ e^-0.95, ŷ e^0.95); formed on y it is (2ŷ − q_hi, 2ŷ − q_lo), whose
    lower end is below 0. The study (decision 0034) measured the log one short of 95 %, so the report
    keeps the linear one."""
    from hopperlab.analysis.scan import basic_interval

    boot = 2.0 * np.exp(np.linspace(-1.0, 1.0, 2001))  # its 2.5 % and 97.5 % points: ln ŷ ∓ 0.95
    lo, hi = basic_interval(2.0, boot, log=True)
    assert (lo, hi) == (pytest.approx(2.0 * math.exp(-0.95)), pytest.approx(2.0 * math.exp(0.95)))
    lo, hi = basic_interval(2.0, boot)
    assert lo == pytest.approx(4.0 - 2.0 * math.exp(0.95)) and lo < 0 and hi == pytest.approx(4.0 - 2.0 * math.exp(-0.95))
    assert basic_interval(2.0, [1.0, 0.0, 3.0], log=True) is None  # a resample of height 0 has no log
    assert basic_interval(2.0, [1.5]) is None and basic_interval(2.0, [1.5], log=True) is None


def test_two_maxima_second_one_reported_with_its_significance(tmp_path):
    # ⟨m⟩/m∞ = 1, 3, 1.5, 1.5, 2.2, 1.2 at h = 1..6 with 400 clogs each
    ref = load_run(sim_run(tmp_path / "ref", [1.0] * 400))
    values = [1.0, 3.0, 1.5, 1.5, 2.2, 1.2]
    runs = [load_run(sim_run(tmp_path / f"h{h}", [v] * 400, h=float(h))) for h, v in enumerate(values, start=1)]
    p = peak_table(runs, [ref], n_boot=20).set_index("quantity").loc["mass"]
    z = min(math.log(2.2 / 1.5), math.log(2.2 / 1.2)) / math.sqrt(2 / 400)
    assert p["resolved"] and p["second_h_d"] == 5.0 and p["second_norm"] == pytest.approx(2.2)
    assert p["second_z"] == pytest.approx(z) and p["second_resolved"]
    # the peak height's interval: every resample equals the data (constant discharges), so the basic
    # bootstrap is the point y_pk itself and the hull is the highest point's own interval, widened to y_pk
    y_pk = locate_peak(range(1, 7), values)[1]
    half = 1.959964 * math.sqrt(2 / 400)
    assert p["peak_norm"] == pytest.approx(y_pk) and y_pk > 3.0
    assert p["peak_norm_low"] == pytest.approx(3.0 * math.exp(-half), rel=1e-6)
    assert p["peak_norm_high"] == pytest.approx(max(y_pk, 3.0 * math.exp(half)), rel=1e-6)
    assert (p["n_min"], p["n_max"]) == (400, 400)
    compare_runs([r.path for r in runs], [ref.path], "obstacle_height_d", tmp_path / "rep", n_boot=20)
    text = (tmp_path / "rep" / "report.html").read_text()
    assert (f"(the paper&#x27;s simulation: 1.9 ± 0.15 d), value {y_pk:.2f} (95 % interval "
            f"{p['peak_norm_low']:.2f}–{p['peak_norm_high']:.2f})") in text  # HTML-escaped apostrophe
    assert "n = 400 discharges a point" in text
    s = secondary_maximum(range(1, 7), values, [4] * 6)  # the same shape from 4 clogs a point: not resolved
    assert s["x"] == 5.0 and not s["resolved"] and s["p"] == pytest.approx(0.5 * math.erfc(s["z"] / math.sqrt(2)))
    assert secondary_maximum([1, 2, 3, 4], [1, 2, 3, 4], [100] * 4)["x"] is None  # monotonic: none


def test_a_peak_every_resample_finds_at_the_same_place_keeps_the_grids_error(tmp_path):
    """Constant discharges: every bootstrap resample is the data, so the bootstrap sees no error on
    h_pk at all. Where between the heights the peak is, the grid still cannot say: h_pk's error is
    the cell's 1/√12 (heights every 0.5 d here; the cell of the highest, h = 3.5 d, is 0.5 d wide), and
    s_pk's the same through s = h/2 + const, half of it; the report names both parts."""
    from hopperlab.analysis.compare import peak_notes
    from hopperlab.analysis.scan import combined_uncertainty, grid_uncertainty

    ref = load_run(sim_run(tmp_path / "ref", [1.0] * 200))
    heights, values = [2.5, 3.0, 3.5, 4.0, 4.5], [1.0, 1.2, 2.5, 1.1, 1.0]
    runs = [load_run(sim_run(tmp_path / f"h{h}", [v] * 200, h=h)) for h, v in zip(heights, values)]
    peaks = peak_table(runs, [ref], n_boot=30)
    p = peaks.set_index("quantity").loc["mass"]
    grid = 0.5 / math.sqrt(12)
    assert p["resolved"] and p["h_pk_boot_se"] == pytest.approx(0.0, abs=1e-12)
    assert p["h_pk_grid_d"] == pytest.approx(grid) and p["h_pk_se"] == pytest.approx(grid)
    assert p["s_pk_se"] == pytest.approx(grid / 2)
    line = next(n for n in peak_notes(peaks) if "<m>/m∞" in n)
    assert f"h_pk = {p['h_pk_d']:.2f} ± 0.14 d (bootstrap 0.00, grid 0.14), s_pk = {p['s_pk_d']:.2f} ± 0.07 d" in line
    # the cell is the highest point's between the midpoints to its neighbours, whatever the spacing
    assert grid_uncertainty([1.0, 2.0, 4.0, 5.0], [1.0, 1.5, 3.0, 1.0]) == pytest.approx(1.5 / math.sqrt(12))  # 3 to 4.5
    assert grid_uncertainty([1.0, 2.0, 3.0, 4.0], [1.0, 1.5, np.nan, 1.0]) == pytest.approx(1.5 / math.sqrt(12))  # no mean at 3
    assert grid_uncertainty([3.0], [1.0]) is None
    assert combined_uncertainty(0.3, 0.4) == pytest.approx(0.5) and combined_uncertainty(0.3, None) is None


def test_replicas_that_share_one_mean_read_so_and_a_replica_three_times_higher_does_not():
    """The likelihood-ratio test of one censored-exponential mean over replicas: on seeded samples of
    4 replicas x 15 discharges from one mean, cut at 3.5 means as the twin cuts its flows, it rejects
    at 5 % in about 5 % of samples; with one replica's mean 3 times the others' in most."""
    from hopperlab.analysis.stats import replica_homogeneity

    rng = np.random.default_rng(21)
    rep = np.repeat(np.arange(4), 15)

    def p_value(scale):
        x = rng.exponential(np.repeat(scale, 15))
        return replica_homogeneity(np.minimum(x, 3.5), x < 3.5, rep)["p"]

    null = np.array([p_value([1.0, 1.0, 1.0, 1.0]) for _ in range(600)])
    assert 0.03 <= np.mean(null < 0.05) <= 0.075 and 0.4 <= np.median(null) <= 0.6
    assert np.mean([p_value([1.0, 1.0, 1.0, 3.0]) < 0.05 for _ in range(200)]) > 0.7
    one = replica_homogeneity([1.0, 2.0], [True, True], [0, 0])
    assert one["replicas"] == 1 and one["p"] is None
    assert replica_homogeneity([1.0, 2.0], [False, False], [0, 1])["g"] is None  # no clog: nothing to compare


@given(st.lists(st.tuples(st.floats(0, 1e6), st.booleans(), st.integers(0, 4)), max_size=40))
@settings(max_examples=300, deadline=None)
def test_the_replica_test_of_any_sample_is_a_probability_or_none(rows):
    """Any sizes (zeros included), clogs or cut flows and replica labels: G >= 0 and p in [0, 1] with
    k - 1 degrees of freedom, or no test (fewer than two replicas, no clog, a replica of zero-size
    clogs); never an exception."""
    from hopperlab.analysis.stats import replica_homogeneity

    x = [r[0] for r in rows]
    r = replica_homogeneity(x, [r[1] for r in rows], [r[2] for r in rows])
    assert r["replicas"] == len({row[2] for row in rows})
    if r["g"] is not None:
        assert r["g"] >= 0 and 0 <= r["p"] <= 1 and r["df"] == r["replicas"] - 1 >= 1
        assert r["dispersion"] == pytest.approx(r["g"] / r["df"])


def test_a_merged_point_says_whether_its_replicas_agree_and_what_one_replica_moves(tmp_path):
    """Merged twin points (merge_runs' replica column): at h = 3 the two replicas' 40 discharges of
    1 g and of 3 g cannot share one mean (G = 2[40 ln(1/1) + 40 ln(1/3) − 80 ln(1/2)] + 0 from the
    −d terms), and m/m∞ without one of them is 3 or 1 (the reference's mean is 1 g); the report says
    they disagree there and gives that range; at h = 4 they agree."""
    from hopperlab.analysis.compare import replica_notes
    from hopperlab.analysis.merge import merge_runs

    ref = load_run(sim_run(tmp_path / "ref", [1.0] * 80))
    merged = []
    for h, (a, b) in ((3.0, (1.0, 3.0)), (4.0, (2.0, 2.0))):
        reps = [sim_run(tmp_path / f"h{h:g}r{k}", [v] * 40, h=h, seed=10 * h + k) for k, v in enumerate((a, b))]
        merged.append(merge_runs(reps, tmp_path / f"h{h:g}"))
    t = scan_table(merged, [ref], "obstacle_height_d").set_index("obstacle_height_d")
    g = 2 * (40 * math.log(1 / 3) - 80 * math.log(1 / 2))
    assert t.loc[3.0, "replicas"] == 2 and t.loc[3.0, "replica_dispersion_mass"] == pytest.approx(g)
    assert t.loc[3.0, "replica_p_mass"] == pytest.approx(math.erfc(math.sqrt(g / 2)))  # χ² on 1 df
    assert (t.loc[3.0, "m_norm_loo_low"], t.loc[3.0, "m_norm_loo_high"]) == (pytest.approx(1.0), pytest.approx(3.0))
    assert t.loc[4.0, "replica_p_mass"] == pytest.approx(1.0) and t.loc[4.0, "m_norm_loo_low"] == pytest.approx(2.0)
    assert t["reference_replica_p_mass"].isna().all()  # one replica: nothing to test
    note, = replica_notes(t.reset_index(), "obstacle_height_d")
    assert "the replicas at h = 3 d disagree" in note and "m/m∞ there is 1.00–3.00 (all: 2.00)" in note
    assert "after Bonferroni over 2 points" in note
    calm = t.reset_index()
    calm = calm[calm["obstacle_height_d"] == 4.0]
    assert "read as one sample at every point" in replica_notes(calm, "obstacle_height_d")[0]
    # a reference without a clog leaves no m/m∞ and its replicas no test: the line says the rest
    bare = pd.DataFrame([{"group": "g", "obstacle_height_d": 3.0, "replicas": 2, "replica_p_mass": 0.01,
                          "replica_dispersion_mass": 6.6, "m_norm": None, "m_norm_loo_low": None,
                          "m_norm_loo_high": None, "reference_replica_p_mass": None}])
    note, = replica_notes(bare, "obstacle_height_d")
    assert "the replicas at h = 3 d disagree" in note and "without one replica" not in note and "reference's" not in note
    # no point alone, but all of them together: the scan's replicas scatter more than their discharges
    spread = pd.concat([bare.assign(obstacle_height_d=h, replica_p_mass=0.04, replica_dispersion_mass=4.2)
                        for h in (3.0, 3.5, 4.0, 4.5)], ignore_index=True)
    note, = replica_notes(spread, "obstacle_height_d")
    assert "over the scan the replicas scatter more than their discharges; they agree least at h = 3 d" in note


def test_the_second_maximum_pays_for_being_chosen_among_several():
    """The most significant of k local maxima needs z above the two-sided value at 0.05/k."""
    # one candidate (h = 4) with z = ln(2/1.5)/sqrt(2/100) = 2.03: above 1.96, resolved
    one = secondary_maximum([1, 2, 3, 4, 5], [1.0, 3.0, 1.5, 2.0, 1.5], [100] * 5)
    assert one["k"] == 1 and one["z"] == pytest.approx(math.log(2 / 1.5) / math.sqrt(0.02)) and one["resolved"]
    # the same drop, but chosen from two candidates (h = 4 and h = 6): 2.03 < 2.24, not resolved
    two = secondary_maximum([1, 2, 3, 4, 5, 6, 7], [1.0, 3.0, 1.5, 2.0, 1.5, 1.9, 1.5], [100] * 7)
    assert two["k"] == 2 and two["x"] == 4.0 and two["z"] == pytest.approx(one["z"]) and not two["resolved"]


def test_weibull_shape_per_point_flags_non_exponential_points(tmp_path):
    rng = np.random.default_rng(2)
    ref = load_run(sim_run(tmp_path / "ref", rng.exponential(1.0, 200)))
    expo = load_run(sim_run(tmp_path / "h2", rng.exponential(1.0, 200), h=2.0))
    peaked = load_run(sim_run(tmp_path / "h3", rng.weibull(2.5, 200), h=3.0))  # k = 2.5: far from exponential
    t = scan_table([expo, peaked], [ref], "obstacle_height_d").set_index("obstacle_height_d")
    assert not t.loc[2.0, "exponential_rejected_mass"] and t.loc[2.0, "weibull_k_mass_low"] < 1 < \
        t.loc[2.0, "weibull_k_mass_high"]
    assert t.loc[3.0, "exponential_rejected_mass"] and t.loc[3.0, "weibull_k_mass_low"] < 2.5 < \
        t.loc[3.0, "weibull_k_mass_high"]


def test_h_model_hand_values():
    # twin: D = 2, a = 3, t = 1: tangent construction 2·(1 + 1 + 1) − 1.5·√3; printed 2·2 − 1.5/√3 − 2/3
    assert h_model_tangent(2.0, 3.0, 1.0) == pytest.approx(6.0 - 1.5 * math.sqrt(3))
    assert h_model(2.0, 3.0, 1.0) == pytest.approx(4.0 - 1.5 / math.sqrt(3) - 2.0 / 3.0)
    assert h_model_tangent(2.0, 3.0, 1.0, reference="bottom") == pytest.approx(5.0 - 1.5 * math.sqrt(3))
    # the gap at the model's height is 1 + t for every D and a; the printed one's varies with a
    for D, a, t in ((0.5, 3.0, 1.0), (2.0, 3.0, 1.0), (3.0, 5.0, 0.86), (1.0, 4.0, 1.86)):
        assert gap_sphere(h_model_tangent(D, a, t), a, D) == pytest.approx(1.0 + t)
    slope = (h_model(2.0, 4.0, 1.0) - h_model(2.0, 3.0, 1.0))
    assert slope == pytest.approx(-1 / (2 * math.sqrt(3)))  # −0.29 per d of outlet
    assert h_model_tangent(2.0, 4.0, 1.0) - h_model_tangent(2.0, 3.0, 1.0) == pytest.approx(-math.sqrt(3) / 2)
    # a point with tangency worked in coordinates: D = 1, a = 2, t = 1, wall z = √3 (r − 1);
    # distance of (0, h) to the wall (h + √3)/2 must be D/2 + 1 + t = 2.5: h = 5 − √3
    assert h_model_tangent(1.0, 2.0, 1.0) == pytest.approx(5.0 - math.sqrt(3))
    with pytest.raises(ValueError, match="top"):
        h_model_tangent(1.0, 2.0, 1.0, reference="top")


def test_h_model_table_states_the_disagreement():
    peaks = pd.DataFrame([{"quantity": "mass", "kind_family": "simulation", "obstacle": "sphere", "group": "g",
                           "obstacle_diameter_d": 2.0, "outlet_d": 3.0, "h_pk_d": 4.0, "h_pk_se": 0.5,
                           "resolved": True, "s_pk_d": 1.8}])
    row = h_model_table(peaks, 1.0).iloc[0]
    assert row["diff_tangent_d"] == pytest.approx(4.0 - (6.0 - 1.5 * math.sqrt(3)))
    assert row["z_printed"] == pytest.approx((4.0 - h_model(2.0, 3.0, 1.0)) / 0.5) and row["s_model_d"] == 2.0


def test_report_on_mu_families_has_simulation_series_in_fig3_and_fig4(two_mu, tmp_path):
    refs, runs = two_mu
    result = compare_runs(runs, refs, "obstacle_height_d", tmp_path / "rep", n_boot=20)
    names = {p.split("/")[-1] for p in result["figures"]}
    assert {"fig3_enhancement.png", "fig4_peaks.png", "h_model.png"} <= names
    text = (tmp_path / "rep" / "report.html").read_text()
    assert "One row per family (simulation)" in text and "μ=0.1" in text and "μ=0.5" in text
    model = pd.read_csv(tmp_path / "rep" / "h_model.csv")
    assert len(model) == 2 and model["h_model_tangent_d"].tolist() == pytest.approx([6 - 1.5 * math.sqrt(3)] * 2)
    assert "h_pk − h_model" in text


def test_beverloo_from_a_bench_log_and_from_runs(hopperlab, tmp_path):
    from hopperlab.analysis.beverloo import beverloo_fit, read_beverloo_log

    log = tmp_path / "beverloo.txt"
    a = [4.0, 5.0, 6.0, 7.0]
    w = [3.0 * (x - 1.4) ** 2.5 for x in a]
    log.write_text("".join(f"beverloo: a = {x} d: W = {y:.6f} grains/tau\n" for x, y in zip(a, w)) + "other line\n")
    table = read_beverloo_log(log)
    fit = beverloo_fit(table["outlet_d"], table["w_grains_per_tau"])
    assert fit["k_d"] == pytest.approx(1.4, abs=1e-5) and fit["C"] == pytest.approx(3.0, rel=1e-5)
    assert fit["k_se"] < 1e-4 and fit["n"] == 4
    # no-obstacle runs at a = 3, 4 d flowing at W = (a − 1.5)^(5/2) grains/τ: rate = W · 0.02 g / 0.016 s
    refs = [sim_run(tmp_path / f"ref_a{x:g}", [2.0] * 10, a=x, rate=(x - 1.5) ** 2.5 * 0.02 / 0.016) for x in (3.0, 4.0)]
    runs = [sim_run(tmp_path / f"a{x:g}_h{h:g}", [2.0 * h] * 10, h=h, a=x) for x in (3.0, 4.0) for h in (2.0, 3.0)]
    rc, out, err = hopperlab("compare", *runs, *refs, "--beverloo", log, "--out", tmp_path / "rep", "--bootstrap", "10")
    assert rc == 0, err
    text = (tmp_path / "rep" / "report.html").read_text()
    assert "k = 1.40 ± 0.00 d" in text and (tmp_path / "rep" / "beverloo.png").stat().st_size > 0
    # without the log, the two no-obstacle runs give W = grains/τ over their discharges and k = 1.5 d
    result = compare_runs(runs, refs, "obstacle_height_d", tmp_path / "rep2", n_boot=10)
    bev = pd.read_csv(tmp_path / "rep2" / "beverloo.csv")
    assert bev["w_grains_per_tau"].tolist() == pytest.approx([1.5**2.5, 2.5**2.5])
    assert "k = 1.50 d" in (tmp_path / "rep2" / "report.html").read_text() and \
        any(f.endswith("beverloo.png") for f in result["figures"])
    with pytest.raises(InputError, match=r"^the Beverloo fit needs flow rates W > 0, got W = \[-5\.0, 3\.0, 8\.0\]"):
        beverloo_fit([3.0, 4.0, 5.0], [-5.0, 3.0, 8.0])  # once a NaN fit, a RuntimeWarning, and "W does not grow"
    bad = tmp_path / "bad.txt"
    bad.write_text("nothing here\n")
    rc, out, err = hopperlab("compare", *runs, *refs, "--beverloo", bad, "--out", tmp_path / "rep3")
    assert rc == 2 and "no 'beverloo: a = ..." in err and not (tmp_path / "rep3").exists()


def rig_run(path, heights):
    """An imaging-rig run reduced by rig hclog: {h: (tip height, [h_clog...])}; columns not needed here are blank."""
    from hopperlab.rundir.rigtables import write_hclog_tables

    path.mkdir(parents=True)
    (path / "rig.json").write_text(json.dumps({"geometry": {"outlet_d": 5.0, "obstacle": "rod",
                                                            "obstacle_diameter_d": 0.5}}))
    rows = [{"obstacle_height_d": h, "n_measured": len(v), "mean_h_clog_d": float(np.mean(v)), "ci_low_d": 0.0,
             "ci_high_d": 1.0} for h, (tip, v) in heights.items()]
    images = [{"file": f"h{h}_{i}.png", "obstacle_height_d": h, "image": i, "stage_um": 0.0, "tip_height_d": tip,
               "h_clog_d": x, "error": ""} for h, (tip, v) in heights.items() for i, x in enumerate(v)]
    write_hclog_tables({"heights": rows, "images": images, "histograms": []}, path)
    return path


def test_arch_zones_shares_and_bimodality(tmp_path):
    from hopperlab.analysis.arches import arch_zones, load_arch_run

    rng = np.random.default_rng(4)
    below = np.r_[rng.normal(0.2, 0.1, 12).clip(0), rng.normal(2.5, 0.2, 18)]  # tip at 2.5 d: half... 12 + 18
    above = rng.normal(0.2, 0.1, 30).clip(0)
    run = rig_run(tmp_path / "rig", {2.3: (2.5, below.tolist()), 4.5: (4.7, above.tolist())})
    z = arch_zones(load_arch_run(run)).set_index("obstacle_height_d")
    assert z.loc[2.3, "share_outlet"] == pytest.approx(12 / 30) and z.loc[2.3, "share_tip"] == pytest.approx(18 / 30)
    assert z.loc[2.3, "bimodal"] and z.loc[2.3, "p_bimodal"] < 0.01
    assert z.loc[2.3, "mode_low_d"] == pytest.approx(0.2, abs=0.1) and z.loc[2.3, "mode_high_d"] == \
        pytest.approx(2.5, abs=0.15)
    assert z.loc[4.5, "share_outlet"] == 1.0 and z.loc[4.5, "share_tip"] == 0.0 and not z.loc[4.5, "bimodal"]


def test_describe_peak_gives_an_error_bar_only_to_a_resolved_peak():
    from hopperlab.analysis.scan import describe_peak

    row = {"resolved": True, "h_pk_d": 3.1, "h_pk_se": 0.2, "s_pk_d": 1.9, "s_pk_se": 0.1, "peak_norm": 1.4,
           "peak_norm_se": 0.12, "second_resolved": False}
    assert describe_peak(row) == "h_pk = 3.10 ± 0.20 d, s_pk = 1.90 ± 0.10 d, peak = 1.40 ± 0.12"
    flat = dict(row, resolved=False)
    assert describe_peak(flat) == "plateau / not resolved at these counts (highest 1.40 near h = 3.10 d)"
    assert describe_peak(dict(flat, n_min=60, n_max=180)).startswith("plateau / not resolved at n = 60–180 discharges a")
    assert describe_peak(dict(flat, n_min=60, n_max=60)).startswith("plateau / not resolved at n = 60 discharges a point")
    second = dict(row, second_resolved=True, second_h_d=4.6, second_z=2.71)
    assert describe_peak(second).endswith("; secondary maximum at h = 4.60 d (z = 2.7)")
    assert describe_peak(dict(row, h_pk_se=float("nan"), s_pk_d=None)) == "h_pk = 3.10 d, peak = 1.40 ± 0.12"


def test_the_scan_figure_reads_the_gap_on_its_top_axis():
    """Fig. 2 against h carries s = s(h) on its top axis (analytic: s = (2h + √3 a − 2D)/4 for a
    sphere, |2h − √3 (D − a)|/4 for a rod), and none without an obstacle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hopperlab.analysis.figures import _gap_axis

    for obstacle, a, D, s_at in (("sphere", 3.0, 2.0, lambda h: (2 * h + math.sqrt(3) * 3.0 - 4.0) / 4),
                                 ("rod", 3.2, 0.5, lambda h: abs(2 * h - math.sqrt(3) * (0.5 - 3.2)) / 4)):
        fig, ax = plt.subplots()
        ax.set_xlim(2.0, 5.0)
        _gap_axis(ax, {"obstacle": obstacle, "outlet_d": a, "obstacle_diameter_d": D})
        fig.canvas.draw()
        (top,) = [c for c in ax.get_children() if type(c).__name__ == "SecondaryAxis"]
        assert top.get_xlim() == pytest.approx((s_at(2.0), s_at(5.0)))
        plt.close(fig)
    fig, ax = plt.subplots()
    _gap_axis(ax, {"obstacle": "none", "outlet_d": 3.0, "obstacle_diameter_d": None})
    assert not [c for c in ax.get_children() if type(c).__name__ == "SecondaryAxis"]
    plt.close(fig)
