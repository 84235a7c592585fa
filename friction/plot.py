"""Friction figure (Supplement): μ vs F_N per rod diameter with the fitted asymptote, and μ∞ vs D."""

import io

import numpy as np

from hopperlab.fileio import atomic_write

__all__ = ["plot_friction"]


def plot_friction(path, tests, groups):
    """One panel of μ against F_N per material, and a last panel of μ∞ against rod diameter D.

    Fitted groups show the curve μ(F_N) = μ∞ + F_0/F_N and μ∞ as a dashed line.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    materials = sorted({g["material"] for g in groups})
    fig, axes = plt.subplots(1, len(materials) + 1, figsize=(4.2 * (len(materials) + 1), 3.8), dpi=110,
                             squeeze=False)
    axes = axes[0]
    diameters = sorted({g["rod_diameter_mm"] for g in groups})
    colors = {d: plt.cm.viridis(i / max(len(diameters) - 1, 1)) for i, d in enumerate(diameters)}
    for ax, material in zip(axes, materials):
        for g in (g for g in groups if g["material"] == material):
            rows = [t for t in tests if t["material"] == material and t["rod_diameter_mm"] == g["rod_diameter_mm"]]
            fn = np.array([t["normal_force_N"] for t in rows])
            mu = np.array([t["mu"] for t in rows])
            c = colors[g["rod_diameter_mm"]]
            ax.plot(fn, mu, "o", color=c, ms=4, label=f"D = {g['rod_diameter_mm']:g} mm")
            if g["mu_inf"] is not None:
                f = np.linspace(fn.min(), fn.max(), 100)
                ax.plot(f, g["mu_inf"] + g["F0_N"] / f, "-", color=c, lw=1)
                ax.axhline(g["mu_inf"], color=c, ls="--", lw=0.8)
        ax.set_xlabel(r"$F_N$ [N]")
        ax.set_ylabel(r"$\mu = F_T/F_N$")
        ax.set_title(material)
        if ax.get_legend_handles_labels()[0]:  # nothing labelled: no legend, nor matplotlib's warning
            ax.legend(frameon=False, fontsize=8)
    ax = axes[-1]
    for material in materials:
        fitted = [g for g in groups if g["material"] == material and g["mu_inf"] is not None]
        if fitted:
            se = [g["mu_inf_se"] if g["mu_inf_se"] is not None and np.isfinite(g["mu_inf_se"]) else 0.0
                  for g in fitted]
            ax.errorbar([g["rod_diameter_mm"] for g in fitted], [g["mu_inf"] for g in fitted], yerr=se,
                        fmt="o-", capsize=3, label=material)
    ax.set_xlabel("rod diameter D [mm]")
    ax.set_ylabel(r"$\mu_\infty$")
    ax.set_title("large-load asymptote")
    if ax.get_legend_handles_labels()[0]:  # nothing labelled: no legend, nor matplotlib's warning
        ax.legend(frameon=False, fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write(path, buf.getvalue())
