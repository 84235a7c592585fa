"""Benchmarks and the physics check of the LAMMPS twin (ratios against baselines run here).

    python bench/sim.py ratio      [--grains 3000] [--steps 2000] [--repeats 5]
    python bench/sim.py loop       [--grains 3000] [--steps 20000]
    python bench/sim.py reference  RUN [--config ref.toml --minutes 60]
    python bench/sim.py beverloo   [--outlets 4 5 6 7] [--grains 2000] [--contacts paper] [--timestep-factor 1]
    python bench/sim.py ranks      [--grains 6000] [--steps 5000] [--ranks 2]
    python bench/sim.py walls      [--grains 1500] [--radius 6.5] [--steps 6000] [--repeats 3] [--contacts soft]
                                   [--sphere-height-d H]
    python bench/sim.py contacts   [--speeds 0.3 1.0] [--timestep-factors 1 2]
    python bench/sim.py size       [--sizes 1500:6.5 4000:8] [--steps 5000] [--repeats 3]

ratio      The same deck (settled closed hopper, reference point) for a fixed number of steps
           through ``hopperlab`` (liblammps in-process) and through the wheel's ``lmp`` binary:
           ratio of LAMMPS loop times (target <= 1.05).
loop       From one flowing state: the clog/release loop's chunks (exit handling, re-insertion,
           clog checks) against one plain ``run`` of the same number of steps: ratio of atom-steps/s
           (target: within 5 %).
reference  Discharges per CPU-hour at the reference point (a = 3 d, no obstacle, N = 3000,
           mu = 0.5, ``paper`` contacts) with the share of steps flowing / detecting / resettling,
           steps per discharge, and <m> at a = 3 d with its 95 % CI (``analysis.stats``). Reads
           RUN (a finished or running ``sim run``); with ``--config`` it first runs it for ``--minutes``.
           Also for a run too short to clog: atom-steps per CPU-second and the flow rate while flowing.
beverloo   Steady flow rate W through outlets that do not clog; fit W = C (a - k d)^(5/2) (linear
           fit of W^(2/5) against a) and print k (expected in [1, 2]).
ranks      One run on several MPI ranks (``mpiexec -n K hopperlab sim run``): the clog/release loop
           from one flowing state on 1 rank and on K ranks (MPICH's ``mpiexec``, interleaved repeats):
           ratio of atom-steps/s (ideal: K; the machine must have K free cores).
walls      The clog/release loop from one flowing state (reference, a = 3 d, or the sphere D = 2 d at
           ``--sphere-height-d``; soft contacts unless ``--contacts paper``) with the twin's deck
           (classic ``gran/hertz/history`` pair, analytic cylinder, each wall testing only the grains
           near it) against the straightforward deck with
           the same contact law (``granular`` pair, one ``wall/gran/region`` per surface testing every
           grain every step), and the steps between (classic pair, region walls; the twin's walls
           testing every grain): ratios of atom-steps per CPU-second (target >= 1.4), and the near
           walls' own ratio (decision 0030), interleaved repeats, best of each, with LAMMPS's own
           timer shares of the default deck.
size       The loop's cost per atom-step at the preset study's two sizes (N grains in R d, the
           paper contacts, release height 9.6 d; bench/studies/paper_size.toml): atom-steps per
           CPU-second of each size from its own flowing state, interleaved repeats, best of each,
           ratio to the first size (ideal 1: a discharge then costs N times more, nothing else),
           with LAMMPS's timer shares and neighbour-list builds per 1000 steps at each size.
contacts   Not a speed benchmark: one collision against every surface (grain, floor, cone, cylinder,
           sphere, rod tip) with the soft and the paper contacts: restitution e, contact time and
           the largest pull, next to the grain–grain values (docs/decisions/0008).
``--timestep-factor(s)`` runs beverloo / contacts with the contacts' timestep times F, every other
constant unchanged (a ``custom`` preset): the timestep check of docs/decisions/0028.
The other benchmarks use one rank and one thread.
"""

import argparse
import itertools
import json
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hopperlab.sim.config import validate_config

REF = {"geometry": {"outlet_d": 3.0, "cylinder_radius_d": 5.0}, "grain": {"count": 3000},
       "contacts": {"preset": "paper", "mu": 0.5, "mu_wall": 0.5}}


#: The soft contacts the preset study tries (bench/studies/fast_preset.toml), SI like the paper's.
SOFT_CONTACTS = {"preset": "custom", "kn_N_m": 1400.0, "kt_N_m": 1800.0, "gamma_n_per_s": 1.13e5,
                 "gamma_t_per_s": 5.65e4, "timestep_s": 1.2e-5}


def contacts_table(name, timestep_factor=1.0):
    """The ``[contacts]`` of the paper preset or the soft contacts, with the timestep times
    ``timestep_factor`` (then a ``custom`` preset with the same constants)."""
    from hopperlab.sim.config import PRESETS

    table = dict(SOFT_CONTACTS) if name == "soft" else {"preset": "paper"}
    if timestep_factor != 1.0:
        constants = SOFT_CONTACTS if name == "soft" else PRESETS["paper"]
        table = {**constants, "preset": "custom", "timestep_s": constants["timestep_s"] * timestep_factor}
    return table


def _cfg(grains, contacts=None, **geometry):
    """The reference point's config at ``grains`` grains (``contacts``: overrides, e.g. SOFT_CONTACTS)."""
    raw = json.loads(json.dumps(REF))
    raw["grain"]["count"] = grains
    raw["geometry"].update(geometry)
    raw["contacts"].update(contacts or {})
    return validate_config(raw)


def _loop_time(log_text):
    times = [float(t) for t in re.findall(r"Loop time of ([0-9.eE+-]+) on", log_text)]
    if not times:
        raise RuntimeError("no 'Loop time' in the LAMMPS log")
    return times[-1]


def _modify_share(log_text):
    """Share of the loop time LAMMPS books under "Modify" (the wall fixes, gravity, integrator)."""
    found = re.findall(r"^Modify\s*\|.*\|\s*([0-9.]+)\s*$", log_text, flags=re.M)
    return float(found[-1]) / 100 if found else float("nan")


def _settled_restart(cfg, path):
    """A settled closed hopper written as a LAMMPS restart (the shared starting state)."""
    from hopperlab.sim.hopper import HopperSim

    sim = HopperSim(cfg)
    sim.build()
    sim.lmp.command(f"write_restart {path}")
    sim.close()


def _deck_after_restart(cfg, restart, steps):
    from hopperlab.sim.config import reduced_units
    from hopperlab.sim.deck import deck_commands, floor_command, hopper_geometry

    units, geom = reduced_units(cfg), hopper_geometry(cfg)
    lines = [f"read_restart {restart}"]
    lines += [c for c in deck_commands(cfg, units, geom, create_box=False) if not c.startswith("pair_")]
    lines += [floor_command(cfg, units), "thermo 1000", f"run {steps}"]
    return "\n".join(lines) + "\n"


def bench_ratio(grains, steps, repeats=5):
    from hopperlab.sim.lmp import lmp_executable, open_lammps

    cfg = _cfg(grains)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        _settled_restart(cfg, tmp / "settled.restart")
        deck = tmp / "in.hopper"
        deck.write_text(_deck_after_restart(cfg, tmp / "settled.restart", steps))
        results = {"hopperlab": [], "lmp": []}
        cpu = {"hopperlab": [], "lmp": []}
        for _ in range(repeats):  # interleaved repeats, best of each: the machine is shared
            log = tmp / "log.lmp"
            exe, env = lmp_executable()
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            subprocess.run([str(exe), "-in", str(deck), "-log", str(log), "-screen", "none", "-nocite"],
                           check=True, env=env)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu["lmp"].append(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime)
            results["lmp"].append(_loop_time(log.read_text()))
            log2 = tmp / "log.py"
            c0 = time.process_time()
            lmp = open_lammps(log2)
            lmp.file(str(deck))
            lmp.close()
            cpu["hopperlab"].append(time.process_time() - c0)
            results["hopperlab"].append(_loop_time(log2.read_text()))
            modify = _modify_share(log2.read_text())
    a, b = min(results["hopperlab"]), min(results["lmp"])
    ca, cb = min(cpu["hopperlab"]), min(cpu["lmp"])
    print(f"ratio: {steps} steps, N = {grains}, best of {repeats}: LAMMPS loop time hopperlab {a:.3g} s, "
          f"lmp binary {b:.3g} s, ratio {a / b:.3f} (target <= 1.05); CPU time (whole deck) "
          f"{ca:.3g} s vs {cb:.3g} s, ratio {ca / cb:.3f}; walls + integration ('Modify') {100 * modify:.0f} % of the loop")
    return a / b


def _flowing_checkpoint(cfg, directory):
    """Fill, settle and open the hopper, flow for 2 tau, checkpoint into ``directory`` (the shared start)."""
    from hopperlab.sim.hopper import HopperSim

    sim = HopperSim(cfg)
    sim.build()
    sim.open()
    sim._run(round(2.0 / sim.dt))  # flow established
    sim.checkpoint(directory, {"next_index": 1, "phase": "flowing"})
    sim.close()


def bench_loop(grains, steps):
    """Clog/release loop chunks against one plain run, from the same flowing state."""
    from hopperlab.sim.hopper import HopperSim

    cfg = _cfg(grains)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        _flowing_checkpoint(cfg, tmp / "ckpt")
        rates = {"loop": [], "plain": []}
        # Both with walls testing every grain: a plain run of all the steps would need wall groups
        # of the grains that could reach a wall in that time (decision 0030), not the loop's.
        deck = {"near_walls": False}
        for _ in range(3):  # interleaved repeats, best of each: the machine is shared
            loop, _ = HopperSim.from_checkpoint(cfg, tmp / "ckpt", deck=deck)
            loop._run(1)
            loop.pair_seconds = 0.0
            t0, s0 = time.perf_counter(), loop.step
            while loop.step - s0 < steps:
                if loop.advance():
                    loop.release()
            wall = time.perf_counter() - t0
            rates["loop"].append((loop.step - s0) * grains / wall)
            loop.close()
            plain, _ = HopperSim.from_checkpoint(cfg, tmp / "ckpt", deck=deck)
            plain._run(1)
            # Without the loop nobody puts fallen grains back: let LAMMPS drop those that leave the
            # box (a few per thousand) and count the atoms actually integrated.
            plain.lmp.command("thermo_modify lost ignore")
            plain._run(1)
            t0 = time.perf_counter()
            plain.lmp.command(f"run {steps} pre no post no")
            wall = time.perf_counter() - t0
            rates["plain"].append(steps * 0.5 * (grains + plain.grain_count()) / wall)
            plain.close()
    a, b = max(rates["loop"]), max(rates["plain"])
    print(f"loop: {steps} steps, N = {grains}: in the loop {a:.3g} atom-steps/s, plain run {b:.3g} atom-steps/s, "
          f"ratio {a / b:.3f} (target >= 0.95)")
    return a / b


def _loop_rate(cfg_json, ckpt, steps):
    """Atom-steps/s of the loop from checkpoint ``ckpt`` on the ranks of this process (rank 0 prints)."""
    from hopperlab.sim.hopper import HopperSim

    cfg = json.loads(Path(cfg_json).read_text())  # validated by bench_ranks
    sim, _ = HopperSim.from_checkpoint(cfg, ckpt)
    sim._run(1)
    t0, s0 = time.perf_counter(), sim.step
    while sim.step - s0 < steps:
        if sim.advance():
            sim.release()
    rate = sim.ranks.max((sim.step - s0) * sim.grain_count() / (time.perf_counter() - t0))
    if sim.ranks.root:
        print(json.dumps({"ranks": sim.ranks.size, "atom_steps_per_s": rate}))
    sim.close()


def bench_ranks(grains, steps, ranks, repeats=2):
    """The loop on 1 rank against the loop on ``ranks`` ranks, from the same flowing state."""
    cfg = _cfg(grains)
    mpiexec = Path(sys.executable).with_name("mpiexec")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        _flowing_checkpoint(cfg, tmp / "ckpt")
        (tmp / "cfg.json").write_text(json.dumps(cfg))
        rates = {1: [], ranks: []}
        for _ in range(repeats):  # interleaved repeats, best of each: the machine is shared
            for k in rates:
                cmd = [sys.executable, __file__, "loop-rate", str(tmp / "cfg.json"), str(tmp / "ckpt"), str(steps)]
                done = subprocess.run(([str(mpiexec), "-n", str(k)] if k > 1 else []) + cmd,
                                      capture_output=True, text=True)
                if done.returncode != 0:
                    raise SystemExit(f"bench ranks: the {k}-rank loop failed:\n{done.stderr[-2000:]}")
                rates[k].append(json.loads(done.stdout.strip().splitlines()[-1])["atom_steps_per_s"])
    a, b = max(rates[ranks]), max(rates[1])
    print(f"ranks: {steps} steps of the loop, N = {grains}: 1 rank {b:.3g} atom-steps/s, {ranks} ranks "
          f"{a:.3g} atom-steps/s, ratio {a / b:.2f} (ideal {ranks})")
    return a / b


#: The decks ``walls`` compares (deck options of :class:`hopperlab.sim.hopper.HopperSim`).
WALL_DECKS = {"straightforward (granular pair, region walls)": {"walls": "regions", "pair": "granular", "near_walls": False},
              "classic pair, region walls": {"walls": "regions", "pair": "classic", "near_walls": False},
              "classic pair, analytic cylinder, walls test every grain": {"near_walls": False},
              "twin (classic pair, analytic cylinder, walls test their near grains)": {}}


def _study_cfg(grains, radius, contacts, sphere_height_d=None):
    """The preset study's reference point (bench/studies/fast_preset.toml's protocol) at ``grains``
    grains in R = ``radius`` d with ``contacts``; with ``sphere_height_d``, its sphere point (the
    sphere D = 2 d at that height) instead."""
    from hopperlab.sim.config import validate_config

    geometry = {"outlet_d": 3.0, "cylinder_radius_d": radius}
    if sphere_height_d is not None:
        geometry.update(obstacle="sphere", obstacle_diameter_d=2.0, obstacle_height_d=sphere_height_d)
    return validate_config({"geometry": geometry, "grain": {"count": grains},
                            "contacts": {"mu": 0.5, "mu_wall": 0.5, **contacts},
                            "protocol": {"release_height_d": 9.6, "settle_tau": 1.0}})


def _loop_cpu_rate(cfg, ckpt, steps, deck=None):
    """Atom-steps per CPU-second of ``steps`` steps of the clog/release loop from checkpoint ``ckpt``."""
    from hopperlab.sim.hopper import HopperSim

    sim, _ = HopperSim.from_checkpoint(cfg, ckpt, deck=deck)
    sim._run(1)
    c0, s0 = time.process_time(), sim.step
    while sim.step - s0 < steps:
        if sim.advance():
            sim.release()
    rate = (sim.step - s0) * sim.grain_count() / (time.process_time() - c0)
    sim.close()
    return rate


def bench_walls(grains, radius, steps, repeats=3, contacts="soft", sphere_height_d=None):
    """The loop's atom-steps per CPU-second with each deck of :data:`WALL_DECKS`, same start."""
    cfg = _study_cfg(grains, radius, SOFT_CONTACTS if contacts == "soft" else {"preset": "paper"}, sphere_height_d)
    rates = {name: [] for name in WALL_DECKS}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        _flowing_checkpoint(cfg, tmp / "ckpt")
        for _ in range(repeats):  # interleaved repeats, best of each: the machine is shared
            for name, deck in WALL_DECKS.items():
                rates[name].append(_loop_cpu_rate(cfg, tmp / "ckpt", steps, deck))
        shares = _timer_shares(cfg, tmp / "ckpt", min(steps, 3000))
    base = max(rates[next(iter(WALL_DECKS))])
    for name, r in rates.items():
        print(f"walls: {name}: {max(r):.3g} atom-steps per CPU-s, ratio {max(r) / base:.2f}")
    every, near = (max(rates[name]) for name in list(WALL_DECKS)[-2:])
    print(f"walls: walls testing their near grains against every grain: ratio {near / every:.2f}")
    where = "reference" if sphere_height_d is None else f"sphere D = 2 d at h = {sphere_height_d:g} d"
    print(f"walls: N = {grains}, R = {radius} d, {where}, {contacts} contacts, {steps} steps of the loop, best of {repeats}; the twin's deck "
          "in LAMMPS's timer: " + ", ".join(f"{k} {v:.0f} %" for k, v in shares.items()))
    return max(rates[list(WALL_DECKS)[-1]]) / base


def _timer_shares(cfg, ckpt, steps):
    """LAMMPS's own breakdown (``post yes``) of ``steps`` plain steps of the twin's deck [% of the loop].

    One run: its wall groups hold the grains that could reach a wall in ``steps`` steps, more than
    a check interval's (decision 0030), so the walls' share is an upper bound of the loop's.
    """
    from hopperlab.sim.hopper import HopperSim

    log = Path(ckpt).parent / "timer.log"
    sim, _ = HopperSim.from_checkpoint(cfg, ckpt, log_path=log)
    sim._log(True)
    sim.lmp.command("thermo_modify lost ignore")  # nobody re-inserts the grains that leave here
    sim._run(steps, post=True)
    sim.close()
    text = log.read_text()
    section = text[text.rfind("MPI task timing breakdown"):]
    return {k: float(v) for k, v in re.findall(r"^(\w+)\s*\|.*\|\s*([0-9.]+)\s*$", section, flags=re.M)}


def _neighbour_builds(log_text):
    """LAMMPS's count of neighbour-list builds in the last run of a log (``Neighbor list builds = n``)."""
    found = re.findall(r"Neighbor list builds = (\d+)", log_text)
    return int(found[-1]) if found else float("nan")


def bench_size(sizes, steps, repeats=3):
    """Atom-steps per CPU-second of the loop at each ``(grains, radius_d)`` of ``sizes``, same protocol."""
    cfgs = {size: _study_cfg(*size, {"preset": "paper"}) for size in sizes}
    rates = {size: [] for size in sizes}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for i, size in enumerate(sizes):
            _flowing_checkpoint(cfgs[size], tmp / f"ckpt{i}")
        for _ in range(repeats):  # interleaved repeats, best of each: the machine is shared
            for i, size in enumerate(sizes):
                rates[size].append(_loop_cpu_rate(cfgs[size], tmp / f"ckpt{i}", steps))
        for i, size in enumerate(sizes):
            shares = _timer_shares(cfgs[size], tmp / f"ckpt{i}", min(steps, 3000))
            builds = _neighbour_builds((tmp / "timer.log").read_text())
            print(f"size: N = {size[0]}, R = {size[1]} d: LAMMPS's timer " +
                  ", ".join(f"{k} {v:.0f} %" for k, v in shares.items()) +
                  f"; {1000 * builds / min(steps, 3000):.0f} neighbour-list builds per 1000 steps", flush=True)
    base = max(rates[sizes[0]])
    for size, r in rates.items():
        print(f"size: N = {size[0]}, R = {size[1]} d: {max(r):.3g} atom-steps per CPU-s, "
              f"ratio {max(r) / base:.2f} (ideal 1)")
    print(f"size: {steps} steps of the loop from each size's own flowing state, best of {repeats}")
    return max(rates[sizes[-1]]) / base


def bench_contacts(speeds, timestep_factors=(1.0,)):
    from hopperlab.sim.collisions import SURFACES, collision
    from hopperlab.sim.config import validate_config

    sphere = {"obstacle": "sphere", "obstacle_diameter_d": 2.0, "obstacle_height_d": 3.2}
    rod = {"obstacle": "rod", "obstacle_diameter_d": 1.0, "obstacle_height_d": 2.0}
    for (name, factor), speed in itertools.product(itertools.product(("soft", "paper"), timestep_factors), speeds):
        contacts = contacts_table(name, factor)
        label_dt = "" if factor == 1.0 else f" dt x{factor:g}"
        cells = []
        for surface, obstacle in [(s, sphere) for s in SURFACES] + [("obstacle", rod)]:
            # no grain count: the collision deck makes its own one or two grains (a count of 2 is
            # refused by the config's bed check)
            cfg = validate_config({"geometry": {"outlet_d": 3.0, "cylinder_radius_d": 5.0, **obstacle},
                                   "contacts": contacts})
            r = collision(cfg, surface, speed)
            label = {"obstacle": obstacle["obstacle"]}.get(surface, surface)
            cells.append(f"{label} e={r['e']:.3f} t={r['contact_tau']:.4f} pull={r['max_pull']:.2g}")
        print(f"contacts: {name}{label_dt}, v = {speed} sqrt(gd): " + "; ".join(cells), flush=True)


def bench_reference(run, config=None, minutes=None):
    from hopperlab.analysis.stats import exponential_mean, usable_discharges
    from hopperlab.rundir.discharges import load_run

    if config is not None:
        from hopperlab.sim.config import load_twin_config
        from hopperlab.sim.run import run_sim

        cfg = load_twin_config(config)
        cfg["protocol"]["max_wall_time_s"] = 60.0 * (minutes or 60.0)
        run_sim(cfg, run, resume=(Path(run) / "checkpoint" / "state.json").exists())
    r = load_run(run)
    perf = r.meta["performance"]
    table = usable_discharges(r.discharges)
    clogged = table[table["clogged"]]
    n_steps = perf["steps"]
    cpu_h = perf["cpu_seconds"] / 3600.0
    grains = perf["grains"]
    # What even a short run measures (no clog needed): LAMMPS speed per CPU-second, and the flow rate
    # while flowing, from every row (the start-up discharge included: it flows like the others).
    import pandas as pd

    flowed_tau = float(pd.to_numeric(r.discharges["duration_tau"], errors="coerce").sum())
    rate = f"{r.discharges['grains'].sum() / flowed_tau:.2f} grains/tau" if flowed_tau > 0 else "n/a"
    print(f"reference: N = {grains}, {n_steps} steps in {perf['cpu_seconds'] / 60:.1f} CPU-min: "
          f"{n_steps * grains / perf['cpu_seconds']:.3g} atom-steps per CPU-second; flow rate {rate} "
          f"over {flowed_tau:.1f} tau of flow; timestep {perf['timestep_tau']:.3g} tau")
    per = f"{n_steps / len(table):.3g}" if len(table) else "n/a (no discharge after the start-up one yet)"
    print(f"reference: {len(clogged)} genuine clogs, {len(clogged) / cpu_h:.1f} discharges per CPU-hour, "
          f"steps per discharge {per}")
    shares = perf["share_by_phase"]
    if all(v is not None for v in shares.values()):
        print("reference: share of steps: " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in shares.items()))
    est = exponential_mean(table["grains"].to_numpy(float), table["clogged"].to_numpy(bool))
    if est.value is not None:
        print(f"reference: <m> at a = 3 d: {est.value:.1f} grains "
              f"(95 % CI {est.ci_low:.1f} .. {est.ci_high:.1f}), {len(clogged)} clogs; LAMMPS atom-steps/s "
              f"in the loop {perf['atom_steps_per_s_in_loop']:.3g}")
    return est


def bench_beverloo(outlets, grains, radius, warmup_tau, measure_tau, contacts="paper", timestep_factor=1.0,
                   windows=1):
    """Print one ``beverloo: a = A d: W = W grains/tau`` line per outlet (``compare --beverloo`` reads
    them) and the fit of :func:`hopperlab.analysis.beverloo.beverloo_fit`. With ``windows`` > 1, W is
    the mean of that many consecutive windows of ``measure_tau`` (N kept constant by re-insertion),
    printed with its standard error over the windows: the scatter one window's W carries."""
    from hopperlab.analysis.beverloo import beverloo_fit
    from hopperlab.sim.hopper import HopperSim

    rates = []
    for a in outlets:
        cfg = _cfg(grains, contacts_table(contacts, timestep_factor), outlet_d=float(a), cylinder_radius_d=radius)
        sim = HopperSim(cfg)
        sim.build()
        sim.open()
        each = [sim.flow_rate(warmup_tau if k == 0 else 0.0, measure_tau) for k in range(windows)]
        sim.close()
        w = sum(each) / windows
        rates.append(w)
        dt = "" if timestep_factor == 1.0 else f", dt x{timestep_factor:g}"
        spread = ""
        if windows > 1:
            se = (sum((x - w) ** 2 for x in each) / (windows - 1) / windows) ** 0.5
            spread = f" +- {se:.2f} over {windows} windows of {measure_tau:g} tau ({', '.join(f'{x:.2f}' for x in each)})"
        print(f"beverloo: a = {a} d: W = {w:.2f} grains/tau{spread} ({contacts} contacts{dt})", flush=True)
    fit = beverloo_fit(outlets, rates)
    k = fit["k_d"]
    print(f"beverloo: W = C (a - k d)^(5/2) with k = {k:.2f} d, C = {fit['C']:.3f} grains/tau/d^(5/2) "
          f"(max relative residual of W^(2/5): {fit['max_rel_residual']:.3f}); k in [1, 2]: {1 <= k <= 2}")
    return k


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    r = sub.add_parser("ratio")
    r.add_argument("--grains", type=int, default=3000)
    r.add_argument("--steps", type=int, default=2000)
    r.add_argument("--repeats", type=int, default=5)
    lo = sub.add_parser("loop")
    lo.add_argument("--grains", type=int, default=3000)
    lo.add_argument("--steps", type=int, default=20000)
    ref = sub.add_parser("reference")
    ref.add_argument("run")
    ref.add_argument("--config")
    ref.add_argument("--minutes", type=float)
    bev = sub.add_parser("beverloo")
    bev.add_argument("--outlets", type=float, nargs="+", default=[4.0, 5.0, 6.0, 7.0])
    bev.add_argument("--grains", type=int, default=2000)
    bev.add_argument("--radius", type=float, default=6.0)
    bev.add_argument("--warmup-tau", type=float, default=3.0)
    bev.add_argument("--measure-tau", type=float, default=10.0)
    bev.add_argument("--contacts", choices=("paper", "soft"), default="paper",
                     help="the paper preset or the soft contacts of the preset study")
    bev.add_argument("--timestep-factor", type=float, default=1.0, help="the contacts' timestep times F")
    bev.add_argument("--windows", type=int, default=1, help="W as the mean of K windows of --measure-tau, with its error")
    rk = sub.add_parser("ranks")
    rk.add_argument("--grains", type=int, default=6000)
    rk.add_argument("--steps", type=int, default=5000)
    rk.add_argument("--ranks", type=int, default=2)
    wa = sub.add_parser("walls")
    wa.add_argument("--grains", type=int, default=1500)
    wa.add_argument("--radius", type=float, default=6.5)
    wa.add_argument("--steps", type=int, default=6000)
    wa.add_argument("--repeats", type=int, default=3)
    wa.add_argument("--contacts", choices=("soft", "paper"), default="soft")
    wa.add_argument("--sphere-height-d", type=float, default=None, help="the sphere D = 2 d at this height, not the reference")
    co = sub.add_parser("contacts")
    co.add_argument("--speeds", type=float, nargs="+", default=[0.3, 1.0])
    co.add_argument("--timestep-factors", type=float, nargs="+", default=[1.0])
    sz = sub.add_parser("size")
    sz.add_argument("--sizes", nargs="+", default=["1500:6.5", "4000:8"], metavar="N:R",
                    help="grains and cylinder radius [d] of each size, the first the baseline")
    sz.add_argument("--steps", type=int, default=5000)
    sz.add_argument("--repeats", type=int, default=3)
    lr = sub.add_parser("loop-rate")  # internal: one measurement, run by 'ranks' under mpiexec
    lr.add_argument("cfg_json")
    lr.add_argument("ckpt")
    lr.add_argument("steps", type=int)
    args = p.parse_args(argv)
    if args.what == "ranks":
        bench_ranks(args.grains, args.steps, args.ranks)
    elif args.what == "loop-rate":
        _loop_rate(args.cfg_json, args.ckpt, args.steps)
    elif args.what == "contacts":
        bench_contacts(args.speeds, args.timestep_factors)
    elif args.what == "size":
        sizes = [(int(n), float(r)) for n, r in (v.split(":") for v in args.sizes)]
        bench_size(sizes, args.steps, args.repeats)
    elif args.what == "walls":
        bench_walls(args.grains, args.radius, args.steps, args.repeats, args.contacts, args.sphere_height_d)
    elif args.what == "ratio":
        bench_ratio(args.grains, args.steps, args.repeats)
    elif args.what == "loop":
        bench_loop(args.grains, args.steps)
    elif args.what == "reference":
        bench_reference(args.run, args.config, args.minutes)
    else:
        bench_beverloo(args.outlets, args.grains, args.radius, args.warmup_tau, args.measure_tau, args.contacts,
                       args.timestep_factor, args.windows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
