"""The imaging rig's tables: ``images.csv`` (raw, one row per image) and the h_clog tables.

Raw, written by the rig (:mod:`hopperlab.acquisition.rig`) as it goes, one row appended and
fsynced per image or fault (a crash leaves at most a torn last line, skipped when read):

- ``images.csv`` (:data:`IMAGE_COLUMNS`): ``index`` (the run's numbering), ``height_index`` and
  ``obstacle_height_d`` (the scanned height h [d]), ``image`` (its number at that height),
  ``file`` (relative to the run directory, ``images/<height_dir_name(h)>/...png``; empty in a
  fault row), ``host_time_s``, ``utc``, ``stage_um``/``target_um`` (stage position reached and
  asked for [µm]), ``tip_height_d`` (rod tip while imaged, h + δh [d]), ``status`` (``ok`` or the
  fault), ``session``, ``note``.
- ``virtual_truth.csv`` (:data:`RIG_TRUTH_COLUMNS`, ``--simulate`` only): the virtual rig's
  arch behind every image.

Reduced, written whole and atomically by :func:`write_hclog_tables` (the reduction is
:mod:`hopperlab.imaging.rig_run`), read by :func:`read_hclog_tables` (the arch analysis,
:mod:`hopperlab.analysis.arches`):

- ``hclog_images.csv`` (:data:`HCLOG_IMAGE_COLUMNS`): h_clog [d] of every ``ok`` image, or its error.
- ``hclog_by_height.csv`` (:data:`HCLOG_HEIGHT_COLUMNS`): per height, ⟨h_clog⟩ with its
  Student-t interval and that interval's level ``ci_level`` (absent from tables reduced before
  it was recorded: :data:`HCLOG_LATER_COLUMNS`), spread, median and the share of arches at the
  orifice.
- ``p_hclog_by_height.csv`` (:data:`PHIST_COLUMNS`): p(h_clog) per height, one row per bin
  (the bins of :data:`HIST_COLUMNS`, also the columns of ``hopperlab imaging hclog --hist-csv``).
"""

from pathlib import Path

from hopperlab.errors import InputError
from hopperlab.fileio import atomic_write, csv_rows, read_text
from hopperlab.rundir.benchlogs import check_numbers, read_rows

__all__ = ["IMAGE_COLUMNS", "RIG_TRUTH_COLUMNS", "HIST_COLUMNS", "HCLOG_IMAGE_COLUMNS", "HCLOG_HEIGHT_COLUMNS",
           "HCLOG_LATER_COLUMNS", "PHIST_COLUMNS", "HCLOG_FILES", "height_dir_name", "read_image_rows", "write_hclog_tables",
           "read_hclog_tables"]

IMAGE_COLUMNS = ["index", "height_index", "obstacle_height_d", "image", "file", "host_time_s", "utc",
                 "stage_um", "target_um", "tip_height_d", "status", "session", "note"]
RIG_TRUTH_COLUMNS = ["index", "file", "clog_id", "tip_height_d", "h_clog_d", "at_tip"]
#: one bin of p(h_clog): edges and centre [d], count, density [1/d]
HIST_COLUMNS = ["h_low_d", "h_high_d", "h_center_d", "count", "p_per_d"]
HCLOG_IMAGE_COLUMNS = ["file", "obstacle_height_d", "image", "stage_um", "tip_height_d", "h_clog_d", "error"]
HCLOG_HEIGHT_COLUMNS = ["obstacle_height_d", "imaging_tip_height_d", "n_images", "n_measured", "mean_h_clog_d",
                        "ci_low_d", "ci_high_d", "ci_level", "std_d", "median_d", "p_at_orifice"]
#: Columns added to the reduced tables later: a table without them still reads (the value unknown).
HCLOG_LATER_COLUMNS = {"ci_level"}
PHIST_COLUMNS = ["obstacle_height_d", *HIST_COLUMNS]
#: key of the reduction's document -> (file name, columns)
HCLOG_FILES = {"heights": ("hclog_by_height.csv", HCLOG_HEIGHT_COLUMNS),
               "histograms": ("p_hclog_by_height.csv", PHIST_COLUMNS),
               "images": ("hclog_images.csv", HCLOG_IMAGE_COLUMNS)}


def height_dir_name(h_d):
    """Directory (and file prefix) of one obstacle height: ``h2.50d``."""
    return f"h{h_d:.2f}d"


def read_image_rows(run_dir, *, need_header=False):
    """Rows of ``images.csv`` as dicts of strings (a torn last line left by a crash is skipped),
    their numbers checked (finite; integers where counted).

    Parameters
    ----------
    run_dir : path-like
    need_header : bool
        Refuse a file without even its header line (the reduction); without it, such a file (a crash
        before the first line was complete, which ``--resume`` continues) has no rows.

    Raises
    ------
    InputError
        No ``images.csv`` (not an imaging-rig run), not text, empty with ``need_header``, or a column missing.
    """
    path = Path(run_dir) / "images.csv"
    if not path.exists():
        raise InputError(f"{path}: no such file (not an imaging-rig run?)")
    rows = read_rows(path, IMAGE_COLUMNS)
    if need_header and not rows and not read_text(path, "a text CSV file").partition("\n")[0].strip():
        raise InputError(f"{path}: empty, not even its header line (a run stopped before its first image, or "
                         f"not written by 'rig acquire')")
    check_numbers(path, _IMAGE_NUMBERS, rows)
    return rows


# the numbers of images.csv the reduction uses: (required, integer, bounds); a failed capture has
# no stage position or tip height
_IMAGE_NUMBERS = {"index": (True, True, (0, None)), "height_index": (True, True, (0, None)),
                  "obstacle_height_d": (True, False, None), "image": (True, True, (0, None)),
                  "stage_um": (False, False, None), "tip_height_d": (False, False, None)}


def write_hclog_tables(doc, out_dir):
    """Write the three h_clog tables of ``doc`` (keys of :data:`HCLOG_FILES`) into ``out_dir``, atomically.

    Returns
    -------
    dict
        The same keys -> the path written.
    """
    from hopperlab.output import records_csv

    paths = {}
    for key, (name, columns) in HCLOG_FILES.items():
        paths[key] = Path(out_dir) / name
        atomic_write(paths[key], records_csv(doc[key], columns))
    return paths


# table key -> column -> (required, integer, (low, high) or None) for check_numbers. Required are
# what the arch analysis draws; a cell the reduction leaves empty (no image measured at a height,
# one image: no interval) is not; it never writes "nan" or "inf" (records_csv leaves such a cell
# empty), so those are damage
_HCLOG_NUMBERS = {
    "heights": {"obstacle_height_d": (True, False, None), "imaging_tip_height_d": (False, False, None),
                "n_images": (False, True, (0, None)), "n_measured": (False, True, (0, None)),
                "mean_h_clog_d": (False, False, None), "ci_low_d": (False, False, None),
                "ci_high_d": (False, False, None), "ci_level": (False, False, (0, 1)),
                "std_d": (False, False, (0, None)), "median_d": (False, False, None),
                "p_at_orifice": (False, False, (0, 1))},
    "histograms": {"obstacle_height_d": (True, False, None), "h_low_d": (True, False, None),
                   "h_high_d": (True, False, None), "h_center_d": (True, False, None),
                   "count": (False, True, (0, None)), "p_per_d": (True, False, (0, None))},
    "images": {"obstacle_height_d": (True, False, None), "image": (False, True, (0, None)),
               "stage_um": (False, False, None), "tip_height_d": (False, False, None),
               "h_clog_d": (False, False, None)},
}


def read_hclog_tables(run_dir):
    """The h_clog tables of a reduced rig run as DataFrames, their numbers checked.

    Returns
    -------
    dict
        ``heights`` (required), ``histograms`` and ``images`` (None when the file is absent).

    Raises
    ------
    InputError
        No ``hclog_by_height.csv`` (the run was not reduced), a directory or an empty file in a
        table's place, a table that is not a readable CSV, one that lacks a column, or a cell that
        is not a finite number where one belongs (the message names the file, the line and the column).
    """
    import io

    import pandas as pd

    run_dir = Path(run_dir)
    out = {}
    for key, (name, columns) in HCLOG_FILES.items():
        path = run_dir / name
        if not path.exists():
            if key == "heights":
                raise InputError(f"{path}: no such file (run 'hopperlab rig hclog {run_dir}' first)")
            out[key] = None
            continue
        lines = read_text(path, "a text CSV file").splitlines()
        if not lines or not lines[0].strip():
            raise InputError(f"{path}: empty, not even a header (run 'hopperlab rig hclog {run_dir}' again)")
        header = csv_rows(lines[:1], path)[0]
        missing = [c for c in columns if c not in header and c not in HCLOG_LATER_COLUMNS]
        if missing:
            raise InputError(f"{path}: missing column(s) {', '.join(missing)}")
        rows = csv_rows(lines, path, dicts=True)
        for line, row in enumerate(rows, start=2):
            # csv.DictReader keys the fields beyond the header's None, and gives a short row's missing ones None
            n = len(header) + len(row[None]) if None in row else sum(v is not None for v in row.values())
            if n != len(header):
                raise InputError(f"{path}: line {line}: {n} fields, the header has {len(header)} (a damaged table?)")
        check_numbers(path, _HCLOG_NUMBERS[key], rows)
        try:
            table = pd.read_csv(io.StringIO("\n".join(lines) + "\n"))
        except (pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
            raise InputError(f"{path}: not a readable CSV ({exc})") from None
        out[key] = table
    return out
