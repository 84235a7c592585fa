"""``hopperlab audio durations``: recordings -> per-avalanche start, end, duration."""

import argparse
import csv
import io
import json
import sys

__all__ = ["register", "durations", "format_events", "add_detection_options", "DETECTION_OPTIONS"]


def _channel(text):
    if text == "mix":
        return "mix"
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a 0-based channel number or 'mix', got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"channel must be >= 0, got {value}")
    return value


def register(subparsers):
    """Add ``audio durations`` to the ``hopperlab`` parser."""
    from hopperlab.cli import add_group

    sub = add_group(subparsers, "audio", help="microphone recordings -> discharge durations")
    p = sub.add_parser(
        "durations",
        help="avalanche intervals (start, end, duration) of one recording or its segments",
        description=(
            "Detect avalanches in a recording: moving-filter band-pass, rectified 1 ms envelope, levels from the "
            "recording (Otsu: noise floor, flow level), hysteresis, hammer-ring rejection, and a granular test "
            "(impulsive, not voiced, lasting) that keeps speech, fans and footsteps out of the flows. Each event "
            "carries its contrast and granular share; the JSON adds the other loud sound (noise) and the "
            "recording's quality figure. Several RECs are segments played back to back (time counts from the "
            "first frame of the first)."
        ),
    )
    p.add_argument("recordings", nargs="+", metavar="REC", help="audio file(s) (WAV, FLAC, OGG...)")
    p.add_argument("--strikes", metavar="HAMMER_CSV",
                   help="bench hammer.csv (audio_time_s): attribute each avalanche to its strike")
    p.add_argument("--format", choices=("csv", "json"), default="csv")
    p.add_argument("-o", "--output", metavar="FILE", help="write here (atomically) instead of stdout")
    p.add_argument("--plot", metavar="FILE.png", help="also draw S1, F(S1), envelope and pulses")
    p.add_argument("--plot-window", nargs=2, type=float, metavar=("START", "END"),
                   help="time window of the figure [s] (default: around the first event)")
    add_detection_options(p)
    p.set_defaults(func=_main)


def add_detection_options(p, *, attach_default=1.0, attach_help=None):
    """The detection options of ``audio durations`` (``--channel``, ``--centre-hz``, ... ``--blocksize``),
    shared with ``hopperlab bench analyze``; their names are :data:`DETECTION_OPTIONS`."""
    p.add_argument("--channel", type=_channel, default="mix", metavar="N|mix",
                   help="0-based channel to analyse, or mix = mean of all channels (default)")
    p.add_argument("--centre-hz", type=float, default=5000.0,
                   help="centre of the pre-filter band [Hz] (default 5000: 2.8-8.3 kHz at 44.1 kHz)")
    p.add_argument("--on-db", type=float, help="fixed on level [dB re full scale] (default: automatic)")
    p.add_argument("--off-db", type=float, help="fixed off level [dB re full scale] (default: automatic)")
    p.add_argument("--smooth-s", type=float, default=0.01, help="envelope smoothing [s] (default 0.01)")
    p.add_argument("--min-gap-s", type=float, default=0.08, help="merge pulses closer than this [s] (default 0.08)")
    p.add_argument("--min-duration-s", type=float, default=0.05,
                   help="drop unattached pulses shorter than this [s] (default 0.05)")
    p.add_argument("--attach-s", type=float, default=attach_default,
                   help=attach_help or "a flow starting this long [s] after a strike belongs to it (default 1)")
    p.add_argument("--level-only", dest="granular", action="store_false",
                   help="no granular test: every loud pulse that is not a ring is a flow (quiet rooms only)")
    p.add_argument("--blocksize", type=int, default=1 << 16, help="frames per read block (default 65536)")


def format_events(result, fmt):
    """The result as CSV text (one row per event) or the JSON document of DESIGN §4."""
    from hopperlab.fileio import json_safe

    if fmt == "json":
        return json.dumps(json_safe(result.to_dict()), indent=2, allow_nan=False) + "\n"
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = result.columns
    w.writerow(cols)
    for ev in result.events:
        row = []
        for c in cols:
            v = ev.get(c)
            row.append("" if v is None else "true" if v is True else "false" if v is False
                       else v if isinstance(v, str) else repr(v))
        w.writerow(row)
    return buf.getvalue()


def durations(recordings, *, strikes=None, channel="mix", fmt="csv", output=None, plot=None, plot_window=None,
              progress=False, **params):
    """Run the detection, write the table (``output`` or return it) and the figure.

    Returns
    -------
    result : AvalancheResult
    text : str
        The formatted table (also written to ``output`` when given).
    """
    from hopperlab.audio.detect import detect_avalanches
    from hopperlab.fileio import atomic_write

    result = detect_avalanches(recordings, strikes=strikes, channel=channel, progress=progress, **params)
    text = format_events(result, fmt)
    if plot:  # before the table, so a bad --plot-window leaves no output behind
        from hopperlab.audio.plot import plot_detection

        plot_detection(result, plot, plot_window)
    if output:
        atomic_write(output, text)
    return result, text


#: Keyword arguments of :func:`hopperlab.audio.detect.detect_avalanches` set by :func:`add_detection_options`
#: (besides ``channel``).
DETECTION_OPTIONS = ("centre_hz", "on_db", "off_db", "smooth_s", "min_gap_s", "min_duration_s", "attach_s", "granular",
                     "blocksize")


def _main(args):
    result, text = durations(
        args.recordings, strikes=args.strikes, channel=args.channel, fmt=args.format, output=args.output,
        plot=args.plot, plot_window=args.plot_window, progress=sys.stderr.isatty(),
        **{name: getattr(args, name) for name in DETECTION_OPTIONS},
    )
    if not args.output:
        sys.stdout.write(text)
    q = result.quality
    if q.get("verdict") in ("poor", "fair"):
        contrast = "n/a" if q.get("contrast_db") is None else f"{q['contrast_db']:.1f} dB"
        print(f"hopperlab: warning: recording quality {q['verdict']}: flow-to-background contrast {contrast}, "
              f"{100 * q['non_granular_share']:.0f}% loud non-granular sound; flows may be missed or cut short",
              file=sys.stderr)
    outside = result.params.get("strikes_outside_recording")
    if outside:
        print(f"hopperlab: warning: {outside} strike(s) after the end of the recording were not analysed",
              file=sys.stderr)
    return 0
