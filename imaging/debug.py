"""Debug panels of one image analysis, as in the Supplement's image-analysis figure."""

import io

import numpy as np

from hopperlab.fileio import atomic_write

__all__ = ["plot_debug_panels"]


def plot_debug_panels(path, result, stages, calibration, title=""):
    """Write one PNG with (a) raw, (b) binary, (c) largest filled component with rays, (d) I(ρ).

    Parameters
    ----------
    path : path-like
    result : dict
        The per-image result of :func:`hopperlab.imaging.hclog.measure_hclog_stages` (or an error
        entry: the panels are then drawn without the ρ marks).
    stages : Stages
        Its intermediate images.
    calibration : Calibration
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = stages.grid
    x0, y0, w, h = grid.region
    extent = (x0 - 0.5, x0 + w - 0.5, y0 + h - 0.5, y0 - 0.5)
    fig, axes = plt.subplots(2, 2, figsize=(10, 8), dpi=100)
    (a, b), (c, d) = axes
    a.imshow(stages.gray, cmap="gray", extent=extent)
    a.set_title("(a) raw")
    b.imshow(stages.binary, cmap="gray", extent=extent)
    b.set_title(f"(b) binary (threshold {result['threshold']:.3f})" if result["threshold"] is not None
                else "(b) binary (given mask)")
    marks = [(result[key], color, label) for key, color, label in (
        ("rho_orifice_px", "tab:cyan", rf"$\rho_{{orifice}}$ ({result['rho_orifice_source']})"),
        ("rho_clog_px", "tab:red", r"$\rho_{clog}$")) if result[key] is not None]
    c.imshow(stages.mask, cmap="gray", extent=extent)
    step = max(1, grid.theta_deg.size // 12)
    for j in range(0, grid.theta_deg.size, step):
        c.plot(grid.map_x[[0, -1], j] + x0, grid.map_y[[0, -1], j] + y0, lw=0.6, color="tab:orange")
    gx, gy = calibration.origin_px
    t = np.radians(np.linspace(*calibration.theta_deg, 60))
    for rho, color, _ in marks:
        c.plot(gx + rho * np.sin(t), gy - rho * np.cos(t), color=color, lw=1.5)
    c.set_xlim(extent[0], extent[1])
    c.set_ylim(extent[2], extent[3])
    c.set_title("(c) filled largest component, rays")
    rho = grid.rho_px
    for j in range(0, grid.theta_deg.size, step):
        d.plot(rho, stages.samples[:, j] / 255.0, lw=0.6, alpha=0.6)
    d.plot(rho, stages.profile, color="k", lw=2, label=r"$\langle I(\rho,\theta)\rangle_\theta$")
    for rho, color, label in marks:
        d.axvline(rho, color=color, lw=1.5, label=label)
    if result["rho_orifice_source"] == "knee":
        outer = np.radians(max(abs(t) for t in calibration.theta_deg))
        d.axvline(result["rho_orifice_px"] / np.cos(outer), color="tab:cyan", lw=1, ls=":",
                  label="knee (outermost rays)")
    d.axhline(0.5, color="0.5", lw=0.8, ls=":")
    d.set_xlabel(r"$\rho$ [px]")
    d.set_ylabel(r"$I(\rho,\theta)$")
    d.set_title(f"(d) h_clog = {result['h_clog_d']:.2f} d ({result['h_clog_px']:.1f} px)"
                if result["error"] is None else f"(d) {result['error']}"[:80])
    d.legend(frameon=False, fontsize=8, loc="lower right")
    for ax in (a, b, c):
        ax.set_axis_off()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write(path, buf.getvalue())
