"""The supplement's audio figure: S1, the filtered signal F(S1), the envelope S2 with the
thresholds and the detected pulses S_th, for one time window of a detection."""

import numpy as np

from hopperlab.audio.envelope import EnvelopeStream
from hopperlab.audio.reader import probe_all, read_window
from hopperlab.errors import InputError

__all__ = ["default_window", "plot_detection"]

WARMUP_S = 0.2  # filter run-in before the window, so F(S1) starts settled
_MAX_POINTS = 4000  # min/max columns drawn per trace


def default_window(result, span_s=30.0):
    """A window around the first event (1 s either side, at most ``span_s``), else the start."""
    if result.events:
        ev = result.events[0]
        lo = max(0.0, ev["start_s"] - 1.0)
        return lo, min(result.duration_s, max(ev["end_s"] + 1.0, lo + 2.0), lo + span_s)
    return 0.0, min(result.duration_s, span_s)


def _minmax(t, y, n=_MAX_POINTS):
    """Per-column min and max so a long trace draws fast and keeps its peaks."""
    if len(y) <= 2 * n:
        return t, y, y
    k = -(-len(y) // n)  # samples per column
    cols = -(-len(y) // k)  # columns needed (<= n): one time per column, so x and y agree in size
    pad = k * cols - len(y)
    y = np.concatenate([y, np.full(pad, y[-1], y.dtype)]).reshape(cols, k)
    return t[::k], y.min(1), y.max(1)


def _granular_strip(ax, result, t0, t1):
    """Mark the windows classified as granular flow along the bottom of the envelope panel."""
    g = result.granular_windows
    if g is None or not len(g):
        return
    span = result.window_frames * result.frame_s
    j0, j1 = int(t0 / span), int(np.ceil(t1 / span))
    part = np.asarray(g[j0:j1], bool)
    if not part.any():
        return
    lo, hi = ax.get_ylim()
    y = lo + 0.02 * (hi - lo)
    starts = (j0 + np.flatnonzero(part)) * span
    ax.hlines(np.full(len(starts), y), starts, starts + span, color="C2", lw=4)


def plot_detection(result, path, window=None):
    """Write the figure as PNG.

    Parameters
    ----------
    result : AvalancheResult
    path : path-like
        Output PNG.
    window : (float, float), optional
        Time window [s] (default :func:`default_window`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hopperlab.fileio import atomic_write

    t0, t1 = default_window(result) if window is None else (float(window[0]), float(window[1]))
    if not 0 <= t0 < t1:
        raise InputError(f"--plot-window: need 0 <= START < END, got {t0:g} {t1:g}")
    t1 = min(t1, result.duration_s)
    if t0 >= t1:
        raise InputError(f"--plot-window starts at {t0:g} s, after the recording's end ({result.duration_s:.3f} s)")
    p = result.params
    infos = probe_all(p["files"])
    fs = result.sample_rate
    f0, f1 = int(t0 * fs), int(t1 * fs)
    w0 = max(0, f0 - int(WARMUP_S * fs))
    raw = read_window(infos, w0, f1, p["channel"])
    stream = EnvelopeStream(fs, p["centre_hz"], p["hop_s"])
    filt = stream.filter(raw) * stream.output_scale
    raw = raw[f0 - w0 :]
    skip = (f0 - w0) // stream.decimation
    filt = filt[skip:]
    t_raw = t0 + np.arange(len(raw)) / fs
    t_f = t0 + np.arange(len(filt)) / stream.filtered_rate
    k0, k1 = int(t0 / result.frame_s), int(np.ceil(t1 / result.frame_s))
    env = result.envelope_db[k0:k1]
    t_env = (np.arange(k0, k0 + len(env)) + 0.5) * result.frame_s

    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True, constrained_layout=True)
    for ax, (t, y), label in ((axes[0], (t_raw, raw), "(a) S1 [full scale]"),
                              (axes[1], (t_f, filt), "(b) F(S1) [full scale]")):
        tt, lo, hi = _minmax(t, y)
        ax.fill_between(tt, lo, hi, color="0.25", linewidth=0.5)
        ax.set_ylabel(label)
    ax = axes[2]
    ax.plot(t_env, env, color="C0", lw=0.8, label="S2 envelope")
    for key, style, name in (("on_db", "--", "on"), ("off_db", ":", "off"), ("noise_floor_db", "-.", "floor")):
        if p.get(key) is not None:
            ax.axhline(p[key], color="C3" if key != "noise_floor_db" else "0.5", ls=style, lw=1, label=f"{name} {p[key]:.1f} dB")
    for ev in result.events:
        if ev["end_s"] >= t0 and ev["start_s"] <= t1:
            ax.axvspan(max(ev["start_s"], t0), min(ev["end_s"], t1) if ev["duration_s"] > 0 else ev["start_s"] + 0.002,
                       color="C4" if ev.get("kind") == "spontaneous" else "C2", alpha=0.25, lw=0)
    for ev in result.noise:
        if ev["end_s"] >= t0 and ev["start_s"] <= t1:
            ax.axvspan(max(ev["start_s"], t0), min(ev["end_s"], t1), color="C3", alpha=0.15, lw=0)

    if result.strikes_s is not None:
        for s in result.strikes_s[(result.strikes_s >= t0) & (result.strikes_s <= t1)]:
            for a in axes:
                a.axvline(s, color="C1", lw=0.8, alpha=0.8)
    live = env[env > -190]
    if len(live):
        ax.set_ylim(max(live.min(), (p.get("noise_floor_db") or live.min()) - 15) - 3, live.max() + 5)
    _granular_strip(ax, result, t0, t1)
    ax.set_ylabel("(c) S2 [dB re FS]")
    ax.set_xlabel("time [s]  (green: flows S_th; purple: flows no strike released; red: other loud sound; "
                  "bottom strip: granular windows; orange: strikes)", fontsize=8)
    ax.legend(loc="upper right", fontsize=8)
    q = result.quality or {}
    contrast = "" if q.get("contrast_db") is None else f", contrast {q['contrast_db']:.1f} dB"
    quality = f"; quality {q['verdict']}{contrast}, {100 * q['non_granular_share']:.0f}% non-granular" if q else ""
    axes[0].set_title(f"{infos[0].path.name}: {len(result.events)} event(s), {t0:.2f}-{t1:.2f} s{quality}",
                      fontsize=9)
    axes[0].set_xlim(t0, t1)
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write(path, buf.getvalue())
