"""Subcommand ``hopperlab friction mu`` (DESIGN §4)."""

import sys

__all__ = ["register", "run_mu"]


def register(sub):
    from hopperlab.cli import add_group
    from hopperlab.output import add_force_option

    m = add_group(sub, "friction", help="rod pull-out tests -> friction coefficient mu").add_parser(
        "mu", help="mu = F_T/F_N per test and the large-load asymptote mu_inf per material and rod",
        description="Input CSV: material, rod_diameter_mm, normal_force_N (or normal_mass_g), tension_N "
                    "(or tension_mass_g); extra columns are kept. mu_inf is the slope of F_T against F_N. "
                    "Bad rows are reported with their line numbers and left out.")
    m.add_argument("table", metavar="TESTS.csv")
    m.add_argument("--format", choices=("csv", "json"), default="csv",
                   help="csv: one row per (material, rod diameter); json: tests, groups, rejected rows")
    m.add_argument("-o", "--output", metavar="FILE", help="write the result here instead of stdout")
    m.add_argument("--tests-csv", metavar="FILE", help="also write mu of every test (one row per pull-out)")
    m.add_argument("--plot", metavar="FILE", help="PNG: mu vs F_N per diameter with the fit, and mu_inf vs D")
    m.add_argument("--confidence", type=float, default=0.95, help="level of the mu_inf interval (default 0.95)")
    add_force_option(m)
    m.set_defaults(func=_mu)


def run_mu(table_path, *, confidence=0.95):
    """Read and fit a pull-out table; return the JSON-ready document.

    Returns
    -------
    dict
        ``params``, ``tests``, ``groups``, ``rejected`` (bad rows with ``line`` and ``reason``).

    Raises
    ------
    InputError
        Unreadable table, missing columns, or no usable row.
    """
    from hopperlab.errors import InputError
    from hopperlab.friction.fit import fit_friction
    from hopperlab.friction.pullout import STANDARD_GRAVITY, read_pullouts

    if not 0 < confidence < 1:
        raise InputError(f"--confidence must be between 0 and 1, got {confidence!r}")
    rows, rejected = read_pullouts(table_path)
    if not rows:
        first = f"; first: line {rejected[0]['line']}: {rejected[0]['reason']}" if rejected else ""
        raise InputError(f"{table_path}: no usable pull-out row ({len(rejected)} rejected{first})")
    tests, groups = fit_friction(rows, confidence)
    params = {"table": str(table_path), "confidence": confidence, "standard_gravity_m_s2": STANDARD_GRAVITY,
              "model": "F_T = F0 + mu_inf * F_N (least squares per material and rod diameter)"}
    return {"params": params, "tests": tests, "groups": groups, "rejected": rejected}


def _mu(args):
    from hopperlab.friction.fit import GROUP_KEYS, TEST_KEYS
    from hopperlab.output import emit, json_text, records_csv

    from hopperlab.fileio import check_outputs

    check_outputs([args.output, args.tests_csv, args.plot], inputs=[args.table], force=args.force)
    doc = run_mu(args.table, confidence=args.confidence)
    emit(json_text(doc) if args.format == "json" else records_csv(doc["groups"], GROUP_KEYS), args.output)
    if args.tests_csv:
        emit(records_csv(doc["tests"], TEST_KEYS), args.tests_csv)
    if args.plot:
        from hopperlab.friction.plot import plot_friction

        plot_friction(args.plot, doc["tests"], doc["groups"])
    for r in doc["rejected"]:
        print(f"hopperlab: {args.table}: line {r['line']}: {r['reason']} (row left out)", file=sys.stderr)
    for g in doc["groups"]:
        if g["fit_error"]:
            print(f"hopperlab: {g['material']} D={g['rod_diameter_mm']:g} mm: no fit: {g['fit_error']}",
                  file=sys.stderr)
    return 0
