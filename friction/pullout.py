"""Read a table of rod pull-out tests (Supplement, "Friction measurements").

One row per pull-out. Required columns: ``material``, ``rod_diameter_mm`` and the
two loads, each either as a force or as the mass hung:

- normal load: ``normal_force_N`` or ``normal_mass_g``
- tension at which the rod slid: ``tension_N`` or ``tension_mass_g``

Masses are converted with standard gravity. Other columns are kept as text.

Plausibility: a load above :data:`MAX_FORCE_N` is refused for the whole table (the usual cause
is grams under a ``_N`` header), and so is a rod wider than :data:`MAX_ROD_DIAMETER_MM` (micrometres
under the ``_mm`` header); a row whose tension exceeds :data:`MU_MAX` times its normal
load is left out with its reason (a rod among beads slides at μ ~ 0.01-0.1; the usual cause is
swapped columns).
"""

import math
from pathlib import Path

from hopperlab.errors import InputError
from hopperlab.fileio import csv_rows, read_text

__all__ = ["STANDARD_GRAVITY", "MAX_FORCE_N", "MAX_ROD_DIAMETER_MM", "MU_MAX", "read_pullouts"]

STANDARD_GRAVITY = 9.80665  # m/s²
#: The largest load a pull-out test plausibly uses [N] (20 kg hung; the paper's plate: up to 3 kg).
MAX_FORCE_N = 200.0
#: The widest rod a pull-out test plausibly uses [mm]: the paper's rods pass through holes in a box
#: 75 mm deep, among beads of 2-2.5 mm; its obstacles are 0.3-3 grain diameters.
MAX_ROD_DIAMETER_MM = 50.0
#: The largest plausible F_T / F_N of one test.
MU_MAX = 1.0

_LOADS = {"normal_force_N": ("normal_force_N", "normal_mass_g"), "tension_N": ("tension_N", "tension_mass_g")}


def _positive(text, what):
    t = text.strip()
    if not t:
        return None, f"{what} is empty"
    try:
        v = float(t)
    except ValueError:
        return None, f"{what} is not a number: {t!r}"
    if not math.isfinite(v):
        return None, f"{what} is not finite: {t!r}"
    if v <= 0:
        return None, f"{what} must be > 0, got {v:g}"
    return v, None


def read_pullouts(path):
    """Read and check a pull-out table.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    rows : list of dict
        Good rows: ``line``, ``material``, ``rod_diameter_mm``, ``normal_force_N``,
        ``tension_N`` (forces in N, converted from grams when given as masses) and
        every other column as text.
    rejected : list of dict
        Bad rows: ``line`` (1-based line number in the file) and ``reason``.

    Raises
    ------
    InputError
        If the file is missing, empty, or its header lacks a required column.
    """
    path = Path(path)
    lines = read_text(path, "a text CSV file", encoding="utf-8-sig").splitlines()
    if not lines or not lines[0].strip():
        raise InputError(f"{path}: empty file (expected a header with material, rod_diameter_mm, "
                         "normal_force_N|normal_mass_g, tension_N|tension_mass_g)")
    reader = iter(csv_rows(lines, path))
    header = [h.strip() for h in next(reader)]
    if len(set(header)) != len(header):
        raise InputError(f"{path}: line 1: duplicate column names")
    missing = [c for c in ("material", "rod_diameter_mm") if c not in header]
    source = {}
    for key, (force, mass) in _LOADS.items():
        if force in header and mass in header:
            raise InputError(f"{path}: line 1: give either {force} or {mass}, not both")
        if force in header:
            source[key] = (force, 1.0)
        elif mass in header:
            source[key] = (mass, 1e-3 * STANDARD_GRAVITY)
        else:
            missing.append(f"{force} (or {mass})")
    if missing:
        raise InputError(f"{path}: line 1: missing column(s) {', '.join(missing)}")
    col = {name: i for i, name in enumerate(header)}
    used = {"material", "rod_diameter_mm"} | {c for c, _ in source.values()}
    rows, rejected = [], []
    for lineno, fields in enumerate(reader, start=2):
        if not fields or all(not f.strip() for f in fields):
            continue
        if len(fields) != len(header):
            rejected.append({"line": lineno, "reason": f"expected {len(header)} fields, got {len(fields)}"})
            continue
        material = fields[col["material"]].strip()
        problems = [] if material else ["material is empty"]
        diameter, why = _positive(fields[col["rod_diameter_mm"]], "rod_diameter_mm")
        if why:
            problems.append(why)
        elif diameter > MAX_ROD_DIAMETER_MM:  # a whole column in the wrong unit, not one bad row
            raise InputError(f"{path}: line {lineno}: rod_diameter_mm = {diameter:g} is not a plausible rod "
                             f"(above {MAX_ROD_DIAMETER_MM:g} mm); give the diameter in millimetres")
        row = {"line": lineno, "material": material, "rod_diameter_mm": diameter}
        for key, (name, scale) in source.items():
            value, why = _positive(fields[col[name]], name)
            if why:
                problems.append(why)
            else:
                row[key] = value * scale
                if row[key] > MAX_FORCE_N:
                    unit = "N" if scale == 1.0 else "g"
                    raise InputError(f"{path}: line {lineno}: {name} = {value:g} {unit} is not a plausible pull-out "
                                     f"load (above {MAX_FORCE_N:g} N); a mass in grams belongs in "
                                     f"{_LOADS[key][1]}")
        if not problems and row["tension_N"] > MU_MAX * row["normal_force_N"]:
            problems.append(f"the tension ({row['tension_N']:.4g} N) exceeds {MU_MAX:g} x the normal load "
                            f"({row['normal_force_N']:.4g} N): implausible for a rod in beads (swapped columns?)")
        if problems:
            rejected.append({"line": lineno, "reason": "; ".join(problems)})
            continue
        row.update({name: fields[i].strip() for name, i in col.items() if name not in used})
        rows.append(row)
    return rows, rejected
