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
"""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from hopperlab.analysis.geometry import CONE_HALF_ANGLE_DEG, wall_radius
from hopperlab.errors import InputError
from hopperlab.fileio import atomic_write_json
from hopperlab.rundir.snapshots import list_snapshots, read_snapshot

__all__ = ["density_rz", "clog_location", "wall_layers", "layer_peaks", "cross_section", "analyze_clog_structure",
           "plot_density_rz", "plot_wall_layers", "plot_cross_section"]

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


def wall_layers(snapshots, bin_d=0.02, t_max_d=3.0):
    """P(t/d) over grains in the conical part, t = d/2 + distance of the centre to the cone wall.

    Returns
    -------
    centres : ndarray
        Bin centres of t/d.
    density : ndarray
        Probability density (integrates to 1 over the grains with t < t_max_d).
    """
    edges = np.arange(0.0, t_max_d + bin_d / 2, bin_d)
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
    t = t[(t >= 0) & (t < t_max_d)]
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


def analyze_clog_structure(run_dir, out_dir=None, bin_d=0.25, z_max_d=None):
    """Run the analyses over every snapshot of a run; write figures, ``clogs.csv`` and JSON.

    Parameters
    ----------
    run_dir : path-like or sequence of path-like
        A twin run, or the replicas of one configuration (one sweep point): their clogs are
        pooled, and ``clogs.csv`` gets a ``replica`` column (position in ``run_dir``).
    out_dir : path-like, optional
        Default ``<first run>/analysis``.

    Returns
    -------
    dict
        ``clogs`` (DataFrame, one row per clog), ``summary`` (JSON-ready dict, also written to
        ``clog_structure.json``: ``params``, ``n_clogs``, ``h_clog_d`` mean/median,
        ``share_above``, ``obstacle_load``, ``share_arch_on_obstacle``, ``wall_layer_peaks_t_d``,
        ``example_clog_index``, ``figures``).
    """
    runs = [Path(run_dir)] if isinstance(run_dir, (str, Path)) else [Path(p) for p in run_dir]
    if not runs:
        raise InputError("no run to analyse")
    snaps, replica, excluded = [], [], {}
    for i, run in enumerate(runs):
        files = list_snapshots(run)
        if not files:
            raise InputError(f"{run}: no clog snapshots (expected snapshots/clog_*.npz)")
        excluded[str(run)] = sorted(_excluded_indices(run))
        kept = [s for s in (read_snapshot(f) for f in files) if s["index"] not in excluded[str(run)]]
        snaps += kept
        replica += [i] * len(kept)
    if not snaps:
        raise InputError(f"{', '.join(map(str, runs))}: only the start-up clog has a snapshot; nothing to analyse")
    if any(s["geometry"] != snaps[0]["geometry"] for s in snaps):
        raise InputError(f"{', '.join(map(str, runs))}: the runs differ in geometry; pool only replicas of one point")
    run_dir = runs[0]
    out_dir = Path(out_dir) if out_dir is not None else run_dir / "analysis"
    out_dir.mkdir(parents=True, exist_ok=True)
    geo = snaps[0]["geometry"]
    r_max = geo["cylinder_radius_d"]
    if z_max_d is None:
        z_max_d = min(math.sqrt(3.0) * (r_max - geo["outlet_d"] / 2) + 2.0, 4.0 * geo["outlet_d"] + 4.0)
    r_edges, z_edges, phi = density_rz(snaps, r_max, z_max_d, bin_d)
    clogs = pd.DataFrame([clog_location(s) for s in snaps])
    if len(runs) > 1:
        clogs.insert(0, "replica", replica)
    centres, density = wall_layers(snaps)
    peaks = layer_peaks(centres, density)
    example = _median_clog(clogs)
    section = cross_section(snaps[example])
    figs = {"density_rz": str(out_dir / "density_rz.png"), "wall_layers": str(out_dir / "wall_layers.png"),
            "example_clog": str(out_dir / "example_clog.png")}
    plot_density_rz(r_edges, z_edges, phi, geo, figs["density_rz"], title=f"clogged state, {len(snaps)} clogs")
    plot_wall_layers(centres, density, peaks, figs["wall_layers"])
    plot_cross_section(section, geo, figs["example_clog"], z_max_d=z_max_d,
                       title=f"clog {int(clogs['index'].iloc[example])}, |y| < d/2")
    clogs.to_csv(out_dir / "clogs.csv", index=False)
    h = clogs["h_clog_d"].to_numpy(float)
    with_obstacle = clogs["relative"] != "none"
    summary = {
        "params": {"run": str(run_dir), "bin_d": bin_d, "z_max_d": z_max_d,
                   "excluded_indices": excluded[str(run_dir)],
                   **({"runs": [str(r) for r in runs], "excluded_by_run": excluded} if len(runs) > 1 else {})},
        "n_clogs": len(snaps),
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
    atomic_write_json(out_dir / "clog_structure.json", summary)
    np.savez_compressed(out_dir / "density_rz.npz", r_edges=r_edges, z_edges=z_edges, phi=phi,
                        geometry=np.array(json.dumps(geo)), n_clogs=len(snaps), wall_t_d=centres,
                        wall_p=density, **{f"example_{k}": v for k, v in section.items()})
    return {"clogs": clogs, "summary": summary, "phi": phi, "r_edges": r_edges, "z_edges": z_edges}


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
