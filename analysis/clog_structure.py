"""Structure of clogs from the twin's snapshots (:mod:`hopperlab.rundir.snapshots`).

The analyses of the paper's clogged states (Fig. 5c and the supplement's wall-layer figure), lengths in grain
diameters d, outlet plane z = 0, hopper axis r = 0:

* :func:`density_rz` -- packing fraction of grains in the clogged state, phi(r, z), averaged over
  clogs: the grain volume inside each annular bin (each grain's volume spread over 1024 fixed
  random points uniform in its ball), divided by the bin's volume.
* :func:`clog_location` -- per clog, the arch height above the outlet, ``h_clog_d``: the mean centre
  height of the lowest grains standing over the outlet disc (r < a/2), those within 0.5 d of the
  lowest one; and where it sits relative to the obstacle (``above``/``below`` the sphere's equator or
  the rod's tip, ``none`` without obstacle), and ``obstacle_load``, the share of the grains' weight
  the obstacle carries (from the snapshot's wall forces): the paper's "the grains clog on the
  obstacle below h_pk, at the outlet above it" as a number per clog.
* :func:`cross_section` -- one clog's grains cut by the plane y = 0 (the example clogs of Fig. 5c).
* :func:`wall_layers` -- P(t/d) of t = d/2 + r_wall, r_wall the distance of a grain centre from the
  cone's inner surface, over grains in the conical part; the supplement finds peaks at t = d and
  t = 1.86 d.

A run's clogs are reduced once (:func:`reduce_run`) into the files of :mod:`hopperlab.rundir.structure`;
replicas are pooled from their reductions (:func:`pool_structures`: the same numbers as reading all
their snapshots at once), so a sweep point, a study kept in git or a shipped scan needs no raw snapshot.
:func:`analyze_clog_structure` is the whole step (``hopperlab sim analyze``).
"""

import math
from pathlib import Path

import numpy as np
import pandas as pd

from hopperlab.analysis.geometry import CONE_HALF_ANGLE_DEG, wall_radius
from hopperlab.errors import InputError
from hopperlab.rundir.snapshots import list_snapshots, read_snapshot
from hopperlab.rundir.structure import (CLOG_COLUMNS, SECTION_KEYS, has_structure, read_structure,
                                        write_structure_files)

__all__ = ["density_rz", "clog_location", "wall_layers", "layer_peaks", "cross_section", "reduce_run",
           "pool_structures", "write_structure", "run_structure", "structure_sources",
           "analyze_clog_structure", "plot_density_rz", "plot_wall_layers", "plot_cross_section"]

#: The wall-layer profile of a reduced structure: bins of t/d and its range (wall_layers's defaults).
_WALL_BIN_D, _WALL_T_MAX_D = 0.02, 3.0


def _half_angle(geometry):
    """The cone's half-angle [rad] (a snapshot records it; the paper's hopper otherwise)."""
    return math.radians(geometry.get("cone_half_angle_deg", CONE_HALF_ANGLE_DEG))


def _cone_radius(z, geometry):
    return wall_radius(z, geometry["outlet_d"], geometry["cylinder_radius_d"], math.degrees(_half_angle(geometry)))


def density_rz(snapshots, r_max_d, z_max_d, bin_d=0.25):
    """Packing fraction phi(r, z) averaged over snapshots.

    Parameters
    ----------
    snapshots : sequence of dict
        From :func:`read_snapshot` (``x`` [d], ``radius`` [d]).
    r_max_d, z_max_d : float
        Extent of the map [d]; z from 0.
    bin_d : float
        Bin size in r and z [d].

    Returns
    -------
    r_edges, z_edges : ndarray
    phi : ndarray, shape (len(r_edges) - 1, len(z_edges) - 1)
        Grain volume with its centre in the bin / bin volume, averaged over snapshots.
    """
    if bin_d <= 0:
        raise ValueError(f"bin_d must be > 0, got {bin_d}")
    r_edges = np.arange(0.0, r_max_d + bin_d / 2, bin_d)
    z_edges = np.arange(0.0, z_max_d + bin_d / 2, bin_d)
    total = np.zeros((len(r_edges) - 1, len(z_edges) - 1))
    ball = _ball_points()
    for snap in snapshots:
        x, radius = snap["x"], snap["radius"]
        keep = (x[:, 2] > -1) & (x[:, 2] < z_max_d + 1)
        x, radius = x[keep], radius[keep]
        pts = x[:, None, :] + radius[:, None, None] * ball[None, :, :]
        w = np.repeat(4 / 3 * np.pi * radius**3 / len(ball), len(ball))
        pts = pts.reshape(-1, 3)
        r = np.hypot(pts[:, 0], pts[:, 1])
        h, _, _ = np.histogram2d(r, pts[:, 2], bins=[r_edges, z_edges], weights=w)
        total += h
    n = max(1, len(snapshots))
    shell = np.pi * (r_edges[1:] ** 2 - r_edges[:-1] ** 2)[:, None] * np.diff(z_edges)[None, :]
    return r_edges, z_edges, total / shell / n


def _ball_points(n=1024):
    """``n`` points uniform in the unit ball (fixed seed: the same for every call)."""
    rng = np.random.default_rng(0)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1)[:, None]
    return v * np.cbrt(rng.uniform(size=n))[:, None]


def clog_location(snapshot):
    """Arch height and its place relative to the obstacle for one clog.

    Returns
    -------
    dict
        ``index``, ``h_clog_d`` (NaN if no grain stands over the outlet), ``arch_grains``,
        ``relative`` ("above" / "below" the sphere's equator or the rod's tip, or "none"),
        ``touches_obstacle`` (an arch grain touches the obstacle), ``obstacle_contacts``,
        ``obstacle_load``: the share of the weight of all grains that the obstacle carries (the
        vertical force of the obstacle on the grains over their total weight; 0 without obstacle).
    """
    geo = snapshot["geometry"]
    x = snapshot["x"]
    a = geo["outlet_d"]
    r = np.hypot(x[:, 0], x[:, 1])
    over = (r < a / 2) & (x[:, 2] >= 0)
    on_obstacle = snapshot["wall_part"] == 2
    weight = float(np.sum((2 * snapshot["radius"]) ** 3))  # in m g: a grain of diameter d weighs 1
    result = {"index": snapshot["index"], "h_clog_d": math.nan, "arch_grains": 0, "relative": "none",
              "touches_obstacle": False,
              "obstacle_contacts": int(np.sum(on_obstacle)),
              "obstacle_load": float(snapshot["wall_f"][on_obstacle, 2].sum() / weight) if weight > 0 else math.nan}
    if not over.any():
        return result
    z_over = x[over, 2]
    arch = over & (x[:, 2] <= z_over.min() + 0.5)
    h = float(x[arch, 2].mean())
    result["h_clog_d"] = h
    result["arch_grains"] = int(arch.sum())
    if geo.get("obstacle", "none") != "none":
        result["relative"] = "above" if h > geo["obstacle_height_d"] else "below"
        obstacle_ids = snapshot["wall_id"][snapshot["wall_part"] == 2]
        result["touches_obstacle"] = bool(np.isin(snapshot["id"][arch], obstacle_ids).any())
    return result


def wall_layers(snapshots, bin_d=_WALL_BIN_D, t_max_d=_WALL_T_MAX_D):
    """P(t/d) over grains in the conical part, t = d/2 + distance of the centre to the cone wall.

    Returns
    -------
    centres : ndarray
        Bin centres of t/d.
    density : ndarray
        Probability density (integrates to 1 over the grains with t < t_max_d).
    """
    return _wall_profile(_wall_distances(snapshots, t_max_d), bin_d, t_max_d)


def _wall_distances(snapshots, t_max_d):
    """t/d of every grain in the conical part of every snapshot, those with 0 <= t < t_max_d."""
    values = []
    for snap in snapshots:
        geo = snap["geometry"]
        z_cone = (geo["cylinder_radius_d"] - geo["outlet_d"] / 2) / math.tan(_half_angle(geo))
        x = snap["x"]
        z = x[:, 2]
        in_cone = (z > 0) & (z < z_cone)
        r = np.hypot(x[in_cone, 0], x[in_cone, 1])
        r_wall = (_cone_radius(z[in_cone], geo) - r) * math.cos(_half_angle(geo))
        values.append(snap["radius"][in_cone] + r_wall)  # furthest edge from the wall: d/2 + r_wall
    t = np.concatenate(values) if values else np.zeros(0)
    return t[(t >= 0) & (t < t_max_d)]


def _wall_profile(t, bin_d, t_max_d):
    edges = np.arange(0.0, t_max_d + bin_d / 2, bin_d)
    density, _ = np.histogram(t, bins=edges, density=len(t) > 0)
    return 0.5 * (edges[1:] + edges[:-1]), density.astype(float)


def layer_peaks(centres, density, n=2, smooth_bins=3):
    """Positions of the ``n`` most prominent maxima of a P(t/d) curve (sorted by t)."""
    from scipy.signal import find_peaks

    kernel = np.ones(smooth_bins) / smooth_bins
    smooth = np.convolve(density, kernel, mode="same")
    idx, props = find_peaks(smooth, prominence=0.0)
    if len(idx) == 0:
        return []
    best = idx[np.argsort(props["prominences"])[::-1][:n]]
    # Refine on the raw curve: the maximum within the smoothing window.
    half = smooth_bins // 2 + 1
    refined = [i - half + int(np.argmax(density[max(0, i - half):i + half + 1])) if i >= half
               else int(np.argmax(density[:i + half + 1])) for i in best]
    return sorted(float(centres[i]) for i in refined)


def cross_section(snapshot, half_width_d=0.5):
    """The grains of one clog cut by the meridian plane y = 0 (cf. the example clogs of Fig. 5c).

    Parameters
    ----------
    snapshot : dict
        From :func:`read_snapshot`.
    half_width_d : float
        Grains whose centre lies within this distance of the plane [d] are kept.

    Returns
    -------
    dict
        ``x_d``, ``z_d``, ``radius_d`` (arrays: centre in the plane and radius [d]) and
        ``on_obstacle`` (bool array: the grain touches the obstacle).
    """
    x = snapshot["x"]
    keep = np.abs(x[:, 1]) < half_width_d
    touching = np.isin(snapshot["id"], snapshot["wall_id"][snapshot["wall_part"] == 2])
    return {"x_d": x[keep, 0], "z_d": x[keep, 2], "radius_d": snapshot["radius"][keep], "on_obstacle": touching[keep]}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_density_rz(r_edges, z_edges, phi, geometry, out_png, title=None):
    """phi(r, z) mirrored about the axis, with the hopper wall and the obstacle outlined (cf. Fig. 5c)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.5, 5))
    full_r = np.concatenate([-r_edges[::-1], r_edges[1:]])
    full_phi = np.concatenate([phi[::-1], phi], axis=0)
    mesh = ax.pcolormesh(full_r, z_edges, full_phi.T, cmap="viridis", vmin=0, vmax=max(0.7, float(phi.max())))
    fig.colorbar(mesh, ax=ax, label="packing fraction")
    draw_hopper(ax, geometry, z_edges[-1], plt)
    _finish(fig, ax, "r / d", title or "clogged state", out_png, plt)


def _finish(fig, ax, xlabel, title, out_png, plt):
    """Equal axes in d, labels and title; write the PNG and close the figure."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel("z / d")
    ax.set_aspect("equal")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)
    plt.close(fig)


def draw_hopper(ax, geometry, z_max, plt, colour="w"):
    """The hopper wall (``colour``) and the obstacle (red) in the (r, z) plane of ``ax``, up to ``z_max`` [d]."""
    zz = np.linspace(0, z_max, 200)
    rw = _cone_radius(zz, geometry)
    ax.plot(rw, zz, "-", color=colour, lw=1.5)
    ax.plot(-rw, zz, "-", color=colour, lw=1.5)
    if geometry.get("obstacle", "none") == "sphere":
        ax.add_patch(plt.Circle((0, geometry["obstacle_height_d"]), geometry["obstacle_diameter_d"] / 2,
                                fill=False, color="r", lw=1.2))
    elif geometry.get("obstacle", "none") == "rod":
        half, h = geometry["obstacle_diameter_d"] / 2, geometry["obstacle_height_d"]
        ax.plot([-half, -half, half, half], [z_max, h, h, z_max], "r-", lw=1.2)


def plot_cross_section(section, geometry, out_png, z_max_d=None, title=None):
    """One clog's grains in the plane y = 0 (grey; red: touching the obstacle), with the walls."""
    plt = _pyplot()
    z_max = z_max_d if z_max_d is not None else float(max(section["z_d"].max(initial=0) + 1, 4))
    fig, ax = plt.subplots(figsize=(4, 4.5))
    for x, z, rad, obst in zip(section["x_d"], section["z_d"], section["radius_d"], section["on_obstacle"]):
        if -1 < z < z_max:
            ax.add_patch(plt.Circle((x, z), rad, color="tab:red" if obst else "0.6", alpha=0.8, lw=0))
    draw_hopper(ax, geometry, z_max, plt, colour="k")
    ax.set_xlim(-geometry["cylinder_radius_d"], geometry["cylinder_radius_d"])
    ax.set_ylim(-1, z_max)
    _finish(fig, ax, "x / d", title or "a clog, |y| < d/2", out_png, plt)


def plot_wall_layers(centres, density, peaks, out_png):
    """P(t/d) with its peaks marked (cf. the supplement's wall-layer figure)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(centres, density, "k-", lw=1)
    for p in peaks:
        ax.axvline(p, color="r", ls="--", lw=1)
        ax.text(p, ax.get_ylim()[1] * 0.9, f" {p:.2f}", color="r")
    ax.set_xlabel("t / d")
    ax.set_ylabel("P(t/d)")
    ax.set_title("layers at the cone wall")
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)
    plt.close(fig)


def reduce_run(run_dir, bin_d=0.25, z_max_d=None, skip=()):
    """The reduced clog structure of one run, from its snapshots (the start-up clog left out).

    Parameters
    ----------
    run_dir : path-like
        A twin run with ``snapshots/clog_*.npz``.
    bin_d : float
        Bin size of the φ(r, z) map [d].
    z_max_d : float, optional
        Top of the map [d]; default from the geometry (the cone's junction + 2 d, at most 4 a + 4 d).
    skip : collection of int
        Clog indices to leave out as well (those a kept reduction already holds, :func:`run_structure`).

    Returns
    -------
    dict
        ``run``, ``geometry``, ``excluded`` (indices left out), ``clogs`` (DataFrame, one row per
        clog, :func:`clog_location`), ``n_clogs``, ``r_edges``, ``z_edges``, ``phi`` (mean over the
        clogs), ``wall_t_d``, ``wall_p``, ``wall_n`` (the wall-layer profile and the grain count it
        was made of), ``sections`` (every clog's :func:`cross_section`, concatenated; ``row`` is the
        clog's row in ``clogs``), ``bin_d``, ``z_max_d``. What :func:`pool_structures` combines and
        :func:`write_structure` writes; a run with only its start-up clog has ``n_clogs`` = 0.
    """
    run = Path(run_dir)
    files = list_snapshots(run)
    if not files:
        raise InputError(f"{run}: no clog snapshots (expected snapshots/clog_*.npz)")
    excluded = sorted(_excluded_indices(run))
    every = [read_snapshot(f) for f in files]
    geo = every[0]["geometry"]
    if any(s["geometry"] != geo for s in every):
        raise InputError(f"{run}: its snapshots differ in geometry")
    snaps = [s for s in every if s["index"] not in excluded and s["index"] not in skip]
    if z_max_d is None:
        r_max = geo["cylinder_radius_d"]
        z_max_d = min(math.sqrt(3.0) * (r_max - geo["outlet_d"] / 2) + 2.0, 4.0 * geo["outlet_d"] + 4.0)
    r_edges, z_edges, phi = density_rz(snaps, geo["cylinder_radius_d"], z_max_d, bin_d)
    clogs = pd.DataFrame([clog_location(s) for s in snaps], columns=CLOG_COLUMNS)
    t = _wall_distances(snaps, _WALL_T_MAX_D)
    centres, density = _wall_profile(t, _WALL_BIN_D, _WALL_T_MAX_D)
    sections = [cross_section(s) for s in snaps]
    return {"run": str(run), "geometry": geo, "excluded": excluded, "clogs": clogs, "n_clogs": len(snaps),
            "r_edges": r_edges, "z_edges": z_edges, "phi": phi, "wall_t_d": centres, "wall_p": density,
            "wall_n": len(t), "sections": _stack_sections(sections), "bin_d": bin_d,
            "z_max_d": z_max_d}


def _stack_sections(sections):
    """Per-clog cross-sections as one table of grains: ``row`` (the clog's row) + :data:`SECTION_KEYS`."""
    out = {"row": np.concatenate([np.full(len(s["x_d"]), i, int) for i, s in enumerate(sections)]
                                 or [np.zeros(0, int)])}
    for k in SECTION_KEYS:
        dtype = bool if k == "on_obstacle" else float
        out[k] = np.concatenate([np.asarray(s[k], dtype) for s in sections] or [np.zeros(0, dtype)])
    return out


def pool_structures(structures, replicas=True):
    """One structure of several runs of one configuration (the replicas of a sweep point).

    φ(r, z) is the clog-weighted mean and the wall-layer profile the grain-weighted one, so the
    pool equals :func:`reduce_run` over all the runs' snapshots at once; ``clogs`` gets a
    ``replica`` column (position in ``structures``), unless ``replicas`` is False (the parts of
    one run's clogs, :func:`run_structure`). The inputs must share geometry and bins.
    """
    if not structures:
        raise InputError("no run to analyse")
    first = structures[0]
    runs = ", ".join(st["run"] for st in structures)
    for st in structures[1:]:
        if st["geometry"] != first["geometry"]:
            raise InputError(f"{runs}: the runs differ in geometry; pool only replicas of one point")
        if not (np.array_equal(st["r_edges"], first["r_edges"]) and np.array_equal(st["z_edges"], first["z_edges"])):
            raise InputError(f"{st['run']}: its reduced structure has other bins than {first['run']}'s; "
                             "analyse its snapshots again")
    missing = [st["run"] for st in structures if st["sections"] is None]
    if missing and len(structures) > 1:
        raise InputError(f"{missing[0]}: its reduced structure has no per-clog sections; analyse its snapshots again")
    n = np.array([st["n_clogs"] for st in structures], float)
    if n.sum() == 0:
        raise InputError(f"{runs}: only the start-up clog has a snapshot; nothing to analyse")
    if len(structures) == 1:
        return dict(first)
    w = np.array([st["wall_n"] for st in structures], float)
    clogs = [st["clogs"].drop(columns="replica", errors="ignore").assign(replica=i) if replicas else st["clogs"]
             for i, st in enumerate(structures)]
    offsets = np.cumsum([0] + [len(c) for c in clogs[:-1]])
    sections = {k: np.concatenate([st["sections"][k] + (o if k == "row" else 0) for st, o in zip(structures, offsets)])
                for k in ("row",) + SECTION_KEYS}
    clogs = pd.concat(clogs, ignore_index=True)
    if replicas:
        clogs = clogs[["replica"] + [c for c in clogs.columns if c != "replica"]]
    pooled = {"run": first["run"], "geometry": first["geometry"], "excluded": first["excluded"]}
    if replicas:
        pooled.update(runs=[st["run"] for st in structures],
                      excluded_by_run={st["run"]: st["excluded"] for st in structures})
    return {**pooled, "clogs": clogs, "n_clogs": int(n.sum()),
            "r_edges": first["r_edges"], "z_edges": first["z_edges"],
            "phi": sum(st["phi"] * k for st, k in zip(structures, n)) / n.sum(),
            "wall_t_d": first["wall_t_d"], "wall_n": int(w.sum()),
            "wall_p": (sum(st["wall_p"] * k for st, k in zip(structures, w)) / w.sum() if w.sum() > 0
                       else np.zeros_like(first["wall_p"])),
            "sections": sections, "bin_d": first["bin_d"], "z_max_d": first["z_max_d"]}


def write_structure(structure, out_dir, figures=True):
    """Write a (pooled) structure to ``out_dir`` (:mod:`hopperlab.rundir.structure`: ``density_rz.npz``,
    ``clogs.csv``, ``clog_structure.json``) with its summary; with ``figures`` the three PNGs.
    Returns the summary (the JSON's content)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    st, clogs, geo = structure, structure["clogs"], structure["geometry"]
    example = _median_clog(clogs)
    rows = st["sections"]["row"] == example
    section = {k: st["sections"][k][rows] for k in SECTION_KEYS}
    names = {"density_rz": "density_rz.png", "wall_layers": "wall_layers.png", "example_clog": "example_clog.png"}
    figs = {k: str(out_dir / v) for k, v in names.items()} if figures else {}
    peaks = layer_peaks(st["wall_t_d"], st["wall_p"])
    if figures:
        plot_density_rz(st["r_edges"], st["z_edges"], st["phi"], geo, figs["density_rz"],
                        title=f"clogged state, {st['n_clogs']} clogs")
        plot_wall_layers(st["wall_t_d"], st["wall_p"], peaks, figs["wall_layers"])
        plot_cross_section(section, geo, figs["example_clog"], z_max_d=st["z_max_d"],
                           title=f"clog {int(clogs['index'].iloc[example])}, |y| < d/2")
    h = clogs["h_clog_d"].to_numpy(float)
    with_obstacle = clogs["relative"] != "none"
    summary = {
        "params": {"run": st["run"], "bin_d": st["bin_d"], "z_max_d": st["z_max_d"],
                   "excluded_indices": st["excluded"],
                   **({"runs": st["runs"], "excluded_by_run": st["excluded_by_run"]} if "runs" in st else {})},
        "n_clogs": st["n_clogs"],
        "h_clog_d": {"mean": _finite(np.nanmean(h)) if np.isfinite(h).any() else None,
                     "median": _finite(np.nanmedian(h)) if np.isfinite(h).any() else None},
        "share_above": (float((clogs["relative"] == "above").sum() / with_obstacle.sum())
                        if with_obstacle.any() else None),
        "obstacle_load": _finite(clogs["obstacle_load"].mean()),
        "share_arch_on_obstacle": (float(clogs.loc[with_obstacle, "touches_obstacle"].mean())
                                   if with_obstacle.any() else None),
        "wall_layer_peaks_t_d": peaks,
        "example_clog_index": int(clogs["index"].iloc[example]),
        "figures": figs,
    }
    write_structure_files(out_dir, st, section, summary)
    return summary


def run_structure(run_dir, bin_d=0.25, z_max_d=None):
    """One run's structure, from its snapshots and, for clogs whose snapshots are gone, from the
    reduction kept in its ``analysis/``.

    A study kept in git (``bench/studies/keep.py``) keeps each replica's reduction, not its raw
    snapshots; restored on another machine, an unfinished replica goes on writing snapshots of its
    new clogs only. Its structure is then the kept reduction's clogs plus the new snapshots'.
    Without a kept reduction, or when the snapshots hold every clog it lists, it is
    :func:`reduce_run`'s; without snapshots, the kept reduction's.
    """
    run = Path(run_dir)
    have_kept = has_structure(run)
    files = list_snapshots(run)
    if not have_kept:
        return reduce_run(run, bin_d, z_max_d)
    kept = read_structure(run)
    if not files:
        return kept
    on_disk = {int(f.stem.split("_")[1]) for f in files}
    covered = {int(i) for i in kept["clogs"]["index"]}
    if kept["sections"] is None or covered <= on_disk:
        return reduce_run(run, bin_d, z_max_d)
    lost = sorted((covered - on_disk) & _excluded_indices(run))
    if lost:  # an average cannot be taken apart again: that clog can leave only with its snapshot back
        raise InputError(f"{run}: clog {lost[0]} is excluded in discharges.csv, but only the reduction kept in "
                         "analysis/ holds it (its snapshot is gone); restore the snapshot to leave it out")
    new = reduce_run(run, kept["bin_d"], kept["z_max_d"], skip=covered)
    return pool_structures([kept, new], replicas=False) if new["n_clogs"] else kept


def structure_sources(run_dir):
    """The runs whose clogs make up ``run_dir``: a merged sweep point (``run.json`` lists
    ``merged_from`` and it has no snapshots of its own) stands for its replicas, found beside it
    (``points/<point>/<replica>``, so a moved sweep directory still works); any other run for itself."""
    from hopperlab.rundir.meta import read_run_json

    run = Path(run_dir)
    if (run / "snapshots").is_dir() or not (run / "run.json").exists():
        return [run]
    merged_from = read_run_json(run).get("merged_from")
    return [run.parent / Path(p).name for p in merged_from] if merged_from else [run]


def analyze_clog_structure(run_dir, out_dir=None, bin_d=0.25, z_max_d=None, figures=True):
    """Reduce the clogs of a run, or of several runs pooled, and write the result.

    Parameters
    ----------
    run_dir : path-like or sequence of path-like
        A twin run, a merged sweep point (its replicas, :func:`structure_sources`), or the
        replicas of one configuration. Each is read from its snapshots and what its ``analysis/``
        keeps of clogs without one (:func:`run_structure`), then they are pooled
        (:func:`pool_structures`).
    out_dir : path-like, optional
        Default ``<first run>/analysis``.
    figures : bool
        Write the PNGs too.

    Returns
    -------
    dict
        ``clogs`` (DataFrame, one row per clog; with a ``replica`` column when pooled),
        ``summary`` (JSON-ready dict, also written to ``clog_structure.json``: ``params``,
        ``n_clogs``, ``h_clog_d`` mean/median, ``share_above``, ``obstacle_load``,
        ``share_arch_on_obstacle``, ``wall_layer_peaks_t_d``, ``example_clog_index``, ``figures``),
        ``phi``, ``r_edges``, ``z_edges``.
    """
    given = [Path(run_dir)] if isinstance(run_dir, (str, Path)) else [Path(p) for p in run_dir]
    if not given:
        raise InputError("no run to analyse")
    runs = [src for run in given for src in structure_sources(run)]
    pooled = pool_structures([run_structure(run, bin_d, z_max_d) for run in runs])
    if len(given) == 1 and len(runs) > 1:
        pooled["run"] = str(given[0])
    out_dir = Path(out_dir) if out_dir is not None else given[0] / "analysis"
    summary = write_structure(pooled, out_dir, figures=figures)
    return {"clogs": pooled["clogs"], "summary": summary, "phi": pooled["phi"], "r_edges": pooled["r_edges"],
            "z_edges": pooled["z_edges"]}


def _median_clog(clogs):
    """Row of the clog whose arch height is the median one (the first clog if none has one)."""
    h = clogs["h_clog_d"].to_numpy(float)
    if not np.isfinite(h).any():
        return 0
    return int(np.nanargmin(np.abs(h - np.nanmedian(h))))


def _finite(x):
    return float(x) if np.isfinite(x) else None


def _excluded_indices(run_dir):
    """Indices marked ``excluded`` in the run's table (the start-up artefact); empty if no table."""
    from hopperlab.rundir.discharges import read_discharges

    path = Path(run_dir) / "discharges.csv"
    if not path.exists():
        return set()
    table = read_discharges(path)
    return set(int(i) for i in table.loc[table["excluded"], "index"])
