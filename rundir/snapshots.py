"""Clog snapshots: one compressed ``.npz`` file per clog, a plain documented format.

The twin writes ``RUN/snapshots/clog_<index:05d>.npz`` when discharge ``index`` ends in a clog
(``numpy.savez_compressed``; read with ``numpy.load`` or :func:`read_snapshot`). Reduced units:
lengths in grain diameters d, velocities in sqrt(g d), forces in m g (m: mass of a grain of
diameter d). Coordinates: outlet disc of diameter ``outlet_d`` in the plane z = 0, hopper axis = z.

==================  ===========  ==============================================================
key                 shape        meaning
==================  ===========  ==============================================================
format              ()           ``"hopperlab-clog-snapshot"``
version             ()           1
index               ()           discharge index (row of ``discharges.csv``) that this clog ends
time_tau            ()           simulated time of the clog [sqrt(d/g)]
geometry            ()           JSON text: ``outlet_d``, ``cylinder_radius_d``, ``cone_half_angle_deg``,
                                 ``obstacle``, ``obstacle_diameter_d``, ``obstacle_height_d``
id                  (N,)         grain ids (stable over the run)
x                   (N, 3)       grain centres [d]
radius              (N,)         grain radii [d]
v                   (N, 3)       grain velocities [sqrt(g d)]
pair_id             (P, 2)       ids of the two grains of each grain–grain contact
pair_fn             (P, 3)       normal contact force on the first grain [m g]
pair_ft             (P, 3)       tangential contact force on the first grain [m g]
wall_id             (W,)         id of each grain touching a wall or the obstacle
wall_part           (W,)         which: 0 cone, 1 cylinder, 2 obstacle
wall_f              (W, 3)       force of that wall on the grain [m g]
==================  ===========  ==============================================================
"""

import io
import json
import zipfile
from pathlib import Path

import numpy as np

from hopperlab.errors import InputError
from hopperlab.fileio import atomic_write

__all__ = ["SNAPSHOT_FORMAT", "WALL_PARTS", "snapshot_path", "write_snapshot", "read_snapshot", "list_snapshots"]

SNAPSHOT_FORMAT = "hopperlab-clog-snapshot"
WALL_PARTS = ("cone", "cylinder", "obstacle")
_ARRAYS = {"id": 1, "x": 2, "radius": 1, "v": 2, "pair_id": 2, "pair_fn": 2, "pair_ft": 2,
           "wall_id": 1, "wall_part": 1, "wall_f": 2}


def snapshot_path(run_dir, index):
    """``RUN/snapshots/clog_<index:05d>.npz``."""
    return Path(run_dir) / "snapshots" / f"clog_{int(index):05d}.npz"


def write_snapshot(path, *, index, time_tau, geometry, **arrays):
    """Write one snapshot atomically (temp file + fsync + rename; no half-written ``.npz`` ever appears)."""
    missing = [k for k in _ARRAYS if k not in arrays]
    if missing:
        raise ValueError(f"snapshot lacks {missing}")
    buf = io.BytesIO()
    np.savez_compressed(buf, format=np.array(SNAPSHOT_FORMAT), version=np.array(1), index=np.array(int(index)),
                        time_tau=np.array(float(time_tau)), geometry=np.array(json.dumps(geometry)),
                        **{k: np.asarray(arrays[k]) for k in _ARRAYS})
    atomic_write(path, buf.getvalue())


def read_snapshot(path):
    """Read a snapshot into a dict of arrays (``geometry`` parsed to a dict).

    Raises
    ------
    InputError
        If the file is missing, not an ``.npz`` of this format, or lacks a key.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such snapshot file")
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as data:  # our handle: closed on a bad file too
            out = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # a torn or foreign file
        raise InputError(f"{path}: not a readable .npz snapshot ({exc})") from None
    if str(out.get("format", "")) != SNAPSHOT_FORMAT:
        raise InputError(f"{path}: not a {SNAPSHOT_FORMAT} file")
    for key, ndim in _ARRAYS.items():
        if key not in out:
            raise InputError(f"{path}: missing array {key!r}")
        if out[key].ndim != ndim:
            raise InputError(f"{path}: array {key!r} has {out[key].ndim} dimensions, expected {ndim}")
    out["geometry"] = json.loads(str(out["geometry"]))
    out["index"] = int(out["index"])
    out["time_tau"] = float(out["time_tau"])
    return out


def list_snapshots(run_dir):
    """Sorted snapshot files of a run directory (empty list if none)."""
    return sorted((Path(run_dir) / "snapshots").glob("clog_*.npz"))
