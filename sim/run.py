"""``hopperlab sim run``: drive :class:`HopperSim` and write the run directory (DESIGN §3).

Run directory::

    RUN/run.json            kind "sim", geometry, grain, the whole config, reduced units, performance
    RUN/discharges.csv      one row per discharge (row 0: the start-up artefact, excluded=true);
                            extra columns start_tau, duration_tau in tau = sqrt(d/g)
    RUN/snapshots/*.npz     one per clog (:mod:`hopperlab.rundir.snapshots`)
    RUN/checkpoint/         LAMMPS restart + loop state (for --resume)
    RUN/log.lammps          LAMMPS log

The target ``protocol.discharges`` counts genuine discharges (rows 1..n after the start-up row).
A discharge still flowing ``protocol.max_flow_tau`` after its release (the twin's strike interval)
is written ``clogged=false`` and released, as a hammer strike ends one on the bench: the censored
statistics take it as "longer than this". A run cut by a limit or Ctrl-C writes the discharge in
progress with ``clogged=false`` and
checkpoints mid-flow; ``--resume`` drops that censored row and continues the same discharge, so
no row is lost or duplicated.

``mpirun -np K hopperlab sim run`` runs the one simulation on K ranks (:mod:`hopperlab.sim.ranks`):
rank 0 checks and writes the run directory and shows the progress bar; every decision that ends
a discharge or the run is taken on numbers all ranks share.
"""

import signal
import time
from contextlib import ExitStack
from pathlib import Path

from hopperlab.errors import ConfigError, InputError, handling_signals
from hopperlab.fileio import check_dir_writable
from hopperlab.rundir.discharges import SIM_EXTRA_COLUMNS, DischargeWriter, read_discharges, write_discharges
from hopperlab.rundir.meta import new_run_meta, read_run_json, write_run_json
from hopperlab.sim.config import load_twin_config, reduced_units
from hopperlab.sim.ranks import world

__all__ = ["run_sim", "counted_discharges", "STARTUP_NOTE", "CUT_NOTE", "TIMEOUT_NOTE"]

STARTUP_NOTE = "start-up artefact: first discharge after opening the bed settled on the closed outlet"
CUT_NOTE = "cut mid-flow: end of run"
TIMEOUT_NOTE = "still flowing after protocol.max_flow_tau: released (censored)"


def _meta(cfg, units, perf=None, lammps_version=None):
    geo, grains = cfg["geometry"], cfg["grains"]
    geometry = {"outlet_d": geo["outlet_d"], "obstacle": geo["obstacle"],
                "obstacle_diameter_d": geo["obstacle_diameter_d"], "obstacle_height_d": geo["obstacle_height_d"],
                "cylinder_radius_d": geo["cylinder_radius_d"]}
    grain = {"diameter_mm": grains["diameter_mm"], "density_kg_m3": grains["density_kg_m3"],
             "material": grains["material"]}
    contacts = cfg["contacts"]
    # What a reader compares runs by, at the top: the preset only when its constants are used
    # unchanged ("custom" otherwise, sim.config), and the one release height of the protocol.
    protocol = {"contacts_preset": contacts["preset"], "release_height_d": cfg["protocol"]["release_height_d"],
                "contact_law": "hertz + viscoelastic damping + mindlin/classic history, limit_damping, on every surface"}
    return new_run_meta("sim", geometry, grain, config=cfg, units=dict(units, system="lj: d=1, m(d)=1, g=1"),
                        protocol=protocol, lammps={"version": lammps_version}, performance=perf or {})


def run_sim(config, out, *, resume=False, progress=True, stop=None):
    """Run the twin described by ``config`` (path or validated dict) into run directory ``out``.

    Parameters
    ----------
    config : path-like or dict
    out : path-like
        Run directory (created; must not hold a run unless ``resume``).
    resume : bool
        Continue the run in ``out`` from its last checkpoint.
    progress : bool
        Progress on stderr (:func:`hopperlab.progress.progress`).
    stop : callable, optional
        ``stop(sim) -> bool`` checked after every chunk, also while the bed is built (``sim.disc``
        is None there): True stops the run as Ctrl-C does (a sweep's stop request; tests).

    Returns
    -------
    dict
        ``discharges`` (rows written this call), ``interrupted`` (bool: Ctrl-C or SIGTERM stopped it),
        ``terminated`` (bool: it was SIGTERM), ``cut``, ``built`` (False: stopped while building the
        bed, before any discharge: nothing to keep or resume, no checkpoint; the same call without
        ``resume`` starts afresh), ``performance`` (see run.json; None when not built).
    """
    from hopperlab.sim.lmp import lammps_input_error

    cfg = load_twin_config(config) if not isinstance(config, dict) else config
    try:
        return _run_sim(cfg, out, resume=resume, progress=progress, stop=stop)
    except Exception as exc:  # a LAMMPS error its input caused: one line naming the setting
        error = lammps_input_error(exc, cfg, where=str(config) if not isinstance(config, dict) else "config")
        if error is None:
            raise
        raise error from None


def _run_sim(cfg, out, *, resume, progress, stop):
    from hopperlab.progress import progress as progress_bar
    from hopperlab.sim.hopper import HopperSim

    ranks = world()
    out = Path(out)
    ckpt = out / "checkpoint"
    log_path = out / "log.lammps"
    proto = cfg["protocol"]
    interrupted = {"flag": False, "sigterm": False}

    def _on_signal(signum, frame):
        # Ctrl-C, or SIGTERM (kill PID; Slurm at a job's time limit, KillWait before its SIGKILL):
        # both end the loop at its next check, checkpointed, with the discharge in flight censored,
        # or the building of the bed, which has nothing to keep.
        interrupted["flag"] = True
        interrupted["sigterm"] |= signum == signal.SIGTERM

    # Installed over a sweep's worker's ignored Ctrl-C too (errors.ignore_between_runs).
    signals = ExitStack()
    signals.enter_context(handling_signals(_on_signal, (signal.SIGINT, signal.SIGTERM)))
    try:
        if resume:
            perf0 = ranks.on_root(_check_resumable, cfg, out)
            sim, state = HopperSim.from_checkpoint(cfg, ckpt, log_path, ranks)
            ranks.on_root(_truncate_table, out, state["next_index"])
        else:
            ranks.on_root(_start_run_dir, cfg, out)
            t_build, cpu_build = time.monotonic(), time.process_time()
            sim = HopperSim(cfg, log_path, ranks)
            wall = proto["max_wall_time_s"]
            if not sim.build(stop=lambda: ranks.any(
                    interrupted["flag"] or (stop is not None and stop(sim))
                    or (wall is not None and time.monotonic() - t_build >= wall))):
                sim.close()
                signals.close()
                interrupted["flag"] = ranks.any(interrupted["flag"])
                return {"discharges": 0, "interrupted": interrupted["flag"], "terminated": interrupted["sigterm"],
                        "cut": False, "built": False, "performance": None}
            sim.open()
            state = {"next_index": 0, "phase": "flowing"}
            # The bed's filling and settling, booked apart from the loop's cost (steps, cpu_seconds),
            # which prices discharges (decision 0025); a run's whole CPU is the sum of the two.
            perf0 = {"build_cpu_seconds": ranks.sum(time.process_time() - cpu_build),
                     "build_wall_seconds": time.monotonic() - t_build}
    except BaseException:
        signals.close()
        raise
    version = sim.lmp.version()
    target_rows = proto["discharges"] + 1
    t_wall0, t_cpu0 = time.monotonic(), time.process_time()
    steps0 = sim.step
    sim.pair_seconds = 0.0  # LAMMPS time inside the loop only (not the filling and settling)
    writer = DischargeWriter(out, extra_columns=SIM_EXTRA_COLUMNS) if ranks.root else None
    next_index = ranks.bcast(writer.next_index if writer is not None else None)
    written = 0
    bar = progress_bar(target_rows, initial=min(next_index, target_rows), unit="discharge", desc="twin",
                       enabled=progress and ranks.root, dynamic_ncols=True)

    def write_row(row, index, note=""):
        if writer is not None:
            writer.write(**row, **_marks(index, note))
        return index + 1

    def save_meta():
        perf = _performance(sim, perf0, sim.step - steps0, time.monotonic() - t_wall0, time.process_time() - t_cpu0)
        if ranks.root:
            write_run_json(out, _meta(cfg, sim.units, perf, version))
        return perf

    cut = False
    try:
        if state.get("phase") == "clogged" and next_index < target_rows:
            sim.release()
        while next_index < target_rows:
            clogged = sim.advance()
            # The twin's strike interval: a discharge still flowing then is released, censored.
            timed_out = (not clogged and proto["max_flow_tau"] is not None
                         and sim.time_tau - sim.disc["t_release"] >= proto["max_flow_tau"] - 1e-9)
            if clogged or timed_out:
                index = next_index
                row = sim.discharge_row(clogged)
                sim.book_steps()
                next_index = write_row(row, index, "" if clogged else TIMEOUT_NOTE)
                written += 1
                if clogged and proto["snapshots"]:
                    sim.snapshot(out, index)
                bar.update(1)
                bar.set_postfix(sim_s=f"{sim.time_tau * sim.units['tau_s']:.2f}", grains=row["grains"])
                if next_index >= target_rows:
                    sim.checkpoint(ckpt, {"next_index": next_index, "phase": "clogged"})
                    break
                sim.release()
                if next_index % proto["checkpoint_every"] == 0:
                    sim.checkpoint(ckpt, {"next_index": next_index, "phase": "flowing"})
                    save_meta()
                continue
            # Wall clocks and signals differ between ranks: stop when any rank says so.
            if ranks.any(interrupted["flag"] or (stop is not None and stop(sim))
                         or _limit_reached(sim, proto, t_wall0)):
                interrupted["flag"] = ranks.any(interrupted["flag"])
                cut = True
                break
        if cut:
            # Checkpoint first (mid-flow, before the censored row), then write the censored row.
            index = next_index
            sim.checkpoint(ckpt, {"next_index": index, "phase": "flowing"})
            next_index = write_row(sim.discharge_row(False), index, CUT_NOTE)
            written += 1
    finally:
        bar.close()
        if writer is not None:
            writer.close()
        signals.close()
        perf = save_meta()
        sim.close()
    return {"discharges": written, "interrupted": bool(interrupted["flag"]), "terminated": interrupted["sigterm"],
            "cut": cut, "built": True, "performance": perf}


def counted_discharges(table):
    """Discharges of a twin table that count toward ``protocol.discharges``: every row but the
    start-up one and a tail cut by Ctrl-C or a limit (a resume replaces it); clogged or released
    at ``max_flow_tau``."""
    released = table["note"] == TIMEOUT_NOTE if "note" in table else False
    return int((~table["excluded"] & (table["clogged"] | released)).sum())


def _check_resumable(cfg, out):
    """Errors unless ``out`` holds a checkpointed run of the same physics; returns its performance so far."""
    if not (out / "checkpoint" / "state.json").exists():
        raise InputError(f"{out}: nothing to resume (no checkpoint/state.json: the run stopped before its first "
                         "discharge, or never started); without --resume it starts afresh")
    from hopperlab.sim.hopper import read_checkpoint_state

    state = read_checkpoint_state(out / "checkpoint")  # damaged: refused before LAMMPS starts
    table, n = out / "discharges.csv", state["next_index"]
    kept = set(read_discharges(table)["index"]) if table.exists() else set()
    lost = n - len(kept & set(range(n)))
    if lost:  # the loop would go on numbering after rows that are not there (and call one the start-up's)
        raise InputError(f"{table}: {lost} of the {n} discharges written before the checkpoint are missing (the "
                         "table was deleted, cut or replaced): resuming would renumber the run; put the table "
                         "back, or start a new run (another --out)")
    stored = read_run_json(out)
    changed = _physics_changes(stored.get("config"), _jsonable(cfg))
    if changed:
        raise ConfigError(f"{out}: the config differs from the one this run was started with in {changed[0]} "
                          f"(only protocol.{', protocol.'.join(_RESUMABLE)} may change on --resume)")
    return stored.get("performance", {})


def _start_run_dir(cfg, out):
    """Create run directory ``out`` with its run.json (an error if it already holds a run)."""
    check_dir_writable(out)
    table = out / "discharges.csv"
    recorded = table.exists() and len(read_discharges(table)) > 0
    if recorded or (out / "checkpoint" / "state.json").exists():
        raise InputError(f"{out}: already holds a run (use --resume to continue it, or another --out)")
    # A run.json alone, or with a table of no rows, is a start that failed or was interrupted
    # before its first discharge: nothing to keep, start afresh.
    if table.exists():
        table.unlink()
    out.mkdir(parents=True, exist_ok=True)
    write_run_json(out, _meta(cfg, reduced_units(cfg)))


def _marks(index, note):
    if index == 0:
        return {"excluded": True, "note": STARTUP_NOTE}
    return {"excluded": False, "note": note}


def _limit_reached(sim, proto, t_wall0):
    if proto["max_sim_time_s"] is not None and sim.time_tau * sim.units["tau_s"] >= proto["max_sim_time_s"]:
        return True
    return proto["max_wall_time_s"] is not None and time.monotonic() - t_wall0 >= proto["max_wall_time_s"]


def _truncate_table(out, next_index):
    """Drop rows at or past the checkpoint (a censored tail, or rows written after it)."""
    path = out / "discharges.csv"
    if not path.exists():
        return
    table = read_discharges(path)
    if (table["index"] >= next_index).any():
        write_discharges(out, table[table["index"] < next_index])


def booked_cost(perf):
    """(atom-steps, CPU seconds) that a run.json ``performance`` block books: the twin's cost, the
    first the same on any machine (steps × grains), the second this machine's (docs/decisions/0025).
    Both are the clog/release loop's; the bed's build is booked apart (``build_cpu_seconds``)."""
    return (perf.get("steps") or 0) * (perf.get("grains") or 0), perf.get("cpu_seconds") or 0.0


def _performance(sim, perf0, steps, wall_s, cpu_s):
    """Cumulative step accounting (over resumes): phases, LAMMPS time, atom-steps/s, discharges/CPU-hour."""
    total = sum(sim.steps.values())
    lammps_s = perf0.get("lammps_seconds", 0.0) + sim.pair_seconds
    cpu = perf0.get("cpu_seconds", 0.0) + sim.ranks.sum(cpu_s)  # all ranks' CPU
    all_steps = perf0.get("steps", 0) + steps
    n = sim.grain_count()
    return {
        "steps": all_steps,
        "steps_by_phase": dict(sim.steps),
        "share_by_phase": {k: (v / total if total else None) for k, v in sim.steps.items()},
        "lammps_seconds": lammps_s,
        "wall_seconds": perf0.get("wall_seconds", 0.0) + wall_s,
        "cpu_seconds": cpu,
        "build_cpu_seconds": perf0.get("build_cpu_seconds"),  # None: a run begun before it was booked
        "build_wall_seconds": perf0.get("build_wall_seconds"),
        "atom_steps_per_s_in_loop": (all_steps * n / lammps_s) if lammps_s > 0 else None,
        "grains": n,
        "ranks": sim.ranks.size,
        "timestep_tau": sim.dt,
        "check_interval_steps": sim.chunk,
    }


_RESUMABLE = ("discharges", "max_sim_time_s", "max_wall_time_s", "checkpoint_every")


def _physics_changes(old, new):
    """Keys (``section.key``) that differ between two configs, ignoring the stopping rules."""
    if not isinstance(old, dict):
        return ["config (run.json has none)"]
    keys = []
    for section in new:
        for key in new[section]:
            if section == "protocol" and key in _RESUMABLE:
                continue
            if old.get(section, {}).get(key) != new[section][key]:
                keys.append(f"{section}.{key}")
    return keys


def _jsonable(cfg):
    import json

    return json.loads(json.dumps(cfg))

