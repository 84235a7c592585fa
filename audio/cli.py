"""``hopperlab audio durations``: recordings -> per-avalanche start, end, duration."""

import csv
import io
import json
import sys

from hopperlab.audio.options import DETECTION_OPTIONS, add_detection_options
from hopperlab.output import add_force_option

__all__ = ["register", "durations", "format_events"]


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
    add_force_option(p)
    p.set_defaults(func=_main)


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

    A recording that is silent throughout (every sample 0, or constant) is an error, not a table:
    it holds no flow and no ring, so each strike would read as a zero-length discharge.

    Returns
    -------
    result : AvalancheResult
    text : str
        The formatted table (also written to ``output`` when given).
    """
    from hopperlab.audio.detect import detect_avalanches
    from hopperlab.errors import InputError
    from hopperlab.fileio import atomic_write

    result = detect_avalanches(recordings, strikes=strikes, channel=channel, progress=progress, **params)
    if result.quality["verdict"] == "silent":
        p = result.params
        mixed = (f" (the mean of its {p['channels']} channels: channels in anti-phase cancel; try --channel 0)"
                 if p["channel"] == "mix" and p["channels"] > 1 else "")
        raise InputError(f"{', '.join(p['files'])}: silent throughout{mixed} (every sample 0, or constant): nothing "
                         "can be measured; is the microphone plugged in and unmuted?")
    text = format_events(result, fmt)
    if plot:  # before the table, so a bad --plot-window leaves no output behind
        from hopperlab.audio.plot import plot_detection

        plot_detection(result, plot, plot_window)
    if output:
        atomic_write(output, text)
    return result, text


def _main(args):
    from hopperlab.fileio import check_outputs

    check_outputs([args.output, args.plot], inputs=[*args.recordings, args.strikes], force=args.force)
    result, text = durations(
        args.recordings, strikes=args.strikes, channel=args.channel, fmt=args.format, output=args.output,
        plot=args.plot, plot_window=args.plot_window, progress=sys.stderr.isatty(),
        **{name: getattr(args, name) for name in DETECTION_OPTIONS},
    )
    if not args.output:
        sys.stdout.write(text)
    for seg in result.params["segments"]:
        if seg["declared_frames"]:
            print(f"hopperlab: warning: {seg['file']}: cut short: its header promises {seg['declared_frames']} "
                  f"frames, the file holds {seg['frames']}; the frames present were analysed", file=sys.stderr)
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
