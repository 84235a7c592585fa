"""A twin run's reduced clog structure: ``RUN/analysis/``, small enough to keep instead of the snapshots.

:func:`hopperlab.analysis.clog_structure.analyze_clog_structure` reduces a run's clog snapshots
(:mod:`hopperlab.rundir.snapshots`), or a sweep point's replicas pooled, to three files. A study kept
in git and a shipped scan keep these, not the raw snapshots (~0.3 MB a clog at 1500 grains), and
they hold what pooling needs: every clog's row and cross-section, and the weights of the averages.
Lengths in grain diameters d, forces in m g.

``clogs.csv`` -- one row per clog (:data:`CLOG_COLUMNS`; ``replica`` first when pooled): ``index``
(the discharge it ends), ``h_clog_d``, ``arch_grains``, ``relative`` (above/below/none),
``touches_obstacle``, ``obstacle_contacts``, ``obstacle_load``.

``density_rz.npz``:

=====================  ===============  ==========================================================
key                    shape            meaning
=====================  ===============  ==========================================================
r_edges, z_edges       (R+1,), (Z+1,)   bins of the φ(r, z) map [d]
phi                    (R, Z)           packing fraction of the clogged states, mean over clogs
n_clogs                ()               clogs averaged (the weight of ``phi`` when pooled)
geometry               ()               JSON text of the run's geometry
wall_t_d, wall_p       (T,), (T,)       the wall-layer profile P(t/d), bin centres and density
wall_n                 ()               grain samples binned in it (the weight of ``wall_p``)
bin_d, z_max_d         ()               the map's bin and top [d]
example_<k>            (G,)             the median-h_clog clog's grains with |y| < d/2, k in
                                        :data:`SECTION_KEYS`
sections_row           (S,)             every clog's section, concatenated: its row in clogs.csv
sections_<k>           (S,)             and the grain's k (:data:`SECTION_KEYS`)
=====================  ===============  ==========================================================

``clog_structure.json`` -- the summary (``params``: run, bin_d, z_max_d, excluded_indices; the
means and shares; the wall-layer peaks; ``figures``) and ``sha256``, the digests of the other two
(kept in git for months, a changed byte in a table of numbers would otherwise read as a number).
It is written last and removed first, so its presence says the other two are whole.
"""

import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd

from hopperlab.errors import InputError
from hopperlab.fileio import atomic_write, atomic_write_json

__all__ = ["CLOG_COLUMNS", "SECTION_KEYS", "STRUCTURE_FILES", "has_structure", "write_structure_files",
           "read_structure"]

#: Columns of ``clogs.csv`` (:func:`hopperlab.analysis.clog_structure.clog_location`'s keys).
CLOG_COLUMNS = ["index", "h_clog_d", "arch_grains", "relative", "touches_obstacle", "obstacle_contacts",
                "obstacle_load"]
#: What a clog's cross-section holds per grain: centre in the plane y = 0 [d], radius [d], touching the obstacle.
SECTION_KEYS = ("x_d", "z_d", "radius_d", "on_obstacle")
#: The files in ``RUN/analysis/``, the summary (the completion mark) first.
STRUCTURE_FILES = ("clog_structure.json", "clogs.csv", "density_rz.npz")


def has_structure(run_dir):
    """Whether ``RUN/analysis/`` holds a whole reduced structure (its summary is written last)."""
    return (Path(run_dir) / "analysis" / STRUCTURE_FILES[0]).exists()


def write_structure_files(out_dir, structure, example, summary):
    """Write the three files into ``out_dir`` (a run's ``analysis/``), each atomically, the summary last.

    ``structure`` has the keys of :func:`read_structure` but ``summary`` and ``example``;
    ``example`` is the example clog's section (:data:`SECTION_KEYS`).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / STRUCTURE_FILES[0]).unlink(missing_ok=True)  # the files below are not whole until it is back
    st = structure
    buf = io.BytesIO()
    np.savez_compressed(buf, r_edges=st["r_edges"], z_edges=st["z_edges"], phi=st["phi"],
                        geometry=np.array(json.dumps(st["geometry"])), n_clogs=st["n_clogs"],
                        wall_t_d=st["wall_t_d"], wall_p=st["wall_p"], wall_n=st["wall_n"], bin_d=st["bin_d"],
                        z_max_d=st["z_max_d"], **{f"example_{k}": example[k] for k in SECTION_KEYS},
                        **{f"sections_{k}": v for k, v in st["sections"].items()})
    files = {"density_rz.npz": buf.getvalue(), "clogs.csv": st["clogs"].to_csv(index=False).encode()}
    for name, data in files.items():
        atomic_write(out_dir / name, data)
    atomic_write_json(out_dir / STRUCTURE_FILES[0],
                      {**summary, "sha256": {name: hashlib.sha256(data).hexdigest() for name, data in files.items()}})


def _check_clogs(clogs, path):
    """Every column there, and every value one a clog can have (h_clog_d is NaN when no grain stood
    over the outlet; nothing else may be missing)."""
    missing = [c for c in CLOG_COLUMNS if c not in clogs]
    if missing:
        raise InputError(f"{path}: lacks the column(s) {', '.join(missing)}")
    numbers = clogs[["index", "arch_grains", "obstacle_contacts", "obstacle_load"]]
    if not all(pd.api.types.is_numeric_dtype(numbers[c]) for c in numbers) or not np.isfinite(
            numbers.to_numpy(float)).all():
        raise InputError(f"{path}: a count or load that is not a finite number")
    if not pd.api.types.is_numeric_dtype(clogs["h_clog_d"]):
        raise InputError(f"{path}: h_clog_d holds something other than numbers")
    if not clogs["relative"].isin(["above", "below", "none"]).all() or clogs["touches_obstacle"].dtype != bool:
        raise InputError(f"{path}: 'relative' must be above/below/none and 'touches_obstacle' True/False")


def read_structure(run_dir):
    """The reduced clog structure of a run, from ``RUN/analysis/``.

    Returns
    -------
    dict
        ``run``, ``geometry``, ``summary``, ``clogs`` (DataFrame), ``excluded``, ``n_clogs``,
        ``r_edges``, ``z_edges``, ``phi``, ``wall_t_d``, ``wall_p``, ``wall_n``, ``bin_d``,
        ``z_max_d``, ``example`` (dict of :data:`SECTION_KEYS`) and ``sections`` (dict: ``row``
        and :data:`SECTION_KEYS`; None in a structure written before they were kept, which can be
        shown but not pooled).

    Raises
    ------
    InputError
        The run has no reduced structure, or it is unreadable.
    """
    an = Path(run_dir) / "analysis"
    need = [an / name for name in STRUCTURE_FILES]
    missing = [p.name for p in need if not p.exists()]
    if missing:
        raise InputError(f"{run_dir}: no reduced clog structure ({', '.join(missing)} missing in analysis/; "
                         "run `hopperlab sim analyze` on it)")
    try:
        summary = json.loads(need[0].read_text(encoding="utf-8"))
        for name, digest in summary.get("sha256", {}).items():
            if hashlib.sha256((an / name).read_bytes()).hexdigest() != digest:
                raise ValueError(f"{name} is not the file the summary was written with")
        text = need[1].read_text(encoding="utf-8")
        if not text.endswith("\n"):  # the writer ends every row; a cut file would read as a shorter number
            raise ValueError(f"{need[1].name} is cut short")
        clogs = pd.read_csv(io.StringIO(text))
        with np.load(need[2], allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        params = summary["params"]
        structure = {
            "run": str(run_dir), "geometry": json.loads(str(arrays["geometry"])), "summary": summary,
            "clogs": clogs, "excluded": list(params.get("excluded_indices", [])),
            "n_clogs": int(arrays["n_clogs"]), "r_edges": arrays["r_edges"], "z_edges": arrays["z_edges"],
            "phi": arrays["phi"], "wall_t_d": arrays["wall_t_d"], "wall_p": arrays["wall_p"],
            "wall_n": int(arrays["wall_n"]) if "wall_n" in arrays else None,
            "bin_d": float(params["bin_d"]), "z_max_d": float(params["z_max_d"]),
            "example": {k[len("example_"):]: v for k, v in arrays.items() if k.startswith("example_")},
            "sections": ({k[len("sections_"):]: v for k, v in arrays.items() if k.startswith("sections_")}
                         if "sections_row" in arrays else None)}
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(f"{an}: unreadable reduced structure ({exc})") from None
    _check_clogs(clogs, need[1])
    if structure["sections"] is not None:
        if structure["wall_n"] is None or set(structure["sections"]) != {"row", *SECTION_KEYS}:
            raise InputError(f"{need[2]}: unreadable reduced structure (wall_n or a section array missing)")
        if len(clogs) != structure["n_clogs"]:
            raise InputError(f"{an}: clogs.csv has {len(clogs)} clogs, density_rz.npz {structure['n_clogs']}")
    return structure
