"""The running twin: a LAMMPS hopper that is filled, opened, clogs, is released, and clogs again.

State lives in :class:`HopperSim` (one LAMMPS instance). The loop advances LAMMPS in short
chunks (``protocol.check_interval_tau``) and, between chunks, in Python on the atom arrays:

* grains whose centre fell below ``Z_EXIT`` are counted (exactly, with their mass) and moved to
  the top, above the free surface, keeping their atom ID and diameter;
* a clog is declared when no grain has moved in the outlet (z < 0) for ``clog_quiet_tau`` and
  every grain below the release height moves slower than ``clog_speed`` [sqrt(g d)] (a grain
  at rest with its centre just below the rim belongs to the arch), or when none has for
  ``clog_patience_tau`` whatever still moves above the arch (a grain rolling round the cone);
* a release moves every grain below ``release_height_d`` to the top (the paper's protocol).

Under ``mpirun -np K`` the grains are spread over K ranks (:mod:`hopperlab.sim.ranks`): every
count, maximum and free-surface height is global, every rank computes the same re-insertion
sites from the same random stream, and snapshots and checkpoints are gathered and written by
rank 0, so the run directory is the same as a single rank's.

Each discharge is one row: ``start_s`` = time of the release (or opening), ``duration_s`` = time
from its first to its last grain out (to one check interval), ``grains`` = grains out, ``mass_g``
their mass (0 grains and duration 0: a release that started no flow). Steps are
booked as *resettling* (release -> first grain out), *flowing* (first -> last grain out) and
*detecting* (last grain out -> clog declared).
"""

import json
import os
import time
from pathlib import Path

import numpy as np

from hopperlab.analysis.geometry import CONE_HALF_ANGLE_DEG
from hopperlab.errors import ConfigError, InputError
from hopperlab.fileio import atomic_write_json, read_json_object
from hopperlab.rundir.snapshots import snapshot_path, write_snapshot
from hopperlab.sim.config import reduced_units
from hopperlab.sim.deck import (DECOMPOSITION, NEAR_GROUPS, Z_EXIT, deck_commands, floor_command, hopper_geometry,
                                initial_positions, wall_distances, wall_fixes, wall_radius)
from hopperlab.sim.lmp import lammps_message, open_lammps
from hopperlab.sim.ranks import world

__all__ = ["HopperSim"]

_PHASES = ("resettle", "flow", "detect")



def free_surface(z, k):
    """Height of a bed's free surface [d] from its grains' heights ``z`` [d]: the height below which
    all but ``k`` grains lie (``k`` about half a layer), so that a few grains still falling onto the
    bed do not count.

    In a sustained fast flow the grains put back on top rain onto the bed all the time; once more
    than ``k`` of them are in the air, the ``k``-th highest grain is one of them, the next grains are
    put back above it and fall longer, and the estimate climbs to the top of the box (seen at
    a = 5 d: W = 22 grains/tau, about 40 tau). So when the grain at that height is not in a dense
    layer (fewer than ``k + 1`` grains within the one diameter below it, itself included), the
    count is taken among the grains that are: raining grains are far apart, a bed's top layer holds
    a layer's worth. Where the old rule finds a dense layer, the result is that rule's, unchanged.
    """
    z = np.sort(np.asarray(z, dtype=float))
    if not len(z):
        return 0.0
    k = min(len(z) - 1, k)
    below = np.searchsorted(z, z, side="right") - np.searchsorted(z, z - 1.0, side="right")  # grains in (z_i - 1, z_i]
    i = len(z) - 1 - k
    if below[i] >= k + 1:
        return float(z[i])
    dense = z[below >= k + 1]
    if not len(dense):
        return float(z[i])
    return float(dense[-1 - min(len(dense) - 1, k)])

#: What a user can do with a run whose checkpoint is damaged (every row of its table is kept).
_DAMAGED = ("it cannot be resumed; its discharges.csv keeps every discharge it wrote: continue with a new run "
            "(another --out)")

#: The loop's state in ``checkpoint/state.json`` (written by :meth:`HopperSim.checkpoint`) and each key's type.
_STATE_KEYS = {"disc": (dict, type(None)), "steps": dict, "rng": dict, "step": int, "restart": str, "next_index": int}


def read_checkpoint_state(directory):
    """The loop's state of a checkpoint directory (``state.json``), checked before LAMMPS reads its restart.

    Raises
    ------
    InputError
        ``state.json`` missing, not JSON, or without a key of :data:`_STATE_KEYS` of its type (a
        partial copy of a run directory, a hand edit): one line naming the file, and what is kept.
    """
    path = Path(directory) / "state.json"
    try:
        state = read_json_object(path, noun="checkpoint state")
    except InputError as exc:
        raise InputError(f"{exc}: a damaged checkpoint; {_DAMAGED}") from None
    state.setdefault("restart", "restart.lmp")  # checkpoints from before the restart was named in it
    for key, kind in _STATE_KEYS.items():
        if key not in state:
            raise InputError(f"{path}: a damaged checkpoint (no '{key}'); {_DAMAGED}")
        value = state[key]
        if isinstance(value, bool) or not isinstance(value, kind) or (kind is int and value < 0):
            raise InputError(f"{path}: a damaged checkpoint ('{key}' = {json.dumps(value)[:40]}); {_DAMAGED}")
    if Path(state["restart"]).name != state["restart"]:
        raise InputError(f"{path}: a damaged checkpoint (restart {state['restart']!r} is not a file of the "
                         f"checkpoint directory); {_DAMAGED}")
    if not (path.parent / state["restart"]).is_file():
        raise InputError(f"{path}: a damaged checkpoint (its restart {state['restart']!r} is missing); {_DAMAGED}")
    return state


class HopperSim:
    """One simulated hopper.

    Parameters
    ----------
    cfg : dict
        Validated config (:func:`hopperlab.sim.config.validate_config`).
    log_path : path-like, optional
        LAMMPS log file.
    ranks : hopperlab.sim.ranks.Ranks, optional
        The ranks this simulation runs on (default :func:`hopperlab.sim.ranks.world`: all the
        processes an MPI launcher started, else one).
    deck : dict, optional
        ``walls``, ``pair`` and ``near_walls`` of :func:`hopperlab.sim.deck.deck_commands` (the
        same physics laid out another way: the speed benchmark's baselines). The twin's walls act
        on the grains near them (``near_walls``, default True), refreshed before every run.
    """

    def __init__(self, cfg, log_path=None, ranks=None, deck=None):
        self.cfg = cfg
        self.units = reduced_units(cfg)
        self.geom = hopper_geometry(cfg)
        self.log_path = log_path
        self.ranks = ranks if ranks is not None else world()
        self.lmp = open_lammps(log_path, self.ranks.comm)
        self.rng = np.random.default_rng(cfg["protocol"]["seed"])
        self.deck = {"near_walls": True, **(deck or {})}
        self.near_bits = {}  # wall fix -> mask bit of its group of near grains (with near_walls)
        self.near_filled = False  # the groups hold the grains near their walls (not yet after a build or restart)
        proto = cfg["protocol"]
        self.dt = self.units["dt"]
        self.chunk = max(1, round(proto["check_interval_tau"] / self.dt))
        self.release_height = proto["release_height_d"]
        self.needs_setup = False  # atoms moved or fixes changed: next run needs a full setup
        self.disc = None  # the discharge in progress (dict)
        self.steps = {p: 0 for p in _PHASES}
        self.pair_seconds = 0.0

    # ------------------------------------------------------------------ building
    def build(self, stop=None):
        """Create the hopper and grains, closed outlet, and let the bed settle (then still closed).

        ``stop() -> bool`` is asked between chunks of the settling (every ten check intervals):
        True ends the build there, unfinished, and :meth:`build` returns False (True when built).
        Without the chunks a Ctrl-C or a sweep's stop request waited for the whole settling.
        """
        lmp = self.lmp
        for c in deck_commands(self.cfg, self.units, self.geom, **self.deck):
            lmp.command(c)
        self._find_near_groups()
        pos = initial_positions(self.cfg, self.geom, self.rng)
        n = len(pos)
        lmp.create_atoms(n, list(range(1, n + 1)), [1] * n, pos.ravel().tolist())
        p = self.cfg["grains"]["polydispersity"]
        diam = self.rng.uniform(1 - p, 1 + p, size=n) if p > 0 else np.ones(n)
        ids, radius, rmass = self._local("id"), self._local("radius"), self._local("rmass")
        radius[:] = 0.5 * diam[ids - 1]
        rmass[:] = diam[ids - 1] ** 3  # mass unit: a grain of diameter d
        lmp.command(floor_command(self.cfg, self.units))
        if not self._settle(stop):
            return False
        self._log(False)
        return True

    def _settle(self, stop=None):
        """Run with the outlet closed for ``settle_tau``, then until the grains near the outlet are
        still (the start-up discharge is excluded from the statistics, so the bed above need not be
        perfectly at rest; at most 20 tau more). False when ``stop()`` said so first."""
        settle = self.cfg["protocol"]["settle_tau"]
        n_min = round(settle / self.dt)
        # consecutive runs without set-up ("pre no") continue one trajectory: chunks change nothing
        done = 0
        while done < n_min:
            n = min(self.chunk * 10, n_min - done)
            self._run(n)
            done += n
            if stop is not None and stop():
                return False
        limit = n_min + round(20.0 / self.dt)
        while self._max_speed(self.release_height) > self.cfg["protocol"]["clog_speed"] and done < limit:
            self._run(self.chunk * 10)
            done += self.chunk * 10
            if stop is not None and stop():
                return False
        return True

    def open(self):
        """Open the outlet: discharge 0 (the start-up artefact) begins."""
        self.lmp.command("unfix floor")
        self.needs_setup = True
        self._begin_discharge()

    # ------------------------------------------------------------------ state access
    @property
    def step(self):
        return int(self.lmp.get_thermo("step"))

    @property
    def time_tau(self):
        return self.step * self.dt

    def _local(self, name):
        """View of per-atom property ``name`` for this rank's own grains (not its ghost copies of
        neighbouring ranks' grains, which follow the owned ones in LAMMPS's arrays)."""
        return self.lmp.numpy.extract_atom(name)[: self.lmp.extract_global("nlocal")]

    def _arrays(self):
        """Views of (id, x, v, radius, rmass) of this rank's grains."""
        return tuple(self._local(name) for name in ("id", "x", "v", "radius", "rmass"))

    def _max_speed(self, z_below=None):
        _, x, v, _, _ = self._arrays()
        sel = slice(None) if z_below is None else x[:, 2] < z_below
        vv = v[sel]
        return self.ranks.max(float(np.sqrt((vv * vv).sum(axis=1).max())) if len(vv) else 0.0)

    def _log(self, on):
        """LAMMPS logs the set-up, restarts and clog events, not every chunk (that would be megabytes)."""
        if self.log_path is not None:
            self.lmp.command(f"log {self.log_path} append" if on else "log none")

    def _run(self, n, post=False):
        """Advance LAMMPS ``n`` steps (the wall groups refreshed first); ``post`` prints LAMMPS's timer."""
        self._refresh_near_walls(n)
        t0 = time.perf_counter()
        self.lmp.command(f"run {int(n)} pre {'yes' if self.needs_setup else 'no'} post {'yes' if post else 'no'}")
        self.needs_setup = False
        self.pair_seconds += time.perf_counter() - t0

    # ------------------------------------------------------------------ walls near their grains
    def _find_near_groups(self):
        """The mask bit of each wall's group of near grains (LAMMPS: bit i for the i-th group)."""
        if not self.deck["near_walls"]:
            return
        names = self.lmp.available_ids("group")
        self.near_bits = {fix: 1 << names.index(NEAR_GROUPS[fix]) for fix in wall_fixes(self.cfg["geometry"]["obstacle"])}
        # A restart written without these groups (an older deck) has them empty: fill before checking.
        self.near_filled = False

    def near_margin(self, n):
        """How far [d] beyond contact a grain must be to stay clear of a wall for ``n`` steps.

        In n steps (T = n dt) a grain moving at the fastest grain's speed v, gaining g T more,
        travels (v + T) T; twice that, plus a quarter diameter, allows for a grain that a collision
        speeds up beyond the fastest one's. The loop's chunks of 0.05 tau give about 0.5 d at v = 2-3 sqrt(g d).
        """
        t = n * self.dt
        return 2.0 * (self._max_speed() + t) * t + 0.25

    def _refresh_near_walls(self, n):
        """Put in each wall's group the grains that could touch it within the next ``n`` steps.

        A wall only tests its group's grains, so the trajectories are those of walls testing every
        grain, as long as no grain outside a group touches its wall. That is checked on the way:
        a grain found touching a wall it was not tested against stops the run (RuntimeError): the
        margin (:meth:`near_margin`) was too thin and the last chunk is not to be trusted.
        """
        if not self.near_bits:
            return
        clearance = self._check_near_walls()
        mask = self._local("mask")
        margin = self.near_margin(n)
        for fix, gap in clearance.items():
            bit = self.near_bits[fix]
            mask[:] = np.where(gap < margin, mask | bit, mask & ~bit)
        self.near_filled = True

    def _check_near_walls(self):
        """Each grain's clearance [d] from each wall (distance of its centre,
        :func:`~hopperlab.sim.deck.wall_distances`, minus its radius), after checking that no grain
        touches a wall outside that wall's group (RuntimeError if one does)."""
        _, x, _, radius, _ = self._arrays()
        clearance = {fix: dist - radius for fix, dist in wall_distances(self.cfg, self.geom, x).items()}
        if self.near_filled:
            mask = self._local("mask")
            for fix, gap in clearance.items():
                missed = (gap < 0) & ((mask & self.near_bits[fix]) == 0)
                if self.ranks.sum(int(missed.sum())):
                    raise RuntimeError(f"{fix}: a grain outside its near group touches the wall at step {self.step}; "
                                       "the near-wall margin was too thin (docs/decisions/0030)")
        return clearance

    # ------------------------------------------------------------------ the loop
    def _begin_discharge(self):
        self.disc = {"t_release": self.time_tau, "t_first": None, "t_last": None, "t_quiet": self.time_tau,
                     "grains": 0, "mass": 0.0, "steps_start": self.step}

    def advance(self):
        """Run one chunk and handle exits. Returns True if the discharge in progress has clogged."""
        self._run(self.chunk)
        ids, x, v, radius, rmass = self._arrays()
        z = x[:, 2]
        now = self.time_tau
        out = np.flatnonzero(z < Z_EXIT)
        # A grain moving in the outlet (below its plane) means the flow goes on. One at rest there is
        # part of the arch: its centre may sit a little below the rim.
        in_outlet = (z < 0.0) & (z >= Z_EXIT)
        moving = in_outlet & (np.einsum("ij,ij->i", v, v) > self.cfg["protocol"]["clog_speed"] ** 2)
        # One reduction for the three global numbers: grains out, their mass, any grain moving in the outlet.
        n_out, mass_out, outlet_busy = self.ranks.sum(np.array([len(out), float(rmass[out].sum()), float(moving.any())]))
        d = self.disc
        if n_out:
            d["grains"] += int(n_out)
            d["mass"] += float(mass_out)
            if d["t_first"] is None:
                d["t_first"] = now
            d["t_last"] = now
            self._reinsert(out)
        if outlet_busy:
            d["t_quiet"] = now
        proto = self.cfg["protocol"]
        quiet = now - d["t_quiet"]
        if quiet < proto["clog_quiet_tau"] - 1e-9:
            return False
        # A grain rolling on a wall is not damped by this law (nor by the paper's: no rolling
        # resistance), so stillness may never come: an outflux that vanished this long is a clog.
        if quiet >= proto["clog_patience_tau"] - 1e-9:
            return True
        return self._max_speed(self.release_height) < proto["clog_speed"]

    def book_steps(self, clogged_at=None):
        """Split the discharge's steps into resettle / flow / detect (``clogged_at`` = end time)."""
        d = self.disc
        end = self.time_tau if clogged_at is None else clogged_at
        t0 = d["t_release"]
        t1 = d["t_first"] if d["t_first"] is not None else end
        t2 = d["t_last"] if d["t_last"] is not None else t1
        parts = {"resettle": t1 - t0, "flow": t2 - t1, "detect": end - t2}
        for k, v in parts.items():
            self.steps[k] += int(round(v / self.dt))
        return parts

    def discharge_row(self, clogged):
        """The DESIGN §3 row of the discharge in progress (physical units)."""
        d = self.disc
        tau_s = self.units["tau_s"]
        # Exits are seen once per chunk: the flow lasts from the chunk of the first grain out to the
        # end of the chunk of the last one, so a discharge of one grain lasts one interval (> 0)
        # and only a release that started no flow at all has duration 0 (a failed release).
        interval = self.chunk * self.dt
        duration = (d["t_last"] - d["t_first"] + interval) * tau_s if d["t_first"] is not None else 0.0
        return {"start_s": d["t_release"] * tau_s, "duration_s": duration,
                "mass_g": d["mass"] * self.units["grain_mass_g"], "grains": d["grains"],
                "clogged": bool(clogged), "source": "sim",
                "start_tau": d["t_release"], "duration_tau": duration / tau_s}

    def release(self):
        """The paper's release: move every grain below the release height to the top."""
        _, x, _, _, _ = self._arrays()
        moved = self._reinsert(np.flatnonzero(x[:, 2] < self.release_height))
        self._begin_discharge()
        return moved

    def _reinsert(self, sel):
        """Put grains ``sel`` (this rank's local indices) above the free surface, at rest, without
        overlaps; returns how many grains moved on all ranks.

        The free surface is the height below which all but half a layer of grains lie (a high
        percentile, not the maximum, which is a grain still falling): see :func:`free_surface`.
        Sites are drawn for the moved grains of all ranks in atom-ID order, so every rank computes
        the same ones.
        """
        ranks = self.ranks
        ids, x, v, radius, _ = self._arrays()
        moved_ids = np.sort(ranks.allgather(np.asarray(ids[sel], dtype=np.int64)))
        if len(moved_ids) == 0:
            return 0
        omega = self._local("omega")
        stay = np.ones(len(x), dtype=bool)
        stay[sel] = False
        big_r = self.geom["R"]
        per_layer = max(1.0, 1.1 * (big_r - 0.5) ** 2)
        surface = free_surface(ranks.allgather(x[stay, 2]), int(per_layer / 2))
        d_max = self.geom["d_max"]
        spacing = d_max + 0.05
        limit = big_r - d_max / 2 - 0.05
        coords = np.arange(-limit, limit + 1e-9, spacing)
        gx, gy = np.meshgrid(coords, coords, indexing="ij")
        disc = np.column_stack([gx.ravel(), gy.ravel()])
        r_disc = np.hypot(disc[:, 0], disc[:, 1])
        keep = r_disc <= limit
        geo = self.cfg["geometry"]
        if geo["obstacle"] == "rod":  # the rod reaches the top: keep clear of it
            keep &= r_disc >= geo["obstacle_diameter_d"] / 2 + d_max / 2 + 0.05
        disc = disc[keep]
        from scipy.spatial import cKDTree

        others = ranks.allgather(np.array(x[stay & (x[:, 2] > surface - 1.0)]).reshape(-1, 3))
        tree = cKDTree(others) if len(others) else None
        placed = []
        z_layer = surface + d_max + 0.1
        z_top = self.geom["z_top"] - d_max
        while len(placed) < len(moved_ids):
            if z_layer > z_top:
                raise ConfigError(f"the flow outran the grains put back: no room left above the bed for {len(moved_ids)} "
                                  f"grain{'s' if len(moved_ids) != 1 else ''} (bed surface at {surface:.1f} d, box top at {self.geom['z_top']:.1f} d); an "
                                  f"outlet of {self.geom['a']:g} d empties a hopper of radius {big_r:g} d faster than "
                                  "they settle: give a wider hopper (geometry.cylinder_radius_d)")
            cand = np.column_stack([disc, np.full(len(disc), z_layer)])
            cand[:, :2] += self.rng.uniform(-0.02, 0.02, size=(len(cand), 2))
            if tree is not None:
                dist, _ = tree.query(cand, k=1, distance_upper_bound=d_max + 0.02)
                cand = cand[~np.isfinite(dist)]
            cand = cand[self.rng.permutation(len(cand))]
            placed.extend(cand[: len(moved_ids) - len(placed)])
            z_layer += spacing
        x[sel] = np.asarray(placed)[np.searchsorted(moved_ids, ids[sel])]
        v[sel] = 0.0
        omega[sel] = 0.0
        if ranks.size > 1:
            # Moved grains may now lie in another rank's sub-domain, possibly not a neighbour's:
            # a null displacement makes LAMMPS migrate them to their owners (irregular comm).
            self.lmp.command("displace_atoms all move 0 0 0 units box")
        self.needs_setup = True
        return len(moved_ids)

    # ------------------------------------------------------------------ outputs
    def snapshot(self, run_dir, index):
        """Write the clog snapshot (positions, radii, velocities, contact forces) of discharge ``index``.

        Every rank contributes its grains, pair contacts and wall contacts; rank 0 writes the file.
        """
        import lammps

        lmp = self.lmp
        g = self.ranks.gather
        ids, x, v, radius, _ = self._arrays()
        id_arr = np.array(ids, dtype=np.int64)
        pairs = lmp.numpy.extract_compute("contacts", lammps.LMP_STYLE_LOCAL, lammps.LMP_TYPE_ARRAY)
        pids = lmp.numpy.extract_compute("contactids", lammps.LMP_STYLE_LOCAL, lammps.LMP_TYPE_ARRAY)
        if pairs is None or pids is None or np.ndim(pairs) != 2:
            pairs = np.zeros((0, 5))
            pids = np.zeros((0, 2))
        pairs = g(np.asarray(pairs, dtype=float).reshape(-1, 5))
        pids = g(np.asarray(pids, dtype=np.int64).reshape(-1, 2))
        wall_id, wall_part, wall_f = [], [], []
        for part, fix in enumerate(wall_fixes(self.cfg["geometry"]["obstacle"])):
            arr = lmp.numpy.extract_fix(fix, lammps.LMP_STYLE_ATOM, lammps.LMP_TYPE_ARRAY)
            # Columns: contact flag, force (3), then the contact point and radius; one row per local grain.
            arr = np.zeros((0, 4)) if arr is None or np.ndim(arr) != 2 else np.asarray(arr)[:len(id_arr)]
            tested = np.ones(len(arr), dtype=bool)
            if fix in self.near_bits:  # a grain that left the group may keep its last contact's row
                tested = (self._local("mask")[:len(arr)] & self.near_bits[fix]) != 0
            hit = np.flatnonzero((arr[:, 0] != 0) & tested)
            wall_id.append(g(id_arr[hit]))
            wall_part.append(g(np.full(len(hit), part, dtype=np.int64)))
            wall_f.append(g(arr[hit, 1:4]))
        atoms = {"id": g(id_arr), "x": g(np.array(x)), "radius": g(np.array(radius)), "v": g(np.array(v))}
        self._log(True)
        lmp.command(f'print "clog: discharge {index} ended at step {self.step}, {self.disc["grains"]} grains out"')
        self._log(False)
        if not self.ranks.root:
            return
        order = np.argsort(atoms["id"])
        atoms = {k: a[order] for k, a in atoms.items()}
        # With ``newton off`` a contact between grains of two ranks is listed by both: keep it once.
        _, first = np.unique(np.sort(pids, axis=1), axis=0, return_index=True)
        first = np.sort(first)
        pairs, pids = pairs[first], pids[first]
        rows = np.searchsorted(atoms["id"], pids)  # pids: (n, 2) atom IDs -> rows of the sorted arrays
        touching = pairs[:, 0] < atoms["radius"][rows[:, 0]] + atoms["radius"][rows[:, 1]]
        pairs, pids, rows = pairs[touching], pids[touching], rows[touching]
        fn = pairs[:, 1:2] * (atoms["x"][rows[:, 0]] - atoms["x"][rows[:, 1]])  # LAMMPS: F_n = fforce (x_i - x_j)
        ft = pairs[:, 2:5]
        geo = dict(self.cfg["geometry"], cone_half_angle_deg=CONE_HALF_ANGLE_DEG)
        write_snapshot(snapshot_path(run_dir, index), index=index, time_tau=self.time_tau, geometry=geo,
                       **atoms, pair_id=pids, pair_fn=fn, pair_ft=ft,
                       wall_id=np.concatenate(wall_id), wall_part=np.concatenate(wall_part),
                       wall_f=np.concatenate(wall_f))

    def grain_count(self):
        """Grains in the simulation (constant: none may be lost)."""
        return int(self.lmp.get_natoms())

    def grains_inside(self):
        """Grains inside the hopper walls (centre above the outlet plane and within the wall radius + 0.05 d)."""
        _, x, _, _, _ = self._arrays()
        z = x[:, 2]
        r = np.hypot(x[:, 0], x[:, 1])
        return self.ranks.sum(int(((z >= 0) & (r <= wall_radius(z, self.geom["a"], self.geom["R"]) + 0.05)).sum()))

    # ------------------------------------------------------------------ checkpoints
    def checkpoint(self, directory, extra):
        """Write a LAMMPS restart and the loop's state as one atomic step.

        The restart goes to a file of its own name; ``state.json``, replaced atomically after
        it, names it, and the older restarts are removed only then. A kill at any moment (Slurm's
        SIGKILL after a time limit's SIGTERM, ``kill -9``) leaves a ``state.json`` and the restart
        it names: this checkpoint or the one before. All ranks write the restart together (one
        file); rank 0 renames it and writes the state, which is the same on every rank.
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        if self.near_bits:
            self._check_near_walls()  # the last run's, before it is kept
        # unique even for two checkpoints at one step (a release moves grains without a step)
        name = self.ranks.bcast(f"restart.{self.step}.{os.urandom(4).hex()}.lmp")
        tmp = directory / f".{name}.tmp"
        self._log(True)
        self.lmp.command(f'print "checkpoint at step {self.step}: next discharge index {extra.get("next_index")}"')
        self.lmp.command(f"write_restart {tmp}")
        self._log(False)
        state = {"disc": self.disc, "steps": self.steps, "rng": self.rng.bit_generator.state,
                 "step": self.step, "restart": name, **extra}
        if self.ranks.root:
            os.replace(tmp, directory / name)
            atomic_write_json(directory / "state.json", state)
            for old in directory.glob("*restart*"):  # older restarts, and the debris of killed writes
                if old.name not in (name, "state.json"):
                    old.unlink(missing_ok=True)
        self.ranks.barrier()

    @classmethod
    def from_checkpoint(cls, cfg, directory, log_path=None, ranks=None, deck=None):
        """Rebuild a :class:`HopperSim` from :meth:`checkpoint`'s files; returns (sim, extra state).

        The restart may be read on another number of ranks than the one that wrote it.
        """
        directory = Path(directory)
        state = read_checkpoint_state(directory)
        restart = directory / state["restart"]
        sim = cls(cfg, log_path, ranks, deck)
        sim.lmp.command(DECOMPOSITION)
        try:
            sim.lmp.command(f"read_restart {restart}")
        except Exception as exc:
            sim.close()
            raise InputError(f"{restart}: a damaged checkpoint ({lammps_message(exc)}); {_DAMAGED}") from None
        # The pair style is given again rather than taken from the restart (the config is the one
        # source of the constants; LAMMPS's ``granular`` pair restart was seen to come back with a
        # neighbour cutoff it could not bin).
        for c in deck_commands(cfg, sim.units, sim.geom, create_box=False, **sim.deck):
            sim.lmp.command(c)
        sim._find_near_groups()
        # Filled before the set-up below, which already evaluates (and rescales) the wall contacts:
        # as walls testing every grain would, so a restart of either deck continues bit for bit.
        sim._refresh_near_walls(sim.chunk)
        # One set-up now lets the fixes take back their per-atom restart data (wall contact
        # histories); until then LAMMPS refuses to migrate atoms, which re-insertion may need.
        sim.lmp.command("run 0 post no")
        sim._log(False)
        sim.needs_setup = True
        sim.disc = state["disc"]
        sim.steps = state["steps"]
        try:
            sim.rng.bit_generator.state = state["rng"]
        except (TypeError, ValueError, KeyError):
            sim.close()
            raise InputError(f"{directory / 'state.json'}: a damaged checkpoint (its 'rng' is not a generator's "
                             f"state); {_DAMAGED}") from None
        step = sim.step
        if step != state["step"]:
            sim.close()
            raise InputError(f"{directory}: a damaged checkpoint (its restart is at step {step}, state.json says "
                             f"{state['step']}); {_DAMAGED}")
        return sim, state

    def close(self):
        self.lmp.close()

    def flow_rate(self, warmup_tau, measure_tau):
        """Open-outlet flow rate [grains / tau] in steady flow (for outlets that do not clog).

        Runs ``warmup_tau`` then counts grains out over ``measure_tau``; re-insertion keeps N constant.
        """
        t_end = self.time_tau + warmup_tau
        while self.time_tau < t_end - 1e-9:
            self.advance()
        g0, t0 = self.disc["grains"], self.time_tau
        while self.time_tau < t0 + measure_tau - 1e-9:
            self.advance()
        return (self.disc["grains"] - g0) / (self.time_tau - t0)

