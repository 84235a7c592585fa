"""Merge replica runs of one configuration into one run directory for the analysis.

A sweep splits a point's discharge target over independent replicas (seeds); the statistics
want them as one sample. Discharges are independent (the paper's Poisson picture; in the twin,
a replica's successive discharges show no lag-1 correlation, docs/decisions/0037), so the
merged table is the concatenation, renumbered, with the replica each row came from. Twin runs
are one sample only when their configurations agree in everything but the keys replicas may
differ in (:data:`hopperlab.sim.config.REPLICA_KEYS`) and no seed is given twice: a replica
merged with itself, or with a run of other contacts, would read as a narrower interval.
"""

from pathlib import Path

import pandas as pd

from hopperlab.errors import InputError
from hopperlab.rundir.discharges import DISCHARGE_COLUMNS, load_run, write_discharges
from hopperlab.rundir.meta import write_run_json

__all__ = ["merge_runs", "check_one_sample"]


def _dotted(cfg):
    """A config's ``{"section.key": value}`` (its tables are one level deep)."""
    return {f"{section}.{k}": v for section, values in cfg.items() for k, v in values.items()}


def check_one_sample(runs):
    """Refuse runs that are not one sample: their geometries differ or, for twin runs (``run.json``
    echoes a ``config``), their configs differ in more than the replica keys, or a seed is given
    twice; a twin run is never merged with a bench run.

    Raises
    ------
    InputError
        One line naming the run and what differs.
    """
    from hopperlab.sim.config import sampled_config

    if not runs:
        raise InputError("merge needs at least one run")
    geo0 = runs[0].geometry
    for r in runs[1:]:
        if r.geometry != geo0:
            raise InputError(f"{r.path}: geometry differs from {runs[0].path}; replicas must share it")
    configs = [r.meta.get("config") for r in runs]
    if all(c is None for c in configs):
        return
    first = runs[0]
    for r, c in zip(runs, configs):
        if not isinstance(c, dict):
            raise InputError(f"{r.path}: not a twin run like {first.path}; only replicas of one configuration merge")
    base = _dotted(sampled_config(configs[0]))
    for r, c in zip(runs[1:], configs[1:]):
        mine = _dotted(sampled_config(c))
        differ = sorted(k for k in base.keys() | mine.keys() if base.get(k) != mine.get(k))
        if differ:
            k = differ[0]
            raise InputError(f"{r.path}: config {k} = {mine.get(k)!r}, {first.path} has {base.get(k)!r}; "
                             "replicas must differ only in their seed, discharges, limits and snapshots")
    seen = {}
    for r, c in zip(runs, configs):
        seed = c.get("protocol", {}).get("seed")
        if seed in seen:
            raise InputError(f"{r.path}: seed {seed} again (also {seen[seed].path}): the same discharges would count twice")
        seen[seed] = r


def merge_runs(run_dirs, out_dir):
    """Concatenate the discharge tables of ``run_dirs`` (one sample: :func:`check_one_sample`) into ``out_dir``.

    The merged ``run.json`` is the first replica's, with ``merged_from`` listing the sources.
    Columns: the DESIGN columns, ``excluded``, ``note`` when present, and ``replica`` (source
    position) and ``replica_index`` (the row's index in its replica).

    Returns
    -------
    Run
        The merged run, reloaded from disk.
    """
    runs = [load_run(p) for p in run_dirs]
    check_one_sample(runs)
    tables = []
    for i, r in enumerate(runs):
        t = r.discharges.copy()
        t["replica"] = i
        t["replica_index"] = t["index"]
        tables.append(t)
    table = pd.concat(tables, ignore_index=True)
    table["index"] = range(len(table))
    extra = [c for c in ("excluded", "note", "replica", "replica_index") if c in table]
    table = table[DISCHARGE_COLUMNS + extra]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    meta = dict(runs[0].meta)
    meta["merged_from"] = [str(r.path) for r in runs]
    write_discharges(out, table)
    write_run_json(out, meta)
    return load_run(out)
