"""Scans: several runs along one parameter (e.g. obstacle height), normalised by a reference.

The paper normalises ⟨m⟩, ⟨τ⟩ and Q by the run without an obstacle (m∞, τ∞, Q∞) and
locates the peak height h_pk of ⟨m⟩/m∞ (and ⟨τ⟩/τ∞).

Which reference
---------------
A reference matches a run when everything but the obstacle agrees (:func:`reference_key`):
family (experiment/simulation), outlet, cone and cylinder, grain (diameter, density, material,
polydispersity) and, for the twin, the contact values stored in ``run.json`` (μ, μ_wall,
μ_obstacle, k_n, k_t, γ_n, γ_t, time step; the values, not the preset's name) and the release
height. Each run is normalised by the one reference that matches it, so several families (two μ,
two outlets) are each divided by their own. A run that no reference matches is an error naming
what differs from the closest one, unless a reference was given explicitly (``explicit``): then
the closest explicit reference is used and ``reference_mismatch`` names the differences.

Uncertainties
-------------
- ratios of censored-exponential means: var(log θ̂) ≈ 1/d, so a ratio r = θ̂_a/θ̂_b has the
  interval r·exp(±z·√(1/d_a + 1/d_b)). Here and below d is a mean's *effective* clogs: its
  clogs, or fewer when its sample is broader than exponential
  (:func:`~hopperlab.analysis.stats.effective_clogs`, docs/decisions/0029);
- Q/Q∞: first-order propagation of the two standard errors;
- h_pk: bootstrap over discharges (each run resampled with replacement, the peak located
  again), its standard deviation and 16–84 % range; the reported error adds in quadrature what
  the grid leaves, W/√12 over the cell W of the highest point (:func:`grid_uncertainty`): on
  the same grid every resample finds a peak narrower than the spacing at the same place.

The peak is located on the scan grid and refined by the vertex of the parabola through
the maximum and its two neighbours (kept inside them), so h_pk is not stuck to the grid.

Is the peak there?
------------------
Points of one group share their reference, so two points are compared by their own means
only: z = (ln θ̂_i − ln θ̂_j)/√(1/d_i + 1/d_j). The peak is *resolved* when, on each side of
it, one of its ``NEAR_POINTS`` nearest points is significantly lower (z above the two-sided
critical value of ``confidence``), and the bootstrap's 16–84 % range of h_pk is at most
``MAX_PEAK_WIDTH_D`` wide (:func:`peak_resolution`). Otherwise the scan reads "plateau / not
resolved at n = … discharges a point" (:func:`describe_counts`). Both parts are needed: a plateau between a plugged point and a far
tail drops significantly on both sides without having a peak, and the seeded scans of
``bench/studies/hpk_power.py`` read it as resolved in 55–82 % of scans under the looser rule
this replaced (any point lower, a range within half the scan; docs/decisions/0026).
A secondary maximum is an interior local maximum other than the peak; its significance is
the smaller z of its drop to the lowest point between it and the peak and to the lowest point
beyond it (:func:`secondary_maximum`). The most significant of k such maxima is the one reported,
so it is resolved when its z exceeds the two-sided critical value for a level divided by k
(Bonferroni): without that, a plateau's noise showed a "resolved" second maximum in 7–12 % of
seeded scans (docs/decisions/0026).
"""

import math

import numpy as np
import pandas as pd
from scipy import stats as sps

from hopperlab.analysis.geometry import CONE_HALF_ANGLE_DEG, gap
from hopperlab.analysis.stats import (effective_clogs, exponential_mean, flow_rate, replica_homogeneity, usable_discharges,
                                     weibull_shape)
from hopperlab.errors import InputError
from hopperlab.rundir.meta import run_param

__all__ = ["CONTACT_KEYS", "MAX_PEAK_WIDTH_D", "NEAR_POINTS", "MIN_BOOTSTRAP", "MAX_BOOTSTRAP", "mean_ratio", "reference_key", "match_reference", "scan_table",
           "locate_peak", "grid_uncertainty", "combined_uncertainty", "peak_resolution", "secondary_maximum", "peak_interval", "basic_interval",
           "highest_point_interval", "scan_peak", "peak_table", "plus_minus", "describe_counts", "describe_peak",
           "h_model_table", "describe_differences"]

#: Contact values of the twin's ``config.contacts`` a reference must share with its runs.
CONTACT_KEYS = ("mu", "mu_wall", "mu_obstacle", "kn_N_m", "kt_N_m", "gamma_n_per_s", "gamma_t_per_s", "timestep_s")
#: A peak whose bootstrap 16–84 % range of h_pk is wider than this [d] is not resolved: ±0.3 d, the
#: location of h_pk issue 12 asks for (docs/decisions/0026).
MAX_PEAK_WIDTH_D = 0.6
#: A resolved peak is significantly above one of its this many nearest points on each side.
NEAR_POINTS = 2
#: Fewest bootstrap resamples of a peak table: h_pk's standard error and that spread need two.
MIN_BOOTSTRAP = 2
#: Most bootstrap resamples: the relative error of a bootstrap standard error falls as 1/sqrt(2 B), 0.2 %
#: here; more only costs time (about 0.5 ms a resample on the shipped scan: 50 s at this bound).
MAX_BOOTSTRAP = 100_000
QUANTITIES = {"mass": "mass_g", "duration": "duration_s"}


def _family(kind):
    return "simulation" if kind == "sim" else "experiment"


def _run_keys(run):
    """The columns that label a run's group in tables and figures."""
    g = run.meta["geometry"]
    sim = run.meta["kind"] == "sim"
    return {
        "kind_family": _family(run.meta["kind"]),
        "obstacle": g.get("obstacle", "none"),
        "obstacle_diameter_d": g.get("obstacle_diameter_d"),
        "outlet_d": g.get("outlet_d"),
        "material": run.param("rod_material") or run.param("obstacle_material"),
        "mu": run_param(run.meta, "config.contacts.mu") if sim else run.param("mu"),
    }


def reference_key(run):
    """Everything a run's no-obstacle reference must share with it (all but the obstacle).

    Returns
    -------
    dict
        ``kind_family``, ``outlet_d``, ``cone_half_angle_deg``, ``cylinder_radius_d``,
        ``grain.diameter_mm``, ``grain.density_kg_m3``, ``grain.material``,
        ``grain.polydispersity``; for the twin also ``contacts.<k>`` for k in
        :data:`CONTACT_KEYS` and ``protocol.release_height_d`` (from ``run.json``'s ``config``).
        Absent values are None (and match None).
    """
    meta = run.meta
    g, grain = meta["geometry"], meta.get("grain") or {}
    sim = meta["kind"] == "sim"
    key = {"kind_family": _family(meta["kind"]), "outlet_d": g.get("outlet_d"),
           "cone_half_angle_deg": g.get("cone_half_angle_deg", CONE_HALF_ANGLE_DEG), "cylinder_radius_d": g.get("cylinder_radius_d"),
           "grain.diameter_mm": grain.get("diameter_mm"), "grain.density_kg_m3": grain.get("density_kg_m3"),
           "grain.material": grain.get("material"),
           "grain.polydispersity": run_param(meta, "config.grains.polydispersity") if sim
           else grain.get("polydispersity")}
    if sim:
        key.update({f"contacts.{k}": run_param(meta, f"config.contacts.{k}") for k in CONTACT_KEYS})
        key["protocol.release_height_d"] = run_param(meta, "config.protocol.release_height_d")
    return key


def _same(a, b):
    numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (a, b))
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12) if numbers else a == b


def _differences(run_key, ref_key):
    """[(name, run value, reference value)] where the two keys disagree."""
    return [(k, run_key.get(k), ref_key.get(k)) for k in dict.fromkeys([*run_key, *ref_key])
            if not _same(run_key.get(k), ref_key.get(k))]


def _fmt_value(v):
    return f"{v:g}" if isinstance(v, float) else ("none" if v is None else str(v))


def describe_differences(diffs):
    """``"outlet_d 3.2 (run) vs 5 (reference); ..."`` for :func:`match_reference`'s differences."""
    return "; ".join(f"{k} {_fmt_value(a)} (run) vs {_fmt_value(b)} (reference)" for k, a, b in diffs)


def match_reference(run, references, *, explicit=None):
    """The reference run for ``run`` and how it differs from it.

    Parameters
    ----------
    run : Run
    references : list of Run
        Candidate runs without obstacle.
    explicit : list of Run, optional
        References the user named: used (closest first) when none matches exactly.
        Default: all of ``references``.

    Returns
    -------
    (Run, list of (key, run value, reference value))
        The matching reference and an empty list, or the closest explicit one and its differences.

    Raises
    ------
    InputError
        No reference at all; several that match (name them: one per group); none matches and
        none was given explicitly (names what differs from the closest).
    """
    if not references:
        raise InputError(f"{run.path}: no reference run (a run without obstacle) to normalise by")
    explicit = references if explicit is None else explicit
    mine = reference_key(run)
    scored = [(ref, _differences(mine, reference_key(ref))) for ref in references]
    exact = [ref for ref, d in scored if not d]
    if len(exact) > 1:
        raise InputError(f"{run.path}: several references match it ({', '.join(str(r.path) for r in exact)}); "
                         "give one reference per group")
    if exact:
        return exact[0], []
    named = {id(r) for r in explicit}
    pool = [(ref, d) for ref, d in scored if id(ref) in named]
    if pool:
        return min(pool, key=lambda rd: len(rd[1]))
    ref, diffs = min(scored, key=lambda rd: len(rd[1]))
    raise InputError(f"{run.path}: no reference matches it (everything but the obstacle must agree); the closest, "
                     f"{ref.path}, differs in {describe_differences(diffs)}")


def _means(table):
    t = usable_discharges(table)
    out = {}
    for q, col in QUANTITIES.items():
        ok = np.isfinite(t[col].to_numpy(float))
        sub = t[ok]
        values, observed = sub[col].to_numpy(float), sub["clogged"].to_numpy(bool)
        out[q] = (exponential_mean(values, observed).value, effective_clogs(values, observed))
    est = flow_rate(t["mass_g"], t["duration_s"])
    m = t["mass_g"].to_numpy(float)
    d = t["duration_s"].to_numpy(float)
    ok = np.isfinite(m) & np.isfinite(d) & (d > 0)
    se = float(np.std(m[ok] / d[ok], ddof=1) / math.sqrt(ok.sum())) if ok.sum() > 1 else None
    out["flow"] = (est.value, se)
    return out


def mean_ratio(a, b, z):
    """Ratio of two censored-exponential means with its interval r·exp(±z·√(1/d_a + 1/d_b)).

    ``a`` and ``b`` are (mean, effective clogs d = 1/var ln θ̂: the clogs, or fewer for a sample
    broader than exponential, :func:`~hopperlab.analysis.stats.effective_clogs`); returns
    (r, low, high), all None when undefined.
    """
    (va, da), (vb, db) = a, b
    if va is None or vb is None or vb == 0 or not da or not db:
        return None, None, None
    return log_ratio_interval(math.log(va / vb), math.sqrt(1.0 / da + 1.0 / db), z)


def log_ratio_interval(log_ratio, se, z):
    """A ratio from its logarithm with the interval exp(log_ratio ± z·se): (r, low, high).

    The form of every ratio of censored-exponential means here, since var ln⟨m⟩ = 1/d: ``se`` is
    √(Σ 1/d) over the means that enter ``log_ratio``, with d each mean's effective clogs
    (:func:`~hopperlab.analysis.stats.effective_clogs`).
    """
    return math.exp(log_ratio), math.exp(log_ratio - z * se), math.exp(log_ratio + z * se)


#: Keys that must match the reference but do not split a scan into groups (the shipped twin scan
#: released each point from its own default height).
_NOT_GROUPING = ("protocol.release_height_d",)


def _group_key(run, ref):
    keys = _run_keys(run)
    family = tuple((k, v) for k, v in reference_key(run).items() if k not in _NOT_GROUPING)
    return (str(ref.path), family, keys["obstacle"], keys["obstacle_diameter_d"], keys["material"])


def _label_text(k):
    return f"{k['kind_family']}, {k['obstacle']}" + \
        (f" D={k['obstacle_diameter_d']:g}d" if k["obstacle_diameter_d"] is not None else "") + \
        f", a={k['outlet_d']:g}d" + (f", {k['material']}" if isinstance(k["material"], str) else "") + \
        (f", μ={k['mu']:g}" if isinstance(k["mu"], (int, float)) and k["mu"] == k["mu"] else "")


def _assign(runs, references, explicit):
    """{id(run): (reference, differences, group label)}; one label per group, distinct groups distinct labels."""
    out, texts = {}, {}
    for run in runs:
        ref, diffs = match_reference(run, references, explicit=explicit)
        key = _group_key(run, ref)
        out[id(run)] = (ref, diffs, key)
        texts.setdefault(key, _label_text(_run_keys(run)))
    labels, seen = {}, {}
    for key, text in texts.items():
        if sum(t == text for t in texts.values()) > 1:  # same visible label: say which reference, then count
            text = f"{text} [ref {key[0].rstrip('/').split('/')[-1]}]"
        seen[text] = seen.get(text, 0) + 1
        labels[key] = text if seen[text] == 1 else f"{text} #{seen[text]}"
    return {k: (ref, diffs, labels[key]) for k, (ref, diffs, key) in out.items()}


def _weibull_columns(table, confidence):
    t = usable_discharges(table)
    row = {}
    for q, col in QUANTITIES.items():
        sub = t[np.isfinite(t[col].to_numpy(float))]
        k = weibull_shape(sub[col].to_numpy(float), sub["clogged"].to_numpy(bool), confidence)
        rejected = k.value is not None and ((k.ci_low is not None and k.ci_low > 1.0)
                                            or (k.ci_high is not None and k.ci_high < 1.0))
        row.update({f"weibull_k_{q}": k.value, f"weibull_k_{q}_low": k.ci_low, f"weibull_k_{q}_high": k.ci_high,
                    f"exponential_rejected_{q}": bool(rejected)})
    return row


def _replica_columns(table, m_inf):
    """Whether a merged point's replicas read as one sample (:func:`~hopperlab.analysis.stats.replica_homogeneity`
    on the mass) and m/m∞ without one replica at a time (its least and greatest), so a report can say
    how much one replica moves the point; None where the table has one replica."""
    t = usable_discharges(table)
    t = t[np.isfinite(t["mass_g"].to_numpy(float))]
    none = {"replicas": 1, "replica_p_mass": None, "replica_dispersion_mass": None,
            "m_norm_loo_low": None, "m_norm_loo_high": None}
    if "replica" not in t or t["replica"].nunique() < 2:
        return none
    values, observed, rep = t["mass_g"].to_numpy(float), t["clogged"].to_numpy(bool), t["replica"].to_numpy()
    h = replica_homogeneity(values, observed, rep)
    loo = [exponential_mean(values[rep != k], observed[rep != k]).value for k in dict.fromkeys(rep.tolist())]
    loo = [m / m_inf for m in loo if m is not None and m_inf]  # none for a reference (m_inf None)
    return {"replicas": h["replicas"], "replica_p_mass": h["p"], "replica_dispersion_mass": h["dispersion"],
            "m_norm_loo_low": min(loo, default=None), "m_norm_loo_high": max(loo, default=None)}


def scan_table(runs, references, by, confidence=0.95, *, explicit=None):
    """One row per run: the parameter ``by``, group keys, normalised means with intervals.

    Parameters
    ----------
    runs : list of Run
    references : list of Run
        Runs without obstacle; each run is normalised by :func:`match_reference`.
    by : str
        Parameter of the scan, looked up with :meth:`Run.param` (e.g. ``obstacle_height_d``).
    explicit : list of Run, optional
        References named by the user (see :func:`match_reference`; default all).

    Returns
    -------
    pandas.DataFrame
        Columns ``run``, ``by`` value, group keys, ``group`` (label of the run's group),
        ``n``, ``n_clogged``, ``mean_mass_g``, ``mean_duration_s``, ``flow_rate_g_per_s``,
        ``m_norm``/``m_norm_low``/``m_norm_high``, ``tau_norm``..., ``q_norm``/``q_norm_se``,
        ``s_d`` (obstacle–wall gap), ``reference`` (the run normalised by),
        ``reference_mismatch`` (what differs from it; empty when it matches), and per point
        the Weibull shape of P(m) and P(τ) with its interval, ``weibull_k_mass``/``_low``/``_high``,
        and ``exponential_rejected_mass`` (k = 1 outside the interval), the same for duration;
        for a merged point (a ``replica`` column) its ``replicas``, ``replica_p_mass`` and
        ``replica_dispersion_mass`` (do they share one mean, :func:`~hopperlab.analysis.stats.replica_homogeneity`)
        and ``m_norm_loo_low``/``_high`` (m/m∞ without one replica at a time; the reference kept whole),
        and ``reference_replica_p_mass``, the same test on its reference.
    """
    z = sps.norm.ppf(0.5 + confidence / 2.0)
    rows = []
    assigned = _assign(runs, references, explicit)
    ref_means = {id(r): _means(r.discharges) for r in references}
    ref_replicas = {id(r): _replica_columns(r.discharges, None)["replica_p_mass"] for r in references}
    for run in runs:
        value = run.param(by)
        if value is None:
            raise InputError(f"{run.path}: run.json has no parameter {by!r} to scan by")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise InputError(f"{run.path}: parameter {by!r} is {value!r}, not a number to scan by "
                             "(--by names a numeric key such as obstacle_height_d)")
        ref, diffs, label = assigned[id(run)]
        mine = _means(run.discharges)
        refm = ref_means[id(ref)]
        t = usable_discharges(run.discharges)
        row = {"run": str(run.path), by: float(value), **_run_keys(run), "group": label,
               "n": int(len(t)), "n_clogged": int(t["clogged"].sum()),
               "mean_mass_g": mine["mass"][0], "mean_duration_s": mine["duration"][0],
               "flow_rate_g_per_s": mine["flow"][0], "reference": str(ref.path),
               "reference_mismatch": describe_differences(diffs)}
        for q, name in (("mass", "m_norm"), ("duration", "tau_norm")):
            r, lo, hi = mean_ratio(mine[q], refm[q], z)
            row.update({name: r, f"{name}_low": lo, f"{name}_high": hi})
        qa, sa = mine["flow"]
        qb, sb = refm["flow"]
        if qa is not None and qb:
            qn = qa / qb
            rel = math.sqrt(((sa or 0) / qa) ** 2 + ((sb or 0) / qb) ** 2) if qa else None
            row.update(q_norm=qn, q_norm_se=None if rel is None else qn * rel)
        else:
            row.update(q_norm=None, q_norm_se=None)
        obstacle = row["obstacle"]
        if obstacle in ("rod", "sphere") and by == "obstacle_height_d":
            row["s_d"] = float(gap(obstacle, value, row["outlet_d"], row["obstacle_diameter_d"]))
        else:
            row["s_d"] = None
        row.update(_weibull_columns(run.discharges, confidence))
        row.update(_replica_columns(run.discharges, refm["mass"][0]))
        row["reference_replica_p_mass"] = ref_replicas[id(ref)]
        rows.append(row)
    df = pd.DataFrame(rows)
    return df.sort_values([k for k in ("kind_family", "group", by) if k in df]).reset_index(drop=True)


def locate_peak(x, y):
    """Position and height of the maximum of y(x), refined by a parabola through its neighbours.

    Returns
    -------
    (x_pk, y_pk) : tuple of float
        With an interior maximum the parabola's vertex (clipped to the neighbours); at an end
        of the grid the grid point itself.

    Examples
    --------
    >>> x_pk, y_pk = locate_peak([1.0, 2.0, 3.0], [1.0, 2.0, 1.5])
    >>> round(x_pk, 4), round(y_pk, 4)
    (2.1667, 2.0208)
    """
    x, y = _sorted_finite(x, y)
    if x.size == 0:
        return None, None
    i = int(np.argmax(y))
    if 0 < i < x.size - 1:
        a, b, c = np.polyfit(x[i - 1:i + 2], y[i - 1:i + 2], 2)
        if a < 0:
            xv = float(np.clip(-b / (2 * a), x[i - 1], x[i + 1]))
            return xv, float(np.polyval([a, b, c], xv))
    return float(x[i]), float(y[i])


def grid_uncertainty(x, y):
    """The standard uncertainty [units of x] the scan's grid leaves on the position of its maximum.

    The maximum of y(x) lies in the cell of its highest point (from the midpoint to one neighbour
    to the midpoint to the other; at an end of the grid, from the end). Where in that cell the
    parabola of :func:`locate_peak` cannot say when the peak is narrower than the spacing: its
    neighbours then sit on the baseline whatever the peak's position. A position uniform over a
    cell of width W has the standard deviation W/√12 (the GUM's rectangular distribution), which
    the bootstrap, drawing the discharges again on the same grid, cannot see: a peak one grid
    point wide had 97 % of its resamples within 0.05 d of its vertex on a 0.3 d grid
    (docs/decisions/0036).

    Examples
    --------
    >>> round(grid_uncertainty([2.6, 2.9, 3.2, 3.5], [1.0, 1.1, 2.2, 1.0]), 4)  # 0.3 / √12
    0.0866
    >>> round(grid_uncertainty([1.0, 2.0, 4.0], [3.0, 2.0, 1.0]), 4)  # the first point's cell: 0.5
    0.1443
    """
    x, y = _sorted_finite(x, y)
    if x.size < 2:
        return None
    i = int(np.argmax(y))
    left = x[i] if i == 0 else (x[i - 1] + x[i]) / 2
    right = x[i] if i == x.size - 1 else (x[i] + x[i + 1]) / 2
    return float((right - left) / math.sqrt(12.0))


def _sorted_finite(x, y):
    """(x, y) of the points with a finite y, in the order of x."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ok = np.isfinite(y)
    order = np.argsort(x[ok])
    return x[ok][order], y[ok][order]


def _sorted_points(x, y, d):
    x, y, d = (np.asarray(v, float) for v in (x, y, d))
    ok = np.isfinite(y) & (y > 0) & (d > 0)
    order = np.argsort(x[ok])
    return x[ok][order], y[ok][order], d[ok][order]


def _z(y, d, i, j):
    """How far point i lies above point j, in standard errors of the log-ratio of their means."""
    return (math.log(y[i]) - math.log(y[j])) / math.sqrt(1.0 / d[i] + 1.0 / d[j])


def peak_resolution(x, y, clogs, boot_x=(), confidence=0.95, near=NEAR_POINTS, max_width_d=MAX_PEAK_WIDTH_D):
    """Whether the maximum of a scan is a resolved peak (see the module docstring).

    Parameters
    ----------
    x : array_like, shape (n,)
        Scan positions (e.g. h [d]).
    y : array_like, shape (n,)
        Means (normalised or not: only ratios between points enter).
    clogs : array_like, shape (n,)
        Effective clogs d behind each mean, var ln θ̂ = 1/d (the observed clogs, or fewer:
        :func:`~hopperlab.analysis.stats.effective_clogs`).
    boot_x : array_like
        Bootstrap peak positions [units of x]; their 16–84 % range must be at most ``max_width_d``.
    near : int
        How many of the maximum's nearest points on each side may show its drop.
    max_width_d : float
        Widest 16–84 % range of the bootstrap peak positions of a resolved peak [units of x].

    Returns
    -------
    dict
        ``resolved`` (bool), ``z_left``/``z_right`` (largest z of the maximum over one of its
        ``near`` nearest points below/above it, None without such a point), ``width`` (of the
        16–84 % range, None without bootstrap), ``reason``.

    Examples
    --------
    >>> peak_resolution([1, 2, 3], [1.0, 1.1, 1.0], [20, 20, 20])["resolved"]
    False
    >>> peak_resolution([1, 2, 3], [1.0, 3.0, 1.0], [100, 100, 100])["resolved"]
    True
    """
    x, y, d = _sorted_points(x, y, clogs)
    zc = sps.norm.ppf(0.5 + confidence / 2.0)
    out = {"resolved": False, "z_left": None, "z_right": None, "width": None, "reason": "no points"}
    if x.size == 0:
        return out
    i = int(np.argmax(y))
    out["z_left"] = max((_z(y, d, i, j) for j in range(max(0, i - near), i)), default=None)
    out["z_right"] = max((_z(y, d, i, j) for j in range(i + 1, min(x.size, i + 1 + near))), default=None)
    boot_x = np.asarray(boot_x, float)
    boot_x = boot_x[np.isfinite(boot_x)]
    if boot_x.size > 1:
        out["width"] = float(np.percentile(boot_x, 84) - np.percentile(boot_x, 16))
    reasons = []
    for side, zs in (("below", out["z_left"]), ("above", out["z_right"])):
        if zs is None:
            reasons.append(f"the maximum is the scan's {'first' if side == 'below' else 'last'} point")
        elif zs < zc:
            reasons.append(f"none of the {near} nearest points {side} it is significantly lower "
                           f"(largest z = {zs:.2f} < {zc:.2f})")
    if out["width"] is not None and out["width"] > max_width_d:
        reasons.append(f"the bootstrap h_pk (16–84 %) spans {out['width']:.2f} d > {max_width_d:g} d")
    out["resolved"] = not reasons
    out["reason"] = "; ".join(reasons) if reasons else \
        f"points on both sides significantly lower (z = {out['z_left']:.2f}, {out['z_right']:.2f})"
    return out


def secondary_maximum(x, y, clogs, confidence=0.95):
    """The most significant interior local maximum besides the scan's maximum.

    Its significance is the smaller of its drops (in z, as in :func:`peak_resolution`) to the
    lowest point between it and the maximum and to the lowest point beyond it. It is chosen as the
    most significant of the scan's ``k`` candidate maxima, so it is resolved when z exceeds the
    two-sided critical value of ``confidence`` with the level divided by ``k`` (Bonferroni).

    Returns
    -------
    dict
        ``x``, ``y``, ``z``, ``p`` (one-sided, 1 − Φ(z), for this maximum alone), ``k`` (candidate
        maxima), ``resolved``; all None (resolved False, k 0) without a local maximum.

    Examples
    --------
    >>> s = secondary_maximum([1, 2, 3, 4, 5], [1.0, 3.0, 1.0, 2.0, 1.0], [400] * 5)
    >>> s["x"], s["resolved"]
    (4.0, True)
    """
    x, y, d = _sorted_points(x, y, clogs)
    none = {"x": None, "y": None, "z": None, "p": None, "k": 0, "resolved": False}
    if x.size < 3:
        return none
    i = int(np.argmax(y))
    best, k = None, 0
    for j in range(1, x.size - 1):
        if j == i or not (y[j] > y[j - 1] and y[j] > y[j + 1]):
            continue
        k += 1
        between = range(min(i, j) + 1, max(i, j))
        beyond = range(j + 1, x.size) if j > i else range(0, j)
        k_in = min(between, key=lambda k: y[k])
        k_out = min(beyond, key=lambda k: y[k])
        z = min(_z(y, d, j, k_in), _z(y, d, j, k_out))
        if best is None or z > best[1]:
            best = (j, z)
    if best is None:
        return none
    j, z = best
    zc = sps.norm.ppf(1.0 - (1.0 - confidence) / (2.0 * k))
    return {"x": float(x[j]), "y": float(y[j]), "z": float(z), "p": float(sps.norm.sf(z)), "k": k,
            "resolved": bool(z > zc)}


def _arrays(table, col):
    """(values, observed) of the usable discharges with a finite ``col``."""
    t = usable_discharges(table)
    t = t[np.isfinite(t[col].to_numpy(float))]
    return t[col].to_numpy(float), t["clogged"].to_numpy(bool)


def _boot_mean(arrays, rng):
    vals, obs = arrays
    if vals.size == 0:
        return None
    idx = rng.integers(0, vals.size, vals.size)
    d = int(obs[idx].sum())
    return float(vals[idx].sum()) / d if d else None


def peak_interval(hs, ys, clogs, y_pk, boot_y, ref_clogs, confidence=0.95):
    """The interval at ``confidence`` on a scan's peak height (m_pk/m∞ or τ_pk/τ∞): the hull of the
    basic bootstrap interval and the nominal interval of the highest point.

    The peak height is a maximum of noisy points, so it is biased upward, most where the points
    near it are alike (a plateau). The bootstrap's percentiles carry that bias twice: at 95 % they
    covered the truth in 39–56 % of seeded plateau scans (67–86 % of a shallow peak's). The basic
    bootstrap, (2ŷ − q_hi, 2ŷ − q_lo), subtracts the bias the bootstrap sees, but covered a sharp
    peak in only 88–92 %. The highest point's own interval (var ln = 1/d + 1/d∞) ignores that the
    point was chosen and covered a plateau in 88–96 %. Their hull covered in 95–100 % of every one of
    the 18 designs and curves tried (``bench/studies/hpk_power.py``, docs/decisions/0034).

    Parameters
    ----------
    hs, ys, clogs : array_like
        The scan's positions, normalised means and effective clogs.
    y_pk : float
        The peak height read (:func:`locate_peak`).
    boot_y : array_like
        The bootstrap's peak heights.
    ref_clogs : float
        The reference's effective clogs.

    Returns
    -------
    (float, float) or (None, None)
        None when neither part can be formed.
    """
    parts = [p for p in (basic_interval(y_pk, boot_y, confidence),
                         highest_point_interval(ys, clogs, ref_clogs, confidence)) if p is not None]
    if not parts:
        return None, None
    return float(max(0.0, min(p[0] for p in parts))), float(max(p[1] for p in parts))


def basic_interval(y_pk, boot_y, confidence=0.95, log=False):
    """The basic bootstrap interval (2ŷ − q_hi, 2ŷ − q_lo) on a peak height ``y_pk`` from its
    resamples ``boot_y``; None with fewer than two (one part of :func:`peak_interval`).

    With ``log`` it is formed on ln y, (ŷ²/q_hi, ŷ²/q_lo): the bias a ratio's maximum has is a
    factor, and the interval stays positive (None unless ŷ and every resample are positive)."""
    boot_y = np.asarray(boot_y, float)
    if boot_y.size < 2:
        return None
    if log:
        if not (y_pk > 0 and (boot_y > 0).all()):
            return None
        lo, hi = basic_interval(math.log(y_pk), np.log(boot_y), confidence)
        return math.exp(lo), math.exp(hi)
    q_lo, q_hi = np.percentile(boot_y, [50 * (1 - confidence), 50 * (1 + confidence)])
    return 2 * y_pk - q_hi, 2 * y_pk - q_lo


def highest_point_interval(ys, clogs, ref_clogs, confidence=0.95):
    """The nominal interval (var ln = 1/d + 1/d∞) of a scan's highest point; None when it or the
    reference has no effective clog (one part of :func:`peak_interval`)."""
    ys, clogs = np.asarray(ys, float), np.asarray(clogs, float)
    ok = np.isfinite(ys) & (ys > 0)
    if not ok.any():
        return None
    i = int(np.flatnonzero(ok)[np.argmax(ys[ok])])
    if not (clogs[i] > 0 and ref_clogs > 0):
        return None
    z = sps.norm.ppf(0.5 + confidence / 2.0)
    _, lo, hi = log_ratio_interval(math.log(ys[i]), math.sqrt(1 / clogs[i] + 1 / ref_clogs), z)
    return lo, hi


def scan_peak(hs, ys, clogs, ref_arrays, member_arrays, n_boot, rng, confidence=0.95):
    """The peak of one scan: h_pk, its bootstrap over discharges, resolution and second maximum.

    Parameters
    ----------
    hs, ys, clogs : array_like, shape (n,)
        Scan positions [d], normalised means and the effective clogs behind each (1/var ln θ̂,
        :func:`~hopperlab.analysis.stats.effective_clogs`).
    ref_arrays, member_arrays
        (values, observed) of the reference's usable discharges and of each point's: every
        bootstrap resample draws each of them again with replacement (the reference's too,
        since its error enters every ratio) and locates the peak again.
    rng : numpy.random.Generator

    Returns
    -------
    dict or None
        The :func:`peak_table` columns ``h_pk_d`` ... ``second_resolved``, ``boot_h`` and
        ``boot_y`` (the bootstrap peaks' positions and heights); None when no point has a mean.
    """
    h_pk, y_pk = locate_peak(hs, ys)
    if h_pk is None:
        return None
    boot_h, boot_y = [], []
    for _ in range(n_boot):
        b = _boot_mean(ref_arrays, rng)
        if not b:
            continue
        yb = np.array([np.nan if (v := _boot_mean(a, rng)) is None else v / b for a in member_arrays])
        hb, vb = locate_peak(hs, yb)
        if hb is not None:
            boot_h.append(hb)
            boot_y.append(vb)
    boot_h = np.array(boot_h)
    boot_se = float(boot_h.std(ddof=1)) if boot_h.size > 1 else None
    grid = grid_uncertainty(hs, ys)
    low, high = peak_interval(hs, ys, clogs, y_pk, boot_y, effective_clogs(*ref_arrays), confidence)
    res = peak_resolution(hs, ys, clogs, boot_h, confidence)
    second = secondary_maximum(hs, ys, clogs, confidence)
    return {"h_pk_d": h_pk, "peak_norm": y_pk,
            "h_pk_se": combined_uncertainty(boot_se, grid), "h_pk_boot_se": boot_se, "h_pk_grid_d": grid,
            "h_pk_low": float(np.percentile(boot_h, 16)) if boot_h.size else None,
            "h_pk_high": float(np.percentile(boot_h, 84)) if boot_h.size else None,
            "peak_norm_se": float(np.std(boot_y, ddof=1)) if len(boot_y) > 1 else None,
            "peak_norm_low": low, "peak_norm_high": high,
            "resolved": res["resolved"], "resolution": res["reason"], "h_pk_width_d": res["width"],
            "second_h_d": second["x"], "second_norm": second["y"], "second_z": second["z"],
            "second_p": second["p"], "second_candidates": second["k"], "second_resolved": second["resolved"],
            "boot_h": boot_h, "boot_y": np.array(boot_y)}


def combined_uncertainty(*parts):
    """The quadrature sum of independent standard uncertainties (the GUM's combined standard
    uncertainty); None when any part is None, since a part unknown is not a part of zero."""
    if any(p is None for p in parts):
        return None
    return float(math.sqrt(sum(p * p for p in parts)))


def plus_minus(error):
    """`` ± 0.12`` for an error, ``""`` for none (None or NaN): how a peak line writes an error."""
    return "" if error is None or error != error else f" ± {error:.2f}"


def describe_counts(p):
    """``n = 60 discharges a point`` (``n = 60–180`` when they differ) from a :func:`peak_table`
    row's ``n_min`` and ``n_max``: the counts a verdict on the peak was reached at."""
    lo, hi = p.get("n_min"), p.get("n_max")
    if lo is None or lo != lo:
        return "these counts"
    return f"n = {int(lo)}{'' if hi == lo else f'–{int(hi)}'} discharges a point"


def describe_peak(p):
    """One line on a :func:`peak_table` row: h_pk (s_pk) with its error (the bootstrap's and the
    grid's) and the peak with its bootstrap standard error when the peak is resolved; otherwise only what the data say (the highest point, where).

    An unresolved peak is never given an h_pk with an error bar: its bootstrap spread is the
    reason it is not resolved.
    """
    def se(key):
        return plus_minus(p.get(key))

    if p["resolved"]:
        s_pk = p.get("s_pk_d")
        s = "" if s_pk is None or s_pk != s_pk else f", s_pk = {s_pk:.2f}{se('s_pk_se')} d"
        text = f"h_pk = {p['h_pk_d']:.2f}{se('h_pk_se')} d{s}, peak = {p['peak_norm']:.2f}{se('peak_norm_se')}"
    else:
        text = f"plateau / not resolved at {describe_counts(p)} (highest {p['peak_norm']:.2f} near h = {p['h_pk_d']:.2f} d)"
    if p.get("second_resolved"):
        text += f"; secondary maximum at h = {p['second_h_d']:.2f} d (z = {p['second_z']:.1f})"
    return text


def peak_table(runs, references, by="obstacle_height_d", n_boot=300, seed=0, confidence=0.95, *, explicit=None):
    """h_pk, m_pk/m∞ and τ_pk/τ∞ per group of a scan, with bootstrap uncertainty and resolution.

    Returns
    -------
    pandas.DataFrame
        One row per (group, quantity): group keys, ``group``, ``reference``, ``quantity``
        ("mass"|"duration"), ``h_pk_d``, ``h_pk_se`` (the bootstrap's ``h_pk_boot_se`` and the grid's
        ``h_pk_grid_d``, :func:`grid_uncertainty`, in quadrature), ``h_pk_low``, ``h_pk_high`` (the bootstrap's 16–84 %),
        ``peak_norm`` (m_pk/m∞ or τ_pk/τ∞), ``peak_norm_se``, its interval at ``confidence``
        ``peak_norm_low``, ``peak_norm_high`` (:func:`peak_interval`), ``s_pk_d`` and its ``s_pk_se`` (both parts, through s(h)),
        ``n_points`` and the fewest and most usable discharges a point has, ``n_min``, ``n_max``;
        ``resolved``, ``resolution`` (why, from :func:`peak_resolution`),
        ``h_pk_width_d`` (of the 16–84 % range); ``second_h_d``, ``second_norm``, ``second_z``, ``second_p``,
        ``second_candidates``, ``second_resolved`` (from :func:`secondary_maximum`).
    """
    if not MIN_BOOTSTRAP <= n_boot <= MAX_BOOTSTRAP:
        raise ValueError(f"n_boot must be in [{MIN_BOOTSTRAP}, {MAX_BOOTSTRAP}]: h_pk's error and its spread need "
                         f"resamples, and more than the maximum change nothing, got {n_boot}")
    rng = np.random.default_rng(seed)
    assigned = _assign(runs, references, explicit)
    groups = {}
    for run in runs:
        groups.setdefault(assigned[id(run)][2], []).append(run)
    rows = []
    for label, members in groups.items():
        keys = _run_keys(members[0])
        if keys["obstacle"] == "none" or len(members) < 2:
            continue
        hs = np.array([float(r.param(by)) for r in members])
        ref = assigned[id(members[0])][0]
        ref_means = _means(ref.discharges)
        member_means = [_means(r.discharges) for r in members]
        for q, col in QUANTITIES.items():
            base = ref_means[q][0]
            if not base:
                continue
            ys = np.array([np.nan if m[q][0] is None else m[q][0] / base for m in member_means])
            clogs = np.array([m[q][1] for m in member_means], float)
            ref_arrays = _arrays(ref.discharges, col)
            member_arrays = [_arrays(r.discharges, col) for r in members]
            peak = scan_peak(hs, ys, clogs, ref_arrays, member_arrays, n_boot, rng, confidence)
            if peak is None:
                continue
            h_pk, boot_h = peak["h_pk_d"], peak.pop("boot_h")
            peak.pop("boot_y")
            counts = [len(usable_discharges(r.discharges)) for r in members]
            row = {**keys, "group": label, "reference": str(ref.path), "quantity": q, **peak,
                   "n_points": len(members), "n_min": min(counts), "n_max": max(counts)}
            if by == "obstacle_height_d" and keys["obstacle"] in ("rod", "sphere"):
                s = lambda h: float(gap(keys["obstacle"], h, keys["outlet_d"], keys["obstacle_diameter_d"]))  # noqa: E731
                row["s_pk_d"] = s(h_pk)
                g = peak["h_pk_grid_d"]  # the grid's part, carried through s(h) at the peak
                row["s_pk_se"] = combined_uncertainty(
                    float(np.std([s(h) for h in boot_h], ddof=1)) if boot_h.size > 1 else None,
                    None if g is None else abs(s(h_pk + g) - s(h_pk - g)) / 2)
            rows.append(row)
    return pd.DataFrame(rows)


def h_model_table(peaks, t_d):
    """The simulated spheres' h_pk (of ⟨m⟩/m∞) against the supplement's model, printed and re-derived.

    Parameters
    ----------
    peaks : DataFrame from :func:`peak_table`
    t_d : float
        Wall-layer spacing t of the model [d] (measured, e.g. the first peak of P(t/d); not fitted).

    Returns
    -------
    pandas.DataFrame
        One row per simulated sphere group: ``group``, ``obstacle_diameter_d``, ``outlet_d``, ``t_d``,
        ``h_pk_d``, ``h_pk_se``, ``resolved``, ``s_pk_d``, ``h_model_printed_d``
        (:func:`~hopperlab.analysis.geometry.h_model`), ``h_model_tangent_d``
        (:func:`~hopperlab.analysis.geometry.h_model_tangent`, sphere centre), ``s_model_d`` (= 1 + t),
        ``diff_printed_d`` and ``diff_tangent_d`` (h_pk − model), ``z_printed``, ``z_tangent``
        (the differences over h_pk's error ``h_pk_se``, the bootstrap's and the grid's).
    """
    from hopperlab.analysis.geometry import h_model, h_model_tangent

    cols = ["group", "obstacle_diameter_d", "outlet_d", "t_d", "h_pk_d", "h_pk_se", "resolved", "s_pk_d",
            "h_model_printed_d", "h_model_tangent_d", "s_model_d", "diff_printed_d", "diff_tangent_d", "z_printed",
            "z_tangent"]
    if not len(peaks):
        return pd.DataFrame(columns=cols)
    p = peaks[(peaks["quantity"] == "mass") & (peaks["kind_family"] == "simulation") & (peaks["obstacle"] == "sphere")]
    rows = []
    for r in p.to_dict("records"):
        D, a = float(r["obstacle_diameter_d"]), float(r["outlet_d"])
        se = r["h_pk_se"] if r["h_pk_se"] is not None and r["h_pk_se"] == r["h_pk_se"] and r["h_pk_se"] > 0 else None
        printed, tangent = h_model(D, a, t_d), h_model_tangent(D, a, t_d)
        rows.append({"group": r["group"], "obstacle_diameter_d": D, "outlet_d": a, "t_d": float(t_d),
                     "h_pk_d": r["h_pk_d"], "h_pk_se": se, "resolved": bool(r["resolved"]), "s_pk_d": r.get("s_pk_d"),
                     "h_model_printed_d": printed, "h_model_tangent_d": tangent, "s_model_d": 1.0 + float(t_d),
                     "diff_printed_d": r["h_pk_d"] - printed, "diff_tangent_d": r["h_pk_d"] - tangent,
                     "z_printed": None if se is None else (r["h_pk_d"] - printed) / se,
                     "z_tangent": None if se is None else (r["h_pk_d"] - tangent) / se})
    return pd.DataFrame(rows, columns=cols)
