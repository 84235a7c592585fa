"""Friction coefficients from pull-out tests: μ = F_T / F_N per test, μ∞ per (material, rod).

The large-load asymptote μ∞ is the slope of the straight line F_T = F_0 + μ∞ F_N
fitted by least squares to the tests of one material and rod diameter; then
μ(F_N) = μ∞ + F_0 / F_N tends to μ∞ at large load.
"""

import math

import numpy as np

__all__ = ["MIN_DISTINCT_LOADS", "GROUP_KEYS", "TEST_KEYS", "fit_friction", "fit_line"]

MIN_DISTINCT_LOADS = 3
TEST_KEYS = ["line", "material", "rod_diameter_mm", "normal_force_N", "tension_N", "mu"]
GROUP_KEYS = ["material", "rod_diameter_mm", "n", "n_loads", "mu_inf", "mu_inf_se", "mu_inf_ci_low",
              "mu_inf_ci_high", "F0_N", "F0_se_N", "r2", "mu_mean", "fit_error"]


def fit_line(x, y, confidence=0.95):
    """Least-squares line y = a + b x with standard errors.

    Returns
    -------
    dict
        ``slope``, ``slope_se``, ``intercept``, ``intercept_se``, ``r2`` and the
        ``confidence`` interval of the slope (``slope_ci``) from Student's t with
        n - 2 degrees of freedom. Standard errors are NaN when n = 2.
    """
    from scipy import stats

    x, y = np.asarray(x, float), np.asarray(y, float)
    n = x.size
    xm, ym = x.mean(), y.mean()
    sxx = ((x - xm) ** 2).sum()
    slope = ((x - xm) * (y - ym)).sum() / sxx
    intercept = ym - slope * xm
    resid = y - intercept - slope * x
    syy = ((y - ym) ** 2).sum()
    r2 = 1.0 - (resid**2).sum() / syy if syy > 0 else math.nan  # constant y: nothing to explain
    if n > 2:
        s2 = (resid**2).sum() / (n - 2)
        slope_se = math.sqrt(s2 / sxx)
        intercept_se = math.sqrt(s2 * (1.0 / n + xm**2 / sxx))
        half = stats.t.ppf(0.5 + confidence / 2, n - 2) * slope_se
    else:
        slope_se = intercept_se = half = math.nan
    return {"slope": float(slope), "slope_se": slope_se, "intercept": float(intercept),
            "intercept_se": intercept_se, "r2": float(r2), "slope_ci": (slope - half, slope + half)}


def fit_friction(table, confidence=0.95):
    """Per-test μ and per-(material, rod diameter) asymptote μ∞.

    Parameters
    ----------
    table : list of dict or pandas.DataFrame
        Rows with ``material``, ``rod_diameter_mm``, ``normal_force_N``, ``tension_N``
        [N] (as returned by :func:`hopperlab.friction.pullout.read_pullouts`); other
        keys are carried into ``tests``.
    confidence : float
        Level of the interval ``mu_inf_ci_low`` .. ``mu_inf_ci_high``.

    Returns
    -------
    tests : list of dict
        The input rows with ``mu`` = F_T / F_N added.
    groups : list of dict
        Keys of :data:`GROUP_KEYS`, sorted by material then diameter. A group with fewer
        than ``MIN_DISTINCT_LOADS`` distinct normal loads has no fit (None values) and
        ``fit_error`` says why; so has a group whose tension does not grow with the load (slope ≤ 0:
        not a friction law).
    """
    if hasattr(table, "to_dict"):
        table = table.to_dict("records")
    tests = []
    for row in table:
        test = dict(row)
        test["mu"] = float(row["tension_N"]) / float(row["normal_force_N"])
        tests.append(test)
    by_group = {}
    for t in tests:
        by_group.setdefault((str(t["material"]), float(t["rod_diameter_mm"])), []).append(t)
    groups = []
    for (material, diameter), rows in sorted(by_group.items()):
        fn = np.array([r["normal_force_N"] for r in rows], float)
        ft = np.array([r["tension_N"] for r in rows], float)
        g = dict.fromkeys(GROUP_KEYS)
        g.update(material=material, rod_diameter_mm=diameter, n=len(rows), n_loads=int(np.unique(fn).size),
                 mu_mean=float(np.mean(ft / fn)))
        if g["n_loads"] < MIN_DISTINCT_LOADS:
            g["fit_error"] = (f"only {g['n_loads']} distinct normal load(s); the asymptote needs at least "
                              f"{MIN_DISTINCT_LOADS}")
        else:
            fit = fit_line(fn, ft, confidence)
            if not fit["slope"] > 0:
                g["fit_error"] = (f"the tension does not grow with the normal load (slope {fit['slope']:.3g}): "
                                  "no friction asymptote; check the load columns")
                groups.append(g)
                continue
            g.update(mu_inf=fit["slope"], mu_inf_se=fit["slope_se"], mu_inf_ci_low=float(fit["slope_ci"][0]),
                     mu_inf_ci_high=float(fit["slope_ci"][1]), F0_N=fit["intercept"],
                     F0_se_N=fit["intercept_se"], r2=fit["r2"])
        groups.append(g)
    return tests, groups
