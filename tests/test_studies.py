"""The studies' sweep files (bench/studies/*.toml) are valid sweeps of one protocol, and the h_pk
scan covers the gaps issue 12 asks for (analytic geometry: s = (2h + √3 a − 2D)/4)."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from hopperlab.analysis.geometry import gap
from hopperlab.sim.sweep import expand_sweep, load_sweep

STUDIES = Path(__file__).resolve().parents[1] / "bench" / "studies"


@pytest.mark.parametrize("path", sorted(STUDIES.glob("*.toml")), ids=lambda p: p.stem)
def test_every_study_file_expands_to_one_protocol(path):
    tasks = expand_sweep(load_sweep(path))  # every point's config validated, as the sweep would run it
    assert len({t["config"]["protocol"]["release_height_d"] for t in tasks}) == 1
    assert len({(t["point"], t["replica"]) for t in tasks}) == len(tasks)


def test_the_hpk_scan_resolves_the_gap_window_of_issue_12():
    tasks = expand_sweep(load_sweep(STUDIES / "hpk_scan.toml"))
    points = {t["point"]: t["config"] for t in tasks}
    spheres = [c for c in points.values() if c["geometry"]["obstacle"] == "sphere"]
    assert sum(c["geometry"]["obstacle"] == "none" for c in points.values()) == 1  # the reference
    assert {c["contacts"]["preset"] for c in points.values()} == {"paper"}
    s = np.array(sorted(float(gap("sphere", c["geometry"]["obstacle_height_d"], 3.0, 2.0)) for c in spheres))
    window = s[(s > 1.55) & (s < 2.85)]
    assert window[0] == pytest.approx(1.6, abs=0.01) and window[-1] == pytest.approx(2.8, abs=0.01)
    assert np.allclose(np.diff(window), 0.15, atol=1e-9)  # every 0.15 d in s (0.3 d in h)
    assert s.min() < 1.5 and s.max() > 3.35  # a plugged point below, and the tail (to s = 3.4 d: the junction)
    # stage 1's counts (issue 12): >= 150 at the reference, its own target with the discharges its pool
    # holds (decision 0033), >= 60 at every height, each height its own entry so that stage 2 raises
    # the points near the peak to 120 within the same sweep
    from hopperlab.rundir.discharges import read_discharges
    from hopperlab.sim.run import counted_discharges
    from hopperlab.sim.sweep import read_pool

    total = {}
    for t in tasks:
        total[t["point"]] = total.get(t["point"], 0) + t["target"]
    ref = next(p for p, c in points.items() if c["geometry"]["obstacle"] == "none")
    pooled = sum(counted_discharges(read_discharges(r)) for r in read_pool(STUDIES / "pools" / "hpk_scan.toml")["reference"])
    assert pooled == 120 and total.pop(ref) + pooled >= 150 and min(total.values()) >= 60
    # stage 2 (session 32, decision 0024): stage 1 put h_pk at 3.19 d, so every height within 0.6 d of
    # 3.2 d has >= 120 with its pool, the others keep 60
    pool = {p: sum(counted_discharges(read_discharges(r)) for r in rs)
            for p, rs in read_pool(STUDIES / "pools" / "hpk_scan.toml").items()}
    by_height = {points[p]["geometry"]["obstacle_height_d"]: n + pool.get(p.split("_", 1)[1], 0) for p, n in total.items()}
    assert {h for h, n in by_height.items() if n >= 120} == {2.6, 2.9, 3.2, 3.5, 3.8}
    assert all(n == 60 for h, n in by_height.items() if abs(h - 3.2) > 0.6 + 1e-9)
    assert len(load_sweep(STUDIES / "hpk_scan.toml")["points"]) == len(points)
    for c in spheres:  # the sphere's top stays a grain below the cone's junction with the cylinder
        top = c["geometry"]["obstacle_height_d"] + c["geometry"]["obstacle_diameter_d"] / 2
        junction = (c["geometry"]["cylinder_radius_d"] - 3.0 / 2) * np.tan(np.radians(60))
        assert top <= junction - 1.0


RESULTS = STUDIES / "results"


@pytest.mark.parametrize("study", sorted(p.name for p in RESULTS.iterdir() if (p / "provenance.json").exists()))
def test_each_kept_study_agrees_with_its_provenance(study):
    """What keep.py recorded is what the kept tables hold: the discharges, the CPU-hours, the
    replicas and their states (index.csv), and every invocation's commit is one of this repository's."""
    import csv
    import json
    import re
    import subprocess

    from hopperlab.rundir.discharges import read_discharges
    from hopperlab.rundir.meta import read_run_json
    from hopperlab.sim.run import counted_discharges

    kept = RESULTS / study
    prov = json.loads((kept / "provenance.json").read_text())
    index = list(csv.DictReader((kept / "index.csv").read_text().splitlines()))
    reps = [kept / r["dir"] for r in index if (kept / r["dir"] / "discharges.csv").exists()]
    assert prov["sweep"] == study and prov["replicas"] == len(index)
    assert prov["complete"] == sum(r["state"] == "complete" for r in index)
    assert prov["discharges"] == sum(counted_discharges(read_discharges(r)) for r in reps)
    cpu = sum(read_run_json(r).get("performance", {}).get("cpu_seconds") or 0.0 for r in reps)
    assert prov["cpu_hours"] == pytest.approx(cpu / 3600, abs=1e-3)
    assert prov["invocations"] and prov["invocations"][-1]["cpu_s_total"] == pytest.approx(cpu, abs=0.1)
    totals = [inv["cpu_s_total"] for inv in prov["invocations"]]
    assert totals == sorted(totals)  # a study's CPU time only grows
    if "atom_steps_total" in prov["invocations"][-1]:  # recorded since 2026-12-21
        perf = [read_run_json(r).get("performance", {}) for r in reps]
        assert prov["invocations"][-1]["atom_steps_total"] == sum(p["steps"] * p["grains"] for p in perf)
    repo = STUDIES.parents[1]
    git = (repo / ".git").exists()
    for inv in prov["invocations"]:
        assert re.fullmatch(r"[0-9a-f]{40}", inv["commit"]) and inv["command"].startswith("hopperlab sim sweep ")
        # run by a study worktree (its command names it): the commit is the code that ran, not the keeper's
        if ran := re.search(r"(?:worktree|code) at ([0-9a-f]{7,40})\b", inv["command"]):
            assert inv["commit"].startswith(ran.group(1)), f"{study}: {inv['commit']} did not run {inv['command']}"
        if git:  # a commit of this history (a clean clone has all of it)
            r = subprocess.run(["git", "cat-file", "-e", f"{inv['commit']}^{{commit}}"], cwd=repo, capture_output=True)
            assert r.returncode == 0, f"{study}: commit {inv['commit']} is not in this repository"


def test_keep_records_each_invocations_machine_speed(tmp_path, monkeypatch):
    """Two keeps of one study: the second invocation's atom-steps per CPU-second is what its
    replicas added over what the first keep holds (the speed of the machine it ran on)."""
    import csv
    import json
    import shutil

    from helpers import load_script

    keep = load_script(STUDIES / "keep.py")
    monkeypatch.setattr(keep, "RESULTS", tmp_path / "results")
    src = RESULTS / "release_height"
    out = tmp_path / "study"
    rows = list(csv.DictReader((src / "index.csv").read_text().splitlines()))
    out.mkdir()
    for name in ("index.csv", "sweep.json"):
        shutil.copy(src / name, out / name)
    for r in rows:
        if (src / r["dir"]).exists():
            shutil.copytree(src / r["dir"], out / r["dir"])

    def book(rep, steps, cpu, build=None):
        meta = json.loads((out / rep / "run.json").read_text())
        meta["performance"].update(steps=steps, cpu_seconds=cpu, build_cpu_seconds=build)
        (out / rep / "run.json").write_text(json.dumps(meta))

    first, second = rows[0]["dir"], rows[1]["dir"]
    grains = json.loads((out / first / "run.json").read_text())["performance"]["grains"]
    book(first, 1000, 10.0)
    book(second, 3000, 20.0, build=4.5)  # the first began before builds were booked
    keep.keep(out, "demo_study", "hopperlab sim sweep x.toml --out S", 60.0)
    book(second, 7000, 36.0, build=4.5)  # the second session ran only this replica: 4000 steps in 16 CPU-s
    keep.keep(out, "demo_study", "hopperlab sim sweep x.toml --out S", 60.0)
    prov = json.loads((tmp_path / "results" / "demo_study" / "provenance.json").read_text())
    first_inv, second_inv = prov["invocations"]
    assert first_inv["atom_steps_per_cpu_s"] == round(4000 * grains / 30.0)
    assert second_inv["atom_steps_per_cpu_s"] == round(4000 * grains / 16.0)
    assert second_inv["atom_steps_total"] == 8000 * grains and second_inv["cpu_s_total"] == 46.0
    assert second_inv["cpu_s_builds"] == 4.5 and second_inv["replicas_build_unbooked"] == len(
        [r for r in rows if (out / r["dir"] / "discharges.csv").exists()]) - 1

    # run by a study worktree's code (--code): its commit is the invocation's, this repository's is kept_with
    import subprocess

    def head(d):
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=d, capture_output=True, text=True,
                              check=True).stdout.strip()

    worktree = tmp_path / "worktree"
    subprocess.run(["git", "init", "-q", str(worktree)], check=True)
    subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@example.org", "commit", "-q",
                    "--allow-empty", "-m", "the code that ran"], cwd=worktree, check=True)
    keep.keep(out, "demo_study", "hopperlab sim sweep x.toml --out S", 60.0, code=worktree)
    third_inv = json.loads((tmp_path / "results" / "demo_study" / "provenance.json").read_text())["invocations"][-1]
    assert third_inv["commit"] == head(worktree) != head(STUDIES) == third_inv["kept_with"]
    assert second_inv["commit"] == head(STUDIES) and "kept_with" not in second_inv
    with pytest.raises(SystemExit, match="not a git checkout with a commit"):
        keep.keep(out, "demo_study", "hopperlab sim sweep x.toml --out S", 60.0, code=tmp_path)

    # another study's sweep kept under this NAME is refused before the kept one is touched
    kept = (tmp_path / "results" / "demo_study" / "provenance.json").read_text()
    sweep = json.loads((out / "sweep.json").read_text())
    (out / "sweep.json").write_text(json.dumps({**sweep, "file": "bench/studies/other.toml"}))
    with pytest.raises(SystemExit, match="ran bench/studies/other.toml, not .* keep it under another NAME"):
        keep.keep(out, "demo_study", "hopperlab sim sweep other.toml --out S", 60.0)
    assert (tmp_path / "results" / "demo_study" / "provenance.json").read_text() == kept


def test_keep_holds_every_clogs_structure_across_machines(tmp_path, monkeypatch):
    """A study taking snapshots (the h_pk scan): keep.py stores each replica's reduced clog
    structure, not its raw snapshots; restored on a fresh machine, a replica that goes on writes
    snapshots of its new clogs only, and the next keep still holds every clog, the same structure
    as all the snapshots give."""
    import shutil

    from hopperlab.analysis.clog_structure import reduce_run
    from hopperlab.rundir.structure import read_structure

    from helpers import build_twin_point, load_script

    keep = load_script(STUDIES / "keep.py")
    monkeypatch.setattr(keep, "RESULTS", tmp_path / "results")
    out = tmp_path / "study"
    rep = build_twin_point(out / "points" / "p", 3.2, on_obstacle=3, load=0.2, arch_z=1.5,
                           masses=[2.0, 4.0, 6.0, 8.0], analyze=False)
    (out / "index.csv").write_text("point,replica,dir,state\np,0,points/p/h3.2,running\n")
    (out / "sweep.json").write_text("{}\n")
    whole = reduce_run(rep)
    later = tmp_path / "later"
    later.mkdir()
    for f in sorted((rep / "snapshots").iterdir())[2:]:  # this session got as far as clog 2
        shutil.move(f, later)
    keep.keep(out, "scan", "hopperlab sim sweep scan.toml --out S", 60.0)
    kept = tmp_path / "results" / "scan" / "points" / "p" / "h3.2"
    assert list(read_structure(kept)["clogs"]["index"]) == [1, 2] and not (kept / "snapshots").exists()
    fresh = tmp_path / "fresh"
    keep.restore("scan", fresh)
    with pytest.raises(SystemExit, match="holds files already; restore into a new directory"):
        keep.restore("scan", fresh)  # never over a sweep that may have run on since
    (fresh / "points" / "p" / "h3.2" / "snapshots").mkdir()
    for f in later.iterdir():  # the next session, on another machine, writes clogs 3 and 4
        shutil.move(f, fresh / "points" / "p" / "h3.2" / "snapshots")
    keep.keep(fresh, "scan", "hopperlab sim sweep scan.toml --out S", 60.0)
    got = read_structure(kept)
    assert list(got["clogs"]["index"]) == [1, 2, 3, 4]
    assert np.allclose(got["phi"], whole["phi"], rtol=1e-12) and np.allclose(got["wall_p"], whole["wall_p"])
    assert np.array_equal(got["sections"]["x_d"], whole["sections"]["x_d"])


def test_the_scans_plan_in_cluster_md_is_the_kept_studys():
    """docs/cluster.md shows what is left of the h_pk scan, its points that ran priced by the kept
    study's own bookings; the block must be what ``--dry-run`` prints on the kept study now, but for
    the machine's own lines (``bench/studies/refresh_docs.py`` re-captures it after every keep)."""
    from hopperlab.sim.sweep import plan_sweep

    from helpers import load_script

    refresh = load_script(STUDIES / "refresh_docs.py")
    plan = plan_sweep(load_sweep(STUDIES / "hpk_scan.toml"), RESULTS / "hpk_scan")
    ran = {p for p, c in plan["costs"].items() if c.get("measured_over")}
    # every point has booked discharges (since session 20), so every point left is priced by its own
    assert ran == set(plan["costs"]) and sum(c["todo"] for c in plan["costs"].values()) == plan["todo_discharges"]
    lines = refresh.scan_plan_lines()
    assert lines[0].startswith("sweep bench/studies/hpk_scan.toml: 13 points of 4 to 8 replicas")  # stage 2: 8 near the peak
    doc = refresh.CLUSTER.read_text(encoding="utf-8")
    assert refresh.block_after(doc, refresh.SCAN_ANCHOR) == "\n".join(lines) + "\n", \
        "stale: run bench/studies/refresh_docs.py"


def test_the_timestep_study_is_the_paper_preset_at_twice_its_timestep():
    """timestep.toml writes the paper constants out (a custom preset); they must stay the preset's,
    with only the timestep doubled, and its arms must pair with the preset study's paper arms."""
    from hopperlab.sim.config import PRESETS

    tasks = expand_sweep(load_sweep(STUDIES / "timestep.toml"))
    paper = {t["point"]: t["config"] for t in expand_sweep(load_sweep(STUDIES / "fast_preset.toml"))
             if t["point"].endswith(("paper_ref", "paper_sphere"))}
    for t in tasks:
        contacts = t["config"]["contacts"]
        assert contacts["preset"] == "custom"
        assert {k: contacts[k] for k in PRESETS["paper"] if k != "timestep_s"} == \
            {k: v for k, v in PRESETS["paper"].items() if k != "timestep_s"}
        assert contacts["timestep_s"] == pytest.approx(2 * PRESETS["paper"]["timestep_s"])
        twin = paper["p002_paper_ref" if t["point"].endswith("_ref") else "p003_paper_sphere"]
        for section in ("geometry", "grains"):
            assert t["config"][section] == twin[section]
        assert {k: v for k, v in t["config"]["protocol"].items() if k not in ("seed", "discharges")} == \
            {k: v for k, v in twin["protocol"].items() if k not in ("seed", "discharges")}
        assert {k: contacts[k] for k in ("mu", "mu_wall", "mu_obstacle")} == \
            {k: twin["contacts"][k] for k in ("mu", "mu_wall", "mu_obstacle")}


def test_the_paper_outlet_study_is_paper_ref_at_other_outlets():
    """thomas_durian_paper.toml's points must be fast_preset.toml's paper_ref but for the outlet, so
    that the Thomas-Durian line is fitted through one contact law, size and protocol, and their names
    must be the ones convergence.py fits."""
    from helpers import load_script

    conv = load_script(STUDIES / "convergence.py")
    tasks = expand_sweep(load_sweep(STUDIES / "thomas_durian_paper.toml"))
    ref = next(t["config"] for t in expand_sweep(load_sweep(STUDIES / "fast_preset.toml"))
               if t["point"] == "p002_paper_ref")
    outlets = {}
    for t in tasks:
        config = t["config"]
        outlets[t["point"].split("_", 1)[1]] = config["geometry"]["outlet_d"]
        assert {k: v for k, v in config["geometry"].items() if k != "outlet_d"} == \
            {k: v for k, v in ref["geometry"].items() if k != "outlet_d"}
        assert config["contacts"] == ref["contacts"] and config["grains"] == ref["grains"]
        assert {k: v for k, v in config["protocol"].items() if k not in ("seed", "discharges")} == \
            {k: v for k, v in ref["protocol"].items() if k not in ("seed", "discharges")}
    assert outlets == {"paper_outlet2_5": 2.5, "paper_outlet2_75": 2.75} and ref["geometry"]["outlet_d"] == 3.0
    assert dict(conv.OUTLET_FITS)["paper contacts"] == ("paper_outlet2_5", "paper_outlet2_75", "paper_ref")


def test_the_scans_pool_is_its_own_configuration_at_its_reference_and_at_3_2_d():
    """Decision 0033 (0031's option 2) rests on this: the arms pools/hpk_scan.toml adds to the h_pk
    scan (the preset study's paper_ref and paper_sphere) ran, by their run.json, the configuration of
    the scan's points they join in everything but the replica keys (seed, discharges, limits,
    snapshots, which leave the trajectory alone: test_sim_run.py), every seed of both once, and they
    pass the merge's check beside the scan's kept replicas."""
    from hopperlab.analysis.merge import check_one_sample
    from hopperlab.rundir.discharges import load_run
    from hopperlab.rundir.meta import read_run_json
    from hopperlab.sim.config import sampled_config
    from hopperlab.sim.sweep import point_replicas, read_pool

    pool = read_pool(STUDIES / "pools" / "hpk_scan.toml")
    tasks = expand_sweep(load_sweep(STUDIES / "hpk_scan.toml"))
    assert set(pool) == {"reference", "height3.2"}
    for name, reps in pool.items():
        mine = [t for t in tasks if t["point"].split("_", 1)[1] == name]
        configs = [read_run_json(r)["config"] for r in reps]
        assert len(mine) == 4 and len(reps) == 4
        assert all(sampled_config(c) == sampled_config(mine[0]["config"]) for c in configs)
        assert mine[0]["config"]["geometry"]["obstacle_height_d"] == (None if name == "reference" else 3.2)
        seeds = [t["config"]["protocol"]["seed"] for t in mine] + [c["protocol"]["seed"] for c in configs]
        assert len(set(seeds)) == 8
        kept = point_replicas(RESULTS / "hpk_scan" / "points" / mine[0]["point"])
        check_one_sample([load_run(r) for r in kept + reps])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(st.text(max_size=80), st.sampled_from([
    'reference = "../results/fast_preset/points/p002_paper_ref"\n',  # the real one, relative to the file
    'reference = 3\n', 'reference = ""\n', 'reference = "no/such/point"\n', '[reference]\nx = 1\n',
    'reference = "../results/fast_preset"\n'])))
def test_a_pool_file_is_read_or_refused_in_one_line(tmp_path_factory, text):
    """Any text as a pool file: its points' replicas, or one InputError line (never another error,
    never a point without a replica)."""
    from hopperlab.errors import InputError
    from hopperlab.sim.sweep import read_pool

    folder = tmp_path_factory.mktemp("pool")
    path = folder / "pool.toml"
    text = text.replace("../results", str(RESULTS))
    path.write_text(text)
    try:
        pool = read_pool(path)
    except InputError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)
        return
    assert all(reps and all((r / "discharges.csv").is_file() for r in reps) for reps in pool.values())


def test_scan_so_far_refuses_a_bad_pool_in_one_line(capsys, tmp_path):
    from helpers import load_script

    so_far = load_script(STUDIES / "scan_so_far.py")
    for where in (tmp_path / "none", tmp_path):  # not a sweep: a line, not an empty table
        assert so_far.main([str(where)]) == 2
        err = capsys.readouterr()
        assert err.out == "" and err.err.count("\n") == 1 and "not a sweep directory" in err.err
    assert so_far.main([str(RESULTS / "hpk_scan"), "--pool", str(tmp_path / "none.toml")]) == 2
    err = capsys.readouterr()
    assert err.out == "" and err.err.count("\n") == 1 and "none.toml" in err.err
    (tmp_path / "pool.toml").write_text(f'height9 = "{RESULTS}/fast_preset/points/p002_paper_ref"\n')
    assert so_far.main([str(RESULTS / "hpk_scan"), "--pool", str(tmp_path / "pool.toml")]) == 2
    assert "the pool names 'height9', not a point of" in capsys.readouterr().err


@pytest.mark.parametrize("study", sorted(p.name for p in RESULTS.iterdir() if (p / "provenance.json").exists()))
def test_ship_reads_the_sweep_file_every_kept_invocation_ran(study):
    """ship_scan.py names the shipped sweep file from the kept provenance's commands, which chunks.sh
    follows with a note in prose ("... one of the session's chunks"): its apostrophe is not a
    shell quote (the h_pk scan's stage 1 could not be shipped before session 32)."""
    import json

    from helpers import load_script

    ship = load_script(STUDIES.parents[1] / "data_samples" / "twin" / "ship_scan.py")
    prov = json.loads((RESULTS / study / "provenance.json").read_text())
    assert ship.sweep_file_of(prov) == f"bench/studies/{study}.toml"


@pytest.mark.slow
def test_a_kept_sweep_ships_with_its_structure_and_provenance(tmp_path, monkeypatch):
    """A real tiny sweep with snapshots, kept by keep.py and shipped by ship_scan.py: every point's
    merged table and pooled clog structure, the sweep file as its record, and the kept provenance,
    which must agree with the sweep; an existing destination is replaced only when asked. With a
    pool file, a point's table also holds a kept arm of its configuration run by another sweep."""
    import json

    from hopperlab.rundir.discharges import load_run
    from hopperlab.rundir.structure import read_structure
    from hopperlab.sim.sweep import run_sweep

    from helpers import load_script, write_tiny_sweep

    keep = load_script(STUDIES / "keep.py")
    ship = load_script(STUDIES.parents[1] / "data_samples" / "twin" / "ship_scan.py")
    monkeypatch.setattr(keep, "RESULTS", tmp_path / "results")
    path = write_tiny_sweep(tmp_path, 'replicas = 1\ndischarges_per_point = 2\n[axes]\n"geometry.outlet_d" = [2.5, 2.7]\n')
    out = tmp_path / "out"
    run_sweep(load_sweep(path), out, executor="local", workers=2, progress=False)
    keep.keep(out, "tiny", f"hopperlab sim sweep {path} --out {out} --workers 2", 12.0)
    kept = tmp_path / "results" / "tiny"
    dest = tmp_path / "scan"
    shipped = ship.ship(out, kept, dest)
    prov = json.loads((kept / "provenance.json").read_text())
    assert shipped["invocations"] == prov["invocations"] and shipped["points"] == 2
    assert json.loads((dest / "provenance.json").read_text()) == shipped
    assert (dest / "sweep.toml").read_text() == path.read_text()
    for point in ("p000_outlet2.5", "p001_outlet2.7"):
        table = load_run(dest / point).discharges
        clogs = int((table["clogged"] & ~table["excluded"]).sum())
        assert clogs > 0 and read_structure(dest / point)["n_clogs"] == clogs
        assert not list((dest / point / "analysis").glob("*.png"))
    with pytest.raises(SystemExit, match="exists: --force replaces it"):
        ship.ship(out, kept, dest)
    for inputs in (out, kept, tmp_path):  # --force never replaces what it ships from
        with pytest.raises(SystemExit, match="is an input of this command"):
            ship.ship(out, kept, inputs, force=True)
    assert (out / "index.csv").is_file() and (kept / "provenance.json").is_file()

    # Pooled (decision 0033): a kept arm of p000's configuration, run by another sweep with another
    # seed and no snapshots, joins p000's table; the structure stays the sweep's own clogs'.
    from hopperlab.sim.sweep import read_pool

    (tmp_path / "gate").mkdir()
    gate_path = write_tiny_sweep(tmp_path / "gate", 'seed = 99\nreplicas = 1\ndischarges_per_point = 2\n'
                                 '[config.protocol]\nsnapshots = false\n[axes]\n"geometry.outlet_d" = [2.5]\n')
    gate_out = tmp_path / "gate_out"
    run_sweep(load_sweep(gate_path), gate_out, executor="local", workers=1, progress=False)
    keep.keep(gate_out, "gate", f"hopperlab sim sweep {gate_path} --out {gate_out}", 5.0)
    gate_point = tmp_path / "results" / "gate" / "points" / "p000_outlet2.5"
    (tmp_path / "pool.toml").write_text('"outlet2.5" = "results/gate/points/p000_outlet2.5"\n')
    pooled = ship.ship(out, kept, dest, force=True, pool=read_pool(tmp_path / "pool.toml"))
    own, extra = load_run(out / "points" / "p000_outlet2.5" / "merged").discharges, load_run(gate_point / "r0").discharges
    table = load_run(dest / "p000_outlet2.5").discharges
    assert len(table) == len(own) + len(extra) and list(table["grains"]) == list(own["grains"]) + list(extra["grains"])
    record = pooled["pooled"]["p000_outlet2.5"]
    gate_prov = json.loads((tmp_path / "results" / "gate" / "provenance.json").read_text())
    assert record["discharges"] == gate_prov["discharges"] and record["replicas"] == 1
    assert record["cpu_hours"] == pytest.approx(gate_prov["cpu_hours"], abs=1e-3)
    assert record["commits"] == [inv["commit"] for inv in gate_prov["invocations"]]
    assert load_run(dest / "p000_outlet2.5").meta["merged_from"] == ["points/p000_outlet2.5/r0", str(gate_point / "r0")]
    own_clogs = int((own["clogged"] & ~own["excluded"]).sum())
    assert read_structure(dest / "p000_outlet2.5")["n_clogs"] == own_clogs
    assert len(load_run(dest / "p001_outlet2.7").discharges) == len(load_run(out / "points" / "p001_outlet2.7" / "merged").discharges)
    # scan_so_far reads the same pool: the pooled discharges beside the sweep's own
    so_far = load_script(STUDIES / "scan_so_far.py")
    rows = {r["arm"]: r for r in so_far.scan_rows(kept, read_pool(tmp_path / "pool.toml"))}
    usable = int((~extra["excluded"]).sum())
    assert rows["outlet2.5"]["pooled"] == usable and rows["outlet2.7"]["pooled"] == 0
    assert rows["outlet2.5"]["clogs"] == own_clogs + int((extra["clogged"] & ~extra["excluded"]).sum())
    # and checks the pool against the scan's own discharges there: <m> = sum of grains / clogs each
    check, ratios = rows["outlet2.5"]["own_over_pool"], []
    for t in (own, extra):
        t = t[~t["excluded"] & (t["duration_s"] != 0)]  # the usable ones
        ratios.append(t["grains"].sum() / t["clogged"].sum())
    assert check["ratio"] == pytest.approx(ratios[0] / ratios[1]) and check["low"] < check["ratio"] < check["high"]
    assert rows["outlet2.7"]["own_over_pool"] is None
    # refused before the shipped scan is touched: a pool of another geometry, a point the sweep lacks
    before = (dest / "provenance.json").read_text()
    (tmp_path / "pool.toml").write_text('"outlet2.7" = "results/gate/points/p000_outlet2.5"\n')
    with pytest.raises(SystemExit, match="p001_outlet2.7 cannot pool .*geometry differs"):
        ship.ship(out, kept, dest, force=True, pool=read_pool(tmp_path / "pool.toml"))
    (tmp_path / "pool.toml").write_text('"outlet9" = "results/gate/points/p000_outlet2.5"\n')
    with pytest.raises(SystemExit, match="the pool names 'outlet9', not a point"):
        ship.ship(out, kept, dest, force=True, pool=read_pool(tmp_path / "pool.toml"))
    assert (dest / "provenance.json").read_text() == before

    prov["discharges"] += 1  # a provenance that is not this sweep's
    (kept / "provenance.json").write_text(json.dumps(prov))
    with pytest.raises(SystemExit, match="keep.py the sweep as it is now"):
        ship.ship(out, kept, dest, force=True)


def test_the_pool_check_reads_a_ratio_of_means_and_its_interval():
    """scan_so_far's pool check: the scan's own <m> over the pool's with var ln = 1/d + 1/d, so
    twice the mean at 100 effective clogs each is 2 (1.51-2.65), not one sample; equal means at
    few clogs are consistent; without a clog on either side there is nothing to check."""
    from helpers import load_script

    check = load_script(STUDIES / "scan_so_far.py").own_over_pool
    mine, pooled = {"m": 200.0, "clogs": 100, "d_eff": 100.0}, {"m": 100.0, "clogs": 100, "d_eff": 100.0}
    c = check(mine, pooled)
    half = 1.959964 * np.sqrt(2 / 100)
    assert c["ratio"] == pytest.approx(2.0) and (c["low"], c["high"]) == pytest.approx((2 * np.exp(-half), 2 * np.exp(half)))
    assert not c["consistent"] and c["mine"] == (200.0, 100)
    assert check({**mine, "d_eff": 10.0}, {**mine, "d_eff": 12.0})["consistent"]
    assert check(mine, {**pooled, "d_eff": 0.0}) is None and check({**mine, "d_eff": None}, pooled) is None


def test_twin_md_quotes_the_shipped_scan_as_the_report_computes_it(tmp_path):
    """Issue 12: the numbers docs/twin.md shows of the shipped twin scan are what scan_numbers.py prints
    from its tables (refresh_docs.py re-captures them), its counts are the tables', and every peak
    line is the one the report of `hopperlab compare` on that scan writes."""
    import html

    from hopperlab.analysis.compare import compare_runs
    from hopperlab.analysis.stats import usable_discharges
    from hopperlab.rundir.discharges import load_run

    from helpers import load_script

    refresh = load_script(STUDIES / "refresh_docs.py")
    block = refresh.block_after(refresh.TWIN.read_text(encoding="utf-8"), refresh.SHIPPED_ANCHOR)
    assert block == refresh.shipped_scan_numbers(), "stale: run bench/studies/refresh_docs.py"
    scan = STUDIES.parents[1] / "data_samples" / "twin" / "scan"
    runs = [p for p in sorted(scan.iterdir()) if (p / "run.json").is_file()]
    rows, peaks = block.split("\n\n")
    counts = [int(line.split(",")[2]) for line in rows.splitlines()[1:]]
    points = [p for p in runs if load_run(p).geometry["obstacle"] != "none"]
    assert counts == [len(usable_discharges(load_run(p).discharges)) for p in points]
    refs = [p for p in runs if p not in points]
    compare_runs(runs, refs, "obstacle_height_d", tmp_path / "report")
    report = (tmp_path / "report" / "report.html").read_text(encoding="utf-8")
    lines = peaks.strip().splitlines()
    assert lines and all(html.escape(line) in report for line in lines)
    # the report's <m>/m∞ and <τ>/τ∞ are the tables' own: the censored exponential means Σx / clogs of
    # each point's usable rows (not excluded, τ > 0) over the reference's, read here from the CSV alone
    import pandas as pd

    def means(run):
        t = pd.read_csv(run / "discharges.csv")
        t = t[~t["excluded"].astype(bool) & (t["duration_s"] != 0)]
        clogs = t["clogged"].astype(bool).sum()
        return t["mass_g"].sum() / clogs, t["duration_s"].sum() / clogs

    (m_ref, tau_ref), = [means(r) for r in refs]
    table = pd.read_csv(tmp_path / "report" / "scan.csv")
    assert sorted(Path(r).name for r in table["run"]) == sorted(p.name for p in points)
    for row in table.itertuples():
        m, tau = means(Path(row.run))
        assert row.m_norm == pytest.approx(m / m_ref, rel=1e-9) and row.tau_norm == pytest.approx(tau / tau_ref, rel=1e-9)
        assert row.m_norm_low < row.m_norm < row.m_norm_high


def test_the_docs_figures_are_the_shipped_scans_as_the_report_draws_it(tmp_path):
    """docs/figures shows the report's figures of the shipped scan (Fig. 2 at least): redrawn here,
    each is the file's figure pixel for pixel but for rendering noise, and the comparison tells a
    changed figure (one point moved) from the same one."""
    import cv2

    from helpers import load_script

    refresh = load_script(STUDIES / "refresh_docs.py")
    drawn = refresh.shipped_scan_figures(tmp_path)
    assert "twin_scan_fig2.png" in drawn
    for name, png in drawn.items():
        assert refresh.same_figure(png, refresh.FIGURES / name), f"stale docs/figures/{name}: run refresh_docs.py"
    img = cv2.imread(str(drawn["twin_scan_fig2.png"]))
    h, w = img.shape[:2]
    cv2.circle(img, (w // 3, h // 2), 12, (0, 0, 0), -1)  # a marker where there was none
    cv2.imwrite(str(tmp_path / "moved.png"), img)
    assert not refresh.same_figure(tmp_path / "moved.png", refresh.FIGURES / "twin_scan_fig2.png")
    assert not refresh.same_figure(tmp_path / "missing.png", refresh.FIGURES / "twin_scan_fig2.png")


def test_scan_numbers_refuses_what_is_not_a_shipped_scan_in_one_line(tmp_path, capsys):
    from helpers import load_script

    numbers = load_script(STUDIES.parents[1] / "data_samples" / "twin" / "scan_numbers.py")
    (tmp_path / "p000").mkdir()
    (tmp_path / "p000" / "run.json").write_text("{not json")
    (tmp_path / "p000" / "discharges.csv").write_text("index\n")
    for where, said in ((tmp_path / "none", "no such scan directory"), (tmp_path, "p000")):
        assert numbers.main([str(where)]) == 2
        err = capsys.readouterr()
        assert err.out == "" and err.err.count("\n") == 1 and said in err.err


def test_0024_shows_the_kept_scan_so_far():
    """docs/decisions/0024's "The scan so far" is what scan_so_far.py prints from the kept h_pk scan now
    (``refresh_docs.py`` re-captures it after every keep), and its counts are the kept tables'."""
    import csv

    from hopperlab.rundir.discharges import read_discharges
    from hopperlab.analysis.stats import usable_discharges

    from helpers import load_script

    refresh = load_script(STUDIES / "refresh_docs.py")
    block = refresh.block_after(refresh.PLAN.read_text(encoding="utf-8"), refresh.SO_FAR_HEADING)
    assert block == refresh.scan_so_far(), "stale: run bench/studies/refresh_docs.py"
    kept = RESULTS / "hpk_scan"
    index = list(csv.DictReader((kept / "index.csv").read_text().splitlines()))
    per_point, goal = {}, {}
    for r in index:
        goal[r["point"]] = goal.get(r["point"], 0) + int(r["target"])
        if (kept / r["dir"] / "discharges.csv").exists():
            n = len(usable_discharges(read_discharges(kept / r["dir"])))
            per_point[r["point"]] = per_point.get(r["point"], 0) + n
    toward = sum(min(n, goal[p]) for p, n in per_point.items())
    assert (f"stage: {sum(per_point.values())} of {sum(goal.values())} discharges ({toward} toward the points' "
            "targets)") in block


def test_stage_two_raises_the_heights_near_the_peak_to_120_with_their_pool():
    """Decision 0024's stage 2: every height within 0.6 d of the height nearest the peak gets 120
    discharges, counting what its pool adds (h = 3.2 d's 120 pooled leave its own 60); the reference and
    the heights farther away keep theirs. Centred on the grid: a vertex a hair off h = 3.2 d (the scan's
    3.204 after session 27) raises both of its neighbours 0.6 d away, not only one."""
    from helpers import load_script

    so_far = load_script(STUDIES / "scan_so_far.py")
    rows = [{"arm": "reference", "h": None, "target": 40, "pooled": 120}]
    rows += [{"arm": f"height{h:g}", "h": h, "target": 60, "pooled": 120 if h == 3.2 else 0}
             for h in (2.0, 2.6, 2.9, 3.2, 3.5, 3.8, 4.1)]
    around_3_2 = {"height2.6": 120, "height2.9": 120, "height3.2": 60, "height3.5": 120, "height3.8": 120}
    for h_pk in (3.2, 3.204, 3.196, 3.34):  # nearest 3.2 d: 0.6 d on each side counts
        assert so_far.stage2_targets(rows, h_pk) == around_3_2, h_pk
    assert so_far.stage2_targets(rows, 3.36) == {"height2.9": 120, "height3.2": 60, "height3.5": 120,
                                                 "height3.8": 120, "height4.1": 120}  # nearest 3.5 d


def test_scan_so_far_previews_the_report_of_the_kept_scan(tmp_path, capsys):
    """--report writes the report `hopperlab compare` writes from the kept h_pk scan as it stands:
    every point with discharges, each table the scan's own plus its pool as scan_rows counts them,
    the same m/m∞, and the clog structure of the scan's own replicas' kept reductions (a replica
    without one has not clogged yet); the sweep is
    not written, an existing directory is replaced only with --force."""
    import pandas as pd

    from hopperlab.rundir.discharges import read_discharges
    from hopperlab.rundir.structure import has_structure, read_structure
    from hopperlab.sim.sweep import point_replicas, read_pool

    from helpers import load_script

    so_far = load_script(STUDIES / "scan_so_far.py")
    kept, pool = RESULTS / "hpk_scan", STUDIES / "pools" / "hpk_scan.toml"
    before = sorted((p, p.stat().st_mtime_ns) for p in kept.rglob("*"))
    assert so_far.main([str(kept), "--pool", str(pool), "--report", str(tmp_path / "pv")]) == 0
    printed = capsys.readouterr().out
    assert "report of the scan as it stands" in printed and "stage 2 from this report" in printed
    assert sorted((p, p.stat().st_mtime_ns) for p in kept.rglob("*")) == before
    rows = {r["arm"]: r for r in so_far.scan_rows(kept, read_pool(pool))}
    report = tmp_path / "pv" / "report"
    summary = pd.read_csv(report / "summary.csv").set_index("run")
    scan = pd.read_csv(report / "scan.csv").set_index("run")
    assert len(summary) == len(rows) and "reference" in rows
    for name, row in rows.items():
        point = next(p for p in summary.index if p.endswith(f"_{name}"))
        assert summary.loc[point, "n"] == row["discharges"] + row["pooled"]
        assert summary.loc[point, "n_clogged"] == row["clogs"]
        if row["norm"] is not None:
            assert scan.loc[point, "m_norm"] == pytest.approx(row["norm"], rel=1e-6)
    structure = pd.read_csv(report / "structure" / "structure.csv").set_index("run")
    for point in structure.index:
        own = point_replicas(kept / "points" / Path(point).name)
        # a replica kept between its start-up discharge and its first clog has no reduction yet,
        # and then no clog the statistics count either
        reduced = [r for r in own if has_structure(r)]
        for r in set(own) - set(reduced):
            table = read_discharges(r)
            assert not (table["clogged"].astype(bool) & ~table["excluded"].astype(bool)).any(), r
        assert structure.loc[point, "n_clogs"] == sum(read_structure(r)["n_clogs"] for r in reduced)
    assert {"fig2_scan.png", "report.html"} <= {p.name for p in report.iterdir()}
    assert {"fig5c.png", "obstacle_load.png", "mass_distributions.png"} <= {p.name for p in (report / "structure").iterdir()}

    assert so_far.main([str(kept), "--report", str(tmp_path / "pv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds files already; use --force" in err
    assert so_far.main([str(kept), "--report", str(tmp_path / "pv"), "--force"]) == 0
    for inside in (kept, kept / "points", kept.parent):  # --force never replaces the scan it reads
        assert so_far.main([str(kept), "--report", str(inside), "--force"]) == 2
        assert "is an input of this command (or holds one)" in capsys.readouterr().err
    assert sorted((p, p.stat().st_mtime_ns) for p in kept.rglob("*")) == before


def test_0035_quotes_the_kept_low_friction_price():
    """docs/decisions/0035's numbers are the kept μ = 0.1 price's: each point's ⟨m⟩ with its interval
    and clogs as scan_so_far computes them from the tables, its CPU-hours and atom-steps as keep.py
    recorded them, and the μ = 0.5 reference it is compared with."""
    import json
    import re

    from helpers import load_script

    so_far = load_script(STUDIES / "scan_so_far.py")
    text = (STUDIES.parents[1] / "docs" / "decisions" / "0035-what-the-low-friction-arms-cost.md").read_text()
    kept = RESULTS / "low_friction_price"
    rows = {r["arm"]: r for r in so_far.scan_rows(kept)}
    for arm, label in (("reference", "| reference |"), ("height3.2", "| h = 3.2 d |")):
        r = rows[arm]
        line = next(l for l in text.splitlines() if l.startswith(label))
        low, high = f"{r['m_low']:,.0f}".replace(",", " "), f"{r['m_high']:,.0f}".replace(",", " ")
        assert line.endswith(f"| {r['clogs']} | {r['m']:.0f} ({low}–{high}) |"), line
        assert r["clogs"] == 1
    # the μ = 0.5 reference as it stood after session 22 (the kept scan grows; 0035 quotes that look)
    m_05 = float(re.search(r"μ = 0.5 reference's\*\* \((\d+) grains, 364–500, after session 22\)", text)[1])
    assert m_05 == 426 and f"about {rows['reference']['m'] / m_05:.0f}× the μ = 0.5 reference's" in text
    prov = json.loads((kept / "provenance.json").read_text())
    (inv,) = prov["invocations"]
    assert f"{prov['cpu_hours']:.2f} CPU-hours, {inv['atom_steps_total'] / 1e9:.1f} G atom-steps" in text
    assert f"at {inv['atom_steps_per_cpu_s'] / 1e6:.1f} M atom-steps per CPU-second" in text


def test_a_replica_that_has_not_clogged_yet_leaves_its_point_its_structure(tmp_path):
    """A running sweep starts a point's next replica with an empty table and no snapshot: the point's
    maps still pool the replicas that have clogs (it left the whole point without them); a replica
    whose table has clogs but no snapshot or kept reduction lost them and is refused."""
    import json
    import shutil

    from hopperlab.errors import InputError
    from hopperlab.rundir.structure import read_structure
    from hopperlab.sim.sweep import merge_with_pool

    point = tmp_path / "points" / "p004_height3.2"
    shutil.copytree(RESULTS / "hpk_scan" / "points" / "p004_height3.2" / "r0", point / "r0")
    own = read_structure(point / "r0")["n_clogs"]
    assert own > 0

    def replica(name, seed, rows):
        (point / name).mkdir()
        meta = json.loads((point / "r0" / "run.json").read_text())
        meta["config"]["protocol"]["seed"] = seed
        (point / name / "run.json").write_text(json.dumps(meta))
        lines = (point / "r0" / "discharges.csv").read_text().splitlines(keepends=True)
        (point / name / "discharges.csv").write_text("".join(lines[:1 + rows]))

    replica("r1", 991, 0)  # just started: the header only
    run, summary = merge_with_pool(point, [], tmp_path / "merged")
    assert summary["n_clogs"] == own and read_structure(tmp_path / "merged")["n_clogs"] == own
    assert run.meta["merged_from"] == ["points/p004_height3.2/r0", "points/p004_height3.2/r1"]
    replica("r2", 992, 4)  # clogs in its table, its snapshots gone
    with pytest.raises(InputError, match="r2: [1-9]\\d* clogs and no snapshot or kept reduction"):
        merge_with_pool(point, [], tmp_path / "merged2")


def _chunks_clone(tmp_path, discharges):
    """A clone of this repository with chunks.sh and keep.py as they are here (committed or not) and a
    tiny sweep of one replica of ``discharges`` as its study ``sweep``: ``(clone, env, git)``, ``env``
    chunks.sh's environment, ``git(*args)`` git's output in the clone."""
    import os
    import shutil
    import subprocess
    import sys

    from helpers import write_tiny_sweep

    repo = STUDIES.parents[1]
    if subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True).returncode:
        pytest.skip("the tests run outside a git checkout: chunks.sh commits")
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", "--shared", str(repo), str(clone)], check=True)
    for script in ("chunks.sh", "keep.py"):
        shutil.copy2(STUDIES / script, clone / "bench" / "studies" / script)
    (clone / ".venv").symlink_to(Path(sys.executable).parents[1])  # the script runs the repository's venv
    write_tiny_sweep(clone / "bench" / "studies",
                     f'replicas = 1\ndischarges_per_point = {discharges}\n[axes]\n"geometry.outlet_d" = [2.5]\n')
    env = {**os.environ, "OUT": str(tmp_path / "out"), "STUDY": "sweep", "GIT_AUTHOR_NAME": "t",
           "GIT_AUTHOR_EMAIL": "t@example.org", "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@example.org"}

    def git(*args):
        return subprocess.run(["git", *args], cwd=clone, capture_output=True, text=True, check=True).stdout.strip()

    return clone, env, git


@pytest.mark.slow
def test_chunks_sh_keeps_and_commits_each_chunk(tmp_path):
    """bench/studies/chunks.sh on a clone of this repository: a real tiny sweep run as one chunk
    (it ends complete, and so do the chunks), kept by keep.py with the code's commit and the session's
    label, and committed alone; handed a running chunk's pid it waits for it and keeps it first,
    it starts no chunk with under 15 minutes left, and a commit that fails is not called kept."""
    import json
    import re
    import subprocess
    import threading
    import time

    clone, env, git = _chunks_clone(tmp_path, 1)

    def chunks(*args):
        return subprocess.run([str(clone / "bench" / "studies" / "chunks.sh"), *map(str, args)], cwd=tmp_path,
                              env=env, capture_output=True, text=True, timeout=600)

    code = git("rev-parse", "HEAD")
    r = chunks(int(time.time()) + 3600, "test session")
    assert r.returncode == 0, r.stderr[-2000:]
    assert len(re.findall(r"chunk, --wall-time 2700$", r.stdout, flags=re.M)) == 1, r.stdout
    assert re.search(r"sweep exit 0\n.*\n\d\d:\d\d stop: the sweep exited 0\n$", r.stdout, flags=re.S), r.stdout
    assert git("log", "-1", "--format=%s").startswith("sweep kept after a chunk of test session (")
    assert all(p.startswith(("bench/studies/results/", "docs/")) for p in git("show", "--name-only", "--format=").split())
    prov = json.loads((clone / "bench" / "studies" / "results" / "sweep" / "provenance.json").read_text())
    inv, = prov["invocations"]
    assert prov["discharges"] == 1 and inv["commit"] == code and "kept_with" not in inv
    assert inv["command"].startswith(f"hopperlab sim sweep bench/studies/sweep.toml --out {tmp_path / 'out'} "
                                     "--workers 2 --wall-time 2700 ") and "test session: " in inv["command"]
    assert git("status", "--porcelain", "bench/studies/results") == ""

    # a chunk already running (here a process that ends in a second) is waited for, then kept
    running = subprocess.Popen(["sleep", "1"])
    reaper = threading.Thread(target=running.wait)  # reaped as it ends: a zombie would pass kill -0
    reaper.start()
    r = chunks(int(time.time()), "next session", running.pid, int(time.time()) - 60, 120)
    reaper.join()
    assert r.returncode == 0 and "chunk, --wall-time" not in r.stdout, r.stdout + r.stderr[-2000:]
    prov = json.loads((clone / "bench" / "studies" / "results" / "sweep" / "provenance.json").read_text())
    assert len(prov["invocations"]) == 2 and "--wall-time 120 " in prov["invocations"][1]["command"]
    assert prov["invocations"][1]["wall_s"] >= 60
    assert git("log", "-1", "--format=%s").startswith("sweep kept after a chunk of next session (")

    # a commit that cannot land (here refused by a hook, five times) is reported as failed, not kept
    head = git("rev-parse", "HEAD")
    hook = clone / ".git" / "hooks" / "pre-commit"
    hook.write_text("#!/bin/sh\nexit 1\n")
    hook.chmod(0o755)
    ended = subprocess.Popen(["true"])
    ended.wait()
    r = chunks(int(time.time()), "third session", ended.pid, int(time.time()) - 60, 120)
    assert re.search(r"^keep of \d\d:\d\d-\d\d:\d\d failed$", r.stdout, flags=re.M), r.stdout + r.stderr[-2000:]
    assert not re.search(r"^\d\d:\d\d kept$", r.stdout, flags=re.M) and git("rev-parse", "HEAD") == head


@pytest.mark.slow
def test_chunks_sh_stopped_by_a_signal_stops_its_sweep_and_keeps_the_chunk(tmp_path):
    """kill PID on chunks.sh mid-chunk: it stops the running sweep as kill stops one (the replica
    checkpoints, the sweep exits 143), keeps and commits what ran, and starts no further chunk;
    the sweep never runs on without the package link the script removes as it ends (before, it
    did, and died with a traceback at its merge)."""
    import json
    import os
    import signal
    import subprocess
    import time

    from hopperlab.rundir.discharges import read_discharges
    from hopperlab.sim.run import counted_discharges

    clone, env, git = _chunks_clone(tmp_path, 500)
    proc = subprocess.Popen([str(clone / "bench" / "studies" / "chunks.sh"), str(int(time.time()) + 3600), "signalled"],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    table = tmp_path / "out" / "points" / "p000_outlet2.5" / "r0" / "discharges.csv"
    try:
        t0 = time.monotonic()
        while not (table.exists() and counted_discharges(read_discharges(table)) >= 1):
            assert proc.poll() is None and time.monotonic() - t0 < 300, proc.communicate()
            time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=300)
    finally:  # nothing of it runs on after a failure (its sweep is in its process group)
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.communicate()
    assert proc.returncode == 0, out + err[-2000:]
    assert "signalled: stopping the running chunk" in out and "sweep exit 143" in out, out
    assert out.count("chunk, --wall-time") == 1 and out.rstrip().endswith("stop: the sweep exited 143"), out
    assert "Traceback" not in err, err[-2000:]
    kept = clone / "bench" / "studies" / "results" / "sweep"
    prov = json.loads((kept / "provenance.json").read_text())
    ran = counted_discharges(read_discharges(table))
    assert len(prov["invocations"]) == 1 and 1 <= prov["discharges"] == ran < 500
    assert (tmp_path / "out" / "points" / "p000_outlet2.5" / "r0" / "checkpoint" / "state.json").exists()
    assert git("log", "-1", "--format=%s").startswith("sweep kept after a chunk of signalled (")
    assert git("status", "--porcelain", "bench/studies/results") == ""
