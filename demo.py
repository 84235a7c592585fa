"""``hopperlab demo``: the embedded default main job, with no hardware.

1. **Virtual bench scan**: the bench procedure (hammer, balance, microphone on pseudo-terminals,
   the real drivers and runner) on the virtual hopper, for a run without obstacle and a rod at
   several heights (``data_samples/bench.toml``), two runs at a time in separate processes;
   each run reduced by ``hopperlab bench analyze`` (audio durations + balance increments).
2. **Virtual imaging rig**: ``data_samples/rig/rig.toml`` on the virtual stage and camera,
   reduced by ``rig hclog`` (arch heights for Fig. 5b).
3. **Live twin run**: a few discharges of the LAMMPS twin (``data_samples/twin/twin.toml``),
   with its clog-structure analysis (ρ(r, z), clog location, wall layers P(t/d)).
4. **Report**: ``compare`` over the bench scan and the twin scan shipped in
   ``data_samples/twin/scan`` (made by ``hopperlab sim sweep``; see its ``provenance.json``),
   plus the rig's arch heights and the live run's analyses, in one ``report.html``.

The demo can be run again into the same ``--out``: it writes a marker file (:data:`MARKER`)
there before anything else, and a later run that finds it replaces the entries the marker
lists (the demo's own output). A directory that holds something but no marker is left alone
(an error): the demo never deletes what it did not write.
"""

import json
import shutil
import sys
from datetime import datetime, timezone
from pathlib import Path

__all__ = ["register", "run_demo", "prepare_out_dir", "DATA_SAMPLES", "BENCH_HEIGHTS_D", "MARKER", "OUTPUTS"]

DATA_SAMPLES = Path(__file__).resolve().parent / "data_samples"
BENCH_HEIGHTS_D = (1.0, 1.75, 2.25, 2.75, 3.5, 4.5)
# The virtual hopper's enhancement at the optimum gap: stronger than bench.toml's default so the
# peak stands out of a demo-sized sample.
DEMO_PEAK_GAIN = 5.0
MARKER = ".hopperlab-demo.json"  # written into --out first: "this directory is the demo's"
OUTPUTS = ("bench", "rig", "twin_live", "report")  # what the demo writes into --out


def prepare_out_dir(out):
    """Make ``out`` ready for a demo run; return the entries of a previous demo run removed.

    ``out`` may be missing or empty (it is created), or hold a previous demo run, recognised by
    its :data:`MARKER`: the entries that marker lists are removed (anything else the user put
    there stays). The marker is written before any output, so an interrupted run is recognised too.

    Raises
    ------
    InputError
        ``out`` is a file, or a non-empty directory without the marker (not the demo's).
    """
    from hopperlab.errors import InputError
    from hopperlab.fileio import atomic_write_json

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a directory; give the demo another --out")
    marker = out / MARKER
    removed = []
    if out.is_dir() and any(out.iterdir()):
        if not marker.is_file():
            raise InputError(f"{out}: holds files the demo did not write (no {MARKER}); "
                             "give the demo another --out (it never deletes what it did not write)")
        try:
            listed = json.loads(marker.read_text()).get("outputs", [])
        except (ValueError, AttributeError, OSError) as exc:
            raise InputError(f"{marker}: unreadable demo marker ({exc}); remove {out} yourself") from None
        for name in listed:
            entry = out / str(name)
            if name not in OUTPUTS:
                continue  # only the demo's own entries
            if entry.is_symlink():  # never through a link: remove the link, not what it points to
                entry.unlink()
                removed.append(name)
            elif entry.is_dir():
                shutil.rmtree(entry)
                removed.append(name)
            elif entry.exists():
                entry.unlink()
                removed.append(name)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(marker, {"written_by": "hopperlab demo", "outputs": list(OUTPUTS),
                               "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds")})
    return removed


def _bench_point(args):
    """One virtual-bench run + its analysis (a process-pool task: the runner's log is per process)."""
    from hopperlab.acquisition.config import load_bench_config
    from hopperlab.acquisition.virtual_bench import run_virtual_bench
    from hopperlab.audio.bench_run import reduce_bench_run

    out, height, strikes, seed = args
    config = load_bench_config(DATA_SAMPLES / "bench.toml")
    if height is None:
        config = config.with_overrides(geometry={"obstacle": "none"})
    run_virtual_bench(config, out, obstacle_height_d=height, strikes=strikes, seed=seed,
                      simulate={"peak_gain": DEMO_PEAK_GAIN})
    reduce_bench_run(out)
    return str(out)


def _twin_live(out, discharges, progress=True):
    from hopperlab.analysis.clog_structure import analyze_clog_structure
    from hopperlab.sim.config import load_twin_config
    from hopperlab.sim.run import run_sim

    cfg = load_twin_config(DATA_SAMPLES / "twin" / "twin.toml")
    cfg["protocol"]["discharges"] = discharges
    cfg["protocol"]["snapshots"] = True  # the scan does without; the clog-structure analysis needs them
    run_sim(cfg, out, progress=progress)
    return analyze_clog_structure(out)


def _rig(out, progress=False):
    from hopperlab.acquisition.virtual_rig import run_virtual_rig
    from hopperlab.acquisition.rigconfig import load_rig_config
    from hopperlab.imaging.rig_run import rig_hclog
    from hopperlab.rundir.rigtables import write_hclog_tables

    run_virtual_rig(load_rig_config(DATA_SAMPLES / "rig" / "rig.toml"), out, progress=progress)
    write_hclog_tables(rig_hclog(out), out)
    return out


def twin_scan_runs():
    """``(runs, references)``: the run directories of the shipped twin scan (``data_samples/twin/scan``)
    and, among them, those without obstacle; both empty when none is shipped."""
    from hopperlab.rundir.meta import read_run_json

    scan = DATA_SAMPLES / "twin" / "scan"
    runs = sorted(p for p in scan.iterdir() if (p / "run.json").exists()) if scan.exists() else []
    ref = [p for p in runs if read_run_json(p)["geometry"]["obstacle"] == "none"]
    return runs, ref


def run_demo(out_dir, *, heights=BENCH_HEIGHTS_D, strikes=60, workers=2, twin_discharges=3, echo=print,
             progress=True):
    """Run the embedded default job into ``out_dir``; returns the compare result plus paths.

    ``out_dir`` is prepared by :func:`prepare_out_dir` (a previous demo run there is replaced).
    ``progress`` shows each long step's progress on stderr (:func:`hopperlab.progress.progress`).
    """
    from concurrent.futures import ProcessPoolExecutor, as_completed
    import multiprocessing

    from hopperlab.analysis.compare import compare_runs
    from hopperlab.analysis.report import Section
    from hopperlab.progress import progress as progress_bar

    out = Path(out_dir)
    removed = prepare_out_dir(out)
    if removed:
        echo(f"replacing the previous demo run in {out} ({', '.join(removed)})")
    bench = out / "bench"
    points = [(bench / "reference", None, strikes, 100)] + [
        (bench / f"rod0.5_h{h:g}", h, strikes, 101 + i) for i, h in enumerate(heights)]
    echo(f"1/4 virtual bench: {len(points)} runs of {strikes} strikes, {workers} at a time")
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as ex, \
            progress_bar(len(points), desc="virtual bench", unit="run", enabled=progress) as bar:
        futures = [ex.submit(_bench_point, p) for p in points]
        for fut in as_completed(futures):
            fut.result()
            bar.update(1)
        bench_runs = [Path(f.result()) for f in futures]
    echo("2/4 virtual imaging rig")
    rig = _rig(out / "rig", progress)
    echo(f"3/4 live twin run: {twin_discharges} discharges of the LAMMPS hopper")
    live = _twin_live(out / "twin_live", twin_discharges, progress)
    echo("4/4 report")
    twin_runs, twin_ref = twin_scan_runs()
    live_summary = live["summary"]
    figs = live_summary.get("figures") or {}
    figs = figs.values() if isinstance(figs, dict) else figs
    live_figs = [(Path(f), f"Live twin run: {Path(f).stem.replace('_', ' ')}.", "twin_live/analysis/clogs.csv")
                 for f in figs if str(f).endswith(".png")]
    peaks_t = live_summary.get("wall_layer_peaks_t_d") or []
    t_d = float(peaks_t[0]) if peaks_t else 1.0  # first wall layer: the model's spacing t
    sections = [Section("Live twin run (clog structure from its snapshots)",
                        f"{live_summary.get('n_clogs')} clogs analysed; wall-layer peaks at t/d = "
                        f"{', '.join(f'{t:.2f}' for t in peaks_t) or 'n/a'} (paper: 1 and 1.86).", figures=live_figs)]
    # each reference once, as a reference (given as a run as well, compare warns it counted it once)
    result = compare_runs(bench_runs[1:] + [p for p in twin_runs if p not in twin_ref], [bench_runs[0]] + twin_ref,
                          "obstacle_height_d", out / "report",
                          arch_paths=[rig], wall_layer_t_d=t_d, extra_sections=sections,
                          title="hopperlab demo report")
    result.update(bench_runs=[str(p) for p in bench_runs], rig=str(rig), twin_live=str(out / "twin_live"))
    return result


def _main(args):
    from hopperlab.analysis.scan import describe_peak
    from hopperlab.errors import InputError

    if args.strikes < 3 or args.workers < 1 or args.twin_discharges < 1:
        raise InputError("--strikes must be >= 3, --workers and --twin-discharges >= 1")
    result = run_demo(args.out, strikes=args.strikes, workers=args.workers, twin_discharges=args.twin_discharges,
                      echo=lambda m: print(m, file=sys.stderr))
    for _, p in result["peaks"].iterrows():
        if p["quantity"] == "mass":
            print(f"{p['kind_family']} {p['obstacle']} D={p['obstacle_diameter_d']:g}d: {describe_peak(p)}")
    print(f"report: {result['report']}")
    return 0


def register(sub):
    p = sub.add_parser("demo", help="the embedded default job: virtual bench scan, rig, twin, report (no hardware)",
                       description="Virtual-bench scan over obstacle heights, virtual imaging rig, a short live "
                                   "twin run, and the report with the shipped twin scan.")
    p.add_argument("--out", default="demo_out", metavar="DIR", help="output directory (default demo_out)")
    p.add_argument("--strikes", type=int, default=60, help="strikes per virtual-bench run (default 60)")
    p.add_argument("--workers", type=int, default=2, help="virtual-bench runs at a time (default 2)")
    p.add_argument("--twin-discharges", type=int, default=3, help="discharges of the live twin run (default 3)")
    p.set_defaults(func=_main)
