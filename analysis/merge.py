"""Merge replica runs of one configuration into one run directory for the analysis.

A sweep splits a point's discharge target over independent replicas (seeds); the statistics
want them as one sample. Discharges are independent (the paper's Poisson picture), so the
merged table is the concatenation, renumbered, with the replica each row came from.
"""

from pathlib import Path

import pandas as pd

from hopperlab.errors import InputError
from hopperlab.rundir.discharges import DISCHARGE_COLUMNS, load_run, write_discharges
from hopperlab.rundir.meta import write_run_json

__all__ = ["merge_runs"]


def merge_runs(run_dirs, out_dir):
    """Concatenate the discharge tables of ``run_dirs`` (same geometry) into ``out_dir``.

    The merged ``run.json`` is the first replica's, with ``merged_from`` listing the sources.
    Columns: the DESIGN columns, ``excluded``, ``note`` when present, and ``replica`` (source
    position) and ``replica_index`` (the row's index in its replica).

    Returns
    -------
    Run
        The merged run, reloaded from disk.
    """
    runs = [load_run(p) for p in run_dirs]
    if not runs:
        raise InputError("merge needs at least one run")
    geo0 = runs[0].geometry
    for r in runs[1:]:
        if r.geometry != geo0:
            raise InputError(f"{r.path}: geometry differs from {runs[0].path}; replicas must share it")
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
