"""Re-capture the four blocks of the docs that show the kept studies and the shipped scan, after ``keep.py``, and its figures.

    python bench/studies/refresh_docs.py           # rewrite the blocks that are stale
    python bench/studies/refresh_docs.py --check   # say which are stale (exit 1), write nothing

- docs/decisions/0009's "Results so far" text block: what ``convergence.py`` prints from the kept
  tables, by the command 0009 gives right above it (its ``--plot`` is drawn too). This is the one
  home of the studies' running numbers; the README and docs/twin.md state only its verdicts.
- docs/cluster.md's plan of the h_pk scan: the lines ``hopperlab sim sweep
  bench/studies/hpk_scan.toml --out bench/studies/results/hpk_scan --dry-run`` prints, but for
  the machine-dependent ones (wall time on this machine's cores, the executor). Until session 19 it
  showed the size gate's (paper_size), which is done.

- docs/decisions/0024's "The scan so far" text block: what ``scan_so_far.py`` prints from the kept
  h_pk scan (``bench/studies/results/hpk_scan``) with the arms its pool file adds (decision 0033).
- docs/twin.md's block of the shipped scan's numbers: what ``data_samples/twin/scan_numbers.py``
  prints (the report's own functions on ``data_samples/twin/scan``), so what the docs quote of the
  shipped scan is its tables'.
- docs/figures/twin_scan_*.png: the figures the report of ``hopperlab compare`` draws for the
  shipped scan (Fig. 2 and, when it ships its clogs' structure, Fig. 5(c), the obstacle's load and
  P(m/m∞)), redrawn and compared pixel by pixel; a file is rewritten only when it shows another figure.

The narrative around them (what the numbers say, the session's bullet, what is left) stays a
person's to write. ``tests/test_studies*.py`` fail while a block is stale.
"""

import argparse
import contextlib
import io
import re
import shlex
import sys
from pathlib import Path

STUDIES = Path(__file__).resolve().parent
REPO = STUDIES.parents[1]
DECISION = REPO / "docs" / "decisions" / "0009-fast-preset-study.md"
CLUSTER = REPO / "docs" / "cluster.md"
RESULTS_HEADING = "## Results so far"
SCAN_ANCHOR = "The h_pk scan of issue 12"
PLAN = REPO / "docs" / "decisions" / "0024-hpk-scan-plan.md"
SO_FAR_HEADING = "## The scan so far"
SCAN_SWEEP = "bench/studies/hpk_scan.toml"
SCAN_OUT = "bench/studies/results/hpk_scan"
SCAN_POOL = "bench/studies/pools/hpk_scan.toml"
TWIN = REPO / "docs" / "twin.md"
SHIPPED_ANCHOR = "The shipped scan's numbers as the report computes them"
FIGURES = REPO / "docs" / "figures"
#: docs/figures/<name>: the figure of the shipped scan's report it copies (its path in the report).
SCAN_FIGURES = {"twin_scan_fig2.png": "fig2_scan.png", "twin_scan_fig5c.png": "structure/fig5c.png",
                "twin_scan_obstacle_load.png": "structure/obstacle_load.png",
                "twin_scan_mass_distributions.png": "structure/mass_distributions.png"}


def _block_span(text, anchor):
    """(start, end) of the first ```text block after ``anchor`` in ``text`` (its body only)."""
    at = text.index(anchor)
    start = text.index("```text\n", at) + len("```text\n")
    return start, text.index("```", start)


def block_after(text, anchor):
    """The body of the first ```text block after ``anchor``."""
    start, end = _block_span(text, anchor)
    return text[start:end]


def replace_block(text, anchor, body):
    """``text`` with the body of the first ```text block after ``anchor`` replaced by ``body``."""
    start, end = _block_span(text, anchor)
    return text[:start] + body + text[end:]


def convergence_args(decision_text):
    """The arguments of the ``convergence.py`` command 0009 gives for its table (paths from the repo)."""
    results = decision_text[decision_text.index(RESULTS_HEADING):]
    command = re.search(r"`python bench/studies/convergence\.py ([^`]+)`", results).group(1)
    return [a if a.startswith("--") else str(REPO / a) for a in shlex.split(command)]


def _printed(script, args, where=STUDIES):
    """What the script ``script`` (a module name in ``where``, default bench/studies) prints for ``args``."""
    sys.path.insert(0, str(where))
    try:
        module = __import__(script)
    finally:
        sys.path.remove(str(where))
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        failed = module.main(args)
    if failed:  # its one line is on stderr already; an empty block must not replace the doc's
        raise SystemExit(f"refresh_docs: {script}.py exited {failed}; no block rewritten")
    return out.getvalue()


def study_table(decision_text, plot=True):
    """What ``convergence.py`` prints for 0009's command now (its plot drawn only if ``plot``)."""
    args = convergence_args(decision_text)
    if not plot and "--plot" in args:
        i = args.index("--plot")
        del args[i:i + 2]
    return _printed("convergence", args)


def scan_plan_lines():
    """The h_pk scan's ``--dry-run`` lines as docs/cluster.md shows them (paths as typed from the repo)."""
    from hopperlab.sim.sweep import format_plan, load_sweep, plan_sweep

    plan = plan_sweep(load_sweep(REPO / SCAN_SWEEP), REPO / SCAN_OUT)
    shown = format_plan(plan).replace(str(REPO / SCAN_SWEEP), SCAN_SWEEP)
    return [line for line in shown.splitlines() if not line.startswith(("wall time", "executor"))]


def scan_so_far():
    """What ``scan_so_far.py`` prints for the kept h_pk scan now, with its pool."""
    return _printed("scan_so_far", [str(REPO / SCAN_OUT), "--pool", str(REPO / SCAN_POOL)])


def shipped_scan_numbers():
    """What ``data_samples/twin/scan_numbers.py`` prints for the shipped scan now."""
    twin = REPO / "data_samples" / "twin"
    return _printed("scan_numbers", [str(twin / "scan")], where=twin)


def shipped_scan_figures(workdir):
    """``{name: PNG}`` of the :data:`SCAN_FIGURES` the report of the shipped scan draws (into ``workdir``)."""
    from hopperlab.analysis.compare import compare_runs
    from hopperlab.demo import twin_scan_runs

    runs, refs = twin_scan_runs()
    report = Path(workdir) / "report"
    with contextlib.redirect_stderr(io.StringIO()):  # its warnings are the report's, shown there
        compare_runs([p for p in runs if p not in refs], refs, "obstacle_height_d", report)
    return {name: report / rel for name, rel in SCAN_FIGURES.items() if (report / rel).is_file()}


def same_figure(a, b):
    """Whether PNGs ``a`` and ``b`` show one figure: the same size, and under 1 pixel in 10,000
    differing by more than a quarter of the range (what antialiasing may change; a marker moved
    changes hundreds); False if either is unreadable."""
    import cv2
    import numpy as np

    x, y = cv2.imread(str(a)), cv2.imread(str(b))
    if x is None or y is None or x.shape != y.shape:
        return False
    changed = (np.abs(x.astype(int) - y.astype(int)).max(axis=2) > 64).sum()
    return bool(changed < 1e-4 * x.shape[0] * x.shape[1])


def refresh_figures(check=False):
    """Redraw the shipped scan's figures; rewrite (unless ``check``) those docs/figures shows otherwise.

    Returns the names that were stale.
    """
    import tempfile

    from hopperlab.fileio import atomic_write

    stale = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, png in shipped_scan_figures(tmp).items():
            dest = FIGURES / name
            if dest.is_file() and same_figure(png, dest):
                continue
            stale.append(name)
            if not check:
                atomic_write(dest, png.read_bytes())
    return stale


def refreshed(plot=True):
    """{path: (old text, new text)} of the four documents (0009's forest plot redrawn if ``plot``)."""
    decision = DECISION.read_text(encoding="utf-8")
    cluster = CLUSTER.read_text(encoding="utf-8")
    plan = PLAN.read_text(encoding="utf-8")
    twin = TWIN.read_text(encoding="utf-8")
    return {DECISION: (decision, replace_block(decision, RESULTS_HEADING, study_table(decision, plot))),
            CLUSTER: (cluster, replace_block(cluster, SCAN_ANCHOR, "\n".join(scan_plan_lines()) + "\n")),
            PLAN: (plan, replace_block(plan, SO_FAR_HEADING, scan_so_far())),
            TWIN: (twin, replace_block(twin, SHIPPED_ANCHOR, shipped_scan_numbers()))}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="say which blocks are stale (exit 1); write nothing")
    args = parser.parse_args(argv)
    from hopperlab.fileio import atomic_write

    stale = 0
    for path, (old, new) in refreshed(plot=not args.check).items():
        if old == new:
            print(f"{path.relative_to(REPO)}: up to date")
            continue
        stale += 1
        if args.check:
            print(f"{path.relative_to(REPO)}: stale (run bench/studies/refresh_docs.py)")
        else:
            atomic_write(path, new)
            print(f"{path.relative_to(REPO)}: block re-captured")
    for name in refresh_figures(check=args.check):
        stale += 1
        print(f"docs/figures/{name}: {'stale (run bench/studies/refresh_docs.py)' if args.check else 'redrawn'}")
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
