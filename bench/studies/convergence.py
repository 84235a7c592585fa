"""The preset study's table (docs/decisions/0009) from the sweeps of ``bench/studies``.

    python bench/studies/convergence.py STUDY_OUT [RELEASE_OUT] [THOMAS_DURIAN_OUT] [--plot PAIRS.png]

For every arm (a point of ``fast_preset.toml``, and ``release_height.toml``'s): genuine clogs d,
⟨m⟩ in grains (censored-exponential MLE, 95 % χ² interval), ⟨τ⟩ in τ = √(d/g), the CPU-hours
spent, the cost of a discharge in atom-steps (steps × grains: the same on any machine), discharges
per CPU-hour, the arm's target (index.csv), the CPU-hours still needed to reach it and, for an
arm short of it, what its next discharge buys: 1/(d_eff² c) per G atom-steps, the fall of
var ln⟨m⟩ = 1/d_eff per atom-step (the core goes to the arm that buys most, docs/decisions/0025).
CPU-hours are converted from atom-steps at one rate for every arm, the studies' pooled atom-steps per
CPU-second: the arms ran on the machines of several sessions, whose speed per CPU-second differed by
up to 2.3× (docs/decisions/0025), so an arm's own discharges per CPU-hour would mix its cost with its
machine's. Then each one-factor pair: the ratio of ⟨m⟩ with its 95 % interval
(var ln⟨m⟩ = 1/d, d the arm's effective clogs: its clogs, or fewer where its discharges are broader
than exponential, :func:`hopperlab.analysis.stats.effective_clogs`), its repeated 95 % interval [low, high] (below), and the smallest difference
the data exclude, read from the repeated interval: every ratio outside it is excluded, so any
difference of more than max(high, 1/low) − 1 either way.
Replicas still running count with what they have written (their cut last discharge as a censored one:
a lower bound on its m, which the resume replaces with the whole discharge).

The table is looked at after every session while the arms grow, so a pair's nominal interval,
read at the look where it first excludes 1, overstates the evidence. Every pair therefore also
gets a *repeated* 95 % interval (docs/decisions/0023): the same interval with z = Φ⁻¹(1 − α/2L)
for L = ``MAX_LOOKS`` looks fixed in advance (Bonferroni over the looks, so all of them together
hold with 95 % whenever the study stops), and the verdict read from it: "differ" when it
excludes 1, "agree within 45 %" when it lies inside [1/1.45, 1.45] (the difference the planned
120 discharges an arm detect at 80 % power), else "undecided". Each ``keep.py`` invocation of a
study is one look; the number made so far is printed, and past ``MAX_LOOKS`` the repeated
intervals no longer hold and the script says so.

Then, for every pair whose arms all have targets, what it will say when they reach them if today's
ratio is the truth (docs/decisions/0031): the repeated interval there, the smallest difference it
excludes, and the probability that the pair reads "differ" by then (:func:`outlook`). It prices
the rest of a study against what the rest can still change.

``--plot`` draws the pairs as a forest plot: each ratio with its nominal (thick) and repeated (thin)
95 % interval on a log axis, the band of "agree within 45 %" shaded.

Last, the outlet dependence without obstacle, for each contact law whose outlets are given
(``thomas_durian.toml``'s a = 2.5, 2.75 d with the soft reference at 3 d; ``thomas_durian_paper.toml``'s
with ``paper_ref``): Thomas & Durian (PRL 2015) find ln⟨N⟩ linear in (a/d)³ for 3D hoppers;
the weighted least-squares line ln⟨m⟩ = c₀ + c₁ (a/d)³ (weights the effective clogs d, since var ln⟨m⟩ = 1/d) is
printed with the standard errors and the χ² of its residuals (points − 2 degrees of freedom).
"""

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from hopperlab.analysis.scan import log_ratio_interval
from hopperlab.analysis.stats import effective_clogs, exponential_mean, usable_discharges
from hopperlab.rundir.discharges import read_discharges
from hopperlab.rundir.meta import read_run_json
from hopperlab.sim.run import booked_cost
from hopperlab.sim.sweep import point_replicas, pooled_rate as sweep_pooled_rate

PAIRS = [("stiffness, reference", "soft_ref", "paper_ref"), ("stiffness, sphere h = 3.2 d", "soft_sphere", "paper_sphere"),
         ("size, reference", "soft_ref", "soft4000_ref"), ("size, sphere h = 3.2 d", "soft_sphere", "soft4000_sphere"),
         ("size, reference, paper", "paper_ref", "paper4000_ref"),
         ("size, sphere h = 3.2 d, paper", "paper_sphere", "paper4000_sphere"),
         ("release height 3 d vs 9.6 d, reference", "soft_ref_release3", "soft_ref"),
         ("timestep 2x, reference, paper", "paper_dt2_ref", "paper_ref"),
         ("timestep 2x, sphere h = 3.2 d, paper", "paper_dt2_sphere", "paper_sphere"),
         ("the physics: sphere h = 3.2 d against the reference, soft", "soft_sphere", "soft_ref"),
         ("the physics: sphere h = 3.2 d against the reference, paper", "paper_sphere", "paper_ref")]
#: Ratios of two enhancements m(h)/m_inf, each (sphere arm, reference arm): does the change between
#: them (stiffness; size and timestep, at the paper contacts) change what the h_pk scan measures? A size effect
#: common to the sphere and the reference cancels here, one that depends on the obstacle does not.
ENHANCEMENT_PAIRS = [("enhancement soft / enhancement paper", ("soft_sphere", "soft_ref"), ("paper_sphere", "paper_ref")),
                     ("size: enhancement N = 1500 / N = 4000, paper", ("paper_sphere", "paper_ref"),
                      ("paper4000_sphere", "paper4000_ref")),
                     ("timestep: enhancement dt x2 / enhancement dt, paper", ("paper_dt2_sphere", "paper_dt2_ref"),
                      ("paper_sphere", "paper_ref"))]
#: Per contact law, its no-obstacle arms at several outlets (same contacts, N, R and release height):
#: the Thomas-Durian line is fitted through each set that has three outlets with clogs.
OUTLET_FITS = (("soft contacts", ("outlet2.5", "outlet2.75", "soft_ref")),
               ("paper contacts", ("paper_outlet2_5", "paper_outlet2_75", "paper_ref")))
#: Looks at the study's table planned in advance (docs/decisions/0023): the repeated intervals hold
#: together over this many looks.
MAX_LOOKS = 20
#: A pair "agrees" when its repeated interval lies within [1/AGREE, AGREE] (issue 11: 100 clogs an
#: arm detect a 45 % difference at 80 % power).
AGREE = 1.45
Z95 = float(stats.norm.ppf(0.975))


def repeated_z(max_looks=MAX_LOOKS, level=0.95):
    """z of a two-sided interval that holds at ``level`` jointly over ``max_looks`` looks (Bonferroni)."""
    return float(stats.norm.ppf(1 - (1 - level) / (2 * max_looks)))


def verdict(low, high, agree=AGREE):
    """What a (repeated) interval of a ratio says: "differ", "agree within X %" or "undecided"."""
    if low is None:
        return "undecided"
    if high < 1 or low > 1:
        return "differ"
    if low >= 1 / agree and high <= agree:
        return f"agree within {100 * (agree - 1):.0f} %"
    return "undecided"


def looks_made(*outs):
    """Looks taken so far: the most ``keep.py`` invocations among the studies (0 for a live sweep)."""
    counts = [len(json.loads(p.read_text()).get("invocations", []))
              for p in (Path(o) / "provenance.json" for o in outs) if p.exists()]
    return max(counts, default=0)


def ratio_with_intervals(log_ratio, se):
    """Ratio exp(log_ratio) with its nominal and repeated 95 % intervals (se of the log ratio)."""
    r, lo, hi = log_ratio_interval(log_ratio, se, Z95)
    _, rlo, rhi = log_ratio_interval(log_ratio, se, repeated_z())
    return r, lo, hi, rlo, rhi


def targets(out):
    """{point directory: its discharge target summed over the replicas} from a sweep's index.csv."""
    index = Path(out) / "index.csv"
    if not index.exists():
        return {}
    table = pd.read_csv(index)
    return table.groupby("point")["target"].sum().to_dict()


def arm_row(arm, replicas, target=None):
    """One arm's row from its replica directories (every usable discharge of them pooled), None
    when none of them has a discharge table yet."""
    tables, cpu, atom_steps, tau_s, n_grains, outlet = [], 0.0, 0.0, None, None, None
    for rep in replicas:
        tables.append(usable_discharges(read_discharges(rep)))
        meta = read_run_json(rep)
        rep_steps, rep_cpu = booked_cost(meta.get("performance", {}))
        cpu += rep_cpu
        atom_steps += rep_steps
        tau_s = meta["units"]["tau_s"]
        n_grains = meta["config"]["grains"]["count"]
        outlet = meta["geometry"]["outlet_d"]
    if not tables:
        return None
    t = pd.concat(tables, ignore_index=True)
    clogged = t["clogged"].to_numpy(bool)
    m = exponential_mean(t["grains"].to_numpy(float), clogged)
    d_eff = effective_clogs(t["grains"].to_numpy(float), clogged)
    tau = exponential_mean(t["duration_s"].to_numpy(float) / tau_s, clogged)
    per = atom_steps / len(t) if len(t) and atom_steps else np.nan  # atom-steps per usable discharge
    return {"arm": arm, "N": n_grains, "a": outlet, "clogs": int(clogged.sum()), "d_eff": d_eff,
            "discharges": len(t), "m": m.value, "m_low": m.ci_low, "m_high": m.ci_high,
            "tau": tau.value, "cpu_h": cpu / 3600, "atom_steps": atom_steps, "cpu_s": cpu,
            "atom_steps_per_discharge": per, "target": target,
            "atom_steps_to_go": max(0, target - len(t)) * per if target else np.nan}


def arm_table(*outs):
    rows = {}
    for out in outs:
        goal = targets(out)
        for point_dir in sorted((Path(out) / "points").glob("p*")):
            arm = point_dir.name.split("_", 1)[1]
            row = arm_row(arm, point_replicas(point_dir), goal.get(point_dir.name))
            if row is not None:
                rows[arm] = row
    rate = pooled_rate(rows)
    for r in rows.values():
        # What the arm's next discharge buys (decision 0025): it lowers var ln<m> = 1/d by about
        # 1/d^2, at c atom-steps; only arms still short of their target can be run.
        short = r["target"] and r["atom_steps_to_go"] > 0 and r["d_eff"] > 0
        r["gain_per_G"] = 1e9 / (r["d_eff"] ** 2 * r["atom_steps_per_discharge"]) if short else np.nan
        r["cpu_h_to_go"] = r["atom_steps_to_go"] / rate / 3600 if rate else np.nan
        r["per_cpu_h"] = 3600 * rate / r["atom_steps_per_discharge"] if rate else np.nan
    return rows


def pooled_rate(rows):
    """Atom-steps per CPU-second over every arm of ``rows`` (None without CPU time)."""
    return sweep_pooled_rate(rows.values())


def pair_rows(rows):
    """Each one-factor pair present in ``rows``, and the enhancement ratio, with both intervals and
    the verdict: dicts label, ratio, low, high, rep_low, rep_high, verdict (None where undefined)."""
    out = []
    for label, a, b in PAIRS:
        if a not in rows or b not in rows:
            continue
        ra, rb = rows[a], rows[b]
        if not (ra["m"] and rb["m"] and ra["clogs"] and rb["clogs"]):
            out.append({"label": label, "ratio": None})
            continue
        lr = np.log(ra["m"] / rb["m"])
        out.append(_pair(label, lr, np.sqrt(1 / ra["d_eff"] + 1 / rb["d_eff"]), outlook(lr, (ra, rb))))
    # Does a change keep the physics the scan measures? The ratio of two enhancements m(h)/m_inf,
    # with var ln = 1/d (effective clogs) summed over the four arms.
    for label, (sa, ra), (sb, rb) in ENHANCEMENT_PAIRS:
        arms = (sa, ra, sb, rb)
        if not all(a in rows for a in arms):
            continue
        if not all(rows[a]["clogs"] and rows[a]["m"] for a in arms):
            out.append({"label": label, "ratio": None})
            continue
        lr = np.log(rows[sa]["m"] / rows[ra]["m"]) - np.log(rows[sb]["m"] / rows[rb]["m"])
        out.append(_pair(label, lr, np.sqrt(sum(1 / rows[a]["d_eff"] for a in arms)),
                         outlook(lr, [rows[a] for a in arms])))
    return out


def _pair(label, log_ratio, se, ahead=None):
    r, lo, hi, rlo, rhi = ratio_with_intervals(log_ratio, se)
    return {"label": label, "ratio": r, "low": lo, "high": hi, "rep_low": rlo, "rep_high": rhi,
            "excluded": excluded(rlo, rhi), "verdict": verdict(rlo, rhi), "outlook": ahead}


def excluded(rep_low, rep_high):
    """The smallest difference a repeated interval [rep_low, rep_high] excludes, either way."""
    return max(rep_high, 1 / rep_low) - 1


def outlook(log_ratio, arms):
    """What a pair will say when its arms reach their targets, if today's ratio is the truth.

    Each arm's effective clogs grow in proportion to its discharges, d_f = d · target / n (an arm at
    or past its target keeps d). To first order ln⟨m⟩ at the target is the clog-weighted mean of
    today's ln⟨m⟩ and that of the d_f − d clogs still to come, so the log ratio then is normal about
    today's with variance Σ (d_f − d)/d_f² (today's data are kept: only the new clogs scatter it). The
    pair reads "differ" at the target when that log ratio leaves ± z·√(Σ 1/d_f), z the repeated
    interval's (:func:`repeated_z`; the repeated intervals hold whenever the study stops).

    Returns None unless every arm has a target and discharges; else a dict: ``se`` = √(Σ 1/d_f),
    ``rep_low``/``rep_high`` the repeated interval at the targets about today's ratio, ``excluded``
    the smallest difference it excludes, and ``p_differ``, the probability (conditional power at
    today's ratio) that the pair reads "differ" at the targets.
    """
    if not all(a.get("target") and a.get("discharges") for a in arms):
        return None
    d_now = np.array([a["d_eff"] for a in arms], float)
    d_end = d_now * np.maximum(1.0, np.array([a["target"] / a["discharges"] for a in arms], float))
    se = float(np.sqrt(np.sum(1 / d_end)))
    spread = float(np.sqrt(np.sum((d_end - d_now) / d_end ** 2)))
    edge = repeated_z() * se
    if spread == 0:
        p = float(abs(log_ratio) > edge)
    else:
        p = float(stats.norm.cdf((log_ratio - edge) / spread) + stats.norm.cdf((-log_ratio - edge) / spread))
    *_, rlo, rhi = ratio_with_intervals(log_ratio, se)
    return {"se": se, "rep_low": rlo, "rep_high": rhi, "excluded": excluded(rlo, rhi), "p_differ": p}


def plot_pairs(pairs, out_png, looks):
    """Forest plot of :func:`pair_rows`: ratio, nominal and repeated 95 % intervals, log axis."""
    from hopperlab.analysis.figures import _pyplot, _save

    plt = _pyplot()
    shown = [p for p in pairs if p["ratio"] is not None]
    fig, ax = plt.subplots(figsize=(9.0, 0.45 * len(shown) + 1.6))
    ax.axvspan(1 / AGREE, AGREE, color="0.9", zorder=0, label=f"agree within {100 * (AGREE - 1):.0f} %")
    ax.axvline(1.0, color="0.4", lw=0.8, zorder=1)
    for y, p in enumerate(shown):
        color = {"differ": "tab:red"}.get(p["verdict"], "tab:green" if p["verdict"].startswith("agree") else "tab:blue")
        ax.plot([p["rep_low"], p["rep_high"]], [y, y], color=color, lw=1.2, zorder=2)
        ax.plot([p["low"], p["high"]], [y, y], color=color, lw=4.0, solid_capstyle="butt", zorder=3)
        ax.plot(p["ratio"], y, "o", color="white", mec=color, ms=6, zorder=4)
        ax.annotate(p["verdict"], (p["rep_high"], y), xytext=(4, 0), textcoords="offset points", va="center",
                    fontsize=8, color=color)
    ax.set_xscale("log")
    lo = min(p["rep_low"] for p in shown) / 1.3
    hi = max(p["rep_high"] for p in shown) * 2.5  # room for the verdicts
    ax.set_xlim(lo, hi)
    ticks = [t for t in (0.1, 0.2, 0.5, 1, 2, 5, 10, 20) if lo <= t <= hi]
    ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
    ax.minorticks_off()
    ax.set_yticks(range(len(shown)), [p["label"] for p in shown], fontsize=8)
    ax.set_ylim(len(shown) - 0.5, -1.2)  # inverted, a row of room for the legend
    ax.set_xlabel(f"ratio of <m>\nthick: 95 % CI at this look; thin: repeated 95 % CI over {MAX_LOOKS} "
                  f"planned looks ({looks} made)", fontsize=9)
    ax.legend(loc="upper right", fontsize=8, frameon=False)
    _save(fig, out_png)


def main(argv):
    argv = list(argv)
    plot = None
    if "--plot" in argv:
        i = argv.index("--plot")
        plot = argv[i + 1]
        del argv[i:i + 2]
    rows = arm_table(*argv)
    print("arm,N,clogs,<m> [grains],95% CI,<tau> [tau],CPU-h,G atom-steps/discharge,discharges/CPU-h,target,"
          "CPU-h to target,1/(d_eff^2 c) per G")
    for r in rows.values():
        ci = f"{r['m_low']:.0f}-{r['m_high']:.0f}" if r["m_low"] is not None else "-"
        m = f"{r['m']:.0f}" if r["m"] is not None else "-"
        tau = f"{r['tau']:.1f}" if r["tau"] is not None else "-"
        to_go = "-" if np.isnan(r["cpu_h_to_go"]) else f"{r['cpu_h_to_go']:.1f}"
        per = "-" if np.isnan(r["atom_steps_per_discharge"]) else f"{r['atom_steps_per_discharge'] / 1e9:.2f}"
        rate_h = "-" if np.isnan(r["per_cpu_h"]) else f"{r['per_cpu_h']:.1f}"
        print(f"{r['arm']},{r['N']},{r['clogs']},{m},{ci},{tau},{r['cpu_h']:.2f},{per},{rate_h},"
              f"{r['target'] or '-'},{to_go},{'-' if np.isnan(r['gain_per_G']) else format(r['gain_per_G'], '.1e')}")
    rate = pooled_rate(rows)
    if rate:
        print(f"(discharges/CPU-h and CPU-h to target at the pooled rate of these studies, {rate / 1e6:.2f} M "
              "atom-steps per CPU-second)")
    looks = looks_made(*argv)
    print(f"\nlooks so far: {looks} of {MAX_LOOKS} planned"
          + ("" if looks <= MAX_LOOKS else " -- PAST THE PLAN: the repeated intervals no longer hold"))
    print(f"pair,ratio of <m>,95% CI,repeated 95% CI ({MAX_LOOKS} looks),smallest difference excluded (repeated),verdict")
    pairs = pair_rows(rows)
    if plot is not None:
        plot_pairs(pairs, plot, looks)
    for p in pairs:
        if p["ratio"] is None:
            print(f"{p['label']},-,-,-,-,undecided")
            continue
        print(f"{p['label']},{p['ratio']:.2f},{p['low']:.2f}-{p['high']:.2f},"
              f"{p['rep_low']:.2f}-{p['rep_high']:.2f},{100 * p['excluded']:.0f} %,{p['verdict']}")
    ahead = [p for p in pairs if p["ratio"] is not None and p["outlook"] is not None]
    if ahead:
        print("\nat the targets, if today's ratios are the truth (decision 0031):")
        print("pair,repeated 95% CI at the targets,smallest difference excluded there,P(differ by the targets)")
        for p in ahead:
            o = p["outlook"]
            print(f"{p['label']},{o['rep_low']:.2f}-{o['rep_high']:.2f},{100 * o['excluded']:.0f} %,"
                  f"{o['p_differ']:.2g}")
    for law, arms in OUTLET_FITS:
        fit = thomas_durian_fit([rows[a] for a in arms if a in rows])
        if fit is None:
            continue
        print(f"\nThomas-Durian, {law}: ln<m> = c0 + c1 (a/d)^3 over a = "
              + ", ".join(f"{a:g}" for a in fit["a"]) + " d (weights: effective clogs)")
        print(f"c0 = {fit['c0']:.2f} +- {fit['c0_se']:.2f}, c1 = {fit['c1']:.3f} +- {fit['c1_se']:.3f}, "
              f"chi2 = {fit['chi2']:.2f} on {fit['dof']} dof")
    return 0


def thomas_durian_fit(arms):
    """Weighted line ln⟨m⟩ = c₀ + c₁ (a/d)³ through arms with ``a``, ``m`` and ``clogs`` (≥ 3 outlets
    with clogs; else None). Weights the effective clogs ``d_eff`` (var ln⟨m⟩ = 1/d); standard errors from the
    weights alone."""
    arms = [r for r in arms if r["m"] and r["clogs"] > 0]
    if len({r["a"] for r in arms}) < 3:
        return None
    x = np.array([r["a"] ** 3 for r in arms], float)
    y = np.log([r["m"] for r in arms])
    w = np.array([r["d_eff"] for r in arms], float)
    design = np.column_stack([np.ones_like(x), x])
    cov = np.linalg.inv(design.T @ (design * w[:, None]))
    c0, c1 = cov @ design.T @ (w * y)
    chi2 = float(np.sum(w * (y - c0 - c1 * x) ** 2))
    return {"a": [r["a"] for r in arms], "c0": float(c0), "c1": float(c1), "c0_se": float(np.sqrt(cov[0, 0])),
            "c1_se": float(np.sqrt(cov[1, 1])), "chi2": chi2, "dof": len(arms) - 2}


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
