"""Keep a study sweep's state in git between sessions: its tables, provenance and checkpoints.

    python bench/studies/keep.py STUDY_OUT NAME --command "hopperlab sim sweep ..." --wall-s S [--code WORKTREE]
    python bench/studies/keep.py --restore NAME STUDY_OUT      # next session, on a fresh machine (a new directory)

``bench/studies/results/NAME/`` gets the sweep's ``index.csv`` and ``sweep.json``, every replica's
``run.json`` and ``discharges.csv`` (what ``convergence.py`` reads), ``checkpoints.tar.gz`` with the
unfinished replicas' checkpoints (LAMMPS restart + loop state, ~0.5 MB per 1500 grains: with them
the same sweep command continues where this session stopped, on any machine), and
the reduced clog structure of each replica that takes snapshots (``analysis/``: φ(r, z), clogs.csv,
every clog's cross-section; the raw snapshots stay behind, and a restored replica's structure is
its kept one plus its new snapshots'), and
``provenance.json`` with one record per invocation (command, the commit of the code that ran it
(``--code``: a study worktree; ``kept_with``: this repository's, when another), wall and CPU time, date, the
atom-steps kept so far, and the invocation's own atom-steps per CPU-second: the speed of the
machine it ran on, which differs between sessions' machines by up to 2.3×, docs/decisions/0025).
LAMMPS logs and raw snapshots stay behind, and so does a replica stopped inside its first discharge
(its CPU time is recorded as ``cpu_s_set_aside``; it starts afresh). ``cpu_s_total`` is the
clog/release loops'; the beds' builds are ``cpu_s_builds``, over the replicas that booked them
(``replicas_build_unbooked`` began before session 18, when the build was not booked).
"""

import argparse
import csv
import datetime
import json
import shutil
import subprocess
import tarfile
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def keep(out, name, command, wall_s, code=None):
    """Keep the sweep in ``out`` as ``results/NAME``, adding one invocation to its provenance.

    ``code``: the git checkout whose code ran this invocation (a study worktree held at the commit
    the study started from), recorded as its ``commit``; by default this repository, whose HEAD is
    recorded as ``kept_with`` whenever it is not the code that ran.
    """
    out, dest = Path(out), RESULTS / name
    here = _head(Path(__file__).parent)
    commit = here if code is None else _head(code)
    from hopperlab.rundir.meta import read_run_json
    from hopperlab.sim.run import booked_cost

    rows = list(csv.DictReader((out / "index.csv").read_text().splitlines()))
    if (dest / "sweep.json").exists():  # a keep replaces NAME whole: only by the same study, run on
        was, now = (json.loads((d / "sweep.json").read_text()).get("file") for d in (dest, out))
        if was != now:
            raise SystemExit(f"{out} ran {now}, not {was} as the kept {name} did: keep it under another NAME")
    # what the previous keep holds of each replica: this invocation's share is the difference
    before = {r["dir"]: booked_cost(read_run_json(dest / r["dir"]).get("performance", {}))
              for r in rows if (dest / r["dir"] / "run.json").exists()}
    if dest.exists():
        old = json.loads((dest / "provenance.json").read_text()) if (dest / "provenance.json").exists() else {}
        shutil.rmtree(dest)
    else:
        old = {}
    dest.mkdir(parents=True)
    shutil.copy(out / "index.csv", dest / "index.csv")
    shutil.copy(out / "sweep.json", dest / "sweep.json")
    from hopperlab.rundir.discharges import read_discharges
    from hopperlab.sim.run import counted_discharges

    unfinished, discharges, cpu, set_aside = [], 0, 0.0, 0.0
    builds_cpu, builds_unbooked = 0.0, 0  # the beds' builds, booked apart from the loop since session 18
    atom_steps, new_steps, new_cpu = 0, 0, 0.0
    for r in rows:
        rep = out / r["dir"]
        if not (rep / "discharges.csv").exists():
            continue
        perf = read_run_json(rep).get("performance", {})
        rep_steps, rep_cpu = booked_cost(perf)
        if perf.get("build_cpu_seconds") is None:
            builds_unbooked += 1
        else:
            builds_cpu += perf["build_cpu_seconds"]
        table = read_discharges(rep)
        if len(table) == 0:
            # Stopped inside its first discharge: nothing to keep (a run directory's table is never
            # shipped empty); it starts afresh next time, and its CPU is recorded as set aside.
            set_aside += rep_cpu
            continue
        # index.csv is written as replicas finish: count what the tables hold now.
        discharges += counted_discharges(table)
        cpu += rep_cpu
        atom_steps += rep_steps
        old_steps, old_cpu = before.get(r["dir"], (0, 0.0))
        if rep_cpu > old_cpu:  # ran in this invocation
            new_steps += rep_steps - old_steps
            new_cpu += rep_cpu - old_cpu
        (dest / r["dir"]).mkdir(parents=True)
        for f in ("run.json", "discharges.csv", "replica.json"):
            if (rep / f).exists():
                shutil.copy(rep / f, dest / r["dir"] / f)
        _keep_structure(rep, dest / r["dir"])
        if r["state"] != "complete" and (rep / "checkpoint" / "state.json").exists():
            unfinished.append(rep / "checkpoint")
    with tarfile.open(dest / "checkpoints.tar.gz", "w:gz") as tar:
        for ck in unfinished:
            tar.add(ck, arcname=str(ck.relative_to(out)))
    invocations = old.get("invocations", []) + [{
        "command": command, "commit": commit, **({"kept_with": here} if here != commit else {}),
        "wall_s": wall_s, "cpu_s_total": round(cpu, 1),
        "cpu_s_set_aside": round(set_aside, 1), "cpu_s_builds": round(builds_cpu, 1),
        "replicas_build_unbooked": builds_unbooked, "atom_steps_total": atom_steps,
        "atom_steps_per_cpu_s": round(new_steps / new_cpu) if new_cpu > 0 else None,
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}]
    provenance = {"sweep": name, "replicas": len(rows), "complete": sum(r["state"] == "complete" for r in rows),
                  "discharges": discharges, "cpu_hours": round(cpu / 3600, 3),
                  "invocations": invocations}
    (dest / "provenance.json").write_text(json.dumps(provenance, indent=2) + "\n")
    print(json.dumps({k: v for k, v in provenance.items() if k != "invocations"}))


def _head(checkout):
    """The commit a git checkout's HEAD is at (40 hex digits); SystemExit if it is not one."""
    r = subprocess.run(["git", "rev-parse", "--verify", "HEAD"], capture_output=True, text=True, cwd=checkout)
    if r.returncode != 0:
        raise SystemExit(f"{checkout}: not a git checkout with a commit ({r.stderr.strip() or r.returncode})")
    return r.stdout.strip()


def _keep_structure(rep, dest):
    """The replica's reduced clog structure (φ(r, z), its clogs, their cross-sections) in
    ``dest/analysis``, in place of its raw snapshots (~0.3 MB a clog at 1500 grains): made from the
    snapshots on this machine and what an earlier keep held of clogs whose snapshots are gone
    (:func:`hopperlab.analysis.clog_structure.run_structure`), so a study restored on another
    machine loses no clog's structure. Nothing when the replica took no snapshot or has no clog yet."""
    from hopperlab.analysis.clog_structure import run_structure, write_structure
    from hopperlab.rundir.snapshots import list_snapshots
    from hopperlab.rundir.structure import has_structure

    if not (list_snapshots(rep) or has_structure(rep)):
        return
    structure = run_structure(rep)
    if structure["n_clogs"]:
        write_structure(structure, dest / "analysis", figures=False)


def restore(name, out):
    """Rebuild STUDY_OUT from what :func:`keep` stored, so the same sweep command continues it.

    STUDY_OUT must be new or empty: restored over a sweep that ran on since, the kept state would
    roll its replicas' tables and checkpoints back beside snapshots of later clogs.
    """
    src, out = RESULTS / name, Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise SystemExit(f"{out}: holds files already; restore into a new directory (over a sweep it would roll "
                         "that sweep back to the kept state)")
    shutil.copytree(src, out, dirs_exist_ok=True, ignore=shutil.ignore_patterns("checkpoints.tar.gz", "provenance.json"))
    with tarfile.open(src / "checkpoints.tar.gz") as tar:
        tar.extractall(out, filter="data")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # two positionals, not one with nargs=2: argparse's --help fails on a tuple metavar there
    ap.add_argument("first", metavar="STUDY_OUT|NAME", help="STUDY_OUT to keep; NAME with --restore")
    ap.add_argument("second", metavar="NAME|STUDY_OUT", help="NAME to keep it as; STUDY_OUT with --restore")
    ap.add_argument("--restore", action="store_true", help="rebuild STUDY_OUT from bench/studies/results/NAME")
    ap.add_argument("--command", default=None, help="the sweep command this invocation ran (provenance)")
    ap.add_argument("--wall-s", type=float, default=None, help="its wall time [s] (provenance)")
    ap.add_argument("--code", type=Path, default=None,
                    help="the git checkout whose code ran it, when not this one (a study worktree)")
    a = ap.parse_args(argv)
    if a.restore:
        restore(a.first, a.second)
    else:
        keep(a.first, a.second, a.command, a.wall_s, a.code)


if __name__ == "__main__":
    main()
