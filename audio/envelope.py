"""Stage 1 and the levels: samples -> 1 ms envelope frames -> noise floor, flow level, thresholds.

The envelope S2 of the paper's supplement, built from moving filters (the supplement's
"moving filter F") so that it costs a few array passes per sample and a block-wise pass over
hours of audio gives exactly the frames a whole-file pass gives:

1. low-pass and decimate: sum of ``M`` consecutive samples (``M = round(fs / 22050)``: 2 at
   44.1/48 kHz, 1 below 33 kHz): a moving sum, first null at ``fs / M``;
2. band-pass: the lag-``k`` difference applied twice, ``y[n] = d[n] - 2 d[n-k] + d[n-2k]``,
   gain ``4 sin^2(pi f k / fs_M)``: zero at DC, peak at ``centre_hz = fs_M / (2k)``
   (``k = round(fs_M / (2 * centre_hz))``), half-gain band ``[fs_M/(4k), 3 fs_M/(4k)]``
   (2.8-8.3 kHz at 44.1 kHz), and 74 dB below the peak at 50 Hz, 46 dB at 250 Hz: DC, mains
   hum and its harmonics are gone, and so is the hiss near the Nyquist frequency;
3. rectify and average ``|y|`` over hops of ~``hop_s`` (1 ms): one frame per hop.

16-bit input runs in exact int32 arithmetic, other input in float32; every step is
element-wise with its state (decimation remainder, the last 2k samples, partial hop)
carried across blocks, so the frames do not depend on the block size.

Then, on the whole frame array (4 bytes per frame, 14 MB per hour at 1 ms): a centred
moving average over ``smooth_s``, converted to dB (``20 log10``, dB re full scale), and the
levels: Otsu's split of the dB histogram separates the noise-floor frames from the loud ones;
the floor is the median of the quiet class, the flow level the median of the loud class.
"""

import numpy as np

from hopperlab.errors import InputError

#: The lowest sample rate the audio analysis accepts [Hz]: below it the band-pass (centred near
#: 5 kHz, at most the Nyquist frequency) cannot reach the granular collision band above the mains
#: hum and its low harmonics. The lab records at 44.1 kHz; the virtual bench at 8 kHz.
MIN_SAMPLE_RATE_HZ = 8000

#: Default centre of the band-pass F [Hz]: the middle of the granular collision band (2.8-8.3 kHz at 44.1 kHz).
CENTRE_HZ = 5000.0
#: Default envelope frame length [s] (the exact one is the nearest whole number of decimated samples).
FRAME_S = 0.001

__all__ = ["EnvelopeStream", "smooth_db", "estimate_levels", "SILENCE_DB", "MIN_SAMPLE_RATE_HZ", "CENTRE_HZ",
           "FRAME_S"]

SILENCE_DB = -200.0  # dB value given to digital silence (envelope exactly 0)


class EnvelopeStream:
    """Block-wise filtered, rectified, hop-averaged envelope with state across blocks.

    Parameters
    ----------
    sample_rate : int
        [Hz], at least 8000.
    centre_hz : float
        Target centre of the band-pass F [Hz]; the one used is :attr:`centre_hz` (at most the
        decimated Nyquist frequency, where F is a high-pass).
    hop_s : float
        Target frame length [s]; the exact one is :attr:`frame_s`.
    integer : bool
        Input samples are integers (16-bit PCM, or sums of them over channels): F then runs
        in exact int32 arithmetic, else in float32.
    input_scale : float
        Factor from input units to full scale (1/32768 for int16; divide by the channel
        count for a channel sum).
    """

    def __init__(self, sample_rate, centre_hz=CENTRE_HZ, hop_s=FRAME_S, *, integer=False, input_scale=1.0):
        if sample_rate < MIN_SAMPLE_RATE_HZ:
            raise InputError(f"sample rate {sample_rate} Hz is below the {MIN_SAMPLE_RATE_HZ} Hz this analysis needs")
        self.sample_rate = int(sample_rate)
        self.decimation = max(1, int(round(self.sample_rate / 22050)))
        rate_d = self.sample_rate / self.decimation
        if not float(centre_hz) >= 500.0:
            raise InputError(f"centre_hz must be >= 500 Hz, got {centre_hz}")
        if not 0 < hop_s <= 0.05:
            raise InputError(f"hop_s must be in (0, 0.05] s, got {hop_s}")
        self.lag = max(1, int(round(rate_d / (2 * float(centre_hz)))))
        self.centre_hz = rate_d / (2 * self.lag)
        self.band_hz = (rate_d / (4 * self.lag), min(rate_d / 2, 3 * rate_d / (4 * self.lag)))
        self.hop_d = max(1, int(round(hop_s * rate_d)))
        self.hop = self.hop_d * self.decimation
        self.frame_s = self.hop / self.sample_rate
        self._acc = np.dtype(np.int32 if integer else np.float32)
        self._dec_rest = None  # undecimated samples left from the last block
        self._hist = None  # last 2k decimated samples
        self._hop_rest = np.zeros(0, self._acc)
        self._skip = self.lag  # outputs before the first sample's centre (group delay k)
        self.output_scale = float(input_scale)
        self._scale = np.float32(self.output_scale / (self.hop_d * self.decimation))
        self.frames_out = 0

    @property
    def filtered_rate(self):
        """Sample rate of :meth:`filter`'s output [Hz]."""
        return self.sample_rate / self.decimation

    def _decimate_into(self, x, head):
        """Decimated samples of ``x`` written after ``head`` (the filter history) in one array."""
        m = self.decimation
        if self._dec_rest is not None and len(self._dec_rest):
            x = np.concatenate([self._dec_rest, x])
        n = len(x) // m * m
        self._dec_rest = x[n:].copy()
        buf = np.empty(len(head) + n // m, self._acc)
        buf[: len(head)] = head
        out = buf[len(head) :]
        if m == 1:
            out[:] = x
        elif m == 2 and x.dtype == np.int16 and x.flags.c_contiguous:
            # pairs of int16 read as one int32: its halves, sign-extended, by shifts
            v = x[:n].view(np.int32)
            lo = np.left_shift(v, 16)
            np.right_shift(lo, 16, out=lo)
            np.right_shift(v, 16, out=out)
            out += lo
        else:
            np.add(x[0:n:m], x[1:n:m], out=out, dtype=self._acc)
            for j in range(2, m):
                out += x[j:n:m]
        return buf

    def filter(self, x):
        """Low-pass/decimate and band-pass the next samples.

        Returns F(S1) at :attr:`filtered_rate` in the accumulator dtype, in units of
        :attr:`output_scale` full scale. Output sample j is centred on decimated input
        sample j (the filter's delay of ``k`` samples is dropped at the start).
        """
        k = self.lag
        if self._hist is None:
            if len(x) == 0:
                return np.zeros(0, self._acc)
            # the signal before its start is held at its first value
            self._hist = np.full(2 * k, x[0], self._acc) * self.decimation
        buf = self._decimate_into(x, self._hist)
        n = len(buf) - 2 * k
        if n == 0:
            return buf[:0]
        self._hist = buf[-2 * k :].copy()
        e = buf[k:] - buf[:-k]
        y = e[k:] - e[:-k]
        if self._skip:
            drop = min(self._skip, n)
            self._skip -= drop
            y = y[drop:]
        return y

    def push(self, x):
        """Feed the next samples; return the frames completed, float32 mean ``|F|`` [full scale]."""
        return self._push(x, False)

    def push_power(self, x):
        """Like :meth:`push`, also the frames' mean ``F^2`` [full scale^2] (float32).

        The pair gives the impulsiveness ``mean|F| / rms(F)`` of any span of frames
        (:mod:`hopperlab.audio.granular`).
        """
        return self._push(x, True)

    def _push(self, x, power):
        y = self.filter(x)
        if len(self._hop_rest):
            y = np.concatenate([self._hop_rest, y])
        n = len(y) // self.hop_d * self.hop_d
        self._hop_rest = y[n:].copy()
        if n == 0:
            empty = np.zeros(0, np.float32)
            return (empty, empty.copy()) if power else empty
        rows = y[:n].reshape(-1, self.hop_d)
        sq = None
        if power:
            if self._acc.kind == "i":
                # float32 products summed per row by einsum: a row's result depends on its values
                # only, not on the block it came from
                wide = rows.astype(np.float32)
                sq = np.einsum("ij,ij->i", wide, wide).astype(np.float64)
            else:  # float32 squares are exact in float64; sum left to right (block-size independent)
                wide = rows.astype(np.float64)
                sq = _row_sums(wide * wide)
        rows = np.abs(rows, out=rows)
        # integers add exactly in any order (einsum: 5x faster than a sum over a short axis);
        # floats left to right, the same whatever block a row came from
        frames = (np.einsum("ij->i", rows) if self._acc.kind == "i" else _row_sums(rows)).astype(np.float32)
        frames *= self._scale
        self.frames_out += len(frames)
        if power:
            sq *= (self.output_scale / self.decimation) ** 2 / self.hop_d
            return frames, sq.astype(np.float32)
        return frames


def _row_sums(rows):
    """Sum each row left to right (fixed order: same result whatever block a row came from)."""
    out = rows[:, 0].copy()
    for j in range(1, rows.shape[1]):
        out += rows[:, j]
    return out


def smooth_db(frames, width):
    """Centred moving average over ``width`` frames (odd, edges held), in dB re full scale.

    Returns
    -------
    linear : ndarray, float32
        Smoothed envelope [full scale].
    db : ndarray, float32
        ``20 log10(linear)``, :data:`SILENCE_DB` where the envelope is exactly 0.
    """
    f = np.asarray(frames, np.float32)
    n, half = len(f), width // 2
    padded = np.concatenate([np.full(half, f[0], np.float32), f, np.full(half, f[-1], np.float32)])
    linear = padded[:n].copy()
    for j in range(1, width):  # width shifted adds: cheaper than a cumulative sum, and exact order
        linear += padded[j : j + n]
    linear *= np.float32(1.0 / width)
    with np.errstate(divide="ignore"):
        db = np.log10(linear)
    db *= np.float32(20.0)
    db[~(linear > 10.0 ** (SILENCE_DB / 20))] = SILENCE_DB
    return linear, db


def _histogram(values, bin_db):
    """Counts of ``values`` in bins of ``bin_db`` from ``values.min()`` (bincount: fast)."""
    lo = float(values.min())
    idx = ((values - np.float32(lo)) * np.float32(1.0 / bin_db)).astype(np.int32)
    return np.bincount(idx), lo


def _otsu_index(counts):
    """Index of the first bin of the upper class maximising the between-class variance."""
    centers = np.arange(len(counts), dtype=np.float64)
    w0 = np.cumsum(counts, dtype=np.float64)
    s0 = np.cumsum(counts * centers)
    total, stotal = w0[-1], s0[-1]
    w1 = total - w0
    valid = (w0 > 0) & (w1 > 0)
    between = np.zeros(len(counts))
    m0 = s0[valid] / w0[valid]
    m1 = (stotal - s0[valid]) / w1[valid]
    between[valid] = w0[valid] * w1[valid] * (m0 - m1) ** 2
    return int(np.argmax(between)) + 1


def _quantile(counts, q):
    """Bin position (fractional, bin centres at i + 0.5) of quantile ``q`` of a histogram."""
    c = np.cumsum(counts, dtype=np.float64)
    target = q * c[-1]
    i = int(np.searchsorted(c, target))
    before = c[i - 1] if i else 0.0
    return i + (target - before) / max(counts[i], 1)


def estimate_levels(db, *, on_margin_db=10.0, off_margin_db=4.0, min_contrast_db=8.0, bin_db=0.1):
    """Noise floor, flow level and hysteresis thresholds from the recording's own envelope.

    Parameters
    ----------
    db : ndarray
        Smoothed envelope [dB re full scale], :data:`SILENCE_DB` for digital silence.
    on_margin_db, off_margin_db : float
        On and off levels above the noise floor [dB]. When the flow stands less than
        ``2 * on_margin_db`` above the floor (but at least ``min_contrast_db``), the on level
        is the midpoint between floor and flow instead, and the off level at most half the
        on margin.
    min_contrast_db : float
        Below this flow-to-floor contrast there is no separate flow class (noise only).
    bin_db : float
        Histogram resolution [dB] of the levels.

    Returns
    -------
    dict
        ``noise_floor_db`` (median of the quiet class), ``noise_spread_db`` (its interquartile
        range / 1.349), ``flow_db`` (median of the loud class, None if no flow class),
        ``contrast_db``, ``otsu_db``, ``on_db``, ``off_db``; all None for a digitally
        silent recording.
    """
    live = db[db > SILENCE_DB]
    none = dict.fromkeys(("noise_floor_db", "noise_spread_db", "flow_db", "contrast_db", "otsu_db", "on_db", "off_db"))
    if len(live) == 0:
        return none
    counts, lo = _histogram(live, bin_db)
    split = _otsu_index(counts) if len(counts) >= 3 else len(counts)
    quiet, loud = counts[:split], counts[split:]
    if quiet.sum() == 0:
        quiet, loud = counts, counts[:0]

    def level(c, q, offset=0):
        return float(lo + (offset + _quantile(c, q)) * bin_db)

    floor = level(quiet, 0.5)
    spread = (level(quiet, 0.75) - level(quiet, 0.25)) / 1.349
    flow = level(loud, 0.5, split) if loud.sum() else floor
    contrast = flow - floor
    if contrast >= 2 * on_margin_db or contrast < min_contrast_db:
        on_margin = on_margin_db
    else:
        on_margin = contrast / 2
    off_margin = min(off_margin_db, on_margin / 2)
    return {
        "noise_floor_db": floor,
        "noise_spread_db": spread,
        "flow_db": flow if contrast >= min_contrast_db else None,
        "contrast_db": contrast,
        "otsu_db": float(lo + split * bin_db),
        "on_db": floor + on_margin,
        "off_db": floor + off_margin,
    }
