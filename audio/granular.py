"""Is this sound granular flow? Window features from the 1 ms envelope frames.

Granular flow under the outlet is a dense train of short broadband impacts: in the band-passed
signal F(S1) it is shot noise, more impulsive than Gaussian noise (a fan, hiss, the fricatives
of speech), with no periodicity at the pitch of a voice (the glottal pulses of voiced speech
repeat every 2.5-12 ms), and it goes on for tens of milliseconds and more, unlike an isolated
impact (a footstep, a door). Two statistics of each window say so, both scale-free (a gain,
automatic or not, does not change them):

- impulsiveness ``r = mean|y| / rms(y)`` over ``span_r`` frames (``y`` = F(S1)):
  ``sqrt(2/pi) = 0.798`` for Gaussian noise, ~0.9 for a tone (a hammer ring), 0.6-0.75 for
  a train of 500-3000 impacts per second, below ~0.45 for one isolated impact in silence;
- periodicity ``p``: the largest normalised autocorrelation of the 1 ms mean-|y| frames at
  lags 3-12 ms over ``span_p`` frames: ~0.2 for shot noise (the bias of a short estimate),
  0.5-0.8 for voiced speech.

A window is granular when ``r_min < r < r_max`` and ``p < p_max``. Both need only the frames'
mean |y| and mean y², which :class:`~hopperlab.audio.envelope.EnvelopeStream` accumulates in
its one pass over the samples; the features cost a few passes over the frames (1/22 of the
samples at 44.1 kHz), the periodicity only for windows that are loud enough to matter.
"""

import math

import numpy as np

__all__ = ["window_features", "GRANULAR_DEFAULTS", "PERIOD_LAGS_S"]

GRANULAR_DEFAULTS = {"r_min": 0.45, "r_max": 0.77, "p_max": 0.45}
PERIOD_LAGS_S = (0.003, 0.012)  # lag range of the periodicity test [s] (voice pitch 83-330 Hz)
_CHUNK = 8192  # windows per periodicity batch


def window_features(mean_abs, mean_sq, frame_s, *, hop_frames=16, span_r=32, span_p=64, candidates=None,
                    r_range=None):
    """Impulsiveness and periodicity of windows of envelope frames.

    Parameters
    ----------
    mean_abs, mean_sq : ndarray, shape (n,)
        Per frame: mean |F(S1)| and mean F(S1)^2 (any common scale).
    frame_s : float
        Frame period [s] (sets the periodicity lags in frames).
    hop_frames : int
        Window hop [frames]; window ``j`` is centred on frame ``(j + 0.5) * hop_frames``.
    span_r, span_p : int
        Frames over which ``r`` and ``p`` are computed (centred on the window).
    candidates : ndarray of bool, shape (m,), optional
        Windows whose periodicity is needed (others get ``p = nan``); default all.
    r_range : (float, float), optional
        Periodicity only where ``r_range[0] < r < r_range[1]`` (a window that fails the
        impulsiveness test needs no periodicity: it is not granular anyway).

    Returns
    -------
    r, p : ndarray, float32, shape (m,) with ``m = n // hop_frames``
        Impulsiveness and periodicity per window (nan where undefined: silence).
    """
    a = np.asarray(mean_abs)
    n = len(a)
    m = n // hop_frames
    centres = (np.arange(m) * hop_frames + hop_frames // 2).astype(np.int64)
    # window sums from sums over blocks of q frames (a few passes over the frames, no full-length
    # float64 temporaries); q divides both the hop's half and the span
    q = math.gcd(max(1, hop_frames // 2), span_r)
    nb = n // q
    ca = _cumsum0(a[: nb * q].reshape(nb, q).sum(axis=1, dtype=np.float64))
    cs = _cumsum0(np.asarray(mean_sq)[: nb * q].reshape(nb, q).sum(axis=1, dtype=np.float64))
    k = span_r // q
    first = np.clip((centres - span_r // 2) // q, 0, max(0, nb - k))
    last = np.minimum(first + k, nb)
    sum_a, sum_s = ca[last] - ca[first], cs[last] - cs[first]
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (sum_a / ((last - first) * q)) / np.sqrt(sum_s / ((last - first) * q))
    p = np.full(m, np.nan)
    lag0 = max(1, int(round(PERIOD_LAGS_S[0] / frame_s)))
    lag1 = max(lag0, int(round(PERIOD_LAGS_S[1] / frame_s)))
    if n >= span_p and lag1 < span_p:
        want = np.ones(m, bool) if candidates is None else np.asarray(candidates, bool)
        if r_range is not None:
            with np.errstate(invalid="ignore"):
                want = want & (r > r_range[0]) & (r < r_range[1])
        idx = np.flatnonzero(want)
        view = np.lib.stride_tricks.sliding_window_view(a.astype(np.float32, copy=False), span_p)
        for c0 in range(0, len(idx), _CHUNK):  # bounded memory: _CHUNK x span_p values at a time
            part = idx[c0 : c0 + _CHUNK]
            z = view[np.clip(centres[part] - span_p // 2, 0, n - span_p)]
            z = z - z.mean(axis=1, keepdims=True)
            var = np.einsum("ij,ij->i", z, z)
            best = np.full(len(part), -np.inf)
            for lag in range(lag0, lag1 + 1):
                np.maximum(best, np.einsum("ij,ij->i", z[:, lag:], z[:, :-lag]), out=best)
            with np.errstate(divide="ignore", invalid="ignore"):
                p[part] = best / var
    return r.astype(np.float32), p.astype(np.float32)


def _cumsum0(x):
    """Cumulative sum in float64 with a leading 0 (window sums by differences), one array."""
    out = np.empty(len(x) + 1, np.float64)
    out[0] = 0.0
    np.cumsum(x, dtype=np.float64, out=out[1:])
    return out
