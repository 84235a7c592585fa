"""``hopperlab summarize`` and ``hopperlab compare`` as plain functions over run directories."""

import json
from pathlib import Path

from hopperlab.analysis.geometry import PAPER_S_PK_D
from hopperlab.analysis.scan import describe_counts, peak_table, plus_minus, scan_table
from hopperlab.analysis.stats import interval_text, level_percent, summarize_discharges
from hopperlab.errors import InputError
from hopperlab.fileio import atomic_write, atomic_write_json, json_safe
from hopperlab.rundir.discharges import load_run

__all__ = ["summarize_runs", "format_summary_table", "compare_runs", "summary_json", "peak_notes", "replica_notes"]


def summarize_runs(paths, confidence=0.95):
    """Per-run statistics (DESIGN §4 ``summarize``) for each run directory in ``paths``."""
    from hopperlab.rundir.meta import audio_source, virtual_audio_note

    out = []
    for p in paths:
        run = load_run(p)
        s = summarize_discharges(run.discharges, confidence)
        out.append({"run": str(run.path), "kind": run.meta["kind"], "geometry": run.geometry,
                    "audio_source": audio_source(run.meta), "virtual_audio": virtual_audio_note(run.meta), **s})
    return out


def _fmt(est, digits=3):
    return interval_text(est["value"], est["ci_low"], est["ci_high"], f".{digits}g")


def format_summary_table(summaries, confidence=0.95):
    """A fixed-width text table of :func:`summarize_runs` output (intervals at ``confidence``), one
    line per run; every estimate with its interval."""

    ci = f"[{level_percent(confidence)}% CI]"
    head = ["run", "n", "clogged", f"<m> g {ci}", f"<tau> s {ci}", f"Q g/s {ci}", f"k_weibull(tau) {ci}",
            f"p_clog/grain {ci}"]
    rows = []
    for s in summaries:
        n_of = lambda key: "" if s.get(key, s["n"]) == s["n"] else f" (n={s[key]})"  # noqa: E731
        rows.append([Path(s["run"]).name, str(s["n"]), str(s["n_clogged"]), _fmt(s["mean_mass_g"]) + n_of("n_mass"),
                     _fmt(s["mean_duration_s"]) + n_of("n_duration"), _fmt(s["flow_rate_g_per_s"]),
                     _fmt(s["weibull_shape_duration"], 2), _fmt(s["p_clog_per_grain"])])
    widths = [max(len(r[i]) for r in [head] + rows) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in [head] + rows]
    virtual = [Path(s["run"]).name for s in summaries if s.get("virtual_audio")]
    if virtual:  # never to be taken for measured τ
        from hopperlab.rundir.meta import virtual_audio_runs

        lines.append(virtual_audio_runs(virtual))
    return "\n".join(lines) + "\n"


def _warn_stderr(message):
    import sys

    print(f"hopperlab: warning: {message}", file=sys.stderr, flush=True)


def load_scan_runs(run_paths, reference_paths):
    """Load a comparison's runs and its candidate references.

    Returns
    -------
    (runs, references, explicit) : lists of Run
        ``runs``: the runs with an obstacle; ``references``: the ``--reference`` runs (``explicit``)
        followed by the runs without obstacle among ``run_paths``.

    Raises
    ------
    InputError
        A ``--reference`` run with an obstacle; no reference at all; no run besides the references.
    """
    explicit = [load_run(p) for p in reference_paths]
    for r in explicit:
        if r.geometry.get("obstacle", "none") != "none":
            raise InputError(f"{r.path}: the reference run must have no obstacle (geometry.obstacle is "
                             f"{r.geometry['obstacle']!r})")
    seen = {str(r.path.resolve()) for r in explicit}
    loaded = []
    for p in run_paths:
        key = str(Path(p).resolve())
        if key in seen:  # the same run twice would count its discharges twice
            _warn_stderr(f"{p}: given more than once (as a run or a --reference); counted once")
            continue
        seen.add(key)
        loaded.append(load_run(p))
    auto = [r for r in loaded if r.geometry.get("obstacle", "none") == "none"]
    runs = [r for r in loaded if r.geometry.get("obstacle", "none") != "none"]
    if not explicit and not auto:
        raise InputError("compare needs a reference: a run without obstacle among RUN... or --reference RUN")
    if not runs:
        raise InputError("compare needs at least one run with an obstacle besides the reference(s)")
    return runs, explicit + auto, explicit


def _mismatch_warnings(scan):
    """One line per reference used although it differs from its runs: which runs, which keys."""
    lines = []
    bad = scan[scan["reference_mismatch"] != ""]
    for ref, df in bad.groupby("reference", sort=False):
        keys = sorted({part.split(" ")[0] for text in df["reference_mismatch"] for part in text.split("; ")})
        names = [Path(r).name for r in df["run"]]
        lines.append(f"{len(names)} run(s) ({', '.join(names[:4])}{', ...' if len(names) > 4 else ''}) normalised by "
                     f"the explicit reference {ref}, which differs from them in {', '.join(keys)} (e.g. "
                     f"{df['reference_mismatch'].iloc[0]}); per run in scan.csv, column reference_mismatch")
    return lines


def error_parts(p):
    """`` (bootstrap 0.16, grid 0.09)``: the two parts of a resolved peak's h_pk error
    (:func:`~hopperlab.analysis.scan.peak_table`), ``""`` when either is unknown."""
    boot, grid = p.get("h_pk_boot_se"), p.get("h_pk_grid_d")
    if boot is None or grid is None or boot != boot or grid != grid:
        return ""
    return f" (bootstrap {boot:.2f}, grid {grid:.2f})"


def peak_notes(peaks, confidence=0.95):
    """One line per scan and quantity: h_pk and s_pk (beside the paper's s_pk) with their errors
    (the bootstrap's and the grid's in quadrature, both parts named), m_pk/m∞ or τ_pk/τ∞ with its
    interval at ``confidence``, and the second maximum; a peak or second maximum not resolved is
    said to be so at the scan's counts."""
    notes = []
    for p in peaks.to_dict("records"):
        name = f"{p['group']}, {'<m>/m∞' if p['quantity'] == 'mass' else '<τ>/τ∞'}"
        n = describe_counts(p)

        s_pk = p.get("s_pk_d")
        paper = PAPER_S_PK_D.get(p.get("kind_family"))
        s_text = "" if s_pk is None or s_pk != s_pk else (
            (f", s_pk = {s_pk:.2f}{plus_minus(p.get('s_pk_se'))} d" if p["resolved"] else f", s = {s_pk:.2f} d")
            + ("" if paper is None else f" (the paper's {p['kind_family']}: {paper[0]:g}"
               f"{'' if paper[1] is None else f' ± {paper[1]:g}'} d)"))
        lo, hi = p.get("peak_norm_low"), p.get("peak_norm_high")
        interval = "" if lo is None or lo != lo else f" ({level_percent(confidence)} % interval {lo:.2f}–{hi:.2f})"
        if p["resolved"]:
            head = (f"{name}: peak at h_pk = {p['h_pk_d']:.2f}{plus_minus(p.get('h_pk_se'))} d{error_parts(p)}{s_text}, value "
                    f"{p['peak_norm']:.2f}{interval} ({p['resolution']}; {n})")
        else:
            head = (f"{name}: plateau / not resolved at {n} ({p['resolution']}); highest point "
                    f"{p['peak_norm']:.2f}{interval} near h = {p['h_pk_d']:.2f} d{s_text}")
        if p["second_h_d"] is None or p["second_h_d"] != p["second_h_d"]:
            tail = "no secondary maximum"
        else:
            tail = (f"secondary maximum at h = {p['second_h_d']:.2f} d (value {p['second_norm']:.2f}, "
                    f"z = {p['second_z']:.2f}, one-sided p = {p['second_p']:.3g}, the most significant of "
                    f"{int(p['second_candidates'])} local maxima): "
                    + ("resolved" if p["second_resolved"] else f"not resolved at {n}"))
        notes.append(f"{head}; {tail}.")
    return notes


def replica_notes(scan, by, confidence=0.95):
    """One line per scan group whose points merge replicas: do each point's replicas share one mean
    (``replica_p_mass``, :func:`~hopperlab.analysis.stats.replica_homogeneity`)? The point where they
    agree least, its p Bonferroni-corrected over the points tested, the test over all points at
    once (the G's and degrees of freedom summed), and m/m∞ there without one replica at a time. The
    intervals take each point's discharges as one sample; where the replicas disagree they are
    too narrow, by about √(G/df) (docs/decisions/0038)."""
    import pandas as pd
    from scipy import stats as sps

    notes = []
    tested = scan[scan["replica_p_mass"].notna()] if "replica_p_mass" in scan else scan.iloc[0:0]
    for label, df in tested.groupby("group", sort=False):
        worst = df.loc[df["replica_p_mass"].idxmin()]
        n, alpha = len(df), 1.0 - confidence
        p_b = min(1.0, float(worst["replica_p_mass"]) * n)
        dof = df["replicas"] - 1
        g_all = float((df["replica_dispersion_mass"] * dof).sum())
        p_all = float(sps.chi2.sf(g_all, int(dof.sum())))
        where = f"h = {worst[by]:g} d" if by == "obstacle_height_d" else f"{by} = {worst[by]:g}"
        loo = (f"; without one replica at a time m/m∞ there is {worst['m_norm_loo_low']:.2f}–{worst['m_norm_loo_high']:.2f} "
               f"(all: {worst['m_norm']:.2f})") if pd.notna(worst["m_norm_loo_low"]) and pd.notna(worst["m_norm"]) else ""
        p_ref = df["reference_replica_p_mass"].iloc[0]
        ref = f"; the reference's replicas: p = {p_ref:.2g}" if pd.notna(p_ref) else ""
        if p_b < alpha:
            verdict = f"the replicas at {where} disagree"
        elif p_all < alpha:
            verdict = f"over the scan the replicas scatter more than their discharges; they agree least at {where}"
        else:
            verdict = f"the replicas read as one sample at every point; they agree least at {where}"
        notes.append(f"{label}, replicas: {verdict} ({int(worst['replicas'])} replicas, G/df = "
                     f"{worst['replica_dispersion_mass']:.2f}, p = {worst['replica_p_mass']:.3g}, {p_b:.3g} after "
                     f"Bonferroni over {n} points; all points together: G = {g_all:.1f} on {int(dof.sum())} df, "
                     f"p = {p_all:.2g}){loo}{ref}. The intervals take each point's discharges as one sample; where "
                     "replicas disagree they are too narrow by about √(G/df).")
    return notes


def _weibull_display(scan, by, confidence):
    import pandas as pd


    def k(row, q):
        text = interval_text(row[f"weibull_k_{q}"], row[f"weibull_k_{q}_low"], row[f"weibull_k_{q}_high"], ".2f")
        return text + (" exponential rejected" if text != "n/a" and row[f"exponential_rejected_{q}"] else "")

    return pd.DataFrame([{"run": Path(r["run"]).name, "group": r["group"], by: r[by], "clogs": r["n_clogged"],
                          f"k of P(m) [{level_percent(confidence)}% CI]": k(r, "mass"),
                          f"k of P(τ) [{level_percent(confidence)}% CI]": k(r, "duration")}
                         for r in scan.to_dict("records")])


_PEAK_COLUMNS = ["group", "quantity", "h_pk_d", "h_pk_se", "h_pk_boot_se", "h_pk_grid_d", "h_pk_low", "h_pk_high", "peak_norm", "peak_norm_se",
                 "peak_norm_low", "peak_norm_high", "s_pk_d", "s_pk_se", "n_min", "n_max", "resolved", "h_pk_width_d", "second_h_d", "second_norm", "second_z", "second_p",
                 "second_candidates", "second_resolved", "reference"]


def _series_families(peaks):
    """The families drawn in Fig. 3 and Fig. 4: all present once any family's peaks form a series over
    D, μ or rod material, or the peaks span several D together; else none."""
    mass = peaks[peaks["quantity"] == "mass"] if len(peaks) else peaks
    present = [f for f in ("experiment", "simulation") if len(mass) and (mass["kind_family"] == f).any()]

    def series(sub):
        return sub["obstacle_diameter_d"].nunique() > 1 or sub["mu"].nunique() > 1 or sub["material"].nunique() > 1

    if any(series(mass[mass["kind_family"] == f]) for f in present) or (len(mass) and series(mass)):
        return present
    return []


def compare_runs(run_paths, reference_paths, by, out_dir, *, n_boot=300, seed=0, arch_paths=(),
                 wall_layer_t_d=1.0, extra_sections=(), title="hopperlab report", beverloo_log=None, warn=None,
                 confidence=0.95):
    """Scan table, peaks, figures and ``report.html`` for runs along parameter ``by``.

    Each run is normalised by the reference that matches it (everything but the obstacle agrees,
    :func:`hopperlab.analysis.scan.match_reference`); candidates are the ``reference_paths`` and
    the runs without obstacle among ``run_paths``. A run no candidate matches is an error, unless
    ``reference_paths`` were given: then the closest of them is used, ``warn`` is called with a
    line naming the difference and ``scan.csv``'s ``reference_mismatch`` says it per run.
    Writes into ``out_dir``: ``summary.csv`` (per-run statistics), ``scan.csv`` (one row per
    run), ``peaks.csv`` (h_pk per group, with its resolution and secondary maximum),
    ``scan.json``, ``fig2_scan.png``, ``flow_rate.png``; when a family's peaks form a series over
    D or μ, ``fig3_enhancement.png`` and ``fig4_peaks.png``; with simulated spheres
    ``h_model.png``/``h_model.csv``; with Beverloo data ``beverloo.png``/``beverloo.csv``; then
    ``report.html`` with every figure embedded. ``report.html`` is written last and a previous one
    removed first, so a directory holding it holds a whole report of this call.

    Parameters
    ----------
    arch_paths : list of path
        Imaging-rig run directories reduced by ``hopperlab rig hclog``: adds Fig. 5b
        (``fig5b_arches.png``, data ``arches.csv``), p(h_clog) per height and the arch zones with
        their bimodality test (``arch_zones.csv``).
    wall_layer_t_d : float
        Layer spacing t of the supplement's model (first wall layer: t = d); measured, not fitted.
    extra_sections : list of hopperlab.analysis.report.Section
        Further sections (arch heights from images, snapshot analyses) added to the report.
    beverloo_log : path, optional
        Saved output of ``python bench/sim.py beverloo`` (W against a of the twin).
    warn : callable, optional
        ``warn(message)`` for each warning; default: one ``hopperlab: warning: ...`` line on stderr.
    confidence : float
        Level of every interval in the outputs (means, ratios, h_pk's resolution, the arch zones).

    Returns
    -------
    dict
        ``scan`` and ``peaks`` DataFrames, ``figures`` (written PNG paths), ``report`` (its path),
        ``warnings`` (the lines passed to ``warn``).
    """
    import pandas as pd
    from scipy import stats

    from hopperlab.analysis.figures import plot_flow_rate, plot_peak_enhancement, plot_peaks, plot_scan
    from hopperlab.analysis.report import Section, write_report
    from hopperlab.analysis.scan import MAX_PEAK_WIDTH_D, NEAR_POINTS

    warn = warn or _warn_stderr
    runs, refs, explicit = load_scan_runs(run_paths, reference_paths)
    scan = scan_table(runs, refs, by, confidence, explicit=explicit)
    bev = None
    if beverloo_log is not None:
        from hopperlab.analysis.beverloo import read_beverloo_log

        bev = read_beverloo_log(beverloo_log)  # read before anything is written: a bad log leaves no output
    from hopperlab.analysis.arches import load_arch_run

    arch_runs = [load_arch_run(p) for p in arch_paths]  # so are the rig runs' tables: checked as they are read
    warnings = _mismatch_warnings(scan)
    from hopperlab.rundir.meta import virtual_audio_note, virtual_audio_runs

    virtual = [r.path.name for r in refs + runs if virtual_audio_note(r.meta)]
    if virtual:  # listed in the report's warnings too: a synthetic <tau> is never a measurement
        warnings.append(virtual_audio_runs(virtual))
    for line in warnings:
        warn(line)
    peaks = peak_table(runs, refs, by, n_boot=n_boot, seed=seed, confidence=confidence, explicit=explicit)
    summary = pd.DataFrame([{"run": str(r.path), "kind": r.meta["kind"],
                             **_flat(summarize_discharges(r.discharges, confidence))}
                            for r in refs + runs])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # report.html is written last: a report stopped half-way (Ctrl-C, a failing figure) into a
    # --force'd directory must not leave the previous run's page beside the new tables
    (out / "report.html").unlink(missing_ok=True)
    params = {"by": by, "runs": [str(p) for p in run_paths], "references": [str(r.path) for r in refs],
              "explicit_references": [str(p) for p in reference_paths], "n_boot": n_boot, "seed": seed,
              "confidence": confidence, "wall_layer_t_d": wall_layer_t_d, "max_peak_width_d": MAX_PEAK_WIDTH_D, "near_points": NEAR_POINTS,
              "arches": [str(p) for p in arch_paths], "beverloo_log": None if beverloo_log is None else str(beverloo_log)}
    atomic_write(out / "summary.csv", summary.to_csv(index=False))
    atomic_write(out / "scan.csv", scan.to_csv(index=False))
    atomic_write(out / "peaks.csv", peaks.to_csv(index=False))
    atomic_write_json(out / "scan.json", {"params": params, "scan": json_safe(scan.to_dict("records")),
                                          "peaks": json_safe(peaks.to_dict("records"))})
    runs_by_path = {str(r.path): r for r in runs + refs}
    figures = []
    pct = level_percent(confidence)
    sections = [Section("Discharge statistics", f"Censored maximum-likelihood means with {pct} % χ² intervals, "
                        "flow rate Q = <m/τ>, Weibull shape of P(τ) (1 = exponential).",
                        tables=[("Per run (summary.csv)", _display(summary, confidence))])]
    norm = pd.DataFrame([{"run": Path(r["run"]).name, "group": r["group"], "reference": r["reference"],
                          "differs in": r["reference_mismatch"] or "(matches)"} for r in scan.to_dict("records")])
    sections.append(Section("Normalisation", "Each run is divided by the run without obstacle that agrees with it in "
                            "everything but the obstacle (family, outlet, cone and cylinder, grain diameter, density, "
                            "material and polydispersity; for the twin the stored contact values μ, μ_wall, "
                            "μ_obstacle, k_n, k_t, γ_n, γ_t, time step and the release height).",
                            notes=[f"warning: {w}" for w in warnings], tables=[("Reference of each run", norm)]))
    png = out / "fig2_scan.png"
    plot_scan(scan, peaks, runs_by_path, by, png)
    figures.append(png)
    shown = peaks[[c for c in _PEAK_COLUMNS if c in peaks]] if len(peaks) else peaks
    sections.append(Section("Flow as a function of obstacle position (paper Fig. 2)",
                            f"Normalised mean duration and mass against {by}; red: h_pk with its error (the bootstrap's "
                            "and the grid's), drawn only when the peak is resolved: one of its "
                            f"{NEAR_POINTS} nearest points on each side significantly lower (z of the log-ratio of "
                            f"the two means above {stats.norm.ppf(0.5 + confidence / 2):.2f}) and the bootstrap "
                            "h_pk (16–84 %) at most "
                            f"{MAX_PEAK_WIDTH_D:g} d wide. Orange triangle: a secondary maximum "
                            "that drops significantly on both sides (the level divided by the number of local "
                            "maxima it was chosen from). Blue squares: points whose P(m) or P(τ) is not "
                            f"exponential (Weibull shape k = 1 outside its {pct} % profile-likelihood interval). Insets: "
                            "distributions of m/m∞ and τ/τ∞ over the whole scan.",
                            figures=[(png, "<τ>/τ∞ and <m>/m∞ against h.", "scan.csv")],
                            notes=(peak_notes(peaks, confidence) if len(peaks) else []) + replica_notes(scan, by, confidence),
                            tables=([("Peaks (peaks.csv)", shown)] if len(peaks) else [])
                            + [("Weibull shape per point (scan.csv)", _weibull_display(scan, by, confidence))]))
    png = out / "flow_rate.png"
    plot_flow_rate(scan, by, png)
    figures.append(png)
    sections.append(Section("Flow rate (Supplement)", figures=[(png, "Q/Q∞ against h.", "scan.csv")]))
    families = _series_families(peaks) if by == "obstacle_height_d" else []
    if families:
        series = peaks[peaks["kind_family"].isin(families)]
        png3, png4 = out / "fig3_enhancement.png", out / "fig4_peaks.png"
        plot_peak_enhancement(series, png3)
        plot_peaks(series, png4)
        figures += [png3, png4]
        open_note = "Open symbols: the scan has no resolved peak (its h_pk is only the highest point)."
        sections.append(Section("Clog suppression against obstacle size (paper Fig. 3)",
                                f"One row per family ({', '.join(families)}), one series per rod material or μ. "
                                + open_note,
                                figures=[(png3, "τ_pk/τ∞ and m_pk/m∞ against D.", "peaks.csv")]))
        sections.append(Section("Optimal location and gap (paper Fig. 4)", open_note,
                                figures=[(png4, "h_pk and s_pk = s(h_pk) against D.", "peaks.csv")]))
    if by == "obstacle_height_d":
        section = _h_model_section(peaks, wall_layer_t_d, out)
        if section is not None:
            sections.append(section)
            figures += [f[0] for f in section.figures]
    for section in _structure_sections(scan, peaks, runs_by_path, out, confidence):
        sections.append(section)
        figures += [f[0] for f in section.figures]
    section = _beverloo_section(bev, refs, out)
    if section is not None:
        sections.append(section)
        figures += [f[0] for f in section.figures]
    if arch_runs:
        sections.append(_arch_section(arch_runs, peaks, out, seed=seed, confidence=confidence))
        figures += [f[0] for f in sections[-1].figures]
    for sec in extra_sections:
        sections.append(sec)
        figures += [f[0] for f in sec.figures]
    report = out / "report.html"
    write_report(report, title, sections, runs=refs + runs, params=params)
    return {"scan": scan, "peaks": peaks, "figures": [str(f) for f in figures], "report": str(report),
            "warnings": warnings}


def _structure_sections(scan, peaks, runs_by_path, out, confidence):
    """Fig. 5(c) and the obstacle's load (:func:`~hopperlab.analysis.scan_structure.structure_section`)
    for every twin group whose points all carry a reduced clog structure (``hopperlab sim analyze``)."""
    from hopperlab.analysis.scan_structure import structure_section
    from hopperlab.rundir.structure import has_structure

    if not len(peaks) or "obstacle_height_d" not in scan:
        return []
    sections = []
    mass = peaks[peaks["quantity"] == "mass"]
    for i, (group, rows) in enumerate(scan[scan["kind_family"] == "simulation"].groupby("group", sort=False)):
        paths = list(rows["run"])
        peak = mass[mass["group"] == group]
        if peak.empty or not all(has_structure(p) for p in paths):
            continue
        reference = runs_by_path[rows["reference"].iloc[0]]
        where = out / ("structure" if i == 0 else f"structure_{i}")
        section, _ = structure_section([runs_by_path[p] for p in paths], reference, float(peak["h_pk_d"].iloc[0]),
                                       where, resolved=bool(peak["resolved"].iloc[0]), confidence=confidence)
        section.title += f": {group}"
        sections.append(section)
    return sections


def _h_model_section(peaks, t_d, out):
    """The supplement's model against the simulated h_pk, both forms, disagreement in numbers."""
    from hopperlab.analysis.figures import plot_h_model
    from hopperlab.analysis.report import Section
    from hopperlab.analysis.scan import h_model_table

    table = h_model_table(peaks, t_d)
    if not len(table):
        return None
    png = out / "h_model.png"
    plot_h_model(table, png)
    atomic_write(out / "h_model.csv", table.to_csv(index=False))
    notes = []
    for r in table.to_dict("records"):
        se = r["h_pk_se"]
        sigma = lambda z: "" if z is None or z != z else f" = {z:+.1f} σ"  # noqa: E731
        notes.append(
            f"{r['group']}: measured h_pk = {r['h_pk_d']:.2f}" + ("" if se is None or se != se else f" ± {se:.2f}")
            + f" d (s_pk = {r['s_pk_d']:.2f} d){'' if r['resolved'] else ', peak not resolved'}; re-derived model "
            f"h_model = {r['h_model_tangent_d']:.2f} d (s = 1 + t = {r['s_model_d']:.2f} d): h_pk − h_model = "
            f"{r['diff_tangent_d']:+.2f} d{sigma(r['z_tangent'])}; printed formula h_model = "
            f"{r['h_model_printed_d']:.2f} d: h_pk − h_model = {r['diff_printed_d']:+.2f} d{sigma(r['z_printed'])}.")
    return Section(
        "Geometric model (Supplement)",
        "The supplement's 2D construction (the grain layer on the sphere, outer radius D/2 + d, touches the wall "
        "layer's outer envelope L′ at the distance t from the wall) gives, with h the sphere centre's height, "
        "h_model = (D/2 + 1 + t) sec θ − (a/2) tan θ, i.e. a gap s = 1 + t whatever D and a. The formula printed "
        "in the supplement, (D/2 + 1) sec θ − (a/2) cot θ − t cos θ cosec² θ, does not follow from that construction "
        f"(docs/decisions/0011); both are shown. θ = 60°, t = {t_d:g} d (the first wall layer, not fitted); "
        "dotted: h_pk = h_model; σ = h_pk's error (the bootstrap's and the grid's in quadrature, docs/decisions/0036).",
        figures=[(png, "Simulated h_pk against h_model, re-derived (black) and as printed (red); symbol size grows "
                       "with D; open: peak not resolved.", "h_model.csv")],
        notes=notes, tables=[("Model against measurement (h_model.csv)", table)])


def _beverloo_section(bev, refs, out):
    """W against a of the twin with the Beverloo fit, from a bench log or the scan's no-obstacle runs."""
    from hopperlab.analysis.beverloo import beverloo_fit, beverloo_from_runs, plot_beverloo
    from hopperlab.analysis.report import Section

    source = "the log of bench/sim.py beverloo (steady flow, outlets that do not clog)"
    if bev is None:
        bev = beverloo_from_runs(refs)
        source = "the twin's runs without obstacle (mean of grains/τ over their discharges, start-up included)"
    if bev["outlet_d"].nunique() < 2:
        return None
    try:
        fit = beverloo_fit(bev["outlet_d"], bev["w_grains_per_tau"])
    except InputError as exc:
        atomic_write(out / "beverloo.csv", bev.to_csv(index=False))
        return Section("Beverloo check of the twin", f"From {source}: {exc}.",
                       tables=[("W against a (beverloo.csv)", bev)])
    png = out / "beverloo.png"
    plot_beverloo(bev, fit, png)
    atomic_write(out / "beverloo.csv", bev.to_csv(index=False))
    k = f"k = {fit['k_d']:.2f}" + (f" ± {fit['k_se']:.2f}" if fit["k_se"] is not None else "") + " d"
    return Section("Beverloo check of the twin",
                   f"W = C (a − k d)^(5/2) fitted as a line of W^(2/5) against a over {fit['n']} outlets from "
                   f"{source}: {k}, C = {fit['C']:.3g} grains/τ/d^(5/2), largest relative residual of W^(2/5) "
                   f"{fit['max_rel_residual']:.3f}; glass beads give k between 1 and 2"
                   + (" (two outlets: the line passes through both, no check of the law's form)." if fit["n"] < 3
                      else "."),
                   figures=[(png, "W against a with the fit; right: W^(2/5) against a.", "beverloo.csv")])


def _arch_section(arch_runs, peaks, out, seed=0, confidence=0.95):
    """Fig. 5b, the arch-height distributions and the arch zones (outlet / tip) from imaging-rig runs
    (each of :func:`hopperlab.analysis.arches.load_arch_run`)."""
    import pandas as pd

    from hopperlab.analysis.arches import RESOLUTION_D, ZONE_D, arch_zones, plot_arch_distributions, plot_arch_heights
    from hopperlab.analysis.report import Section
    from hopperlab.analysis.stats import BIMODALITY_BOOT, BIMODALITY_MIN_N

    table = pd.concat([r["heights"].assign(obstacle_diameter_d=r["geometry"]["obstacle_diameter_d"], run=r["path"])
                       for r in arch_runs], ignore_index=True)
    atomic_write(out / "arches.csv", table.to_csv(index=False))
    png = out / "fig5b_arches.png"
    plot_arch_heights(arch_runs, peaks, png)
    figs = [(png, "Mean arch height <h_clog> above the orifice against the rod-tip height h "
                  f"({_arch_interval_levels(arch_runs)}); dashed: the experiment's h_pk for the same D.", "arches.csv")]
    for k, run in enumerate(arch_runs):
        if run["histograms"] is not None and len(run["histograms"]):
            p = out / f"p_hclog_{k}.png"
            plot_arch_distributions(run, p)
            figs.append((p, f"p(h_clog) per obstacle height, {Path(run['path']).name}.",
                         f"{run['path']}/p_hclog_by_height.csv"))
    zones = [arch_zones(r, seed=seed, confidence=confidence).assign(run=Path(r["path"]).name,
                                             obstacle_diameter_d=r["geometry"]["obstacle_diameter_d"])
             for r in arch_runs]
    zones = pd.concat([z for z in zones if len(z)], ignore_index=True) if any(len(z) for z in zones) else None
    tables, text = [], "Arch heights measured on side-view images of clogs (imaging rig)."
    if zones is not None:
        atomic_write(out / "arch_zones.csv", zones.to_csv(index=False))
        tables.append(("Where the arches form, per height (arch_zones.csv)", zones))
        text += (f" Per height: the share of arches at the outlet (h_clog < {ZONE_D:g} d) and at the rod tip "
                 f"(within {ZONE_D:g} d of the tip's height), and a test of two modes against one: likelihood ratio "
                 f"of a two-normal mixture to one normal (standard deviations floored at {RESOLUTION_D:g} d), p-value "
                 f"from {BIMODALITY_BOOT} parametric-bootstrap samples under the single normal; bimodal when p < 0.05; "
                 f"untested (empty) with fewer than {BIMODALITY_MIN_N} arches at a height. "
                 "The supplement "
                 "finds p(h_clog) bimodal below h_pk and at the outlet above it.")
    return Section("Where the clog forms (paper Fig. 5b, Supplement arch heights)", text, figures=figs, tables=tables)


def _arch_interval_levels(arch_runs):
    """How the arch figure names its error bars: the level ``rig hclog`` drew them at."""
    levels = sorted({float(v) for r in arch_runs if "ci_level" in r["heights"]
                     for v in r["heights"]["ci_level"] if v == v})
    unknown = any("ci_level" not in r["heights"] or r["heights"]["ci_level"].isna().any() for r in arch_runs)
    named = ", ".join(f"{level_percent(v)} %" for v in levels)
    if unknown:
        return f"t-intervals{' at ' + named if named else ''}; level not recorded for tables reduced before it was"
    return f"{named} t-intervals"


def _display(summary, confidence):
    """The summary's main columns, runs by name, intervals (at ``confidence``) folded into one text column."""
    import pandas as pd


    def ci(row, key, fmt="{:.3g}"):
        v, lo, hi = row[key], row[f"{key}_ci_low"], row[f"{key}_ci_high"]
        if v is None or v != v:
            return "n/a"
        return f"{fmt.format(v)} [{fmt.format(lo) if lo == lo and lo is not None else '?'}, " \
               f"{fmt.format(hi) if hi == hi and hi is not None else '?'}]"

    level = f"[{level_percent(confidence)}% CI]"
    return pd.DataFrame([{"run": Path(r["run"]).name, "kind": r["kind"], "n": r["n"], "clogged": r["n_clogged"],
                          f"<m> g {level}": ci(r, "mean_mass_g"), f"<τ> s {level}": ci(r, "mean_duration_s"),
                          f"Q g/s {level}": ci(r, "flow_rate_g_per_s"),
                          f"k Weibull (τ) {level}": ci(r, "weibull_shape_duration", "{:.2f}"),
                          f"p clog/grain {level}": ci(r, "p_clog_per_grain")} for r in summary.to_dict("records")])


def _flat(summary):
    """One flat row of a run summary: {value, ci_low, ci_high} become three columns."""
    row = {}
    for key, value in summary.items():
        if isinstance(value, dict) and "value" in value:
            row[key] = value["value"]
            row[f"{key}_ci_low"] = value["ci_low"]
            row[f"{key}_ci_high"] = value["ci_high"]
        elif isinstance(value, dict):
            row.update({f"{key}_{k}": v for k, v in value.items()})
        else:
            row[key] = value
    return row


def summary_json(summaries, confidence):
    return json.dumps(json_safe({"params": {"confidence": confidence}, "runs": summaries}), indent=2,
                      allow_nan=False)
