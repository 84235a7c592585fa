"""Statistics of one run's discharges (DESIGN §6).

P(m) and P(τ) are exponential (paper, Fig. 2 insets), and a discharge cut by the next
strike or the end of the run is right-censored (``clogged`` false). The maximum-likelihood
mean of an exponential sample with right-censoring is the total exposure over the number
of observed clogs, θ̂ = Σ x_i / d. Its confidence interval comes from the χ² law of
2Σx/θ; with censoring at arbitrary times (type I) we use the conservative pair
[2T/χ²_{1−α/2}(2d+2), 2T/χ²_{α/2}(2d)], which is exact when nothing is censored apart
from the lower bound's extra two degrees of freedom.

The naive mean (all values averaged as if complete) is reported too: it is biased low
whenever anything is censored.

The exponential law gives var ln θ̂ = 1/d, the form of every ratio's interval here. A sample
broader than exponential (Weibull k < 1; the shipped twin scan has k = 0.74 at h = 3.8 d) has a
larger variance than that, and 1/d would make its intervals over-confident. So every interval
uses the wider of the model's 1/d and the sample's own robust (sandwich) variance,
:func:`effective_clogs` (docs/decisions/0029).

Rows with ``excluded`` true are left out. Rows with ``duration_s == 0`` are failed releases
(a strike that did not break the clog): counted in ``n_failed_releases`` and left out of the
means, since no discharge happened.
"""

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy import optimize, stats

__all__ = [
    "Estimate",
    "exponential_mean",
    "effective_clogs",
    "replica_homogeneity",
    "weibull_shape",
    "censored_histogram",
    "flow_rate",
    "mass_duration_slope",
    "clog_probability_per_grain",
    "usable_discharges",
    "share",
    "summarize_discharges",
    "bimodality_test",
    "level_percent",
    "interval_text",
    "BIMODALITY_BOOT",
    "BIMODALITY_MIN_N",
]

#: Parametric-bootstrap samples of :func:`bimodality_test`'s p-value.
BIMODALITY_BOOT = 200
#: Fewest values :func:`bimodality_test` tests (two modes need a few values each).
BIMODALITY_MIN_N = 6


@dataclass(frozen=True)
class Estimate:
    """A point estimate with a confidence interval (None where undefined)."""

    value: float | None
    ci_low: float | None
    ci_high: float | None

    def as_dict(self):
        return asdict(self)

    def scaled(self, factor):
        return Estimate(*(None if v is None else v * factor for v in (self.value, self.ci_low, self.ci_high)))


_NONE = Estimate(None, None, None)


def level_percent(confidence):
    """An interval's level as tables and the report name it: ``"95"`` for 0.95, ``"99.9"`` for 0.999.

    Every label of an interval computed at a ``confidence`` comes from here, so none says 95 %
    of an interval drawn at another level.
    """
    return f"{100.0 * confidence:.4g}"


def interval_text(value, low, high, spec=".3g"):
    """``value [low, high]`` for a report; an open or undefined end reads ``?``, no value ``n/a``.

    >>> interval_text(1.15, 0.99, None, ".2f")
    '1.15 [0.99, ?]'
    """
    def one(x):
        return "?" if x is None or x != x else format(x, spec)

    return "n/a" if value is None or value != value else f"{format(value, spec)} [{one(low)}, {one(high)}]"


def _finite_or_none(x):
    return float(x) if x is not None and math.isfinite(x) else None


def exponential_mean(values, observed, confidence=0.95):
    """Maximum-likelihood mean of a right-censored exponential sample.

    Parameters
    ----------
    values : array_like, shape (n,)
        Durations or masses, >= 0. Censored values are lower bounds.
    observed : array_like of bool, shape (n,)
        True where the event (the clog) was observed, False where censored.
    confidence : float
        Two-sided confidence level of the interval.

    Returns
    -------
    Estimate
        θ̂ = Σ values / d with its χ² interval; all None when d = 0
        (no clog observed: the mean is unbounded by the data), and when the values sum to 0 or less
        (masses within a balance's noise of zero, down to the −1 g a table allows: nothing measured
        flowed, and a mean of zero or below is no exponential mean).

    Examples
    --------
    >>> e = exponential_mean([1.0, 2.0, 3.0], [True, True, False])
    >>> e.value
    3.0
    """
    x = np.asarray(values, float)
    obs = np.asarray(observed, bool)
    if x.shape != obs.shape:
        raise ValueError(f"values and observed differ in shape: {x.shape} vs {obs.shape}")
    d = int(obs.sum())
    total = float(x.sum())
    if d == 0 or not total > 0:
        return _NONE
    alpha = 1.0 - confidence
    low = 2.0 * total / stats.chi2.ppf(1.0 - alpha / 2.0, 2 * d + 2)
    high = 2.0 * total / stats.chi2.ppf(alpha / 2.0, 2 * d)
    d_eff = effective_clogs(x, obs)
    if d_eff < d:  # broader than exponential: the interval its own variance gives, where that is wider
        half = stats.norm.ppf(1.0 - alpha / 2.0) / math.sqrt(d_eff)
        low, high = min(low, total / d * math.exp(-half)), max(high, total / d * math.exp(half))
    return Estimate(total / d, float(low), float(high))


def effective_clogs(values, observed):
    """1 / var ln θ̂ of a right-censored sample's exponential mean θ̂ = Σx/d: the clogs d, or fewer.

    The exponential law gives var ln θ̂ = 1/d. Without assuming it, the robust (sandwich) estimate
    is Σ (c_i − x_i/θ̂)² / d² (c_i = 1 for a clog, 0 for a censored value), which is d·CV²/d² for
    an uncensored sample. The wider of the two is used, so that a sample broader than exponential
    gets the wider interval it needs, and one narrower keeps the model's (conservative) 1/d: the
    result is min(d, d² / Σ (c_i − x_i/θ̂)²). The sandwich term is itself noisy (its relative
    spread is about √(8/d) for an exponential sample), so the rule also widens some exponential
    samples' intervals by chance; docs/decisions/0029 measured what that costs.

    Parameters
    ----------
    values, observed : array_like, shape (n,)
        As for :func:`exponential_mean`.

    Returns
    -------
    float or None
        None without an observed clog (nor a total above zero).

    Examples
    --------
    >>> effective_clogs([1.0, 1.0, 1.0], [True, True, True])  # no spread: the model's d
    3.0
    >>> round(effective_clogs([0.1, 0.1, 0.1, 3.7], [True] * 4), 2)  # broader: CV² = 2.43
    1.65
    """
    x = np.asarray(values, float)
    c = np.asarray(observed, bool).astype(float)
    d = float(c.sum())
    total = float(x.sum())
    if d == 0 or total <= 0:
        return None
    spread = float(np.sum((c - x * d / total) ** 2))
    return d if spread <= d else d * d / spread


def replica_homogeneity(values, observed, replica):
    """Do a merged sample's replicas share one censored-exponential mean? The likelihood-ratio test.

    Every interval here takes a point's discharges as one sample of independent draws; replicas of
    one configuration should then differ only by chance. Replica r, with d_r clogs and total S_r,
    has the maximised log-likelihood d_r ln(d_r/S_r) − d_r (0 without a clog: its mean is
    unbounded). G = 2 (Σ_r ℓ_r − ℓ_pooled) is χ² with k − 1 degrees of freedom when they share
    one mean. ``dispersion`` G/(k − 1) is about 1 then; a larger one says the replicas scatter more
    than their discharges do, which the intervals do not include (docs/decisions/0038).

    Parameters
    ----------
    values, observed : array_like, shape (n,)
        As for :func:`exponential_mean`.
    replica : array_like, shape (n,)
        Which replica each value came from (``merge_runs``' ``replica`` column).

    Returns
    -------
    dict
        ``replicas`` (k), ``g``, ``df``, ``p``, ``dispersion``; ``g`` ... None with fewer than two
        replicas, no clog, or a replica whose clogs all have size 0 (a mean of 0 has no likelihood to compare).

    Examples
    --------
    >>> r = replica_homogeneity([1.0, 1.0, 3.0, 3.0], [True] * 4, [0, 0, 1, 1])
    >>> r["replicas"], r["df"], round(r["g"], 4)   # 2 [(2 ln 1 − 2) + (2 ln(1/3) − 2) − (4 ln(1/2) − 4)]
    (2, 1, 1.1507)
    """
    x = np.asarray(values, float)
    c = np.asarray(observed, bool)
    rep = np.asarray(replica)
    keys = list(dict.fromkeys(rep.tolist()))
    out = {"replicas": len(keys), "g": None, "df": None, "p": None, "dispersion": None}
    d_all, s_all = float(c.sum()), float(x.sum())
    if len(keys) < 2 or d_all == 0 or s_all <= 0:
        return out

    def loglik(d, s):
        return d * math.log(d / s) - d if d > 0 else 0.0

    parts = [(float(c[rep == k].sum()), float(x[rep == k].sum())) for k in keys]
    if any(d > 0 and s <= 0 for d, s in parts):  # a replica of clogs at zero size: its mean is 0, no test
        return out
    split = sum(loglik(d, s) for d, s in parts)
    g = max(0.0, 2.0 * (split - loglik(d_all, s_all)))
    df = len(keys) - 1
    out.update(g=g, df=df, p=float(stats.chi2.sf(g, df)), dispersion=g / df)
    return out


def weibull_shape(values, observed, confidence=0.95):
    """Weibull shape k of a right-censored sample by maximum likelihood, with a profile-likelihood CI.

    k = 1 is the exponential law; the interval says how well the data pin it down.
    Zero values (no support in the Weibull law) are left out.

    Returns
    -------
    Estimate
        All None with fewer than 3 observed positive values.
    """
    x = np.asarray(values, float)
    obs = np.asarray(observed, bool)
    keep = x > 0
    x, obs = x[keep], obs[keep]
    d = int(obs.sum())
    if d < 3 or np.ptp(x) == 0:
        return _NONE
    x = x / np.median(x)  # scale-free: improves conditioning of Σ x^k
    sum_log_obs = float(np.log(x[obs]).sum())

    def profile(log_k):
        k = math.exp(log_k)
        s = float(np.sum(x**k))
        return d * log_k + (k - 1.0) * sum_log_obs - d * math.log(s / d) - d

    res = optimize.minimize_scalar(lambda lk: -profile(lk), bounds=(-5.0, 5.0), method="bounded",
                                   options={"xatol": 1e-10})
    lk_hat = float(res.x)
    l_max = profile(lk_hat)
    cut = stats.chi2.ppf(confidence, 1) / 2.0

    def g(lk):
        return l_max - profile(lk) - cut

    try:
        lo = optimize.brentq(g, -5.0, lk_hat) if g(-5.0) > 0 else None
        hi = optimize.brentq(g, lk_hat, 5.0) if g(5.0) > 0 else None
    except ValueError:
        lo = hi = None
    return Estimate(math.exp(lk_hat), None if lo is None else math.exp(lo), None if hi is None else math.exp(hi))


def censored_histogram(values, observed, edges):
    """P(x) per bin of a right-censored sample, from the Kaplan–Meier estimate of its survival.

    A discharge still flowing when it was cut (``observed`` false) is not a clog of that size:
    counted as one, the cut flows of a capped run pile up in the last bins and bend an
    exponential P(m) upwards at its tail. Here each bin holds the drop of the Kaplan–Meier
    survival S(x) across it, over the bin's width: for x below every cut this is the plain
    histogram's count / (n · width), and above a cut it counts the clogs against the discharges
    still at risk. Without censoring it equals ``numpy.histogram(values, edges, density=True)``.

    Parameters
    ----------
    values : array_like
        Masses or durations (any unit; the bins are in the same).
    observed : array_like of bool
        True for a clog, False for a censored discharge.
    edges : array_like
        Increasing bin edges; the last bin includes its right edge, as ``numpy.histogram``'s.

    Returns
    -------
    ndarray
        One density per bin; NaN where it cannot be estimated: a bin whose right edge no
        discharge outlives while some discharge in or past it was cut. There the risk set runs
        out and the survival below it is unknown (Kaplan–Meier's drop there is biased: −19 % on
        average in the last bin for 200 discharges cut between 1.5 and 2.5 means, measured).
        Zeros for an empty sample.

    Examples
    --------
    >>> censored_histogram([1.0, 2.0, 3.0, 3.0, 4.0], [True, True, False, False, True], [0.0, 1.5, 2.5, 5.0])
    array([0.13333333, 0.2       ,        nan])
    """
    x = np.asarray(values, float)
    obs = np.asarray(observed, bool)
    e = np.asarray(edges, float)
    keep = np.isfinite(x)
    x, obs = x[keep], obs[keep]
    out = np.zeros(len(e) - 1)
    if x.size == 0:
        return out
    # at a tie the clogs leave the risk set before the cut flows of the same size (the usual convention)
    order = np.lexsort((~obs, x))
    x, obs = x[order], obs[order]
    at_risk = x.size - np.arange(x.size)
    survival = np.cumprod(np.where(obs, 1.0 - 1.0 / at_risk, 1.0))
    drops = np.concatenate(([1.0], survival[:-1])) - survival  # the mass each clog takes
    binned = np.digitize(x, e[1:-1], right=False)
    inside = (x >= e[0]) & (x <= e[-1])
    np.add.at(out, binned[inside], drops[inside])
    out /= np.diff(e)
    outlived = x.size - np.searchsorted(x, e[1:], side="right")  # discharges longer than each right edge
    cuts = x[~obs]
    last_cut = cuts.max() if cuts.size else -np.inf
    # past the sample's end the survival is known only when the longest discharge was a clog
    unknown = (outlived == 0) & ((last_cut >= e[:-1]) | (not obs[-1]))
    out[unknown] = np.nan
    return out


def flow_rate(mass_g, duration_s, confidence=0.95):
    """Mean flow rate during a discharge, Q = ⟨m/τ⟩ [g/s], with a t-interval.

    Discharges with τ = 0 or a missing value are left out. All None when the mean is 0 or less
    (masses within a balance's noise of zero: nothing measured flowed; see :func:`exponential_mean`).
    """
    m = np.asarray(mass_g, float)
    t = np.asarray(duration_s, float)
    ok = np.isfinite(m) & np.isfinite(t) & (t > 0)
    q = m[ok] / t[ok]
    n = q.size
    if n == 0:
        return _NONE
    mean = float(q.mean())
    if not mean > 0:
        return _NONE
    if n < 2:
        return Estimate(mean, None, None)
    half = stats.t.ppf(0.5 + confidence / 2.0, n - 1) * q.std(ddof=1) / math.sqrt(n)
    return Estimate(mean, mean - half, mean + half)


def mass_duration_slope(mass_g, duration_s):
    """Least-squares slope of m against τ over discharges (the supplement's flow rate) [g/s].

    Returns
    -------
    dict
        ``slope``, ``slope_se``, ``intercept``, ``intercept_se``, ``r``, ``n`` (None where undefined).
    """
    m = np.asarray(mass_g, float)
    t = np.asarray(duration_s, float)
    ok = np.isfinite(m) & np.isfinite(t)
    n = int(ok.sum())
    out = {"slope": None, "slope_se": None, "intercept": None, "intercept_se": None, "r": None, "n": n}
    if n < 3 or np.ptp(t[ok]) == 0:
        return out
    fit = stats.linregress(t[ok], m[ok])
    out.update(slope=float(fit.slope), slope_se=_finite_or_none(fit.stderr), intercept=float(fit.intercept),
               intercept_se=_finite_or_none(fit.intercept_stderr), r=_finite_or_none(fit.rvalue))
    return out


def clog_probability_per_grain(grains, observed, confidence=0.95):
    """Probability that a passing grain clogs the outlet, p = d/(Σ grains + d).

    With N the number of grains per discharge (geometric law of mean 1/p − 1), the interval
    maps the censored-exponential interval of ⟨N⟩ through p = 1/(⟨N⟩ + 1).
    """
    g = np.asarray(grains, float)
    obs = np.asarray(observed, bool)
    ok = np.isfinite(g)
    g, obs = g[ok], obs[ok]
    d = int(obs.sum())
    if d == 0:
        return _NONE
    mean = exponential_mean(g, obs, confidence)
    return Estimate(d / (float(g.sum()) + d), 1.0 / (mean.ci_high + 1.0), 1.0 / (mean.ci_low + 1.0))


def share(k, n, confidence=0.95):
    """A share k/n with its Wilson score interval (honest at small n and at 0 or n).

    Returns
    -------
    Estimate
        All None when n is 0.
    """
    k, n = int(k), int(n)
    if n <= 0:
        return _NONE
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    z = stats.norm.ppf(0.5 + confidence / 2)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # The interval holds p exactly (0 at k = 0, 1 at k = n); without the clip round-off leaves it
    # 1e-17 outside, and an error bar drawn from it is negative.
    return Estimate(float(p), float(min(p, max(0.0, centre - half))), float(max(p, min(1.0, centre + half))))


def usable_discharges(table):
    """Rows that enter the statistics: not excluded and not failed releases (τ = 0)."""
    t = table[~table["excluded"]] if "excluded" in table else table
    return t[~(t["duration_s"] == 0)]


def _mean_of(table, column, confidence):
    ok = np.isfinite(table[column].to_numpy(float))
    sub = table[ok]
    est = exponential_mean(sub[column].to_numpy(float), sub["clogged"].to_numpy(bool), confidence)
    naive = float(sub[column].mean()) if len(sub) else None
    return est, naive, sub


def summarize_discharges(table, confidence=0.95):
    """All per-run statistics of a discharge table (see module docstring).

    Parameters
    ----------
    table : pandas.DataFrame
        As returned by :func:`hopperlab.rundir.discharges.read_discharges`.

    Returns
    -------
    dict
        JSON-ready: ``n``, ``n_mass`` and ``n_duration`` (the rows each mean is over: a blank
        mass or τ leaves its row out of that mean only), ``n_clogged``, ``n_excluded``, ``n_failed_releases``,
        ``mean_mass_g``, ``mean_grains``, ``mean_duration_s`` (each value/ci_low/ci_high),
        their ``naive_*`` means, ``flow_rate_g_per_s`` (Q = ⟨m/τ⟩), ``mass_duration_slope``,
        ``weibull_shape_mass``, ``weibull_shape_duration``, ``p_clog_per_grain``.
    """
    n_excluded = int(table["excluded"].sum()) if "excluded" in table else 0
    kept = table[~table["excluded"]] if "excluded" in table else table
    n_failed = int((kept["duration_s"] == 0).sum())
    t = usable_discharges(table)
    mass, naive_mass, mass_rows = _mean_of(t, "mass_g", confidence)
    grains, naive_grains, grain_rows = _mean_of(t, "grains", confidence)
    dur, naive_dur, dur_rows = _mean_of(t, "duration_s", confidence)
    return {
        "n": int(len(t)),
        "n_mass": int(len(mass_rows)),  # rows whose mass enters ⟨m⟩ (a failed reading is blank)
        "n_duration": int(len(dur_rows)),  # rows whose τ enters ⟨τ⟩ (a flow too short to hear is blank)
        "n_clogged": int(t["clogged"].sum()),
        "n_excluded": n_excluded,
        "n_failed_releases": n_failed,
        "confidence": confidence,
        "mean_mass_g": mass.as_dict(),
        "mean_grains": grains.as_dict(),
        "mean_duration_s": dur.as_dict(),
        "naive_mean_mass_g": naive_mass,
        "naive_mean_grains": naive_grains,
        "naive_mean_duration_s": naive_dur,
        "flow_rate_g_per_s": flow_rate(t["mass_g"], t["duration_s"], confidence).as_dict(),
        "mass_duration_slope": mass_duration_slope(t["mass_g"], t["duration_s"]),
        "weibull_shape_mass": weibull_shape(mass_rows["mass_g"], mass_rows["clogged"], confidence).as_dict(),
        "weibull_shape_duration": weibull_shape(dur_rows["duration_s"], dur_rows["clogged"], confidence).as_dict(),
        "p_clog_per_grain": clog_probability_per_grain(grain_rows["grains"], grain_rows["clogged"], confidence).as_dict(),
    }


def _normal_loglik(x, mean, sd):
    return -0.5 * ((x - mean) / sd) ** 2 - np.log(sd) - 0.5 * math.log(2 * math.pi)


def _mixture_lr(x, min_sd, iterations=300):
    """2 (ln L₂ − ln L₁) of a two-normal mixture against one normal, row by row of x (shape (B, n))."""
    n = x.shape[1]
    m0 = x.mean(axis=1, keepdims=True)
    s0 = np.maximum(x.std(axis=1, keepdims=True), min_sd)
    ll1 = _normal_loglik(x, m0, s0).sum(axis=1)
    xs = np.sort(x, axis=1)
    best = ll1.copy()
    # two starts: split at the widest gap and at the median
    for cut in (np.argmax(np.diff(xs, axis=1), axis=1) + 1, np.full(x.shape[0], n // 2)):
        low = np.arange(n)[None, :] < cut[:, None]
        w = low.mean(axis=1, keepdims=True)
        m1 = (xs * low).sum(axis=1, keepdims=True) / np.maximum(low.sum(axis=1, keepdims=True), 1)
        m2 = (xs * ~low).sum(axis=1, keepdims=True) / np.maximum((~low).sum(axis=1, keepdims=True), 1)
        s1 = s2 = np.maximum(s0 / 2, min_sd)
        for _ in range(iterations):
            l1 = np.log(w) + _normal_loglik(x, m1, s1)
            l2 = np.log1p(-w) + _normal_loglik(x, m2, s2)
            r = np.exp(l1 - np.logaddexp(l1, l2))
            n1 = np.clip(r.sum(axis=1, keepdims=True), 1e-9, n - 1e-9)
            w = np.clip(n1 / n, 1e-9, 1 - 1e-9)
            m1 = (r * x).sum(axis=1, keepdims=True) / n1
            m2 = ((1 - r) * x).sum(axis=1, keepdims=True) / (n - n1)
            s1 = np.maximum(np.sqrt((r * (x - m1) ** 2).sum(axis=1, keepdims=True) / n1), min_sd)
            s2 = np.maximum(np.sqrt(((1 - r) * (x - m2) ** 2).sum(axis=1, keepdims=True) / (n - n1)), min_sd)
        ll2 = np.logaddexp(np.log(w) + _normal_loglik(x, m1, s1), np.log1p(-w) + _normal_loglik(x, m2, s2)).sum(axis=1)
        best = np.maximum(best, ll2)
    return 2.0 * (best - ll1), (m1[:, 0], m2[:, 0], w[:, 0])


def bimodality_test(values, min_sd, *, n_boot=BIMODALITY_BOOT, seed=0):
    """Likelihood-ratio test of two normal modes against one, p-value by parametric bootstrap.

    The LR statistic of a mixture does not follow a χ² law (a component may vanish), so its
    null distribution is drawn: samples of the same size from the single normal fitted to the
    data, each refitted both ways. Standard deviations are floored at ``min_sd`` (a measurement
    resolution), which keeps the mixture likelihood bounded.

    Parameters
    ----------
    values : array_like, shape (n,)
        E.g. arch heights h_clog [d] at one obstacle height. NaN values are left out.
    min_sd : float
        Smallest standard deviation of a component (units of ``values``).
    n_boot : int
        Bootstrap samples under one normal.
    seed : int

    Returns
    -------
    dict
        ``n``, ``lr`` (2Δ ln L), ``p`` ((1 + #{LR* ≥ LR})/(n_boot + 1)), ``modes`` (the two fitted
        means, low first) and ``weight_low``; all None with fewer than :data:`BIMODALITY_MIN_N` values.

    Examples
    --------
    >>> r = bimodality_test([0.1, 0.2, 0.15, 0.05, 0.1, 3.0, 3.1, 2.9, 3.05, 2.95], 0.1, n_boot=50)
    >>> [round(m, 2) for m in r["modes"]], r["p"] < 0.05
    ([0.12, 3.0], True)
    """
    x = np.asarray(values, float)
    x = x[np.isfinite(x)]
    out = {"n": int(x.size), "lr": None, "p": None, "modes": None, "weight_low": None}
    if x.size < BIMODALITY_MIN_N:
        return out
    lr, (m1, m2, w) = _mixture_lr(x[None, :], min_sd)
    rng = np.random.default_rng(seed)
    null = rng.normal(x.mean(), max(x.std(), min_sd), size=(n_boot, x.size))
    lr_null, _ = _mixture_lr(null, min_sd)
    low = 0 if m1[0] <= m2[0] else 1
    modes = sorted((float(m1[0]), float(m2[0])))
    out.update(lr=float(lr[0]), p=float((1 + np.sum(lr_null >= lr[0])) / (n_boot + 1)), modes=modes,
               weight_low=float(w[0] if low == 0 else 1 - w[0]))
    return out
