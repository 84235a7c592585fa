"""Each geometry fact and default has one definition (issue 16): the source is searched for copies,
and every config's parsed defaults are compared with the one definition's."""

import math
import re
from pathlib import Path

import pytest

from hopperlab.acquisition.config import parse_config
from hopperlab.acquisition.rigconfig import rig_config_from_dict
from hopperlab.acquisition.virtual.rig import VIRTUAL_CALIBRATION
from hopperlab.analysis.geometry import CONE_HALF_ANGLE_DEG, OBSTACLES, Geometry, Grain
from hopperlab.imaging.calibration import Calibration
from hopperlab.imaging.distribution import BIN_WIDTH_D
from hopperlab.sim import sweep
from hopperlab.sim.config import DEFAULTS, validate_config
from hopperlab.sim.deck import SQRT3

ROOT = Path(__file__).resolve().parents[1]

# fact -> (pattern of a copy, the one file allowed to hold it); the home's value is checked by import below
COPIES = {
    "cone half-angle 30": (r"cone_half_angle_deg\W{1,8}30\b|radians\(30\)|\bcos30\b|\btan30\b", "analysis/geometry.py"),
    "obstacle choices": (r"\(\s*\"none\",\s*\"(rod|sphere)\"", "analysis/geometry.py"),
    "obstacle height check": (r"obstacle_height_d\"?\]?\s*(<=|>=|<|>)\s*0\b", "analysis/geometry.py"),
    "grain defaults": (r"(density_kg_m3|diameter_mm)\"?\s*[:=,]\s*(2500|2\.5)\b", "analysis/geometry.py"),
    "bin width": (r"bin.width.d.{0,40}\b0\.5\b", "imaging/distribution.py"),
    "executor default": (r"(default|kind)\s*=\s*\"local\"|get\(\"kind\",\s*\"local\"\)", "sim/sweep.py"),
    "virtual hopper defaults": (r"\b(p_break|tau_inf_s|peak_gain|s_pk_d|s_width_d|h_plug_d|settle_s|fall_s|ring_decay_s)"
                                r"(\"\s*[:,]|\s*=|``\s*\[)\s*[0-9]", "acquisition/virtual_hopper.py"),
    "paper's s_pk": (r"s_pk\w*\W{1,8}(1\.9|2\.4)\b|\(1\.9,\s*0\.15\)", "analysis/geometry.py"),
}


def _code_lines():
    """(file, line) of every package and benchmark line of code (docstrings and comments included:
    a default written in prose is a copy too, except in a TOML example)."""
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.split("/")[0] in ("tests", "data_samples", ".venv") or rel.startswith("."):
            continue
        for line in path.read_text(encoding="utf-8").splitlines():
            yield rel, line


@pytest.mark.parametrize("fact", sorted(COPIES))
def test_no_copy_of_the_fact_outside_its_home(fact):
    pattern, home = COPIES[fact]
    found = [(rel, line.strip()) for rel, line in _code_lines() if rel != home and re.search(pattern, line)]
    # a TOML example in a docstring (rig.toml's) is the layout, not a default
    found = [(rel, line) for rel, line in found if not re.fullmatch(r"\w+ = [0-9.]+(\s+#.*)?", line)]
    assert found == []


def test_every_config_takes_the_one_definitions_defaults():
    bench = parse_config({"run": {"strikes": 1}, "balance": {"protocol": "and"}, "geometry": {"outlet_d": 3.2, "obstacle": "none"}})
    assert bench.hopper == Geometry(3.2) and bench.geometry["cone_half_angle_deg"] == CONE_HALF_ANGLE_DEG
    assert bench.grains == Grain() and bench.grain_mass_g == Grain().mass_g
    rig = rig_config_from_dict({"run": {"heights_d": [1.0], "images_per_height": 1},
                                "geometry": {"outlet_d": 5, "obstacle_diameter_d": 0.5},
                                "grain": {"diameter_mm": 2.5}, "stage": {"zero_um": 1000}})
    assert rig.geometry == Geometry(5.0, "rod", 0.5).as_dict()
    assert rig.grain == {k: v for k, v in Grain().as_dict().items() if k != "polydispersity"}
    twin = validate_config({})
    assert {k: twin["grains"][k] for k in Grain().as_dict()} == Grain().as_dict()
    assert DEFAULTS["grains"]["density_kg_m3"] == Grain.density_kg_m3
    assert Calibration(1.0, (0, 0), (-1, 1)).cone_half_angle_deg == CONE_HALF_ANGLE_DEG
    assert VIRTUAL_CALIBRATION["cone_half_angle_deg"] == CONE_HALF_ANGLE_DEG
    assert SQRT3 == pytest.approx(1 / math.tan(math.radians(CONE_HALF_ANGLE_DEG))) == pytest.approx(math.sqrt(3))
    assert sweep.executor_options({})["executor"] == sweep.DEFAULT_EXECUTOR in sweep.EXECUTORS
    assert sweep.executor_options({"executor": {"kind": "dask", "workers": 3}}, workers=2) == \
        {"executor": "dask", "workers": 2, "scheduler": None}
    assert BIN_WIDTH_D == 0.5 and set(OBSTACLES) == {"none", "rod", "sphere"}


def test_the_virtual_hopper_has_one_set_of_defaults():
    """What ``[simulate]`` leaves out, the model's keywords and the paper's s_pk are one definition."""
    import inspect

    from hopperlab.acquisition.virtual_hopper import MODEL_DEFAULTS, HopperModel, mean_duration_s
    from hopperlab.analysis.geometry import PAPER_S_PK_D

    bench = parse_config({"run": {"strikes": 1}, "balance": {"protocol": "and"}, "geometry": {"outlet_d": 3.2, "obstacle": "none"}})
    assert {k: bench.simulate[k] for k in MODEL_DEFAULTS} == MODEL_DEFAULTS
    for function in (HopperModel.__init__, mean_duration_s):
        keywords = {k: p.default for k, p in inspect.signature(function).parameters.items()
                    if k in MODEL_DEFAULTS and p.default is not p.empty}
        assert keywords and keywords == {k: MODEL_DEFAULTS[k] for k in keywords}
    assert MODEL_DEFAULTS["s_pk_d"] == PAPER_S_PK_D["experiment"][0] == 2.4
    assert PAPER_S_PK_D["simulation"] == (1.9, 0.15)


def test_the_three_obstacle_height_checks_are_one():
    """A non-positive or non-finite height is refused with the same words by bench, twin and run.json."""
    from hopperlab.errors import ConfigError, InputError
    from hopperlab.rundir.meta import new_run_meta

    geo = {"outlet_d": 3.0, "obstacle": "sphere", "obstacle_diameter_d": 1.0}
    for bad in (0.0, -1.0, math.inf):
        words = "geometry.obstacle_height_d must be"
        with pytest.raises(ConfigError, match=words):
            parse_config({"run": {"strikes": 1}, "balance": {"protocol": "and"},
                          "geometry": {**geo, "obstacle_height_d": bad}})
        with pytest.raises(ConfigError, match=words):
            validate_config({"geometry": {**geo, "obstacle_height_d": bad}})
        with pytest.raises(InputError, match=words):
            new_run_meta("sim", {**geo, "obstacle_height_d": bad}, {})


def test_firmware_limits_have_one_python_definition():
    """The hammer's pulse limit and cool-down: the Python constants are the firmware's #defines."""
    from hopperlab.acquisition.hammer import MIN_GAP_MS, PULSE_MAX_MS

    ino = (ROOT / "acquisition" / "firmware" / "hammer" / "hammer.ino").read_text()
    assert int(re.search(r"#define HAMMER_PULSE_MAX_MS (\d+)", ino).group(1)) == PULSE_MAX_MS
    assert int(re.search(r"#define HAMMER_MIN_GAP_MS (\d+)", ino).group(1)) == MIN_GAP_MS
    copies = [(rel, line.strip()) for rel, line in _code_lines()
              if re.search(r"pulse_max_ms\s*=\s*100\b|or 100\b", line)]
    assert copies == []


# -- the run directory's formats (hopperlab.rundir) and where the reductions live -----------------

def _imports(path):
    """Every module a file imports (module level and inside functions), as dotted names."""
    import ast

    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names)
    return found


def _package_files(top):
    return sorted(p for p in (ROOT / top).rglob("*.py") if ".venv" not in p.parts)


REDUCTIONS = {"hopperlab.audio.bench_run", "hopperlab.imaging.rig_run"}
#: the command groups `bench` and `rig` dispatch to acquisition and to its reductions
ACQUISITION_CLI = {"acquisition/cli.py", "acquisition/rigcli.py", "acquisition/setupcli.py"}


def test_acquisition_imports_no_cli_of_another_package_and_no_reduction():
    cli = [(p.relative_to(ROOT).as_posix(), m) for p in _package_files("acquisition") for m in _imports(p)
           if m.startswith(("hopperlab.imaging.cli", "hopperlab.audio.cli"))]
    assert cli == []
    reductions = [(rel, m) for p in _package_files("acquisition")
                  if (rel := p.relative_to(ROOT).as_posix()) not in ACQUISITION_CLI
                  for m in _imports(p) if m in REDUCTIONS or m.startswith(tuple(f"{r}." for r in REDUCTIONS))]
    assert reductions == []
    assert not (ROOT / "acquisition" / "analyze.py").exists() and not (ROOT / "acquisition" / "rig_hclog.py").exists()


def test_the_rig_reduction_calls_the_imaging_library_not_its_cli():
    imported = _imports(ROOT / "imaging" / "rig_run.py")
    assert "hopperlab.imaging.batch.hclog_batch" in imported
    assert not any(m.startswith("hopperlab.imaging.cli") for m in imported)


#: column lists that are no file of a run directory (a command's output table, a report's column order)
NOT_RUN_FILES = {"EVENT_COLUMNS": "audio/detect.py", "_PEAK_COLUMNS": "analysis/compare.py",
                 "STRUCTURE_COLUMNS": "analysis/scan_structure.py"}  # a report's structure.csv


def test_every_column_list_is_defined_once_in_rundir():
    defined = [(rel, m.group(1)) for rel, line in _code_lines()
               if (m := re.match(r"\s*(\w*_COLUMNS)\s*=\s*[\[(]", line))]
    names = [name for _, name in defined]
    assert sorted(n for n in set(names) if names.count(n) > 1) == []
    outside = {name: rel for rel, name in defined if not rel.startswith("rundir/")}
    assert outside == NOT_RUN_FILES
    from hopperlab.rundir import benchlogs, discharges, rigtables

    assert {"HAMMER_COLUMNS", "BALANCE_COLUMNS", "CLOCK_COLUMNS", "BENCH_TRUTH_COLUMNS"} <= set(vars(benchlogs))
    assert {"IMAGE_COLUMNS", "RIG_TRUTH_COLUMNS", "HCLOG_HEIGHT_COLUMNS", "HCLOG_IMAGE_COLUMNS",
            "PHIST_COLUMNS", "HIST_COLUMNS"} <= set(vars(rigtables))
    assert {"DISCHARGE_COLUMNS", "OPTIONAL_COLUMNS", "SIM_EXTRA_COLUMNS"} <= set(vars(discharges))


def test_rundir_sits_below_the_packages_that_use_it():
    """rundir imports, from hopperlab, only the shared bottom (errors, fileio, output), the version and
    the Geometry/Grain checks of analysis.geometry (which import nothing of hopperlab but errors)."""
    allowed = ("hopperlab", "hopperlab.errors", "hopperlab.fileio", "hopperlab.output", "hopperlab.analysis.geometry",
               "hopperlab.rundir")
    used = {m for p in _package_files("rundir") for m in _imports(p) if m.startswith("hopperlab")}
    assert sorted(m for m in used if not m.startswith(allowed)) == []
    assert sorted(m for m in _imports(ROOT / "analysis" / "geometry.py") if m.startswith("hopperlab")) == \
        ["hopperlab.errors", "hopperlab.errors.ConfigError"]


def test_no_module_keeps_a_second_reader_of_a_run_file():
    """The old homes are gone (no re-exports), and run.json / the h_clog tables are parsed only in rundir."""
    for gone in ("analysis/rundir.py", "analysis/snapshots.py"):
        assert not (ROOT / gone).exists()
    pattern = r"json\.loads\(.*(run|rig)\.json|read_csv\(.*hclog"
    found = [(rel, line.strip()) for rel, line in _code_lines() if not rel.startswith("rundir/") and re.search(pattern, line)]
    assert found == []
