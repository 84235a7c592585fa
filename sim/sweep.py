"""Sweeps of the twin over (h, D, shape, a, μ, ...) at cluster scale.

A sweep file (TOML) is a base config plus axes; every point of the cartesian product (plus any
explicit ``[[points]]``) gets a discharge target split over independent replicas (seeds), so
one point runs on many workers. Each replica is one ordinary run directory written by
:func:`hopperlab.sim.run.run_sim`; because that run checkpoints and resumes, a replica is an
idempotent task: running it again finishes what is partial and does nothing when it is done.
A started sweep may later raise a point's target, or give a point more replicas (new seeds, the
replicas it has untouched); anything else makes it another sweep, refused in its ``--out``. A
complete replica resumes for a raised target only from its checkpoint: one kept without it
(``bench/studies/keep.py`` keeps only the unfinished replicas') is refused, since it could only
start again from nothing, and its point takes more replicas instead.

Execution goes through the :class:`concurrent.futures.Executor` interface of existing engines
(:func:`open_executor`): ``local`` (a process pool), ``dask`` (``dask.distributed``: an existing
scheduler, a ``LocalCluster``, or a Slurm cluster via ``dask-jobqueue``) and ``mpi``
(``mpi4py.futures`` under ``mpirun``/``srun``). Nothing here schedules work itself.

Layout of ``--out DIR``::

    sweep.json              the expanded plan (every replica's full config)
    index.csv               per replica: point, axes, state, discharges so far, CPU seconds, worker
                            (host:pid) and the Slurm job it ran in
    points/<point>/r<k>/    replica run directories
    points/<point>/merged/  the point's replicas merged into one run for the analysis; with snapshots
                            on, ``merged/analysis/`` holds the point's pooled clog structure
                            (φ(r, z), clogs.csv, :mod:`hopperlab.analysis.clog_structure`)
    stop.<host>.<pid>.request  only while an interrupted command stops its replicas (STOP_FILE)

Sweep file::

    base = "twin.toml"              # sim config (path relative to the sweep file), optional
    replicas = 2                    # independent seeds per point
    discharges_per_point = 40       # split over the replicas
    seed = 1
    cpu_hours_per_discharge = 0.3   # optional: cost of one discharge, for --dry-run (a point that has run uses its own)
    [config]                        # overrides of the base, same sections as a sim config
    grain.count = 1500
    [axes]                          # "section.key" = list, or {start, stop, num} (linspace)
    "geometry.obstacle_height_d" = [1.5, 2.0, 2.5]
    [[points]]                      # extra points, e.g. the reference without obstacle
    name = "reference"              # optional: the point's directory is p<i>_<name>
    discharges = 150                # optional: this point's target instead of discharges_per_point
    replicas = 4                    # optional: this point's replicas instead of the file's
    "geometry.obstacle" = "none"
    [[points]]                      # a list value makes a block: the product of its lists
    "geometry.obstacle_diameter_d" = 1.0
    "geometry.obstacle_height_d" = [1.4, 2.0, 2.6]
    [executor]                      # defaults for the command line
    kind = "local"
    workers = 2
    [executor.slurm]                # dask-jobqueue SLURMCluster arguments, plus jobs = N
                                    # and resubmit = K (lost jobs replaced; default 2 per replica)

On Slurm the sweep keeps ``jobs`` jobs alive while replicas remain: a job that ends early
(``scancel``, its ``-t`` time limit, a node failure) is seen in ``squeue`` and replaced, and dask
moves the replica it held to another worker, where it resumes from its last checkpoint. A
replica whose workers kept dying (dask's ``KilledWorker``), or one left when no job is alive and
the ``resubmit`` budget is spent, is left ``partial``: the same command run again continues it.
"""

import copy
import csv
import fcntl
import io
import itertools
import json
import math
import os
import signal
import socket
import sys
import time
from collections import Counter
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from hopperlab.errors import ConfigError, InputError, StopOnSigterm, Terminated, handling_signals, ignore_between_runs
from hopperlab.fileio import atomic_write, atomic_write_json, check_dir_writable, load_toml, read_json_object

__all__ = ["select_points", "load_sweep", "point_replicas", "read_pool", "expand_sweep", "scan_release_height", "replica_state", "run_replica", "open_executor",
           "run_sweep", "merge_points", "plan_sweep", "format_plan", "pooled_rate", "measured_costs", "makespan", "EXECUTORS", "DEFAULT_EXECUTOR", "executor_options"]

EXECUTORS = ("local", "dask", "mpi")
#: The executor of a sweep that names none (on the command line or in its ``[executor]``).
DEFAULT_EXECUTOR = "local"
#: The protocol key a sweep sets once for all its points (:func:`scan_release_height`).
RELEASE_KEY = "protocol.release_height_d"
_TOP_KEYS = {"base", "replicas", "discharges_per_point", "seed", "config", "axes", "points", "executor",
             "cpu_hours_per_discharge"}
DONE_FILE = "replica.json"
#: Written in a sweep's ``--out`` when its command is interrupted (one name per invocation, so
#: two invocations on one directory, e.g. with different ``--points``, stop apart): every replica
#: it runs, on any engine, checkpoints at its next check and returns. The directory is the one
#: thing every worker of every engine shares.
STOP_FILE = "stop.{host}.{pid}.request"
#: The most replicas a point may have: a replica's seed is ``seed + 1000 * point + replica``.
_MAX_REPLICAS = 999
#: A replica is not started with less than this left before a sweep's deadline [s].
_MIN_SLOT_S = 60.0


def _set(cfg, dotted, value, where):
    parts = dotted.split(".")
    if len(parts) != 2:
        raise ConfigError(f"{where}: axis/point key {dotted!r} must be 'section.key'")
    section, key = parts
    cfg.setdefault(section, {})
    if not isinstance(cfg[section], dict):
        raise ConfigError(f"{where}: [{section}] must be a table")
    cfg[section][key] = value


def _axis_values(name, spec, where):
    if isinstance(spec, list):
        if not spec:
            raise ConfigError(f"{where}: axes.{name} is empty")
        return spec
    if isinstance(spec, dict):
        unknown = set(spec) - {"start", "stop", "num"}
        if unknown or not {"start", "stop", "num"} <= set(spec):
            raise ConfigError(f"{where}: axes.{name} must be a list or {{start, stop, num}}")
        num = spec["num"]
        if not isinstance(num, int) or num < 1:
            raise ConfigError(f"{where}: axes.{name}.num must be a positive integer, got {num!r}")
        return [round(float(v), 10) for v in np.linspace(spec["start"], spec["stop"], num)]
    raise ConfigError(f"{where}: axes.{name} must be a list or {{start, stop, num}}, got {spec!r}")


def load_sweep(path):
    """Read and validate a sweep file; returns the raw sweep dict with ``base`` loaded."""
    path = Path(path)
    raw = load_toml(path, noun="sweep file", error=ConfigError)
    unknown = set(raw) - _TOP_KEYS
    if unknown:
        raise ConfigError(f"{path}: unknown key {sorted(unknown)[0]!r} (expected {', '.join(sorted(_TOP_KEYS))})")
    base = {}
    if "base" in raw:
        base_path = (path.parent / raw["base"]).resolve()
        if not base_path.is_file():
            raise ConfigError(f"{path}: base config {raw['base']!r} not found")
        base = load_toml(base_path, error=ConfigError)
    for key, default in (("replicas", 1), ("discharges_per_point", None), ("seed", 1)):
        value = raw.get(key, default)
        if value is None:
            raise ConfigError(f"{path}: missing key 'discharges_per_point'")
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ConfigError(f"{path}: {key} must be a positive integer, got {value!r}")
        if key == "replicas" and value > _MAX_REPLICAS:
            raise ConfigError(f"{path}: replicas must be at most {_MAX_REPLICAS} (seeds are seed + 1000 * point + "
                              f"replica), got {value}")
        raw[key] = value
    cost = raw.get("cpu_hours_per_discharge")
    if cost is not None and (not isinstance(cost, (int, float)) or isinstance(cost, bool) or not cost > 0):
        raise ConfigError(f"{path}: cpu_hours_per_discharge must be a positive number, got {cost!r}")
    sweep = {"file": str(path), "base": base, "config": raw.get("config", {}), "axes": raw.get("axes", {}),
             "points": raw.get("points", []), "replicas": raw["replicas"],
             "discharges_per_point": raw["discharges_per_point"], "seed": raw["seed"],
             "executor": raw.get("executor", {}), "cpu_hours_per_discharge": cost}
    if not sweep["axes"] and not sweep["points"]:
        raise ConfigError(f"{path}: a sweep needs [axes] or [[points]]")
    expand_sweep(sweep)  # validates every point's config now, before any work starts
    executor_options(sweep)  # and its [executor]
    return sweep


def _deep_merge(a, b):
    out = copy.deepcopy(a)
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _slug(params):
    if not params:
        return "base"
    parts = []
    for k, v in params.items():
        short = k.split(".")[-1].replace("obstacle_", "").replace("_d", "")
        parts.append(f"{short}{v:g}" if isinstance(v, (int, float)) else f"{short}-{v}")
    return "_".join(parts)


def expand_sweep(sweep):
    """Every replica of the sweep as a task dict.

    Returns
    -------
    list of dict
        ``point`` (directory name), ``replica``, ``params`` (axis values), ``config`` (full,
        validated sim config with ``protocol.seed`` and ``protocol.discharges`` set), ``target``.
    """
    from hopperlab.sim.config import validate_config

    where = sweep.get("file", "sweep")
    base = _deep_merge(sweep["base"], sweep["config"])
    combos, names_given, targets, own_replicas = _combinations(sweep, where)
    points = []
    seen = set()
    for i, params in enumerate(combos):
        point = f"p{i:03d}_{names_given.get(i) or _slug(params)}"
        if point in seen:
            raise ConfigError(f"{where}: point {params} appears twice")
        seen.add(point)
        if RELEASE_KEY in params:
            raise ConfigError(f"{where}: point {point} sets {RELEASE_KEY}: a sweep uses one release height for "
                              f"every point (set it in [config] or the base config, or leave it to the sweep)")
        cfg = copy.deepcopy(base)
        for key, value in params.items():
            _set(cfg, key, value, where)
        points.append((i, point, params, cfg))
    release = scan_release_height(sweep)
    sweep["release_height_d"] = release
    tasks = []
    for i, point, params, cfg in points:
        replicas = own_replicas.get(i, sweep["replicas"])
        per_replica = math.ceil(targets.get(i, sweep["discharges_per_point"]) / replicas)
        for r in range(replicas):
            cfg_r = copy.deepcopy(cfg)
            _set(cfg_r, RELEASE_KEY, release, where)
            _set(cfg_r, "protocol.seed", sweep["seed"] + 1000 * i + r, where)
            _set(cfg_r, "protocol.discharges", per_replica, where)
            full = validate_config(cfg_r, where=f"{where} (point {point})", source=where)  # an old layout is said once a file
            tasks.append({"point": point, "replica": r, "params": params, "config": full, "target": per_replica})
    return tasks


def _combinations(sweep, where):
    """The points' parameters: the axes' cartesian product, then each ``[[points]]`` entry (a block
    with list values gives the product of its lists); {index: name} for the named entries,
    {index: discharges} for the entries with their own target and {index: replicas} for those
    with their own replica count."""
    names = list(sweep["axes"])
    grids = [_axis_values(n, sweep["axes"][n], where) for n in names]
    combos = [dict(zip(names, values)) for values in itertools.product(*grids)] if names else []
    names_given, targets, own_replicas = {}, {}, {}
    for extra in sweep["points"]:
        if not isinstance(extra, dict):
            raise ConfigError(f"{where}: each [[points]] entry must be a table")
        extra = dict(extra)
        label = extra.pop("name", None)
        if label is not None and (not isinstance(label, str) or not label.replace("_", "").isalnum()):
            raise ConfigError(f"{where}: a point's name must be letters, digits and '_', got {label!r}")
        target = extra.pop("discharges", None)
        if target is not None and (not isinstance(target, int) or isinstance(target, bool) or target < 1):
            raise ConfigError(f"{where}: a point's discharges must be a whole number >= 1, got {target!r}")
        n_rep = extra.pop("replicas", None)
        if n_rep is not None and (not isinstance(n_rep, int) or isinstance(n_rep, bool)
                                  or not 1 <= n_rep <= _MAX_REPLICAS):
            raise ConfigError(f"{where}: a point's replicas must be a whole number from 1 to {_MAX_REPLICAS}, "
                              f"got {n_rep!r}")
        lists = {k: v for k, v in extra.items() if isinstance(v, list)}
        for k, v in lists.items():
            if not v:
                raise ConfigError(f"{where}: [[points]] {k} is an empty list")
        for values in itertools.product(*lists.values()):  # a block: the product of its list values
            if label is not None:
                names_given[len(combos)] = label
            if target is not None:
                targets[len(combos)] = target
            if n_rep is not None:
                own_replicas[len(combos)] = n_rep
            combos.append({k: (dict(zip(lists, values))[k] if k in lists else v) for k, v in extra.items()})
    return combos, names_given, targets, own_replicas


def scan_release_height(sweep):
    """The one release height of a sweep [d]: the one its base/[config] sets, else the lowest that
    clears every point's obstacle (the largest of the points' defaults,
    :func:`hopperlab.sim.config.default_release_height`), the reference's included.

    The paper's protocol removes the grains below *one fixed height* after every clog, so m(h)/m∞
    compares like with like only when every point, the reference too, uses the same one.
    """
    from hopperlab.sim.config import default_release_height, validate_config

    where = sweep.get("file", "sweep")
    base = _deep_merge(sweep["base"], sweep["config"])
    fixed = base.get("protocol", {}).get("release_height_d")
    combos = _combinations(sweep, where)[0]
    heights = []
    for params in combos:
        cfg = copy.deepcopy(base)
        for key, value in params.items():
            _set(cfg, key, value, where)
        cfg.setdefault("protocol", {}).pop("release_height_d", None)
        heights.append(default_release_height(validate_config(cfg, where=where)["geometry"]))
    if fixed is not None:
        return fixed  # validate_config refuses it at any point whose obstacle it does not clear
    return max(heights)


def replica_dir(out, task):
    return Path(out) / "points" / task["point"] / f"r{task['replica']}"


def point_replicas(point_dir):
    """The replica directories (``r0``, ``r1``, ...) of a sweep's point directory that hold a
    discharge table, in replica order."""
    reps = [p for p in Path(point_dir).glob("r[0-9]*") if p.name[1:].isdigit() and (p / "discharges.csv").is_file()]
    return sorted(reps, key=lambda p: int(p.name[1:]))


def read_pool(path):
    """A pool file: for points of a sweep, kept points run elsewhere whose discharges their tables pool.

    The file is TOML, one ``point = "directory"`` line a point (its name in the sweep file; the
    directory, relative to the file, a sweep point's directory holding replicas ``r0``, ``r1``, ...).
    Only the analysis pools them (``data_samples/twin/ship_scan.py``, ``bench/studies/scan_so_far.py``),
    through :func:`hopperlab.analysis.merge.merge_runs`, which refuses replicas that are not one sample;
    the sweep itself runs only its own replicas.

    Returns
    -------
    dict
        ``{point name: [replica directories]}``.

    Raises
    ------
    InputError
        A missing or malformed file, a value that is not a directory's name, a directory without a
        replica's discharge table.
    """
    path = Path(path)
    raw = load_toml(path, noun="pool file")
    pools = {}
    for point, where in raw.items():
        if not isinstance(where, str) or not where:
            raise InputError(f"{path}: {point} must name a directory (a string), got {where!r}")
        folder = (path.parent / where).resolve()
        reps = point_replicas(folder)
        if not reps:
            raise InputError(f"{path}: {point} = {where!r}: no replica with a discharges.csv in {folder}")
        pools[point] = reps
    return pools


def merge_with_pool(point_dir, extra, dest, label=str):
    """Merge a sweep point's replicas and a pool's replicas of the point (:func:`read_pool`) into the
    run ``dest``, with the clog structure of the point's own replicas in ``dest/analysis``.

    One way for both readers of a scan with a pool (``ship_scan.py``, ``scan_so_far.py --report``):
    the table pools every discharge (``merge_runs`` refuses replicas that are not one sample), the
    maps and the obstacle's load are the sweep's own, since the pooled arms took no snapshots.
    ``run.json`` names what was merged in ``merged_from``: the own replicas as
    ``points/<point>/r<k>``, the pooled ones as ``label(replica)``.

    The structure pools the replicas that have a snapshot or a kept reduction. A replica of a
    running sweep that has not clogged yet has neither and adds nothing (it used to leave the whole
    point without its maps); one with clogs but neither, beside replicas that have them, lost its
    snapshots and is refused.

    Returns
    -------
    (Run, dict or None)
        The merged run and its clog-structure summary, None when the own replicas took no
        snapshots (or there are none), or have no clog but the start-up one.

    Raises
    ------
    InputError
        Replicas that are not one sample (``merge_runs``), a replica whose clogs lost their snapshots.
    """
    from hopperlab.analysis.clog_structure import analyze_clog_structure
    from hopperlab.analysis.merge import merge_runs
    from hopperlab.rundir.discharges import load_run, read_discharges
    from hopperlab.rundir.meta import write_run_json
    from hopperlab.rundir.snapshots import list_snapshots
    from hopperlab.rundir.structure import has_structure

    point_dir, dest = Path(point_dir), Path(dest)
    own = point_replicas(point_dir)
    run = merge_runs(own + list(extra), dest)
    meta = dict(run.meta)
    meta["merged_from"] = [f"points/{point_dir.name}/{r.name}" for r in own] + [label(r) for r in extra]
    write_run_json(dest, meta)
    run = load_run(dest)  # with the merged_from just written
    reduced = [r for r in own if has_structure(r) or list_snapshots(r)]
    clogs = {r: _counted_clogs(read_discharges(r)) for r in own}
    lost = [r for r in own if r not in reduced and clogs[r]]
    if reduced and lost:
        raise InputError(f"{lost[0]}: {clogs[lost[0]]} clogs and no snapshot or kept reduction of them, "
                         f"while {reduced[0].name} has its snapshots: its clog structure is lost")
    if not reduced or not sum(clogs[r] for r in reduced):
        return run, None
    return run, analyze_clog_structure(reduced, out_dir=dest / "analysis", figures=False)["summary"]


def _counted_clogs(table):
    """The clogs of a discharge table that the statistics count (not the start-up one)."""
    return int((table["clogged"].astype(bool) & ~table["excluded"].astype(bool)).sum())


def replica_state(run_dir, target=None):
    """``(state, discharges)`` of a replica directory: pending, partial or complete.

    A replica completed for a smaller ``target`` than the one given (the sweep's target was
    raised) is partial again: it resumes and adds discharges.
    """
    run_dir = Path(run_dir)
    done_n = 0
    info = read_done(run_dir)
    if info is not None:
        if target is None or info["discharges"] >= target:
            return "complete", info["discharges"]
        done_n = info["discharges"]  # resumed for the raised target: its table grows past this
    table = run_dir / "discharges.csv"
    if not table.exists():
        return ("partial", done_n) if done_n else ("pending", 0)
    from hopperlab.rundir.discharges import read_discharges
    from hopperlab.sim.run import counted_discharges

    try:
        t = read_discharges(table)
    except InputError:
        return "partial", done_n
    return "partial", max(done_n, counted_discharges(t))


def read_done(run_dir):
    """The :data:`DONE_FILE` of a replica directory (``discharges``, ``cpu_s``, ``target``), None if it has none.

    Raises
    ------
    InputError
        The file is not JSON, or has no whole ``discharges`` count: one line naming it (the replica is
        complete only by this file; deleting it makes the sweep resume the replica from its checkpoint).
    """
    done = Path(run_dir) / DONE_FILE
    if not done.exists():
        return None
    info = read_json_object(done, noun="replica record")
    n, cpu = info.get("discharges"), info.get("cpu_s")
    if isinstance(n, bool) or not isinstance(n, int) or n < 0 or (
            cpu is not None and (isinstance(cpu, bool) or not isinstance(cpu, (int, float))
                                 or not math.isfinite(cpu) or cpu < 0)):
        raise InputError(f"{done}: a damaged replica record (discharges {n!r}, cpu_s {cpu!r}); delete it and the "
                         "sweep resumes the replica from its checkpoint")
    return {"cpu_s": cpu, **info}


@contextmanager
def _exclusive(lock_path):
    """An flock held for the replica: released by the kernel if the worker dies."""
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    fh = open(lock_path, "w")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fh, fcntl.LOCK_UN)
        fh.close()


def run_replica(task, out, deadline=None, stop_file=None, parent_pid=None):
    """Worker function: bring one replica to completion (resuming what a lost worker left).

    With ``deadline`` (a ``time.time()`` value) the replica stops there, checkpointed, and stays
    partial (its ``protocol.max_wall_time_s`` is the time left, a key a resume may change); one
    reached after the deadline is not started. It also stops so, or is not started, once
    ``stop_file`` exists (the sweep's command was interrupted) or, given ``parent_pid``, once that
    process is no longer its parent (the command was killed: a local worker does not compute on
    for nobody).

    Safe to run twice, concurrently or after a crash: an flock serialises attempts, a finished
    replica returns at once, a checkpointed one resumes, one killed before its first checkpoint
    starts again from nothing (it had no complete discharge to keep).

    Returns
    -------
    dict
        ``point``, ``replica``, ``state``, ``discharges``, ``cpu_s``, ``host``, ``pid``, ``slurm_job``
        (the Slurm job the worker ran in, None outside Slurm).
    """
    from hopperlab.rundir.discharges import read_discharges
    from hopperlab.rundir.meta import read_run_json
    from hopperlab.sim.run import counted_discharges, run_sim

    run_dir = replica_dir(out, task)

    def stop(sim=None):
        return ((stop_file is not None and os.path.exists(stop_file))
                or (parent_pid is not None and os.getppid() != parent_pid))

    with _exclusive(run_dir.with_name(run_dir.name + ".lock")):
        state, n = replica_state(run_dir, task["target"])
        left = None if deadline is None else deadline - time.time()
        if (left is not None and left < _MIN_SLOT_S) or stop():
            return {"point": task["point"], "replica": task["replica"], "state": state, "discharges": n,
                    "cpu_s": _cpu(run_dir), "host": os.uname().nodename, "pid": os.getpid()}
        if left is not None:
            task = copy.deepcopy(task)
            limit = task["config"]["protocol"]["max_wall_time_s"]
            task["config"]["protocol"]["max_wall_time_s"] = left if limit is None else min(limit, left)
        if state != "complete":
            resume = (run_dir / "checkpoint" / "state.json").exists()
            if not resume and run_dir.exists():
                _discard(run_dir)
            if run_sim(task["config"], run_dir, resume=resume, progress=False, stop=stop)["built"]:
                n = counted_discharges(read_discharges(run_dir))
                if n >= task["target"]:
                    cpu = read_run_json(run_dir).get("performance", {}).get("cpu_seconds")
                    atomic_write_json(run_dir / DONE_FILE, {"discharges": n, "cpu_s": cpu, "target": task["target"]})
                    state = "complete"
                else:
                    state = "partial"
            else:  # stopped while building its bed: no discharge, nothing to resume or to keep aside
                _remove_unstarted(run_dir)
                state, n = "pending", 0
        cpu = read_run_json(run_dir).get("performance", {}).get("cpu_seconds") if run_dir.exists() else None
    if parent_pid is not None and os.getppid() != parent_pid:
        # Nobody is left to take the result, and the pool's queues (whose both ends a spawned
        # worker holds) would keep this process waiting for a next replica forever.
        os._exit(0)
    return {"point": task["point"], "replica": task["replica"], "state": state, "discharges": n, "cpu_s": cpu,
            "host": os.uname().nodename, "pid": os.getpid(), "slurm_job": os.environ.get("SLURM_JOB_ID")}


def _remove_unstarted(run_dir):
    """Remove a replica directory that holds only its start (``run.json``, ``log.lammps``)."""
    if {p.name for p in run_dir.iterdir()} <= {"run.json", "log.lammps"}:
        for p in run_dir.iterdir():
            p.unlink()
        run_dir.rmdir()


def _discard(run_dir):
    """Move aside a replica that died before its first checkpoint (kept for inspection)."""
    k = 0
    while (aside := run_dir.with_name(f"{run_dir.name}.abandoned{k}")).exists():
        k += 1
    run_dir.rename(aside)


#: Slurm job states in which a job still is, or will be, a worker (``squeue -t all``'s %T).
_LIVE_JOB_STATES = {"PENDING", "CONFIGURING", "RUNNING", "RESIZING", "SUSPENDED", "REQUEUED", "REQUEUE_HOLD",
                    "REQUEUE_FED", "SIGNALING", "STAGE_OUT"}
#: Where a Slurm sweep's dask scheduler serves its dashboard unless ``[executor.slurm]
#: scheduler_options`` says otherwise: this machine only, on a free port (printed at start). Its
#: workers' HTTP servers likewise, each on its own node, unless ``worker_extra_args`` names one.
DASHBOARD_ADDRESS = "127.0.0.1:0"
#: ``SLURMCluster`` keywords that belong to the cluster, not to its job script (left out of --dry-run's).
_CLUSTER_ONLY_KEYS = {"n_workers", "scheduler_options", "silence_logs", "asynchronous", "security", "dashboard_address",
                      "host", "loop", "shared_temp_directory", "scheduler_cls", "name"}


class _SlurmJobs:
    """Keeps a dask-jobqueue ``SLURMCluster``'s jobs alive while replicas remain.

    ``SpecCluster`` forgets nothing by itself: a job that ``scancel``, its time limit or a node
    failure ended stays in ``cluster.worker_spec``, so the cluster neither replaces it nor notices
    when no job is left (the sweep would wait for ever). :meth:`check` asks ``squeue`` for the
    cluster's jobs every ``interval_s``, drops the ended ones and submits replacements, at most
    ``resubmit`` in all; with the budget spent and no job alive it gives up.
    """

    def __init__(self, cluster, jobs, resubmit, interval_s=5.0):
        self.cluster, self.jobs, self.resubmit, self.interval_s = cluster, jobs, resubmit, interval_s
        self.replaced = 0
        self._last = time.monotonic()

    def _states(self, job_ids):
        """``{job_id: (state, reason)}`` from squeue; None when squeue could not answer."""
        import subprocess

        try:
            done = subprocess.run(["squeue", "-h", "-t", "all", "-j", ",".join(job_ids), "-o", "%i %T %r"],
                                  capture_output=True, text=True, timeout=60)
        except (OSError, subprocess.SubprocessError):
            return None
        if done.returncode != 0:
            # slurmctld forgets ended jobs after MinJobAge: then none of ours is known any more
            return {} if "Invalid job id" in done.stderr else None
        states = {}
        for line in done.stdout.splitlines():
            parts = line.split(None, 2)
            if len(parts) >= 2:
                states[parts[0]] = (parts[1], parts[2] if len(parts) > 2 else "")
        return states

    async def _forget(self, names):
        for name in names:
            self.cluster.worker_spec.pop(name, None)
            self.cluster.workers.pop(name, None)

    async def _grow(self, n):
        # SpecCluster.scale would submit from a loop callback, where a refused sbatch only logs a
        # traceback; awaiting the cluster's own state correction here raises it instead.
        for _ in range(n):
            self.cluster.worker_spec.update(self.cluster.new_worker_spec())
        await self.cluster._correct_state()

    def submit(self, n):
        """Submit ``n`` more jobs now; raises ConfigError with sbatch's words when it refuses them."""
        try:
            self.cluster.sync(self._grow, n)
        except RuntimeError as exc:
            from distributed.core import Status

            # a refused job never ran: forget it, marked failed (closing the cluster checks every job's state)
            refused = [name for name, job in self.cluster.workers.items() if getattr(job, "job_id", None) is None]
            for name in refused:
                self.cluster.workers[name].status = Status.failed
            self.cluster.sync(self._forget, refused)
            said = [line.split("error:", 1)[1].strip() for line in str(exc).splitlines() if "error:" in line]
            raise ConfigError(f"[executor.slurm]: sbatch refused the job: {said[-1] if said else exc}") from None

    def check(self, unfinished, say):
        """Replace ended jobs; returns False when no job is alive and none may be submitted."""
        now = time.monotonic()
        if now - self._last < self.interval_s:
            return True
        self._last = now
        submitted = {name: str(job.job_id) for name, job in dict(self.cluster.workers).items()}
        states = self._states(list(submitted.values())) if submitted else {}
        if states is None:
            return True  # squeue did not answer: ask again later
        ended = [name for name, jid in submitted.items() if states.get(jid, ("GONE",))[0] not in _LIVE_JOB_STATES]
        for name in ended:
            state, reason = states.get(submitted[name], ("GONE", "no longer listed"))
            say(f"hopperlab: Slurm job {submitted[name]} ended ({state}"
                f"{', ' + reason if reason and reason != 'None' else ''}) with {unfinished} replica(s) unfinished")
        if ended:
            self.cluster.sync(self._forget, ended)
        alive = len(self.cluster.worker_spec)  # jobs running or queued
        wanted = min(self.jobs, unfinished)
        if alive < wanted:
            n = min(wanted - alive, self.resubmit - self.replaced)
            if n > 0:
                self.replaced += n
                try:
                    self.submit(n)
                    say(f"hopperlab: submitted {n} replacement Slurm job(s) ({self.replaced} of at most "
                        f"{self.resubmit})")
                except ConfigError as exc:
                    say(f"hopperlab: {exc}")
            elif alive == 0:
                say(f"hopperlab: no Slurm job left and {self.resubmit} replacements spent; "
                    f"leaving {unfinished} replica(s) partial")
                return False
        return True


def _slurm_args(slurm, where="[executor.slurm]"):
    """``(SLURMCluster kwargs, jobs, resubmit or None)`` from an ``[executor.slurm]`` table."""
    args = dict(slurm)
    jobs = args.pop("jobs", 1)
    resubmit = args.pop("resubmit", None)
    for key, value, low in (("jobs", jobs, 1), ("resubmit", resubmit, 0)):
        if value is not None and (not isinstance(value, int) or isinstance(value, bool) or value < low):
            raise ConfigError(f"{where}: {key} must be an integer >= {low}, got {value!r}")
    # The scheduler's web server (dashboard, metrics) answers on this machine only unless the file
    # says otherwise (tunnel to it: ssh -L); dask's default, ':8787', is every interface. The
    # scheduler's own port stays where dask puts it: the workers on the nodes must reach it.
    options = dict(args.get("scheduler_options") or {})
    options.setdefault("dashboard_address", DASHBOARD_ADDRESS)
    args["scheduler_options"] = options
    # Each worker serves HTTP too (dask's default: every interface of its compute node, even with
    # interface = "lo"): that node only, on a free port, unless the file chooses.
    extra = args.get("worker_extra_args")
    if extra is not None and (not isinstance(extra, list) or not all(isinstance(a, str) for a in extra)):
        raise ConfigError(f"{where}: worker_extra_args must be a list of strings, got {extra!r}")
    extra = list(extra or [])
    if not any(a.split("=")[0] in ("--dashboard-address", "--dashboard", "--no-dashboard") for a in extra):
        extra += ["--dashboard-address", DASHBOARD_ADDRESS]
    args["worker_extra_args"] = extra
    return args, jobs, resubmit


def executor_options(sweep, executor=None, workers=None, scheduler=None):
    """The executor a sweep runs on: each argument given (the command line), else the sweep file's
    ``[executor]`` value, else the default (:data:`DEFAULT_EXECUTOR`, a worker per core)."""
    file = sweep.get("executor") or {}
    where = f"{sweep.get('file') or 'sweep'} [executor]"
    if not isinstance(file, dict):
        raise ConfigError(f"{where}: must be a table, got {file!r}")
    kind = executor or file.get("kind", DEFAULT_EXECUTOR)
    if kind not in EXECUTORS:
        said = "--executor" if executor else f"{where} kind"
        raise ConfigError(f"{said}: must be one of {', '.join(EXECUTORS)}, got {kind!r}")
    count = workers if workers is not None else file.get("workers")
    if count is not None and (isinstance(count, bool) or not isinstance(count, int) or count < 1):
        said = "--workers" if workers is not None else f"{where} workers"
        raise ConfigError(f"{said}: must be a whole number >= 1, got {count!r}")
    address = scheduler or file.get("scheduler")
    if address is not None and not isinstance(address, str):
        raise ConfigError(f"{where} scheduler: must be an address (tcp://host:port), got {address!r}")
    return {"executor": kind, "workers": count, "scheduler": address}


@contextmanager
def open_executor(kind=DEFAULT_EXECUTOR, workers=None, scheduler=None, slurm=None):
    """A :class:`concurrent.futures.Executor` on an existing engine.

    Parameters
    ----------
    kind : {"local", "dask", "mpi"}
    workers : int, optional
        Process-pool size (local) or LocalCluster workers (dask without a scheduler).
    scheduler : str, optional
        ``tcp://host:port`` of a running dask scheduler.
    slurm : dict, optional
        ``dask_jobqueue.SLURMCluster`` keyword arguments plus ``jobs`` (how many to start) and
        ``resubmit`` (how many ended jobs may be replaced).
    """
    with _open_engine(kind, workers, scheduler, slurm) as (ex, _):
        yield ex


@contextmanager
def _open_engine(kind="local", workers=None, scheduler=None, slurm=None, replicas=None):
    """:func:`open_executor` plus its keeper (``check(unfinished, say) -> bool`` or None).

    ``replicas`` (the number to run) caps the Slurm jobs started and sets the default ``resubmit``.
    """
    if kind not in EXECUTORS:
        raise ConfigError(f"executor must be one of {', '.join(EXECUTORS)}, got {kind!r}")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if kind == "local":
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # spawn: every worker gets a fresh interpreter (LAMMPS and MPI state are per process).
        # Workers ignore the terminal's Ctrl-C outside a replica's loop (where run_sim's own
        # handler checkpoints), and inside it too when the command was started ignoring it (a
        # background job); the sweep's stop request reaches them all the same.
        with ProcessPoolExecutor(max_workers=workers or os.cpu_count(), initializer=_ignore_sigint,
                                 mp_context=multiprocessing.get_context("spawn")) as ex:
            yield ex, None
    elif kind == "dask":
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ConfigError("the dask executor needs dask.distributed: pip install 'hopperlab[cluster]'") from None
        keeper = None
        if scheduler:
            client = Client(scheduler, timeout="20s")
            cluster = None
        elif slurm:
            try:
                from dask_jobqueue import SLURMCluster
            except ImportError:
                raise ConfigError("a Slurm cluster needs dask-jobqueue: pip install 'hopperlab[cluster]'") from None
            args, jobs, resubmit = _slurm_args(slurm)
            if replicas is not None:
                jobs = max(1, min(jobs, replicas))  # no job without a replica to run
            try:
                cluster = SLURMCluster(**args)
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"[executor.slurm]: {exc}") from None
            keeper = _SlurmJobs(cluster, jobs, 2 * (replicas or jobs) if resubmit is None else resubmit)
            try:
                keeper.submit(jobs)
            except ConfigError:
                cluster.close()
                raise
            client = Client(cluster)
            keeper = keeper.check
            if args["scheduler_options"]["dashboard_address"] == DASHBOARD_ADDRESS:
                # dask's own link names the scheduler's host, where nothing answers
                port = cluster.scheduler_info.get("services", {}).get("dashboard")
                print(f"hopperlab: dask dashboard on this machine only: http://127.0.0.1:{port}/status",
                      file=sys.stderr, flush=True)
        else:
            # no dashboard; the scheduler's HTTP server (metrics) on this machine and a free port, not
            # dask's fixed 8787 (a warning in every sweep while another scheduler holds it)
            cluster = LocalCluster(n_workers=workers or os.cpu_count(), threads_per_worker=1, processes=True,
                                   dashboard_address=None, scheduler_kwargs={"dashboard_address": DASHBOARD_ADDRESS})
            client = Client(cluster)
        try:
            yield client.get_executor(pure=False), keeper
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    else:
        try:
            from mpi4py.futures import MPIPoolExecutor
        except ImportError:
            raise ConfigError("the mpi executor needs mpi4py: pip install 'hopperlab[cluster]'") from None
        with MPIPoolExecutor(max_workers=workers) as ex:
            yield ex, None


def _ignore_sigint():
    ignore_between_runs((signal.SIGINT,))


@contextmanager
def _stop_signals():
    """While active (in the main thread): Ctrl-C and SIGTERM are appended to the yielded list, not raised.

    Installed by :func:`~hopperlab.errors.handling_signals`: outside the main thread (a sweep run
    from a thread) the list stays empty, and a signal the process was started ignoring stays ignored.
    """
    signalled = []
    with handling_signals(lambda signum, frame: signalled.append(signum), (signal.SIGINT, signal.SIGTERM)):
        yield signalled


def _stopped_by(signum):
    """What a stopped sweep raises at its end: :class:`Terminated` for SIGTERM, ``KeyboardInterrupt`` for Ctrl-C."""
    return Terminated("SIGTERM") if signum == signal.SIGTERM else KeyboardInterrupt()


def _lost_worker(exc):
    """True for the errors by which an engine says a replica's worker died (not the replica's own)."""
    try:
        from distributed.scheduler import KilledWorker
    except ImportError:
        return False
    return isinstance(exc, KilledWorker)


def plan_sweep(sweep, out=None, *, executor=None, workers=None, cores=(64, 256), points=None):
    """What running the sweep into ``out`` would take, without running or submitting anything.

    Parameters
    ----------
    sweep : dict
        From :func:`load_sweep`.
    out : path, optional
        An existing sweep directory: its complete replicas and the discharges of its partial
        ones are subtracted, and the cost of a point whose replicas have run is the one they
        booked (:func:`measured_costs`) instead of the sweep file's ``cpu_hours_per_discharge``.
    executor, workers : optional
        As for :func:`run_sweep` (default: the sweep file's ``[executor]``).
    cores : sequence of int
        Further numbers of concurrent replicas to estimate the wall time for.
    points : list of str, optional
        Plan only these points' replicas (as :func:`select_points` takes them).

    Returns
    -------
    dict
        ``points``, ``replicas``, ``discharges`` (the whole sweep), ``todo_replicas``,
        ``todo_discharges``, ``cpu_hours_per_discharge`` (the file's, None when it gives none),
        ``costs`` ({point: its cost, for the points with discharges to run}: ``todo``,
        ``cpu_hours_per_discharge``, ``atom_steps_per_discharge`` (None unless measured),
        ``measured_over`` (the discharges the measurement rests on, 0 for the file's estimate)),
        ``atom_steps_per_cpu_s`` (the rate measured points are converted at, None without any),
        ``atom_steps`` (to run, over the measured points; None without any), ``cpu_hours`` (to run;
        None when a point has no cost), ``wall_hours`` ({slots: hours}, each slot running one
        replica at a time, the longest first), ``executor`` (kind, slots, and for Slurm ``jobs``,
        ``resubmit``, ``job_script``).
    """
    tasks = expand_sweep(sweep)
    if out is not None:
        _check_same_sweep(out, tasks)
        _check_resumable(out, tasks)
    chosen = {(t["point"], t["replica"]) for t in select_points(tasks, points)}
    defaults = sweep.get("executor") or {}
    kind = executor or defaults.get("kind", "local")
    todo = {}
    for t in tasks:
        state, n = replica_state(replica_dir(out, t), t["target"]) if out is not None else ("pending", 0)
        if state != "complete" and (t["point"], t["replica"]) in chosen:
            todo[(t["point"], t["replica"])] = max(0, t["target"] - n)
    file_cost = sweep.get("cpu_hours_per_discharge")
    measured = measured_costs(out, tasks) if out is not None else {}
    rate = pooled_rate(measured.values())
    costs = {}
    for (point, _), n in todo.items():
        if not n:
            continue
        c = costs.setdefault(point, {"todo": 0, "cpu_hours_per_discharge": file_cost,
                                     "atom_steps_per_discharge": None, "measured_over": 0})
        c["todo"] += n
        m = measured.get(point)
        if m and rate:
            c.update(atom_steps_per_discharge=m["atom_steps"] / m["discharges"], measured_over=m["discharges"],
                     cpu_hours_per_discharge=m["atom_steps"] / m["discharges"] / rate / 3600)
    priced = all(c["cpu_hours_per_discharge"] is not None for c in costs.values())
    replica_hours = [n * costs[p]["cpu_hours_per_discharge"] for (p, _), n in todo.items() if n] if priced else []
    info = {"kind": kind}
    slurm = defaults.get("slurm")
    if kind == "dask" and slurm and not defaults.get("scheduler"):
        args, jobs, resubmit = _slurm_args(slurm)
        jobs = max(1, min(jobs, len(todo) or 1))
        info.update(jobs=jobs, resubmit=2 * len(todo) if resubmit is None else resubmit,
                    slots=jobs * int(args.get("cores", 1)), job_script=_job_script(args))
    elif kind in ("local", "dask"):
        info["slots"] = workers or defaults.get("workers") or os.cpu_count()
    else:
        info["slots"] = None  # the mpi pool's size is mpiexec's -n minus one
    slots = sorted({c for c in (info["slots"], *cores) if c})
    steps = [c["todo"] * c["atom_steps_per_discharge"] for c in costs.values() if c["atom_steps_per_discharge"]]
    return {"file": sweep.get("file"), "points": len({t["point"] for t in tasks}), "replicas": len(tasks),
            "replicas_per_point": _span(Counter(t["point"] for t in tasks).values()),
            "discharges_per_replica": _span(t["target"] for t in tasks),
            "discharges": sum(t["target"] for t in tasks), "todo_replicas": len(todo),
            "todo_discharges": sum(todo.values()), "cpu_hours_per_discharge": file_cost, "costs": costs,
            "atom_steps_per_cpu_s": rate, "atom_steps": sum(steps) if measured and rate else None,
            "cpu_hours": sum(replica_hours) if priced else None,
            "wall_hours": {c: makespan(replica_hours, c) for c in slots} if priced else {},
            "executor": info}


def _prices(sweep, out, opts, points):
    """({point: CPU-seconds a discharge}, concurrent replicas) for a running sweep's progress, priced
    as ``--dry-run`` prices them (:func:`plan_sweep`); no prices where that cannot say."""
    try:
        plan = plan_sweep(sweep, out, executor=opts["executor"], workers=opts["workers"], points=points)
    except ConfigError:  # e.g. a Slurm section dask-jobqueue cannot render: the run itself reports it
        return {}, None
    return ({p: c["cpu_hours_per_discharge"] * 3600 for p, c in plan["costs"].items()
             if c["cpu_hours_per_discharge"] is not None}, plan["executor"]["slots"])


def measured_costs(out, tasks):
    """What the replicas in ``out`` booked so far, per point: ``discharges`` (counted, as toward
    the target), ``cpu_s`` and ``atom_steps`` (steps × grains, the same on any machine; decision
    0025), summed over the replicas that have counted a discharge and booked time.

    The booking includes each replica's start-up discharge (not counted) and the flow a stopped
    replica was cut in (resumed, counted later), so the cost per counted discharge errs high. A
    running replica's ``run.json`` is rewritten at its checkpoints, so its booking can lag its
    table by up to ``protocol.checkpoint_every`` discharges.
    """
    from hopperlab.rundir.meta import read_run_json
    from hopperlab.sim.run import booked_cost

    booked = {}
    for t in tasks:
        rd = replica_dir(out, t)
        if not (rd / "run.json").exists():
            continue
        _, n = replica_state(rd)
        try:
            steps, cpu = booked_cost(read_run_json(rd).get("performance") or {})
        except InputError:
            continue  # a damaged run.json: its replica resumes or is refused when it runs, not here
        if n and steps and cpu:
            b = booked.setdefault(t["point"], {"discharges": 0, "cpu_s": 0.0, "atom_steps": 0})
            b["discharges"] += n
            b["cpu_s"] += cpu
            b["atom_steps"] += steps
    return booked


def pooled_rate(booked):
    """Atom-steps per CPU-second over every booking (dicts with ``atom_steps`` and ``cpu_s``) that
    counted atom-steps; None without CPU time. One rate for all points or arms, since one's own CPU
    per discharge mixes its cost with the machine it happened to run on (decision 0025)."""
    booked = [b for b in booked if b["atom_steps"]]
    cpu = sum(b["cpu_s"] for b in booked)
    return sum(b["atom_steps"] for b in booked) / cpu if cpu else None


def makespan(hours, slots):
    """Wall hours for jobs of ``hours`` on ``slots`` slots, each slot taking the longest job left
    whenever it is free (within 4/3 of the best order; exact for equal jobs, which go in waves)."""
    import heapq

    free = [0.0] * max(1, min(slots, len(hours) or 1))
    for h in sorted(hours, reverse=True):
        heapq.heapreplace(free, free[0] + h)
    return max(free)


def priced_left_s(left, cost_s, slots):
    """Wall seconds the discharges still ``left`` take at their points' booked price.

    Parameters
    ----------
    left : dict
        ``{(point, replica): discharges still to run}``.
    cost_s : dict
        ``{point: CPU-seconds a discharge}`` (:func:`plan_sweep`'s ``costs``: what the point's
        replicas booked, else the sweep file's estimate).
    slots : int or None
        Replicas running at once, each one a core.

    Returns
    -------
    float or None
        The :func:`makespan` of the replicas' CPU-seconds (a running replica's discharge in flight
        counted whole); None when the slots are unknown or a point with discharges left has no price.
        A sweep's own rate-based ETA says "?" until this call has finished a discharge, which at
        the paper's constants and N = 4000 is twenty minutes; this one is there from the start.
    """
    work = [(p, n) for (p, _), n in left.items() if n > 0]
    if not slots or any(cost_s.get(p) is None for p, _ in work):
        return None
    return makespan([n * cost_s[p] for p, n in work], slots)


def _job_script(args):
    """The batch script dask-jobqueue would submit for ``[executor.slurm]`` (nothing is started)."""
    try:
        from dask_jobqueue.slurm import SLURMJob
    except ImportError:
        raise ConfigError("a Slurm cluster needs dask-jobqueue: pip install 'hopperlab[cluster]'") from None
    import tempfile

    job_args = {k: v for k, v in args.items() if k not in _CLUSTER_ONLY_KEYS}
    logs = job_args.get("log_directory")
    with tempfile.TemporaryDirectory() as tmp:  # dask-jobqueue creates the log directory: not here
        if logs is not None:
            job_args["log_directory"] = tmp
        try:
            script = SLURMJob(scheduler="tcp://SCHEDULER:PORT", name="WORKER", **job_args).job_script()
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"[executor.slurm]: {exc}") from None
    return script if logs is None else script.replace(tmp, str(logs))


def _span(values):
    """One value when all are equal, else [smallest, largest]."""
    values = sorted(set(values))
    return values[0] if len(values) == 1 else [values[0], values[-1]]


def format_plan(plan):
    """:func:`plan_sweep`'s result as the lines ``hopperlab sim sweep --dry-run`` prints."""
    ex = plan["executor"]
    each = plan["discharges_per_replica"]
    each = f"{each[0]} to {each[1]}" if isinstance(each, list) else each
    per = plan["replicas_per_point"]
    per = f"of {per[0]} to {per[1]} replicas" if isinstance(per, list) else f"x {per} replicas"
    lines = [f"sweep {plan['file']}: {plan['points']} points {per} = "
             f"{plan['replicas']} replicas of {each} discharges "
             f"({plan['discharges']} discharges)",
             f"to run: {plan['todo_replicas']} replicas, {plan['todo_discharges']} discharges"]
    costs = plan["costs"]
    measured = {p: c for p, c in costs.items() if c["measured_over"]}
    if not plan["todo_discharges"]:
        lines.append("estimate: nothing to run (every replica complete)")
    elif not measured:
        if plan["cpu_hours"] is None:
            lines.append("estimate: none (the sweep file gives no cpu_hours_per_discharge)")
        else:
            lines.append(f"estimate: {plan['cpu_hours_per_discharge']:g} CPU-hours a discharge -> "
                         f"{plan['cpu_hours']:,.0f} CPU-hours")
    else:
        rate = plan["atom_steps_per_cpu_s"]
        total = (f"{plan['cpu_hours']:,.1f} CPU-hours" if plan["cpu_hours"] is not None else
                 "CPU-hours unknown: the other points have not run and the sweep file gives no "
                 "cpu_hours_per_discharge")
        lines.append(f"estimate: {len(measured)} of {len(costs)} points to run measured by what their replicas "
                     f"booked ({plan['atom_steps'] / 1e9:,.0f} G atom-steps to run; CPU-hours at this sweep's "
                     f"{rate / 1e6:.2f} M atom-steps per CPU-second) -> {total}")
        for point, c in costs.items():
            hours = "" if c["cpu_hours_per_discharge"] is None else \
                f" = {c['todo'] * c['cpu_hours_per_discharge']:,.1f} CPU-hours"
            if c["measured_over"]:
                lines.append(f"  {point}: {c['todo']} to run x {c['atom_steps_per_discharge'] / 1e9:.2f} G atom-steps "
                             f"(measured over {c['measured_over']}){hours}")
            else:
                each = "no estimate" if c["cpu_hours_per_discharge"] is None else \
                    f"{c['cpu_hours_per_discharge']:g} CPU-hours (the sweep file's estimate)"
                lines.append(f"  {point}: {c['todo']} to run x {each}{hours}")
    if plan["wall_hours"]:
        walls = ", ".join(f"{h:,.0f} h ({h / 24:.1f} days) on {c} slots" for c, h in plan["wall_hours"].items())
        lines.append(f"wall time (each slot runs one replica at a time, the longest first): {walls}")
    if "jobs" in ex:
        lines.append(f"executor: dask on Slurm: {ex['jobs']} jobs, {ex['slots']} slots; ended jobs replaced up to "
                     f"{ex['resubmit']} times; each job's script:")
        lines += ["    " + line for line in ex["job_script"].strip().splitlines() if line.strip()]
    else:
        lines.append(f"executor: {ex['kind']}" + (f", {ex['slots']} slots" if ex["slots"] else ""))
    return "\n".join(lines)


def _write_index(out, tasks, results):
    names = sorted({k for t in tasks for k in t["params"]})
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["point", "replica", *names, "state", "discharges", "target", "cpu_s", "worker", "slurm_job", "dir"])
    for t in tasks:
        r = results[(t["point"], t["replica"])]
        w.writerow([t["point"], t["replica"], *[t["params"].get(n, "") for n in names], r["state"],
                    r["discharges"], t["target"], "" if r.get("cpu_s") is None else f"{r['cpu_s']:.1f}",
                    f"{r['host']}:{r['pid']}" if r.get("pid") else "", r.get("slurm_job") or "",
                    str(replica_dir("", t))])
    atomic_write(Path(out) / "index.csv", buf.getvalue())


def select_points(tasks, names):
    """The tasks of the points named in ``names`` (a point's directory name, ``p003_paper_sphere``, or
    its name without the ``pNNN_`` prefix); all tasks when ``names`` is None.

    Raises
    ------
    InputError
        A name that is no point of the sweep (the message lists the points).
    """
    if names is None:
        return tasks
    points = list(dict.fromkeys(t["point"] for t in tasks))
    short = {p.split("_", 1)[1]: p for p in points}
    chosen = set()
    for name in names:
        point = name if name in points else short.get(name)
        if point is None:
            raise InputError(f"--points {name}: no such point in this sweep (its points: {', '.join(points)})")
        chosen.add(point)
    return [t for t in tasks if t["point"] in chosen]


def run_sweep(sweep, out, *, executor=None, workers=None, scheduler=None, progress=True, wall_time_s=None,
              points=None):
    """Run (or continue) a sweep into ``out``; returns the index as a list of per-replica dicts.

    ``executor``, ``workers``, ``scheduler`` left None take the sweep file's ``[executor]`` values
    (:func:`executor_options`).

    Replicas already complete are not submitted; the others go replica by replica across the
    points (every point's r0, then every point's r1, ...), so a sweep stopped early has every
    point at a similar count. Each finished replica updates ``index.csv`` at once; at the end each
    point's replicas are merged (:func:`merge_points`). With ``wall_time_s`` every replica stops,
    checkpointed, that long after the call (continue with the same command). ``points`` (names, as
    :func:`select_points` takes them) runs only those points' replicas: the others stay as they are,
    so a sweep's costly points can be given the cores first.
    """
    from hopperlab.progress import format_duration, progress as progress_bar

    deadline = None if wall_time_s is None else time.time() + wall_time_s

    tasks = expand_sweep(sweep)
    chosen = {(t["point"], t["replica"]) for t in select_points(tasks, points)}
    out = Path(out)
    check_dir_writable(out)
    opts = executor_options(sweep, executor, workers, scheduler)  # refused before anything is written
    out.mkdir(parents=True, exist_ok=True)
    plan = out / "sweep.json"
    plan_data = {"file": sweep.get("file"), "release_height_d": sweep["release_height_d"], "tasks": tasks}
    old = _check_same_sweep(out, tasks)
    _check_resumable(out, tasks)
    if old is None or _canonical(old) != _canonical(tasks):  # new, or only the discharge targets changed
        atomic_write_json(plan, plan_data)
    results = {}
    todo = []
    for t in tasks:
        results[(t["point"], t["replica"])] = r = _from_disk(out, t)
        if r["state"] != "complete" and (t["point"], t["replica"]) in chosen:
            todo.append(t)
    _write_index(out, tasks, results)
    if todo:
        from concurrent.futures import FIRST_COMPLETED, wait

        slurm = (sweep.get("executor") or {}).get("slurm")
        stop_file = out / STOP_FILE.format(host=socket.gethostname(), pid=os.getpid())
        stop_file.unlink(missing_ok=True)  # left by a killed command whose pid this one has now
        parent_pid = os.getpid() if opts["executor"] == "local" else None
        stopped_by = None
        with StopOnSigterm(), \
                _open_engine(opts["executor"], opts["workers"], opts["scheduler"], slurm, replicas=len(todo)) as (ex, keeper):
            todo.sort(key=lambda t: (t["replica"], t["point"]))
            futures = {ex.submit(run_replica, t, str(out), deadline, str(stop_file), parent_pid): t for t in todo}
            # Progress in discharges, not replicas: a study's replica runs for hours, and a bar of
            # replicas said "0/4, ETA ?" all session. Running replicas' tables are read as they grow.
            chosen_tasks = [t for t in tasks if (t["point"], t["replica"]) in chosen]
            shown = {(t["point"], t["replica"]): min(results[(t["point"], t["replica"])]["discharges"], t["target"])
                     for t in chosen_tasks}
            bar = progress_bar(sum(t["target"] for t in chosen_tasks), initial=sum(shown.values()), desc="sweep",
                               unit="discharge", enabled=progress, dynamic_ncols=True)
            replicas_done = len(chosen) - len(todo)
            cost_s, slots = _prices(sweep, out, opts, points) if progress else ({}, None)

            def left_s():
                return priced_left_s({k: chosen_targets[k] - n for k, n in shown.items()}, cost_s, slots)

            def postfix():
                kw = {"replicas": f"{replicas_done}/{len(chosen)}"}
                if priced:  # priced from the start: not a 0:00 at the end only
                    kw["left"] = f"{format_duration(left_s())} (priced as --dry-run)"
                if deadline is not None:
                    kw["stops"] = time.strftime("%H:%M" if deadline - time.time() < 86400 else "%Y-%m-%d %H:%M",
                                                time.localtime(deadline)) + " (--wall-time)"
                bar.set_postfix(**kw)

            chosen_targets = {(t["point"], t["replica"]): t["target"] for t in chosen_tasks}
            priced = left_s() is not None
            postfix()
            tables, polled = {}, time.monotonic()
            pending = set(futures)

            def show(t, n):
                key = (t["point"], t["replica"])
                n = min(n, t["target"])
                if n > shown[key]:  # never backwards (a table caught mid-write reads short)
                    step, shown[key] = n - shown[key], n
                    postfix()  # the time left falls with each discharge, not only when a replica ends
                    bar.update(step)

            def say(message):
                bar.write(message)

            def collect(fut):
                nonlocal replicas_done
                t = futures[fut]
                try:
                    r = fut.result()
                except Exception as exc:
                    if not _lost_worker(exc):
                        raise
                    r = _from_disk(out, t)
                    say(f"hopperlab: replica {t['point']}/r{t['replica']} lost its worker too often "
                        f"({type(exc).__name__}); left {r['state']}")
                results[(r["point"], r["replica"])] = r
                _write_index(out, tasks, results)
                show(t, r["discharges"])
                replicas_done += r["state"] == "complete"
                postfix()

            try:
                with _stop_signals() as signalled:
                    while pending:
                        # Ctrl-C or SIGTERM, recorded by a handler and read here once a round (an exception
                        # raised wherever the main thread happened to be could be lost, or leave a replica
                        # collected halfway): ask the replicas to stop, then go on collecting them. Leaving
                        # at once would leave the engine waiting for replicas that run on for hours, unseen.
                        if signalled and stopped_by is None:
                            stopped_by = _stopped_by(signalled[0])
                            pending = _stop_replicas(stop_file, pending, futures, results, out,
                                                     cancel_queued=opts["executor"] == "local")
                            say(f"hopperlab: stopping the sweep: waiting for {len(pending)} replica(s); a running "
                                "one checkpoints at its next check (one still settling its bed stops there, with "
                                "nothing to keep)")
                        # Never wait longer than a poll of the tables: a replica's discharges show as they end.
                        done = wait(pending, timeout=min(1.0, _POLL_TABLES_S), return_when=FIRST_COMPLETED).done
                        for fut in done:
                            pending.discard(fut)
                            try:
                                collect(fut)
                            except Exception as exc:  # a replica refused (say a damaged checkpoint)
                                # Stop the others as Ctrl-C does, then raise it: raising at once left the
                                # engine's exit waiting for every running replica, for hours, unseen.
                                t = futures[fut]
                                results[(t["point"], t["replica"])] = _from_disk(out, t)
                                if stopped_by is None:
                                    stopped_by = exc
                                    pending = _stop_replicas(stop_file, pending, futures, results, out,
                                                             cancel_queued=opts["executor"] == "local")
                                    say(f"hopperlab: replica {t['point']}/r{t['replica']} failed; stopping the "
                                        f"sweep: waiting for {len(pending)} replica(s) to checkpoint")
                        if progress and time.monotonic() - polled >= _POLL_TABLES_S:
                            polled = time.monotonic()
                            for fut in pending:
                                show(futures[fut], _discharges_on_disk(out, futures[fut], tables))
                        if (stopped_by is None and pending and keeper is not None
                                and not keeper(len(pending), say)):
                            for fut in pending:
                                fut.cancel()
                                t = futures[fut]
                                results[(t["point"], t["replica"])] = _from_disk(out, t)
                            _write_index(out, tasks, results)
                            break
                    if signalled and stopped_by is None:  # during the last round: every replica had ended
                        stopped_by = _stopped_by(signalled[0])
            finally:
                bar.close()
                if stopped_by is not None:
                    _write_index(out, tasks, results)
                    stop_file.unlink(missing_ok=True)
        if stopped_by is not None:
            merge_points(out, tasks, structures=False)  # a stopped sweep stops now; the pooling can wait
            raise stopped_by
    merge_points(out, tasks, progress=progress)
    return [dict(t, **{k: v for k, v in results[(t["point"], t["replica"])].items() if k != "point"})
            for t in tasks]


#: How often a sweep's progress re-reads the tables of the replicas still running [s].
_POLL_TABLES_S = 10.0


def _discharges_on_disk(out, task, cache):
    """Counted discharges of a replica's table so far (read again only when the table changed)."""
    table = replica_dir(out, task) / "discharges.csv"
    try:
        st = table.stat()
    except FileNotFoundError:
        return 0
    # With the size: a row caught half-written and finished within one tick of the file clock keeps its mtime.
    stamp = (st.st_mtime_ns, st.st_size)
    key = (task["point"], task["replica"])
    if cache.get(key, (None,))[0] != stamp:
        cache[key] = (stamp, replica_state(table.parent, task["target"])[1])
    return cache[key][1]


def _stop_replicas(stop_file, pending, futures, results, out, cancel_queued):
    """Ask every replica of this sweep to stop; returns the futures to wait for.

    Running replicas see ``stop_file`` at their next check, checkpoint, and return partial; queued
    ones that start return at once. With ``cancel_queued`` (a process pool, whose ``cancel()``
    succeeds only for work not started) the queued ones are cancelled and recorded as their
    directories say. A dask future's ``cancel()`` also succeeds for a running task without
    stopping its thread, so there every future is waited for, and the file stays until then.
    """
    atomic_write(stop_file, "stop\n")
    if not cancel_queued:
        return set(pending)
    running = set()
    for fut in pending:
        if fut.cancel():
            t = futures[fut]
            results[(t["point"], t["replica"])] = _from_disk(out, t)
        else:
            running.add(fut)
    return running


def _from_disk(out, task):
    """The index entry of a replica as its directory says (no worker known)."""
    state, n = replica_state(replica_dir(out, task), task["target"])
    return {"point": task["point"], "replica": task["replica"], "state": state, "discharges": n,
            "cpu_s": _cpu(replica_dir(out, task))}


def _check_same_sweep(out, tasks):
    """The tasks ``out/sweep.json`` holds (None when there is none); refuses a directory that holds
    another sweep: one whose tasks differ in anything but their discharge targets and the replicas
    added to its points (every replica it had is still there, unchanged but for its target)."""
    plan = Path(out) / "sweep.json"
    if not plan.exists():
        return None
    try:
        old = json.loads(plan.read_text()).get("tasks")
        if not isinstance(old, list) or not all(isinstance(t, dict) for t in old):
            raise ValueError
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        raise InputError(f"{plan}: not a sweep plan (unreadable, or not the tasks of one); use another --out") from None
    before, now = _physics(old), _physics(tasks)
    if any(now.get(key) != physics for key, physics in before.items()) or \
            {point for point, _ in before} != {point for point, _ in now}:
        raise InputError(f"{out}: holds a different sweep (sweep.json differs); use another --out")
    return old


def _check_resumable(out, tasks):
    """Refuses a raised target at complete replicas that have no checkpoint to resume from.

    Without one (``keep.py`` keeps only the unfinished replicas' checkpoints, so a sweep restored
    on another machine has none for its complete ones) the replica could only start again from
    nothing: its discharges set aside and run again (the same, for the same seed), twice the
    cost of what the raise asks. More replicas at the point ask only for the new discharges.
    """
    stuck = []
    for t in tasks:
        run_dir = replica_dir(out, t)
        info = read_done(run_dir)
        if info is not None and info["discharges"] < t["target"] and \
                not (run_dir / "checkpoint" / "state.json").exists():
            stuck.append((t, info["discharges"]))
    if stuck:
        (t, done), more = stuck[0], len(stuck) > 1
        raise InputError(
            f"{out}: {len(stuck)} complete replica(s) ({t['point']}/r{t['replica']}{', ...' if more else ''}) "
            f"have no checkpoint to resume for their raised target ({done} -> {t['target']}): they would run "
            "again from their start; give their points more replicas instead ([[points]] replicas = N)")


def _canonical(tasks):
    return json.dumps(json.loads(json.dumps(tasks)), sort_keys=True)


def _physics(tasks):
    """``{(point, replica): the task without its discharge target}`` (a target may change between
    runs of one sweep), each as canonical JSON."""
    stripped = json.loads(json.dumps(tasks or []))
    for t in stripped:
        t.pop("target", None)
        t.get("config", {}).get("protocol", {}).pop("discharges", None)
    return {(t.get("point"), t.get("replica")): _canonical(t) for t in stripped}


def _cpu(run_dir):
    info = read_done(run_dir)
    return None if info is None else info["cpu_s"]


def merge_points(out, tasks, structures=True, progress=False):
    """Merge each point whose replicas are all complete into ``points/<point>/merged``; with
    ``structures``, pool the clog structure of each merged point whose replicas took snapshots
    into ``merged/analysis`` (again only when its clog count changed: a raised target), with a
    progress line per point if ``progress`` (a few seconds a point at 1500 grains)."""
    from hopperlab.analysis.merge import merge_runs
    from hopperlab.progress import progress as progress_bar

    out = Path(out)
    merged, to_pool = [], []
    for point, group in itertools.groupby(tasks, key=lambda t: t["point"]):
        group = list(group)
        dirs = [replica_dir(out, t) for t in group]
        if all(replica_state(d, t["target"])[0] == "complete" for d, t in zip(dirs, group)):
            run = merge_runs(dirs, out / "points" / point / "merged")
            merged.append(point)
            if structures and all(t["config"]["protocol"]["snapshots"] for t in group):
                to_pool.append((run, point))
    with progress_bar(len(to_pool), desc="clog structures", unit="point", enabled=progress and bool(to_pool)) as bar:
        for run, point in to_pool:
            _pool_structure(run, point)
            bar.update()
    return merged


def _pool_structure(run, point):
    """The pooled clog structure of a merged point, unless its ``analysis/`` already holds as many
    clogs as the merged table has (a snapshot per counted clog); a point with no clog is said."""
    from hopperlab.analysis.clog_structure import analyze_clog_structure
    from hopperlab.rundir.structure import has_structure, read_structure

    clogs = _counted_clogs(run.discharges)
    if has_structure(run.path):
        try:
            if read_structure(run.path)["n_clogs"] == clogs:
                return
        except InputError:
            pass  # unreadable: written again below
    try:
        analyze_clog_structure(run.path)
    except InputError as exc:
        print(f"hopperlab: warning: point {point}: no clog structure ({exc})", file=sys.stderr)
