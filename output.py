"""Machine output of the reduction commands: CSV or JSON, to stdout or atomically to a file."""

import csv
import io
import json
import math
import sys

from hopperlab.fileio import atomic_write, json_safe

__all__ = ["records_csv", "json_text", "emit", "add_force_option"]


def _cell(value):
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return value


def records_csv(records, columns):
    """CSV text of ``records`` (mappings) with ``columns`` first, then any other key seen."""
    extra = []
    for rec in records:
        extra.extend(k for k in rec if k not in columns and k not in extra)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(columns) + extra)
    for rec in records:
        w.writerow([_cell(json_safe(rec.get(c))) for c in list(columns) + extra])
    return buf.getvalue()


def json_text(obj):
    """Indented JSON with NaN/inf written as null."""
    return json.dumps(json_safe(obj), indent=2, allow_nan=False) + "\n"


def emit(text, path=None):
    """Write ``text`` to ``path`` atomically, or to stdout when ``path`` is None or "-"."""
    if path is None or str(path) == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
    else:
        atomic_write(path, text)


def add_force_option(parser):
    """``--force``: the one option, on every command that writes files a user names, that allows
    replacing an existing output (checked by :func:`hopperlab.fileio.check_outputs`)."""
    parser.add_argument("--force", action="store_true",
                        help="replace output files that exist (always atomically; never an input)")
