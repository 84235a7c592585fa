"""The twin really runs LAMMPS: grains stay inside, the loop counts exactly, resume and Ctrl-C.

Small systems (N = 250) with softer contacts than the ``paper`` preset (k_n / 50, damping
scaled to keep the restitution, dt x 3.75) so the whole file runs in well under a minute.
"""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hopperlab.rundir.discharges import load_run, read_discharges
from hopperlab.sim.config import validate_config
from hopperlab.sim.deck import Z_EXIT, wall_radius
from hopperlab.sim.hopper import HopperSim
from hopperlab.sim.run import CUT_NOTE, STARTUP_NOTE, TIMEOUT_NOTE, run_sim

from helpers import SMALL_TOML

SOFT = {"kn_N_m": 1400.0, "kt_N_m": 1800.0, "gamma_n_per_s": 1.13e5, "gamma_t_per_s": 5.65e4, "timestep_s": 1.2e-5}

def small_cfg(discharges=4, **geometry):
    geo = {"outlet_d": 2.5, "cylinder_radius_d": 3.0, **geometry}
    return validate_config({"geometry": geo, "grain": {"count": 250}, "contacts": dict(SOFT),
                            "protocol": {"discharges": discharges, "settle_tau": 1.0}})


def _segment_distance(r, z, p0, p1):
    """Distance in the (r, z) half-plane from points to the segment p0-p1."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    t = np.clip(((r - p0[0]) * d[0] + (z - p0[1]) * d[1]) / (d @ d), 0.0, 1.0)
    return np.hypot(r - p0[0] - t * d[0], z - p0[1] - t * d[1])


def _inside(sim, tol=0.05):
    """Every grain on the inner side of the walls, overlapping them by at most ``tol`` d, and
    outside the obstacle; below the outlet only grains that fell through its opening."""
    _, x, _, radius, _ = sim._arrays()
    x, radius = np.array(x), np.array(radius)
    z, r = x[:, 2], np.hypot(x[:, 0], x[:, 1])
    a, big_r, z_cone = sim.geom["a"], sim.geom["R"], sim.geom["z_cone"]
    inner = r <= wall_radius(np.clip(z, 0, None), a, big_r)
    ok = np.all(inner[z >= 0])
    ok &= np.all(r[z < 0] <= a / 2 + 1e-9 + np.clip(-z[z < 0], 0, None) * 10)  # fell through the hole
    dist_cone = _segment_distance(r, z, (a / 2, 0.0), (big_r, z_cone))
    dist_cyl = np.where(z >= z_cone, big_r - r, np.inf)
    ok &= np.all(np.minimum(dist_cone, dist_cyl) >= radius - tol)
    geo = sim.cfg["geometry"]
    if geo["obstacle"] == "sphere":
        dist = np.hypot(r, z - geo["obstacle_height_d"]) - geo["obstacle_diameter_d"] / 2
        ok &= np.all(dist >= radius - tol)
    elif geo["obstacle"] == "rod":
        h, rr = geo["obstacle_height_d"], geo["obstacle_diameter_d"] / 2
        dist = np.where(z >= h, r - rr, np.where(r <= rr, h - z, np.hypot(r - rr, h - z)))
        ok &= np.all(dist >= radius - tol)
    return bool(ok)


@pytest.mark.parametrize("geometry", [
    {"outlet_d": 3.5, "cylinder_radius_d": 4.2, "obstacle": "sphere", "obstacle_diameter_d": 1.0, "obstacle_height_d": 2.5},
    {"outlet_d": 3.5, "obstacle": "rod", "obstacle_diameter_d": 0.6, "obstacle_height_d": 1.5},
])
def test_geometry_holds_grains(geometry):
    cfg = small_cfg(**geometry)
    sim = HopperSim(cfg)
    try:
        sim.build()
        assert sim.grain_count() == 250
        assert sim.grains_inside() == 250  # closed outlet: the settled bed is all inside
        assert _inside(sim)
        sim.open()
        for _ in range(400):
            if sim.advance():
                sim.release()
            assert _inside(sim)
        assert sim.grain_count() == 250
        # Grains did flow through the outlet (the walls are not a closed box).
        assert sim.disc["grains"] > 0 or sim.steps["flow"] > 0
    finally:
        sim.close()


def test_loop_counts_every_grain_exactly(tmp_path, monkeypatch):
    moves = []
    original = HopperSim._reinsert

    def recording(self, sel):
        _, x, _, _, _ = self._arrays()
        ids = np.array(self.lmp.numpy.extract_atom("id"))[sel]
        moves.append((ids.copy(), np.array(x[sel, 2]), self.time_tau))
        original(self, sel)

    monkeypatch.setattr(HopperSim, "_reinsert", recording)
    cfg = small_cfg(discharges=4)
    cfg["grains"]["polydispersity"] = 0.1
    run = tmp_path / "run"
    result = run_sim(cfg, run, progress=False)
    table = read_discharges(run)
    assert list(table["index"]) == [0, 1, 2, 3, 4]
    assert result["discharges"] == 5
    assert table["clogged"].all()
    assert list(table["excluded"]) == [True, False, False, False, False]
    assert table.loc[0, "note"] == STARTUP_NOTE
    # Exits: moves of grains below the exit plane; releases: the others. Each grain counted once per exit.
    exits = [(ids, z) for ids, z, _ in moves if np.all(z < Z_EXIT)]
    total_exits = sum(len(ids) for ids, _ in exits)
    assert all(len(set(ids)) == len(ids) for ids, _ in exits)
    assert table["grains"].sum() == total_exits
    assert (table["grains"] == table["grains"].round()).all()
    meta = load_run(run).meta
    # Polydisperse: mass is the sum of each grain's d^3 (not grains x mean mass); bounds (0.9^3, 1.1^3).
    m1 = meta["units"]["grain_mass_g"]
    flowing = table[table["grains"] > 0]
    assert np.all(flowing["mass_g"] >= 0.9**3 * m1 * flowing["grains"] - 1e-12)
    assert np.all(flowing["mass_g"] <= 1.1**3 * m1 * flowing["grains"] + 1e-12)
    assert not np.allclose(flowing["mass_g"], m1 * flowing["grains"])
    # Every row's start is a release time, in order; durations fit between consecutive starts.
    starts = table["start_s"].to_numpy()
    assert np.all(np.diff(starts) > 0)
    assert np.all(table["duration_s"].to_numpy()[:-1] <= np.diff(starts) + 1e-9)
    tau_s = meta["units"]["tau_s"]
    assert np.allclose(table["duration_tau"].astype(float) * tau_s, table["duration_s"])
    assert np.allclose(table["start_tau"].astype(float) * tau_s, table["start_s"])
    perf = meta["performance"]
    assert sum(perf["share_by_phase"].values()) == pytest.approx(1.0)
    assert meta["kind"] == "sim" and meta["config"]["contacts"]["kn_N_m"] == 1400.0
    assert len(list((run / "snapshots").glob("clog_*.npz"))) == 5


def test_snapshots_leave_the_trajectory_alone(tmp_path):
    """A run with a snapshot at every clog and one without, from the same seed, with a sphere whose
    wall contacts a snapshot reads: the same discharges, to the grain and to the step (decision 0031:
    a study's arms without snapshots may stand for a scan's points with them)."""
    geo = {"outlet_d": 3.0, "cylinder_radius_d": 4.2, "obstacle": "sphere", "obstacle_diameter_d": 1.0,
           "obstacle_height_d": 2.5}
    tables = {}
    for snaps in (True, False):
        cfg = small_cfg(discharges=3, **geo)
        cfg["protocol"]["snapshots"] = snaps
        run_sim(cfg, tmp_path / str(snaps), progress=False)
        tables[snaps] = read_discharges(tmp_path / str(snaps))
        assert len(list((tmp_path / str(snaps) / "snapshots").glob("clog_*.npz"))) == (
            int(tables[snaps]["clogged"].sum()) if snaps else 0)
    assert tables[True]["clogged"].sum() >= 2
    cols = ["grains", "clogged", "start_s", "duration_s"]
    assert tables[True][cols].equals(tables[False][cols])


@pytest.mark.slow
def test_resume_continues_numbering(tmp_path):
    run = tmp_path / "run"
    run_sim(small_cfg(discharges=2), run, progress=False)
    first = read_discharges(run)
    assert list(first["index"]) == [0, 1, 2]
    with pytest.raises(Exception, match="already holds a run"):
        run_sim(small_cfg(discharges=2), run, progress=False)
    run_sim(small_cfg(discharges=4), run, resume=True, progress=False)
    table = read_discharges(run)
    assert list(table["index"]) == [0, 1, 2, 3, 4]
    assert table.iloc[:3].equals(first)
    assert np.all(np.diff(table["start_s"]) > 0)
    changed = small_cfg(discharges=4)
    changed["contacts"]["mu"] = 0.3
    with pytest.raises(Exception, match="contacts.mu"):
        run_sim(changed, run, resume=True, progress=False)


def test_run_json_books_the_loops_cpu_time_and_steps(tmp_path):
    """The cost the studies plan with (docs/decisions/0025): a resume adds to ``cpu_seconds`` the CPU
    time the process spent in it (less only the restart's reading and setup), and to ``steps`` the
    steps LAMMPS advanced."""
    from hopperlab.rundir.meta import read_run_json

    run = tmp_path / "run"
    c0 = time.process_time()
    run_sim(small_cfg(discharges=1), run, progress=False)
    first = time.process_time() - c0
    before = read_run_json(run)["performance"]
    # the bed's build is booked apart: with the first call's loop it makes the whole call's CPU
    assert before["build_cpu_seconds"] > 0 and before["build_wall_seconds"] > 0
    assert 0.85 * first <= before["build_cpu_seconds"] + before["cpu_seconds"] <= first, (before, first)
    c0 = time.process_time()
    run_sim(small_cfg(discharges=3), run, resume=True, progress=False)
    spent = time.process_time() - c0
    after = read_run_json(run)["performance"]
    booked = after["cpu_seconds"] - before["cpu_seconds"]
    assert 0.85 * spent <= booked <= spent, (booked, spent)
    assert after["build_cpu_seconds"] == before["build_cpu_seconds"]  # a resume builds nothing
    # the loop's steps, from its start (the start-up row's release) to LAMMPS's step at the
    # checkpoint the resume ended on: none lost or counted twice over the resume
    start_step = float(read_discharges(run)["start_tau"].iloc[0]) / after["timestep_tau"]
    state = json.loads((run / "checkpoint" / "state.json").read_text())
    assert after["steps"] == pytest.approx(state["step"] - start_step, abs=2)
    assert after["steps"] == sum(after["steps_by_phase"].values())


@pytest.mark.slow
def test_cut_mid_flow_then_resume_replaces_the_censored_row(tmp_path):
    run = tmp_path / "run"
    calls = {"n": 0}

    def stop(sim):  # like Ctrl-C: mid-flow in discharge 2, after at least one grain is out
        calls["n"] += 1
        return sim.disc is not None and sim.disc["grains"] > 0 and calls["n"] > 5 and len(read_discharges(run)) >= 2

    run_sim(small_cfg(discharges=3), run, progress=False, stop=stop)
    cut = read_discharges(run)
    assert list(cut["index"]) == [0, 1, 2]
    assert not cut.loc[2, "clogged"] and cut.loc[2, "note"] == CUT_NOTE and cut.loc[2, "grains"] > 0
    run_sim(small_cfg(discharges=3), run, resume=True, progress=False)
    table = read_discharges(run)
    assert list(table["index"]) == [0, 1, 2, 3]
    assert table["clogged"].all()
    # The resumed discharge continues the cut one: it has at least the grains already counted.
    assert table.loc[2, "grains"] >= cut.loc[2, "grains"]
    assert table.loc[2, "start_s"] == cut.loc[2, "start_s"]


def test_a_run_stopped_while_building_its_bed_keeps_nothing_and_starts_afresh(tmp_path):
    """The settling is asked to stop between chunks (not only once it has finished): a stop there
    leaves no checkpoint and no table, and the same directory then takes a fresh start."""
    run = tmp_path / "run"
    seen = []

    def stop(sim):
        seen.append(sim.disc)
        return len(seen) >= 2

    result = run_sim(small_cfg(discharges=1), run, progress=False, stop=stop)
    assert seen == [None, None]  # asked twice, both times while the bed was settling
    assert result["built"] is False and result["discharges"] == 0 and result["performance"] is None
    assert not (run / "checkpoint").exists() and not (run / "discharges.csv").exists()
    again = run_sim(small_cfg(discharges=1), run, progress=False)
    assert again["built"] and len(read_discharges(run)) == 2


@pytest.mark.slow
def test_cli_ctrl_c_while_the_bed_settles(tmp_path):
    """Ctrl-C during a long settling: exit 130 at the next chunk with one line (no --resume to offer)."""
    config = tmp_path / "slow_settle.toml"
    config.write_text(SMALL_TOML.format(discharges=1).replace("settle_tau = 1.0", "settle_tau = 5000.0"))
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "hopperlab", "sim", "run", str(config), "--out", str(run),
                             "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = run / "log.lammps"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (log.exists() and "Step" in log.read_text()):
        time.sleep(0.2)  # the settling has begun: the thermo header of its first run
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()  # a settling that does not stop would run on for minutes
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == [
        "hopperlab: interrupted while building the bed, before the first discharge: nothing to keep; "
        "the same command (without --resume) starts afresh"]
    assert json.loads(out) == {"run": str(run), "discharges_written": 0, "cut": False, "built": False}
    assert not (run / "checkpoint").exists() and not (run / "discharges.csv").exists()
    resumed = subprocess.run([sys.executable, "-m", "hopperlab", "sim", "run", str(config), "--out", str(run),
                              "--resume", "--no-progress"], capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 2 and resumed.stderr.strip().splitlines() == [
        f"hopperlab: error: {run}: nothing to resume (no checkpoint/state.json: the run stopped before its first "
        "discharge, or never started); without --resume it starts afresh"]


def test_max_flow_tau_releases_a_long_discharge_censored(tmp_path):
    """protocol.max_flow_tau is the twin's strike interval: a discharge still flowing then is cut."""
    cfg = small_cfg(discharges=4)
    cfg["protocol"]["max_flow_tau"] = 3.0
    run = tmp_path / "run"
    run_sim(cfg, run, progress=False)
    table = read_discharges(run)
    assert list(table["index"]) == [0, 1, 2, 3, 4]
    start = table["start_tau"].astype(float).to_numpy()
    timed_out = (~table["clogged"]).to_numpy()
    assert timed_out[1:].any()  # ~1.5 grains / tau for tens of grains: some run past 3 tau
    assert all(note == TIMEOUT_NOTE for note in table.loc[timed_out & (table["index"] > 0), "note"])
    # A cut discharge ends with the release that starts the next, 3 tau after its own (one check interval).
    gaps = np.diff(start)[timed_out[:-1]]
    assert np.allclose(gaps, 3.0, atol=0.051), gaps
    # A clogged one ended before the strike could come.
    assert np.all(table["duration_tau"].astype(float)[~timed_out] <= 3.0 + 1e-9)
    assert len(list((run / "snapshots").glob("clog_*.npz"))) == int((~timed_out).sum())


def _cli_run_until_two_rows(tmp_path):
    """``sim run`` of a 40-discharge config as a child process, returned once its table has 2 rows."""
    config = tmp_path / "small.toml"
    config.write_text(SMALL_TOML.format(discharges=40), encoding="utf-8")
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "hopperlab", "sim", "run", str(config), "--out", str(run),
                             "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    csv = run / "discharges.csv"
    while time.monotonic() < deadline and not (csv.exists() and len(csv.read_text().splitlines()) >= 3):
        time.sleep(0.2)  # header + 2 rows
    return config, run, proc


@pytest.mark.slow
def test_cli_run_ctrl_c_saves_and_resumes(tmp_path):
    config, run, proc = _cli_run_until_two_rows(tmp_path)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "--resume" in err
    table = read_discharges(run)
    assert not table["clogged"].iloc[-1]  # the discharge in progress, censored
    n_cut = len(table)
    config.write_text(SMALL_TOML.format(discharges=n_cut), encoding="utf-8")
    done = subprocess.run([sys.executable, "-m", "hopperlab", "sim", "run", str(config), "--out", str(run),
                           "--resume", "--no-progress"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    final = read_discharges(run)
    assert list(final["index"]) == list(range(n_cut + 1))
    assert final["clogged"].all()


@pytest.mark.slow
def test_cli_run_sigterm_saves_like_ctrl_c(tmp_path):
    """kill PID, or Slurm at a job's time limit: the loop stops at its next check, checkpointed."""
    _, run, proc = _cli_run_until_two_rows(tmp_path)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("hopperlab: terminated (SIGTERM)")
    table = read_discharges(run)
    assert len(table) >= 2 and table["note"].iloc[-1] == CUT_NOTE and not table["clogged"].iloc[-1]
    assert (run / "checkpoint" / "state.json").exists()


def test_declared_clogs_are_real_clogs():
    """Early but safe: after each declared clog, 8 tau more without a release let no grain out."""
    sim = HopperSim(small_cfg())
    try:
        sim.build()
        sim.open()
        for _ in range(4):
            while not sim.advance():
                pass
            held = sim.disc["grains"]
            t_end = sim.time_tau + 8.0
            while sim.time_tau < t_end:
                sim.advance()
            assert sim.disc["grains"] == held
            sim.release()
    finally:
        sim.close()


def test_a_checkpoint_killed_half_written_leaves_the_previous_one_whole(tmp_path, monkeypatch):
    """Killed after the new restart is on disk but before state.json names it (where SIGKILL
    after a Slurm time limit's SIGTERM can land), the directory still resumes: the previous pair."""
    import hopperlab.sim.hopper as hopper

    ckpt = tmp_path / "checkpoint"
    sim = HopperSim(small_cfg())
    try:
        sim.build()
        sim.open()
        sim.advance()
        sim.checkpoint(ckpt, {"next_index": 1, "phase": "flowing"})
        first = sim.step
        sim.advance()
        assert sim.step > first

        def killed(path, data):
            raise KeyboardInterrupt("SIGKILL between the restart and state.json")

        monkeypatch.setattr(hopper, "atomic_write_json", killed)
        with pytest.raises(KeyboardInterrupt):
            sim.checkpoint(ckpt, {"next_index": 2, "phase": "flowing"})
        monkeypatch.undo()
        assert len(list(ckpt.glob("restart.*.lmp"))) == 2  # the new restart is there, unnamed
    finally:
        sim.close()
    back, state = HopperSim.from_checkpoint(small_cfg(), ckpt)
    try:
        assert back.step == first and state["next_index"] == 1
        back.advance()
        back.checkpoint(ckpt, {"next_index": 1, "phase": "flowing"})
        # one restart left, the one state.json names; no debris
        assert sorted(p.name for p in ckpt.iterdir()) == sorted([json.loads((ckpt / "state.json").read_text())["restart"],
                                                                  "state.json"])
    finally:
        back.close()


def test_a_lammps_error_is_one_line_naming_the_setting(tmp_path, cli):
    """A time step far too long for the contacts: LAMMPS loses every grain; the user gets one line
    naming contacts.timestep_s (not LAMMPS's traceback), exit 2, and can start again in the same place."""
    config = tmp_path / "dt.toml"
    config.write_text(SMALL_TOML.format(discharges=2).replace("timestep_s = 1.2e-5", "timestep_s = 5e-4"))
    done = cli("sim", "run", config, "--out", tmp_path / "run")
    err = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(err) == 1, done.stderr
    assert err[0].startswith("hopperlab: error:") and "LAMMPS lost grains" in err[0]
    assert "contacts.timestep_s = 0.0005 s" in err[0] and "Traceback" not in done.stderr
    table = tmp_path / "run" / "discharges.csv"
    assert not table.exists() or len(read_discharges(table)) == 0  # nothing that looks like a result
    from hopperlab.sim.run import _start_run_dir

    _start_run_dir(small_cfg(), tmp_path / "run")  # nothing was recorded: the directory is free again
    assert not (tmp_path / "run" / "discharges.csv").exists()
