"""Where the h_pk scan stands (docs/decisions/0024's "The scan so far"): a look at a running sweep.

    python bench/studies/scan_so_far.py SCAN_OUT [--pool bench/studies/pools/hpk_scan.toml]

One row per point of ``hpk_scan.toml`` that has discharges: h and the sphere–wall gap s [d], the
discharges the scan wrote (a running replica's last, cut discharge counts as censored) against its
target, those a pool file adds from arms of the same configuration run elsewhere (decision 0033),
the clogs, ⟨m⟩ in grains with its 95 % interval (censored-exponential MLE) and m/m∞ with its
nominal 95 % interval (var ln ratio = 1/d_eff + 1/d_eff,∞, as in ``convergence.py``), all over the
pooled discharges; then the scan's own CPU-hours and discharges, all written and those within each
point's target (what the stage still needs is the targets' sum less these; ``sim sweep --dry-run``
counts a running replica's cut discharge as still to run); then, at each pooled point, the scan's
own ⟨m⟩ over the pool's with its nominal 95 % interval: the configuration makes them one sample
(decision 0033), and this is the measured check that they read as one. These are progress, not the scan's
result: h_pk, its error and whether a peak is resolved come from ``hopperlab compare`` on the
finished stage (decision 0026), which is not read at every look.

With ``--report DIR`` it also writes the whole report ``hopperlab compare`` would write from the
scan as it stands (``DIR/points/``: each point's replicas and pool merged as ``ship_scan.py``
merges them, with the clog structure of the scan's own replicas, kept or on disk; ``DIR/report/``).
A look at the figures and the peak line before the stage is done, and a dry run of the analysis on
the real scan's data: previewing stage 1 found a report that raised on its obstacle-load figure.
Nothing of the sweep is written; ``DIR``'s ``points/`` and ``report/`` are replaced only with
``--force``, and never when ``DIR`` is the sweep or holds it. Last it prints the targets stage 2
(decision 0024) would set from that report's h_pk, or from its highest point when the peak is not
resolved: ``discharges = 120`` at every height within ±0.6 d, counting the pooled discharges.
"""

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from convergence import Z95, arm_row, targets  # noqa: E402  (a sibling script, not a package)
from hpk_power import STAGE2_DISCHARGES, stage2_window  # noqa: E402

from hopperlab.analysis.geometry import gap  # noqa: E402
from hopperlab.analysis.merge import check_one_sample  # noqa: E402
from hopperlab.analysis.scan import log_ratio_interval  # noqa: E402
from hopperlab.errors import InputError  # noqa: E402
from hopperlab.rundir.discharges import load_run  # noqa: E402
from hopperlab.sim.sweep import point_replicas, read_pool  # noqa: E402

REFERENCE = "reference"


def scan_rows(out, pool=None):
    """Per point with discharges (its own or pooled): ``convergence.arm_row`` over both, with the
    scan's own ``discharges`` and ``cpu_h``, the ``pooled`` discharges, ``h``, ``s`` and m/m∞.
    ``pool``: :func:`hopperlab.sim.sweep.read_pool`'s ``{point: replica dirs}``."""
    pool = pool or {}
    if not (Path(out) / "index.csv").is_file():  # else an empty table, read as "nothing run yet"
        raise InputError(f"{out}: not a sweep directory (no index.csv)")
    goal = targets(out)
    points = {d.split("_", 1)[1]: Path(out) / "points" / d for d in sorted(goal)}  # index.csv's, run or not
    unknown = sorted(set(pool) - set(points))
    if unknown:
        raise InputError(f"the pool names {unknown[0]!r}, not a point of {out}")
    rows = []
    for name, point_dir in points.items():
        own, extra = point_replicas(point_dir), pool.get(name, [])
        if not own and not extra:
            continue
        runs = [load_run(r) for r in own + extra]
        check_one_sample(runs)
        row = arm_row(name, own + extra, goal.get(point_dir.name))
        mine = arm_row(name, own) if own else {"discharges": 0, "cpu_h": 0.0}
        geo = runs[0].geometry
        h = geo.get("obstacle_height_d")
        row.update(discharges=mine["discharges"], cpu_h=mine["cpu_h"], pooled=row["discharges"] - mine["discharges"],
                   h=h, s=float(gap("sphere", h, geo["outlet_d"], geo["obstacle_diameter_d"])) if h else None,
                   norm=None, norm_low=None, norm_high=None, own_over_pool=None)
        if own and extra:
            row["own_over_pool"] = own_over_pool(mine, arm_row(name, extra))
        rows.append(row)
    ref = next((r for r in rows if r["arm"] == REFERENCE), None)
    for row in rows:
        if row["h"] and ref and (ref["d_eff"] or 0) > 0 and (row["d_eff"] or 0) > 0:  # none before a usable discharge
            se = float(np.sqrt(1 / row["d_eff"] + 1 / ref["d_eff"]))
            row["norm"], row["norm_low"], row["norm_high"] = log_ratio_interval(
                np.log(row["m"] / ref["m"]), se, Z95)
    return sorted(rows, key=lambda r: (r["h"] is not None, r["h"] or 0))


def own_over_pool(mine, pooled):
    """The scan's own ⟨m⟩ over its pool's at one point, ``{"mine", "pooled"}`` each (m, clogs) and
    ``{"ratio", "low", "high"}`` the ratio with its nominal 95 % interval (var ln = 1/d_eff + 1/d_eff);
    ``consistent`` when that interval holds 1. None while either has no effective clog.
    ``mine``, ``pooled``: ``convergence.arm_row``'s rows."""
    if not ((mine["d_eff"] or 0) > 0 and (pooled["d_eff"] or 0) > 0):
        return None
    r, lo, hi = log_ratio_interval(np.log(mine["m"] / pooled["m"]), np.sqrt(1 / mine["d_eff"] + 1 / pooled["d_eff"]), Z95)
    return {"mine": (mine["m"], mine["clogs"]), "pooled": (pooled["m"], pooled["clogs"]),
            "ratio": r, "low": lo, "high": hi, "consistent": lo <= 1 <= hi}


def stage2_targets(rows, h_pk_d):
    """What stage 2 (decision 0024) would set from a peak at ``h_pk_d`` [d]: ``{point: discharges}``,
    the scan's own target of every height ``hpk_power.stage2_window`` picks (within ±0.6 d of the
    height nearest the peak) whose discharges would then number STAGE2_DISCHARGES with its pooled
    ones (its target as it is when they already do).
    ``rows``: :func:`scan_rows`'s, with the sweep's ``target`` of each point."""
    heights = [r for r in rows if r["h"] is not None]
    near = stage2_window([r["h"] for r in heights], h_pk_d)
    return {r["arm"]: max(r["target"], STAGE2_DISCHARGES - (r["pooled"] or 0)) for r, n in zip(heights, near) if n}


def preview_report(out, dest, pool=None, force=False):
    """Merge the scan's points as they stand into ``dest/points`` and write ``dest/report`` (see the
    module docstring); returns what ``compare_runs`` returns. Raises InputError on a bad pool or ``dest``."""
    from hopperlab.analysis.compare import compare_runs
    from hopperlab.fileio import check_output_dir
    from hopperlab.sim.sweep import merge_with_pool

    dest, pool = Path(dest), pool or {}
    scan_rows(out, pool)  # the same refusals as the table: an unknown point, pools of another sample
    points = {point: (point_replicas(Path(out) / "points" / point), pool.get(point.split("_", 1)[1], []))
              for point in sorted(targets(out))}
    # neither the sweep nor a pooled replica may be, or lie inside, what --force replaces
    check_output_dir(dest, inputs=[Path(out), *(r for own, extra in points.values() for r in own + extra)],
                     force=force)
    for name in ("points", "report"):  # what this writes; the rest of dest stays
        shutil.rmtree(dest / name, ignore_errors=True)
    merged = []
    for point, (own, extra) in points.items():
        if own or extra:
            run, _ = merge_with_pool(Path(out) / "points" / point, extra, dest / "points" / point)
            merged.append(run.path)
    return compare_runs(merged, [], "obstacle_height_d", dest / "report")


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="the scan's sweep directory (--out), or where keep.py kept it")
    ap.add_argument("--pool", help="a pool file (bench/studies/pools/hpk_scan.toml)")
    ap.add_argument("--report", type=Path, help="also write the report of the scan as it stands into this directory")
    ap.add_argument("--force", action="store_true", help="replace an existing --report directory")
    args = ap.parse_args(argv)
    try:
        pool = read_pool(args.pool) if args.pool else None
        rows = scan_rows(args.out, pool)
        report = preview_report(args.out, args.report, pool, args.force) if args.report else None
    except InputError as exc:
        print(f"scan_so_far: {exc}", file=sys.stderr)
        return 2
    print("point,h [d],s [d],discharges,target,pooled,clogs,<m> [grains],95% CI,m/m_inf,95% CI")
    for r in rows:
        h = "-" if r["h"] is None else f"{r['h']:g}"
        s = "-" if r["s"] is None else f"{r['s']:.2f}"
        m = "-,-" if r["m"] is None else f"{r['m']:.0f},{r['m_low']:.0f}-{r['m_high']:.0f}"
        norm = "-,-" if r["norm"] is None else f"{r['norm']:.2f},{r['norm_low']:.2f}-{r['norm_high']:.2f}"
        print(f"{r['arm']},{h},{s},{r['discharges']},{r['target']},{r['pooled'] or '-'},{r['clogs']},{m},{norm}")
    goal = targets(args.out)
    done, cpu = sum(r["discharges"] for r in rows), sum(r["cpu_h"] for r in rows)
    # a point's discharges beyond its target (the reference's r0 ran 38 under an earlier target)
    # count in what was written, not toward the stage: "696 of 760" alone overstated its progress
    toward = sum(min(r["discharges"], r["target"]) for r in rows)  # every point has its target (index.csv's)
    own = sum(1 for r in rows if r["discharges"])
    print(f"\nstage: {done} of {sum(goal.values())} discharges ({toward} toward the points' targets), {cpu:.2f} CPU-hours; "
          f"points without a discharge of the scan's own yet: {len(goal) - own}"
          + (f"; pooled from elsewhere: {sum(r['pooled'] for r in rows)} discharges at {sum(1 for r in rows if r['pooled'])} points"
             if args.pool else ""))
    for r in rows:
        if (c := r["own_over_pool"]) is not None:
            print(f"pool check at {r['arm']}: the scan's own <m> {c['mine'][0]:.0f} ({c['mine'][1]} clogs) over the "
                  f"pool's {c['pooled'][0]:.0f} ({c['pooled'][1]}) = {c['ratio']:.2f} (95% CI {c['low']:.2f}-{c['high']:.2f}): "
                  + ("consistent" if c["consistent"] else "they differ; is the pool one sample with the scan? (decision 0033)"))
    if report:
        print(f"report of the scan as it stands: {report['report']}")
        mass = report["peaks"][report["peaks"]["quantity"] == "mass"]
        if len(mass) == 1 and np.isfinite(mass["h_pk_d"].iloc[0]):
            h_pk, resolved = float(mass["h_pk_d"].iloc[0]), bool(mass["resolved"].iloc[0])
            now = {r["arm"]: r["target"] for r in rows}
            raise_ = {p: n for p, n in stage2_targets(rows, h_pk).items() if n > now[p]}
            print(f"stage 2 from this report (m/m_inf's {'h_pk' if resolved else 'highest point, not resolved,'} "
                  f"at h = {h_pk:.2f} d; decision 0024): "
                  + (", ".join(f"{p} discharges = {n}" for p, n in raise_.items()) or "no point to raise"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
