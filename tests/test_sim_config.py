"""Config validation and the unit mapping of the twin (no LAMMPS run needed)."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hopperlab.analysis.geometry import grains_below
from hopperlab.errors import ConfigError
from hopperlab.sim.config import PRESETS, load_twin_config, reduced_units, validate_config


def write(tmp_path, text, name="sim.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_defaults_are_the_paper_preset(tmp_path):
    cfg = load_twin_config(write(tmp_path, "[geometry]\noutlet_d = 3.0\n"))
    assert cfg["contacts"]["preset"] == "paper"
    for key, value in PRESETS["paper"].items():
        assert cfg["contacts"][key] == value
    assert cfg["contacts"]["kn_N_m"] == 7e4 and cfg["contacts"]["timestep_s"] == 3.2e-6
    assert cfg["grains"]["count"] == 10000


def test_unit_mapping_worked_by_hand():
    cfg = validate_config({"grains": {"diameter_mm": 2.5, "density_kg_m3": 2500.0}})
    u = reduced_units(cfg)
    d = 2.5e-3
    m = 2500.0 * math.pi / 6 * d**3  # 2.045e-5 kg
    tau = math.sqrt(d / 9.80665)  # 15.97 ms
    assert u["tau_s"] == pytest.approx(0.0159665, rel=1e-5)
    assert u["grain_mass_g"] == pytest.approx(m * 1e3)
    assert u["kn"] == pytest.approx(7e4 * d / (m * 9.80665))
    assert u["kn"] == pytest.approx(8.725e5, rel=1e-3)
    assert u["gamma_n"] == pytest.approx(8e5 * tau)
    assert u["gamma_t"] == pytest.approx(u["gamma_n"] / 2)
    assert u["dt"] == pytest.approx(3.2e-6 / tau)
    assert u["dt"] == pytest.approx(2.004e-4, rel=1e-3)


@pytest.mark.parametrize("text, key", [
    ("[geometry]\noutlet_d = -1\n", "geometry.outlet_d"),
    ("[geometry]\noutlet_d = 'big'\n", "geometry.outlet_d"),
    ("[geometry]\nobstacle = 'cube'\n", "geometry.obstacle"),
    ("[geometry]\nobstacle = 'sphere'\nobstacle_diameter_d = 2.0\n", "geometry.obstacle_height_d"),
    ("[grains]\ncount = 10.5\n", "grains.count"),
    ("[grains]\ncolour = 'red'\n", "grains.colour"),
    ("[contacts]\nmu = -0.1\n", "contacts.mu"),
    ("[contacts]\npreset = 'stiff'\n", "contacts.preset"),
    ("[protocol]\ndischarges = 0\n", "protocol.discharges"),
    ("[protocol]\nsnapshots = 1\n", "protocol.snapshots"),
    ("[geometry]\nobstacle = 'sphere'\nobstacle_diameter_d = 2.0\nobstacle_height_d = 4.0\n"
     "[protocol]\nrelease_height_d = 3.0\n", "protocol.release_height_d"),
    ("[geometry]\noutlet_d = 3.0\ncylinder_radius_d = 2.0\n", "geometry.cylinder_radius_d"),
    ("[geometry]\noutlet_d = 0.5\n", "geometry.outlet_d"),  # narrower than a grain
    # a D = 2 d sphere dipping into a 2.5 d outlet leaves 0.35 d to the rim: nothing can flow
    ("[geometry]\noutlet_d = 2.5\nobstacle = 'sphere'\nobstacle_diameter_d = 2.0\nobstacle_height_d = 0.5\n",
     "geometry.obstacle_height_d"),
    ("[geometry]\nobstacle = 'rod'\nobstacle_diameter_d = 0.5\nobstacle_height_d = 500.0\n", "geometry.cylinder_radius_d"),
    ("[grain]\ncount = 20\n", "grain.count"),  # the release zone (3 d above a 3 d outlet) holds ~63
])
def test_bad_value_names_the_key(tmp_path, text, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")) as info:
        load_twin_config(write(tmp_path, text))
    assert "\n" not in str(info.value)


def test_unknown_section_and_toml_syntax(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown section \[geometri\]"):
        load_twin_config(write(tmp_path, "[geometri]\noutlet_d = 3\n"))
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_twin_config(write(tmp_path, "[geometry\n"))
    with pytest.raises(ConfigError, match="no such config file"):
        load_twin_config(tmp_path / "absent.toml")


def test_an_empty_config_is_refused(tmp_path):
    """An empty or comments-only file is not silently the 10^4-grain paper default."""
    for text in ("", "# nothing yet\n\n"):
        with pytest.raises(ConfigError, match="no settings"):
            load_twin_config(write(tmp_path, text))


def test_passage_between_obstacle_and_wall():
    """The narrowest opening a grain must pass, against the analytic gap and the rim."""
    from hopperlab.analysis.geometry import gap_rod, gap_sphere, passage

    for h in (2.0, 3.2, 5.0):  # above the outlet the wall line is the wall: the same as the gap
        assert passage("sphere", h, 3.0, 2.0) == pytest.approx(gap_sphere(h, 3.0, 2.0))
        assert passage("rod", h, 3.2, 0.5) == pytest.approx(gap_rod(h, 3.2, 0.5))
    # sphere centre at (0, 0.5), rim at (1.25, 0): sqrt(1.25² + 0.5²) - 1
    assert passage("sphere", 0.5, 2.5, 2.0) == pytest.approx(math.hypot(1.25, 0.5) - 1.0)
    # a rod through the outlet: its side is a/2 - D/2 from the rim
    assert passage("rod", -1.0, 3.2, 0.5) == pytest.approx(1.6 - 0.25)


@settings(max_examples=60, deadline=None)
@given(a=st.floats(1.2, 8.0), extra_r=st.floats(1.1, 10.0), release=st.floats(0.0, 20.0))
def test_a_bed_must_reach_above_the_release_height(a, extra_r, release):
    """grain.count below what the hopper holds under the release height is refused, at it accepted:
    the capacity is the analytic volume (cone frustum, then cylinder) at the bed packing."""
    geometry = {"outlet_d": a, "cylinder_radius_d": a / 2 + extra_r}
    height = max(release, 3.0, a)
    held = grains_below(height, a, a / 2 + extra_r)
    protocol = {"release_height_d": height}
    assert validate_config({"geometry": geometry, "grain": {"count": math.ceil(held)}, "protocol": protocol})
    if math.floor(held) < held and math.floor(held) >= 1:
        with pytest.raises(ConfigError, match=rf"grain\.count = {math.floor(held)} does not fill the hopper"):
            validate_config({"geometry": geometry, "grain": {"count": math.floor(held)}, "protocol": protocol})


def test_release_height_clears_the_obstacle():
    sphere = validate_config({"geometry": {"obstacle": "sphere", "obstacle_diameter_d": 2.0, "obstacle_height_d": 4.0}})
    assert sphere["protocol"]["release_height_d"] >= 4.0 + 1.0 + 1.0
    rod = validate_config({"geometry": {"obstacle": "rod", "obstacle_diameter_d": 0.5, "obstacle_height_d": 5.0}})
    assert rod["protocol"]["release_height_d"] >= 5.0 + 1.0
    none = validate_config({"geometry": {"outlet_d": 3.0}})
    assert none["protocol"]["release_height_d"] == 3.0


def test_cli_bad_config_is_one_line_exit_2(tmp_path, capsys):
    import argparse

    from hopperlab.sim import cli as sim_cli

    parser = argparse.ArgumentParser(prog="hopperlab")
    sim_cli.register(parser.add_subparsers(dest="command"))
    path = write(tmp_path, "[contacts]\nmu_wall = 'sticky'\n")
    from hopperlab.cli import main

    code = main(["sim", "run", str(path), "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "contacts.mu_wall" in err[0]
    assert not (tmp_path / "run").exists()


def test_readme_config_example_is_valid(tmp_path):
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "docs" / "twin.md").read_text(encoding="utf-8")
    section = text.split("## The LAMMPS twin", 1)[1]
    block = section.split("```toml\n", 1)[1].split("```", 1)[0]
    cfg = load_twin_config(write(tmp_path, block))
    assert cfg["geometry"]["obstacle"] == "sphere" and cfg["protocol"]["release_height_d"] == 7.0
    assert cfg["contacts"]["kn_N_m"] == 7e4


def test_docs_sweep_example_expands(tmp_path):
    """The sweep file docs/twin.md shows loads and expands over the shipped twin.toml it names
    (its first version scanned a D = 2 d sphere at h = 1 d, which leaves no passage)."""
    import shutil
    from pathlib import Path

    from hopperlab.sim.sweep import expand_sweep, load_sweep

    repo = Path(__file__).resolve().parent.parent
    text = (repo / "docs" / "twin.md").read_text(encoding="utf-8")
    block = next(b.split("```", 1)[0] for b in text.split("```toml\n")[1:] if b.startswith("base = "))
    shutil.copy(repo / "data_samples" / "twin" / "twin.toml", tmp_path / "twin.toml")
    tasks = expand_sweep(load_sweep(write(tmp_path, block, "sweep.toml")))
    assert len({t["point"] for t in tasks}) == 5 + 1 + 3


def test_preset_is_named_only_when_used_unchanged():
    from hopperlab.sim.config import PRESETS

    paper = validate_config({})
    assert paper["contacts"]["preset"] == "paper"
    same = validate_config({"contacts": {"kn_N_m": PRESETS["paper"]["kn_N_m"]}})
    assert same["contacts"]["preset"] == "paper"
    soft = validate_config({"contacts": {"kn_N_m": 1400.0}})
    assert soft["contacts"]["preset"] == "custom"
    assert soft["contacts"]["kn_N_m"] == 1400.0 and soft["contacts"]["kt_N_m"] == PRESETS["paper"]["kt_N_m"]
    # run.json's stored contacts ("custom" with every constant) read back as the same contacts
    assert validate_config({"contacts": soft["contacts"]})["contacts"] == soft["contacts"]
    with pytest.raises(ConfigError, match="custom.*needs contacts.kn_N_m"):
        validate_config({"contacts": {"preset": "custom"}})


def test_run_json_names_preset_and_release_height():
    from hopperlab.sim.config import reduced_units
    from hopperlab.sim.run import _meta

    cfg = validate_config({"contacts": {"timestep_s": 1e-6}, "protocol": {"release_height_d": 7.5}})
    meta = _meta(cfg, reduced_units(cfg))
    assert meta["protocol"]["contacts_preset"] == "custom"
    assert meta["protocol"]["release_height_d"] == 7.5


def _sweep(tmp_path, body):
    from hopperlab.sim.sweep import load_sweep

    path = tmp_path / "sweep.toml"
    path.write_text(body)
    return load_sweep(path)


def test_a_sweep_releases_every_point_from_one_height(tmp_path):
    from hopperlab.sim.sweep import expand_sweep

    body = ('discharges_per_point = 2\n[axes]\n"geometry.obstacle_height_d" = [2.0, 4.0]\n'
            '[config.geometry]\nobstacle = "sphere"\nobstacle_diameter_d = 2.0\n'
            '[[points]]\nname = "reference"\n"geometry.obstacle" = "none"\n')
    sweep = _sweep(tmp_path, body)
    tasks = expand_sweep(sweep)
    # The highest sphere (h = 4 d, top at 5 d) needs 5 + 2 = 7 d; the reference and h = 2 d get it too.
    assert sweep["release_height_d"] == pytest.approx(7.0)
    assert {t["config"]["protocol"]["release_height_d"] for t in tasks} == {7.0}
    assert [t["point"] for t in tasks][-1] == "p002_reference"
    fixed = _sweep(tmp_path, body + '[config.protocol]\nrelease_height_d = 8.0\n')
    assert {t["config"]["protocol"]["release_height_d"] for t in expand_sweep(fixed)} == {8.0}
    with pytest.raises(ConfigError, match="must clear the sphere"):
        _sweep(tmp_path, body + '[config.protocol]\nrelease_height_d = 5.5\n')
    with pytest.raises(ConfigError, match="one release height for every point"):
        _sweep(tmp_path, body + '[[points]]\n"protocol.release_height_d" = 9.0\n')


def test_a_sweep_says_an_old_layout_once_for_its_file(tmp_path, capsys):
    """A sweep validates its config at every point: the old [grains] is said once for the file, not
    once a point (the paper campaign's 79 points printed 80 lines)."""
    from hopperlab.sim.sweep import expand_sweep

    sweep = _sweep(tmp_path, 'discharges_per_point = 2\n[axes]\n"geometry.outlet_d" = [3.0, 3.2, 3.4]\n'
                             '[config.grains]\ncount = 1500\n')
    tasks = expand_sweep(sweep)
    assert len(tasks) == 3 and all(t["config"]["grains"]["count"] == 1500 for t in tasks)
    err = [line for line in capsys.readouterr().err.splitlines() if "deprecated" in line]
    assert err == [f"hopperlab: warning: {tmp_path / 'sweep.toml'}: [grains] is deprecated, use [grain]"]


def test_grain_table_is_the_shared_layout_and_grains_still_reads(tmp_path, capsys):
    new = load_twin_config(write(tmp_path, "[grain]\ncount = 300\ndiameter_mm = 2.0\n"))
    assert capsys.readouterr().err == ""
    old_path = tmp_path / "old.toml"
    old_path.write_text("[grains]\ncount = 300\ndiameter_mm = 2.0\n", encoding="utf-8")
    old = load_twin_config(old_path)
    assert old == new and new["grains"]["count"] == 300 and new["grains"]["diameter_mm"] == 2.0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "[grains] is deprecated, use [grain]" in err[0]
    with pytest.raises(ConfigError, match=r"grain\.polydispersity must be < 0\.5"):
        validate_config({"grain": {"polydispersity": 0.5}})
    with pytest.raises(ConfigError, match=r"grain\.count must be >= 1"):
        validate_config({"grain": {"count": 0}})


def test_passage_threshold_follows_the_smallest_grain():
    """s = 0.85 d: refused for equal grains (below 0.9 d), accepted when the grains are spread by
    ±20 % (the smallest, 0.8 d, passes 0.72 d); the paper's s = 1.0 d point (0.999 d) is accepted."""
    from hopperlab.analysis.geometry import MIN_PASSAGE, height_from_gap_sphere

    h = round(float(height_from_gap_sphere(0.85, 3.0, 2.0)), 6)
    geo = {"outlet_d": 3.0, "obstacle": "sphere", "obstacle_diameter_d": 2.0, "obstacle_height_d": h}
    with pytest.raises(ConfigError, match="less than one grain"):
        validate_config({"geometry": geo})
    assert validate_config({"geometry": geo, "grain": {"polydispersity": 0.2}})["geometry"]["obstacle_height_d"] == h
    assert MIN_PASSAGE == 0.9
    validate_config({"geometry": {**geo, "obstacle_height_d": 1.4}})  # s = 0.999 d
