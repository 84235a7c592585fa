"""The audio detector's parameters as command-line options, for every command that runs it.

``hopperlab audio durations`` and the bench reduction's command (``hopperlab bench analyze``) take the
same options, defined once here; :data:`DETECTION_OPTIONS` names the keyword arguments of
:func:`hopperlab.audio.detect.detect_avalanches` they set. A module of its own, not part of
:mod:`hopperlab.audio.cli`, so that the acquisition package's command line needs no other
package's command-line module.
"""

import argparse

from hopperlab.audio.envelope import CENTRE_HZ

__all__ = ["add_detection_options", "DETECTION_OPTIONS"]

#: Keyword arguments of :func:`hopperlab.audio.detect.detect_avalanches` set by :func:`add_detection_options`
#: (besides ``channel``).
DETECTION_OPTIONS = ("centre_hz", "on_db", "off_db", "smooth_s", "min_gap_s", "min_duration_s", "attach_s", "granular",
                     "blocksize")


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


def add_detection_options(p, *, attach_default=1.0, attach_help=None):
    """The detection options of ``audio durations`` (``--channel``, ``--centre-hz``, ... ``--blocksize``),
    shared with ``hopperlab bench analyze``; their names are :data:`DETECTION_OPTIONS`."""
    p.add_argument("--channel", type=_channel, default="mix", metavar="N|mix",
                   help="0-based channel to analyse, or mix = mean of all channels (default)")
    p.add_argument("--centre-hz", type=float, default=CENTRE_HZ,
                   help=f"centre of the pre-filter band [Hz] (default {CENTRE_HZ:g}: 2.8-8.3 kHz at 44.1 kHz)")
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
