import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hopperlab.analysis.stats import (
    censored_histogram,
    clog_probability_per_grain,
    effective_clogs,
    exponential_mean,
    flow_rate,
    interval_text,
    mass_duration_slope,
    summarize_discharges,
    weibull_shape,
)


def censored_sample(rng, mean, n, cut):
    x = rng.exponential(mean, n)
    return np.minimum(x, cut), x < cut


def test_exponential_mean_hand_values():
    e = exponential_mean([1.0, 2.0, 3.0], [True, True, False])
    assert e.value == 3.0  # (1+2+3)/2
    assert e.ci_low < 3.0 < e.ci_high
    assert exponential_mean([1.0, 2.0], [False, False]).value is None


def test_effective_clogs_known_answers():
    assert effective_clogs([1.0, 1.0, 1.0], [True] * 3) == 3.0  # no spread: the model's d
    assert effective_clogs([0.1, 0.1, 0.1, 3.7], [True] * 4) == pytest.approx(4 / 2.43)  # d / CV², CV² = 2.43
    # censored, by hand: θ = 3, c − x/θ = (2/3, 1/3, −1), Σ² = 14/9 < d = 2: narrower, the model's d kept
    assert effective_clogs([1.0, 2.0, 3.0], [True, True, False]) == 2.0
    # censored and broad: θ = 9.2/3, Σ (c − x/θ)² = 3.9705 > 3
    x, c = np.array([0.1, 0.1, 5.0, 4.0]), np.array([1.0, 1.0, 1.0, 0.0])
    spread = np.sum((c - x * 3 / 9.2) ** 2)
    assert spread == pytest.approx(3.9705, abs=1e-4)
    assert effective_clogs(x, c.astype(bool)) == pytest.approx(9 / spread)
    assert effective_clogs([1.0, 2.0], [False, False]) is None


@pytest.mark.parametrize("k, n", [(0.6, 40), (0.6, 120), (1.0, 40)])
def test_a_sample_broader_than_exponential_gets_the_interval_it_needs(k, n):
    """Weibull samples of shape k (0.6: broader than exponential; 1: exponential), seeded. The χ² interval
    of the exponential law alone covers the true mean in only about 76 % of broad samples; widened by
    the sample's own variance, in 92–94 %. An exponential sample keeps its 95 %."""
    from scipy import stats

    rng = np.random.default_rng(17)
    truth = math.gamma(1 + 1 / k)
    old = new = 0
    reps = 600
    for _ in range(reps):
        x = rng.weibull(k, n)
        e = exponential_mean(x, np.ones(n, bool))
        new += e.ci_low <= truth <= e.ci_high
        low, high = 2 * x.sum() / stats.chi2.ppf(0.975, 2 * n + 2), 2 * x.sum() / stats.chi2.ppf(0.025, 2 * n)
        old += low <= truth <= high
    if k < 1:
        assert old / reps < 0.82 and new / reps >= 0.89
    else:
        assert 0.93 <= new / reps <= 0.98 and new - old <= 0.01 * reps  # hardly ever widened


def test_the_ratio_of_two_broad_samples_is_not_over_confident():
    """Two points with the same true mean, each a Weibull k = 0.5 sample of 60 with 15 % censored at a
    fixed cut: the ratio's 95 % interval from the effective clogs excludes 1 in about 4 % of pairs, the
    one from the clogs alone in about 14 % (the over-confident reading a peak test would make)."""
    from hopperlab.analysis.scan import mean_ratio

    rng = np.random.default_rng(23)
    cut = 3.0  # ~15 % of Weibull(0.5) samples lie above it
    wrong_new = wrong_old = 0
    reps = 600
    for _ in range(reps):
        means = []
        for _ in range(2):
            x = rng.weibull(0.5, 60)
            v, obs = np.minimum(x, cut), x < cut
            means.append((v, obs))
        (va, oa), (vb, ob) = means
        ma, mb = exponential_mean(va, oa).value, exponential_mean(vb, ob).value
        _, lo, hi = mean_ratio((ma, effective_clogs(va, oa)), (mb, effective_clogs(vb, ob)), 1.959964)
        wrong_new += not lo <= 1 <= hi
        _, lo, hi = mean_ratio((ma, int(oa.sum())), (mb, int(ob.sum())), 1.959964)
        wrong_old += not lo <= 1 <= hi
    assert wrong_old / reps > 0.1 and wrong_new / reps <= 0.08


def test_censored_ci_covers_truth_and_naive_mean_is_biased():
    truth = 2.0
    covered = 0
    naive = []
    for seed in range(100):
        rng = np.random.default_rng(seed)
        x, obs = censored_sample(rng, truth, 80, cut=2.5)  # ~29 % censored
        e = exponential_mean(x, obs)
        covered += e.ci_low <= truth <= e.ci_high
        naive.append(x.mean())
    assert covered >= 90
    # The naive mean of a censored sample is biased low: E[min(X, c)] = θ(1 − e^{−c/θ}).
    expected_naive = truth * (1 - math.exp(-2.5 / truth))
    assert np.mean(naive) == pytest.approx(expected_naive, rel=0.03)
    assert np.mean(naive) < 0.8 * truth


def test_weibull_shape_recovers_exponential_and_weibull():
    rng = np.random.default_rng(7)
    x, obs = censored_sample(rng, 1.0, 600, cut=2.0)
    k = weibull_shape(x, obs)
    assert k.ci_low < 1.0 < k.ci_high
    y = 3.0 * rng.weibull(2.0, 600)
    k2 = weibull_shape(y, np.ones(600, bool))
    assert k2.ci_low < 2.0 < k2.ci_high
    assert k2.ci_low > 1.5


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 1e4, allow_nan=False), min_size=1, max_size=60), st.integers(1, 15))
def test_censored_histogram_without_cuts_is_the_plain_histogram(values, bins):
    x = np.asarray(values)
    edges = np.linspace(0.0, x.max() + 1.0, bins + 1)
    plain, _ = np.histogram(x, edges, density=True)
    assert np.allclose(censored_histogram(x, np.ones(x.size, bool), edges), plain, rtol=1e-9, atol=1e-12)


def test_censored_histogram_recovers_the_exponential_past_the_cuts():
    # P(m) = e^{-m}, each discharge cut where the run's cap falls, between 1.5 and 2.5 (as flows
    # cut at 400 τ hold 1360–1711 grains): the exact bin means are (e^{-a} − e^{-b}) / (b − a).
    rng = np.random.default_rng(11)
    m, cap = rng.exponential(1.0, 40000), rng.uniform(1.5, 2.5, 40000)
    x, clogged = np.minimum(m, cap), m < cap
    edges = np.linspace(0.0, 2.5, 11)
    truth = (np.exp(-edges[:-1]) - np.exp(-edges[1:])) / np.diff(edges)
    hist = censored_histogram(x, clogged, edges)
    assert hist[:-1] == pytest.approx(truth[:-1], rel=0.05)
    # no discharge outlives 2.5 and flows were cut in [2.25, 2.5]: that bin is not estimable
    assert np.isnan(hist[-1])
    # counting the cut flows as clogs piles them up where the cuts fall: the tail bends upwards
    naive, _ = np.histogram(x, edges, density=True)
    assert np.all(naive[6:9] > 1.3 * truth[6:9]) and naive[:6] == pytest.approx(truth[:6], rel=0.05)


def test_censored_histogram_by_hand_and_ties():
    # S: 1 → 4/5 (the clog at 1, 5 at risk) → 3/5 (at 2, 4 at risk); the cuts at 3 take nothing,
    # and [2.5, 5] is unknown: nothing outlives 5 and flows were cut inside it
    hist = censored_histogram([1.0, 2.0, 3.0, 3.0, 4.0], [True, True, False, False, True], [0.0, 1.5, 2.5, 5.0])
    assert hist[:2] == pytest.approx([0.2 / 1.5, 0.2]) and np.isnan(hist[2])
    # the longest discharge a clog and no cut past 2.5: S falls to zero inside the last bin
    hist = censored_histogram([1.0, 2.0, 3.0, 4.0], [True, False, True, True], [0.0, 2.5, 5.0])
    assert hist == pytest.approx([0.25 / 2.5, 0.75 / 2.5])
    # the longest discharge cut: every bin past it is unknown, not empty
    hist = censored_histogram([1.0, 2.0], [True, False], [0.0, 1.5, 3.0, 4.0])
    assert hist[0] == pytest.approx(0.5 / 1.5) and np.isnan(hist[1:]).all()
    # a clog and a cut flow of the same size: the clog leaves first (4 at risk, then 2 clogs of 2 left)
    assert censored_histogram([1.0, 1.0, 2.0, 2.0], [True, False, True, True], [0.0, 1.5, 3.0]) \
        == pytest.approx([0.25 / 1.5, 0.75 / 1.5])
    assert not censored_histogram([], [], [0.0, 1.0]).any()


def test_interval_text_open_ends():
    assert interval_text(1.154, 0.99, 1.331, ".2f") == "1.15 [0.99, 1.33]"
    assert interval_text(2.0, None, float("nan"), ".2f") == "2.00 [?, ?]"
    assert interval_text(None, 1.0, 2.0) == "n/a"


def test_flow_rate_and_slope_known_rate():
    rng = np.random.default_rng(3)
    tau = rng.exponential(1.0, 400)
    m = 12.0 * tau + rng.normal(0, 0.05, 400)
    q = flow_rate(m, tau)
    assert q.ci_low < 12.0 + 0.5 and q.value == pytest.approx(12.0, rel=0.05)
    fit = mass_duration_slope(m, tau)
    assert fit["slope"] == pytest.approx(12.0, abs=4 * fit["slope_se"])
    assert abs(fit["intercept"]) < 4 * fit["intercept_se"]


def test_clog_probability_per_grain_geometric():
    p = 0.01
    covered = 0
    for seed in range(50):
        rng = np.random.default_rng(100 + seed)
        grains = rng.geometric(p, 300) - 1  # grains passed before the clog
        est = clog_probability_per_grain(grains, np.ones(300, bool))
        assert est.value == pytest.approx(300 / (grains.sum() + 300))
        covered += est.ci_low <= p <= est.ci_high
    assert covered >= 44


def test_summary_excludes_rows_and_failed_releases():
    table = pd.DataFrame({
        "index": range(5), "start_s": [0, 20, 40, 60, 80.0], "duration_s": [1.0, 2.0, 0.0, 3.0, 50.0],
        "mass_g": [10.0, 20.0, 0.0, 30.0, 1.0], "grains": [100.0, 200, 0, 300, 10], "clogged": [True] * 5,
        "source": "t", "excluded": [False, False, False, False, True]})
    s = summarize_discharges(table)
    assert (s["n"], s["n_excluded"], s["n_failed_releases"]) == (3, 1, 1)
    assert s["mean_duration_s"]["value"] == pytest.approx(2.0)
    assert s["mean_mass_g"]["value"] == pytest.approx(20.0)
    assert s["flow_rate_g_per_s"]["value"] == pytest.approx(10.0)
    assert s["p_clog_per_grain"]["value"] == pytest.approx(3 / 603)

# No subnormal masses: a table's grams are never 1e-320; a sum that small would put the interval's
# low end (2 Σm / χ²) below the smallest float, 0, which is rounding, not a wrong interval.
_masses = st.lists(st.tuples(st.floats(-1.0, 50.0, allow_subnormal=False), st.booleans(), st.floats(0.01, 10.0)),
                   min_size=1, max_size=12)


def test_masses_that_sum_to_nothing_have_no_mean_nor_flow_rate():
    """A balance within its noise of zero (every mass -1 g, or -0.2/0.1 alternating: the -1 g a table
    allows): no <m>, no Q, rather than a negative mean or a crash."""
    for masses in ([-1.0] * 5, [-0.2, 0.1] * 3):
        table = pd.DataFrame({"index": range(len(masses)), "start_s": np.arange(len(masses)) * 20.0,
                              "duration_s": 1.0, "mass_g": masses, "grains": 10.0, "clogged": True, "source": "t"})
        s = summarize_discharges(table)
        assert s["mean_mass_g"] == {"value": None, "ci_low": None, "ci_high": None}
        assert s["flow_rate_g_per_s"] == {"value": None, "ci_low": None, "ci_high": None}
        assert s["mean_duration_s"]["value"] == pytest.approx(1.0)  # the rest of the summary stands


@settings(max_examples=300, deadline=None)
@given(rows=_masses)
def test_any_masses_give_a_positive_mean_inside_its_interval_or_none(rows):
    """Masses down to -1 g, clogged or censored, any τ: <m> and Q are each None, or > 0 and inside
    their interval; never an exception."""
    m = np.array([r[0] for r in rows])
    clogged = np.array([r[1] for r in rows])
    tau = np.array([r[2] for r in rows])
    est = exponential_mean(m, clogged)
    if clogged.any() and m.sum() > 0:
        assert est.value == pytest.approx(m.sum() / clogged.sum())
        assert 0 <= est.ci_low <= est.value <= est.ci_high
        assert est.ci_low > 0 or m.sum() < 1e-300  # 0 only where a cancelling sum leaves nearly nothing
    else:
        assert est.value is None and est.ci_low is None and est.ci_high is None
    q = flow_rate(m, tau)
    if (m / tau).mean() > 0:
        assert q.value == pytest.approx((m / tau).mean())
    else:
        assert q.value is None
