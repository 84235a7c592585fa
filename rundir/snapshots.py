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

from hopperlab.analysis.geometry import GEOMETRY_KEYS, Geometry
from hopperlab.errors import InputError
from hopperlab.fileio import atomic_write
from hopperlab.sim.config import check_geometry_maxima

__all__ = ["SNAPSHOT_FORMAT", "WALL_PARTS", "snapshot_path", "write_snapshot", "read_snapshot", "list_snapshots"]

SNAPSHOT_FORMAT = "hopperlab-clog-snapshot"
WALL_PARTS = ("cone", "cylinder", "obstacle")
# Each array's shape: its row count (N grains, P contacts, W wall contacts) and its columns (None: a vector).
_ARRAYS = {"id": ("N", None), "x": ("N", 3), "radius": ("N", None), "v": ("N", 3),
           "pair_id": ("P", 2), "pair_fn": ("P", 3), "pair_ft": ("P", 3),
           "wall_id": ("W", None), "wall_part": ("W", None), "wall_f": ("W", 3)}
_IDS = ("id", "pair_id", "wall_id", "wall_part")  # integers; every other array holds finite numbers
_ROWS = {"N": "grain", "P": "grain-grain contact", "W": "wall contact"}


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
    """Read a snapshot into a dict of arrays (``geometry`` parsed to a dict), every value checked.

    The analyses trust what this returns: each array of the table above is there with its shape
    (one row per grain, contact or wall contact, the same count in the arrays of a kind), ids and
    ``wall_part`` integers, every other array finite, radii > 0, at least one grain, grain ids
    unique and every contact's ids among them, ``wall_part`` an index of :data:`WALL_PARTS`; the
    geometry a JSON object checked by :class:`~hopperlab.analysis.geometry.Geometry` (with the
    cylinder and the obstacle the twin always records) and within the twin's limits
    (:func:`~hopperlab.sim.config.check_geometry_maxima`); every grain centre inside the twin's box
    (:func:`_check_in_box`). A snapshot without grains is refused:
    the twin writes every grain at a clog, so it is a damaged file, not an empty clog.

    Parameters
    ----------
    path : str or Path
        A ``clog_<index>.npz`` file.

    Returns
    -------
    dict
        The arrays by key; ``index`` and ``version`` ints, ``time_tau`` a float, ``geometry`` the
        recorded dict with every key of :data:`~hopperlab.analysis.geometry.GEOMETRY_KEYS` holding
        its checked value (a default where the snapshot has none, None where it does not apply).

    Raises
    ------
    InputError
        One line naming the file: missing, not an ``.npz`` of this format, or a key missing or
        holding what no clog can (a wrong shape, a non-finite number, no grains, a geometry that
        is not JSON or not a hopper).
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
    _check_arrays(out, path)
    out["version"] = _scalar(out, "version", path, "an integer", int)
    if out["version"] != 1:
        raise InputError(f"{path}: snapshot version {out['version']}; this hopperlab reads version 1")
    out["index"] = _scalar(out, "index", path, "an integer", int)
    if out["index"] < 0:
        raise InputError(f"{path}: index must be >= 0, got {out['index']}")
    out["time_tau"] = _scalar(out, "time_tau", path, "a finite number", float)
    out["geometry"] = _geometry(_scalar(out, "geometry", path, "JSON text", str), path)
    _check_in_box(out, path)
    return out


def _check_in_box(out, path):
    """Every grain centre inside the twin's box: ``|x|, |y| <= R + BOX_MARGIN_D``, ``z >= Z_BOTTOM``
    and below the longest length a geometry may have (``MAX_LENGTH_D``). The box's walls are fixed
    (LAMMPS loses a grain that crosses them), so a centre outside is a damaged file; read as a clog,
    its grains would fall outside every bin, and every arch height would come out null."""
    from hopperlab.analysis.geometry import MAX_LENGTH_D
    from hopperlab.sim.deck import BOX_MARGIN_D, Z_BOTTOM

    half = out["geometry"]["cylinder_radius_d"] + BOX_MARGIN_D
    x = out["x"]
    outside = (np.abs(x[:, 0]) > half) | (np.abs(x[:, 1]) > half) | (x[:, 2] < Z_BOTTOM) | (x[:, 2] > MAX_LENGTH_D)
    if outside.any():
        row = int(np.argmax(outside))
        raise InputError(f"{path}: array 'x' puts grain {int(out['id'][row])} at {x[row].tolist()!r} d, outside "
                         f"the twin's box (|x|, |y| <= {half:g} d, {Z_BOTTOM:g} d <= z <= {MAX_LENGTH_D:g} d)")


def _scalar(out, key, path, what, kind):
    """The 0-d value ``out[key]`` as ``kind`` (int, float or str), or one line naming ``path``."""
    if key not in out:
        raise InputError(f"{path}: missing {key!r}")
    value = out[key]
    dtype_ok = {int: "iu", float: "iuf", str: "U"}[kind]
    if value.shape != () or value.dtype.kind not in dtype_ok or (kind is float and not np.isfinite(value)):
        raise InputError(f"{path}: {key!r} must be {what}, got {value!r}")
    return kind(value)


def _check_arrays(out, path):
    """Shapes, kinds and values of the arrays (see :func:`read_snapshot`)."""
    rows = {}
    for key, (count, columns) in _ARRAYS.items():
        if key not in out:
            raise InputError(f"{path}: missing array {key!r}")
        a = out[key]
        expected = f"({count},)" if columns is None else f"({count}, {columns})"
        if a.ndim != (1 if columns is None else 2) or (columns is not None and a.shape[1] != columns):
            raise InputError(f"{path}: array {key!r} has shape {a.shape}, expected {expected}")
        first = rows.setdefault(count, (key, len(a)))
        if len(a) != first[1]:
            raise InputError(f"{path}: array {key!r} has {len(a)} rows but {first[0]!r} has {first[1]}: "
                             f"both hold one row per {_ROWS[count]}")
        if key in _IDS:
            if a.dtype.kind not in "iu":
                raise InputError(f"{path}: array {key!r} must hold integers, got {a.dtype}")
        elif a.dtype.kind not in "iuf":
            raise InputError(f"{path}: array {key!r} must hold numbers, got {a.dtype}")
        elif not np.isfinite(a).all():
            row = int(np.argwhere(~np.isfinite(a))[0][0])
            raise InputError(f"{path}: array {key!r} holds a non-finite value at row {row} "
                             f"({a[row].tolist()!r})")
    if rows["N"][1] == 0:  # the twin writes every grain at a clog: none means a damaged file
        raise InputError(f"{path}: holds no grains; a clog snapshot holds every grain of the run")
    radius = out["radius"]
    if (radius <= 0).any():
        row = int(np.argmax(radius <= 0))
        raise InputError(f"{path}: array 'radius' must be > 0, got {float(radius[row])!r} at row {row}")
    ids = out["id"]
    unique = np.unique(ids)
    if len(unique) != len(ids):
        raise InputError(f"{path}: array 'id' names a grain twice (grain ids are unique)")
    for key in ("pair_id", "wall_id"):
        stray = np.setdiff1d(out[key], unique)
        if len(stray):
            raise InputError(f"{path}: array {key!r} names grain {int(stray[0])}, which is not in 'id'")
    parts = out["wall_part"]
    if ((parts < 0) | (parts >= len(WALL_PARTS))).any():
        bad = int(parts[(parts < 0) | (parts >= len(WALL_PARTS))][0])
        raise InputError(f"{path}: array 'wall_part' holds {bad}; expected "
                         f"{', '.join(f'{i} ({name})' for i, name in enumerate(WALL_PARTS))}")


def _geometry(text, path):
    """The geometry JSON text parsed and checked (see :func:`read_snapshot`): the recorded dict, with
    every key of ``GEOMETRY_KEYS`` holding the checked value."""
    try:
        geo = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: geometry is not valid JSON ({exc})") from None
    if not isinstance(geo, dict):
        raise InputError(f"{path}: geometry must be a JSON object, got {type(geo).__name__}")
    # As for run.json: the shared keys checked by their one definition. The twin always records its
    # cylinder and obstacle: a snapshot without them is cut short, not a hopper without an obstacle.
    hopper = Geometry.from_table({k: geo[k] for k in GEOMETRY_KEYS if k in geo}, str(path),
                                 required=("cylinder_radius_d", "obstacle"), error=InputError)
    # Its values, defaults filled in (a null half-angle is the paper's), as the analyses read them.
    geo = {**geo, **{k: getattr(hopper, k) for k in GEOMETRY_KEYS}}
    check_geometry_maxima(geo, str(path), error=InputError)
    return geo


def list_snapshots(run_dir):
    """Sorted snapshot files of a run directory (empty list if none)."""
    return sorted((Path(run_dir) / "snapshots").glob("clog_*.npz"))
