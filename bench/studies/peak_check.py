"""A fresh sample at the h_pk scan's peak read against the sample the scan shipped there (decision 0038).

    python bench/studies/peak_check.py FRESH --shipped DIR [DIR ...] --reference DIR [DIR ...]

Every argument is a sweep point's directory holding replicas ``r0``, ``r1``, ...: FRESH the new
replicas (``bench/studies/hpk_peak_check.toml``), ``--shipped`` those the shipped point pools (the
scan's own and its pool's), ``--reference`` those of the reference (the same). It prints

- one line per replica: its seed, usable discharges, clogs, flows cut at ``max_flow_tau`` and ⟨m⟩;
- the fresh sample's ⟨m⟩ and m/m∞, and the shipped sample's, each over the pooled reference, with
  nominal 95 % intervals (var ln ratio = 1/d_eff + 1/d_eff,∞, as ``scan_so_far.py``);
- the fresh ⟨m⟩ over the shipped ⟨m⟩ with its interval: whether the peak's value holds on
  discharges that did not choose the peak (the shipped ones both picked h = 3.2 d and measured it);
- the likelihood-ratio test that replicas share one censored-exponential mean
  (``hopperlab.analysis.stats.replica_homogeneity``) among the fresh replicas, among the shipped and
  over all of them, and m/m∞ over all of them without one replica at a time.

All means are censored-exponential MLEs over the usable discharges (``usable_discharges``), as the
report computes them. Exit 2 with one line on a directory without replicas.
"""

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from scan_so_far import own_over_pool  # noqa: E402  (a sibling script, not a package)

from hopperlab.analysis.stats import (effective_clogs, exponential_mean, replica_homogeneity,  # noqa: E402
                                      usable_discharges)
from hopperlab.errors import InputError  # noqa: E402
from hopperlab.rundir.discharges import read_discharges  # noqa: E402
from hopperlab.rundir.meta import read_run_json  # noqa: E402
from hopperlab.sim.sweep import point_replicas  # noqa: E402


def sample(point_dirs):
    """The replicas of ``point_dirs`` pooled: ``{"replicas": [per-replica dicts], "values",
    "observed", "replica", "m", "m_low", "m_high", "clogs", "d_eff", "discharges"}``; a replica's dict
    has ``label`` (its directory, point/replica), ``seed``, ``discharges``, ``clogs``, ``cut`` and ``m``."""
    reps = [r for d in point_dirs for r in point_replicas(d)]
    if not reps:
        raise InputError(f"{', '.join(map(str, point_dirs))}: no replica with a discharges.csv")
    rows, tables = [], []
    for k, rep in enumerate(reps):
        t = usable_discharges(read_discharges(rep))
        seed = read_run_json(rep).get("config", {}).get("protocol", {}).get("seed")
        clogs = int(t["clogged"].sum())
        rows.append({"label": f"{rep.parent.name}/{rep.name}", "seed": seed, "discharges": len(t), "clogs": clogs,
                     "cut": len(t) - clogs, "m": float(t["grains"].sum()) / clogs if clogs else None})
        tables.append(t.assign(replica=k))
    t = pd.concat(tables, ignore_index=True)
    values, observed = t["grains"].to_numpy(float), t["clogged"].to_numpy(bool)
    m = exponential_mean(values, observed)
    return {"replicas": rows, "values": values, "observed": observed, "replica": t["replica"].to_numpy(),
            "m": m.value, "m_low": m.ci_low, "m_high": m.ci_high, "clogs": int(observed.sum()),
            "d_eff": effective_clogs(values, observed), "discharges": len(t)}


def normalised(s, ref):
    """``s``'s ⟨m⟩ over the reference's, (ratio, low, high) at nominal 95 % (scan_so_far's ratio of
    means); None without a clog."""
    c = own_over_pool(s, ref)
    return None if c is None else (c["ratio"], c["low"], c["high"])


def join(*samples):
    """Several samples' replicas as one sample's arrays (values, observed, replica labels 0..k-1)."""
    values = np.concatenate([s["values"] for s in samples])
    observed = np.concatenate([s["observed"] for s in samples])
    offsets = np.cumsum([0] + [len(s["replicas"]) for s in samples[:-1]])
    replica = np.concatenate([s["replica"] + o for s, o in zip(samples, offsets)])
    return values, observed, replica


def peak_check(fresh_dirs, shipped_dirs, reference_dirs):
    """Everything the script prints, as a dict (see the module docstring)."""
    fresh, shipped, ref = sample(fresh_dirs), sample(shipped_dirs), sample(reference_dirs)
    values, observed, replica = join(fresh, shipped)
    loo = []
    for k in np.unique(replica):
        m = exponential_mean(values[replica != k], observed[replica != k]).value
        loo.append(m / ref["m"] if m is not None and ref["m"] else None)
    loo = [x for x in loo if x is not None]
    everything = exponential_mean(values, observed)
    return {"fresh": fresh, "shipped": shipped, "reference": ref,
            "fresh_norm": normalised(fresh, ref), "shipped_norm": normalised(shipped, ref),
            "all_norm": normalised({"m": everything.value, "clogs": int(observed.sum()),
                                    "d_eff": effective_clogs(values, observed)}, ref),
            "fresh_over_shipped": own_over_pool(fresh, shipped),
            "homogeneity": {"fresh": replica_homogeneity(fresh["values"], fresh["observed"], fresh["replica"]),
                            "shipped": replica_homogeneity(shipped["values"], shipped["observed"], shipped["replica"]),
                            "all": replica_homogeneity(values, observed, replica)},
            "loo": (min(loo), max(loo)) if loo else None}


def _ci(r):
    return "-" if r is None else f"{r[0]:.2f} ({r[1]:.2f}-{r[2]:.2f})"


def _test(h):
    if h["g"] is None:
        return f"{h['replicas']} replicas: no test"
    return f"{h['replicas']} replicas, G = {h['g']:.1f} on {h['df']} df (G/df = {h['dispersion']:.2f}), p = {h['p']:.3g}"


def report_lines(c):
    """The lines the script prints from :func:`peak_check`'s dict."""
    lines = ["sample,replica,seed,discharges,clogs,cut,<m> [grains]"]
    for name in ("fresh", "shipped", "reference"):
        for r in c[name]["replicas"]:
            m = "-" if r["m"] is None else f"{r['m']:.0f}"
            lines.append(f"{name},{r['label']},{r['seed']},{r['discharges']},{r['clogs']},{r['cut']},{m}")
    lines.append("")
    for name in ("fresh", "shipped", "reference"):
        s = c[name]
        m = "-" if s["m"] is None else f"{s['m']:.0f} ({s['m_low']:.0f}-{s['m_high']:.0f})"
        lines.append(f"{name}: {s['discharges']} discharges, {s['clogs']} clogs, <m> = {m}"
                     + ("" if name == "reference" else f", m/m_inf = {_ci(c[name + '_norm'])}"))
    ratio = c["fresh_over_shipped"]
    lines.append("fresh <m> over shipped <m>: " + ("no clogs to compare" if ratio is None else
                 f"{ratio['ratio']:.2f} ({ratio['low']:.2f}-{ratio['high']:.2f}): "
                 + ("consistent" if ratio["consistent"] else "differ")))
    for name in ("fresh", "shipped", "all"):
        lines.append(f"replicas, {name}: {_test(c['homogeneity'][name])}")
    loo = c["loo"]
    lines.append(f"all: m/m_inf = {_ci(c['all_norm'])}"
                 + ("" if loo is None else f"; without one replica at a time {loo[0]:.2f}-{loo[1]:.2f}"))
    return lines


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("fresh", type=Path, help="the fresh sample's point directory (replicas r0, r1, ...)")
    p.add_argument("--shipped", type=Path, nargs="+", required=True, help="the shipped point's replicas' point directories")
    p.add_argument("--reference", type=Path, nargs="+", required=True, help="the reference's point directories")
    args = p.parse_args(argv)
    try:
        lines = report_lines(peak_check([args.fresh], args.shipped, args.reference))
    except InputError as exc:
        print(f"peak_check: {exc}", file=sys.stderr)
        return 2
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
