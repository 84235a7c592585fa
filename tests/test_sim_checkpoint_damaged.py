"""A damaged checkpoint (a partial copy of a run directory, a hand edit, a truncated restart):
``sim run --resume`` refuses it in one line naming the file, exit 2, and its table is left as it
was; every kind of damage to ``state.json`` is refused, never a traceback (real LAMMPS, one tiny run
of two discharges)."""

import json
import shutil
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from hopperlab.errors import InputError
from hopperlab.rundir.discharges import read_discharges
from hopperlab.sim.hopper import _STATE_KEYS, read_checkpoint_state

from helpers import SMALL_TOML

DAMAGED = ("it cannot be resumed; its discharges.csv keeps every discharge it wrote: continue with a new run "
           "(another --out)")


@pytest.fixture(scope="module")
def checkpointed(tmp_path_factory):
    """A run of one discharge, checkpointed, and its config raised to two (what --resume continues)."""
    folder = tmp_path_factory.mktemp("ckpt")
    config = folder / "c.toml"
    config.write_text(SMALL_TOML.format(discharges=1))
    run = folder / "run"
    done = subprocess.run([sys.executable, "-m", "hopperlab", "sim", "run", str(config), "--out", str(run),
                           "--no-progress"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    config.write_text(SMALL_TOML.format(discharges=2))
    return config, run


def _resume(config, run):
    return subprocess.run([sys.executable, "-m", "hopperlab", "sim", "run", str(config), "--out", str(run),
                           "--resume", "--no-progress"], capture_output=True, text=True, timeout=300)


def _state(run):
    return json.loads((run / "checkpoint" / "state.json").read_text())


def _damage_restart_truncated(run):
    restart = run / "checkpoint" / _state(run)["restart"]
    restart.write_bytes(restart.read_bytes()[:1000])
    return f"{restart}: a damaged checkpoint (Incomplete or corrupted LAMMPS restart file); {DAMAGED}"


def _damage_step(run):
    state = _state(run)
    step, state["step"] = state["step"], state["step"] + 5
    (run / "checkpoint" / "state.json").write_text(json.dumps(state))
    return (f"{run / 'checkpoint'}: a damaged checkpoint (its restart is at step {step}, state.json says "
            f"{step + 5}); {DAMAGED}")


def _damage_restart_missing(run):
    name = _state(run)["restart"]
    (run / "checkpoint" / name).unlink()
    return f"{run / 'checkpoint' / 'state.json'}: a damaged checkpoint (its restart {name!r} is missing); {DAMAGED}"


def _damage_state_truncated(run):
    path = run / "checkpoint" / "state.json"
    path.write_text(path.read_text()[:40])
    return None  # the JSON parser's words: checked by their start and end


def _damage_table_deleted(run):
    (run / "discharges.csv").unlink()
    return (f"{run / 'discharges.csv'}: 2 of the 2 discharges written before the checkpoint are missing (the table "
            "was deleted, cut or replaced): resuming would renumber the run; put the table back, or start a new "
            "run (another --out)")


def _damage_table_cut(run):
    path = run / "discharges.csv"
    path.write_text("".join(path.read_text().splitlines(keepends=True)[:2]))  # the header and the start-up row
    return (f"{path}: 1 of the 2 discharges written before the checkpoint are missing (the table was deleted, cut "
            "or replaced): resuming would renumber the run; put the table back, or start a new run (another --out)")


@pytest.mark.parametrize("damage", [_damage_restart_truncated, _damage_step, _damage_restart_missing,
                                    _damage_state_truncated, _damage_table_deleted, _damage_table_cut])
def test_a_damaged_checkpoint_is_refused_in_one_line_and_its_table_kept(checkpointed, tmp_path, damage):
    config, run = checkpointed
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    expected = damage(copy)
    table = (copy / "discharges.csv").read_bytes() if (copy / "discharges.csv").exists() else None
    done = _resume(config, copy)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    if expected is None:
        assert lines[0].startswith(f"hopperlab: error: {copy / 'checkpoint' / 'state.json'}: not valid JSON (")
        assert lines[0].endswith(f": a damaged checkpoint; {DAMAGED}")
    else:
        assert lines[0] == f"hopperlab: error: {expected}"
    assert ((copy / "discharges.csv").read_bytes() if (copy / "discharges.csv").exists() else None) == table


def test_the_undamaged_copy_resumes(checkpointed, tmp_path):
    """The damage, not the copying, is what the refusals above see."""
    config, run = checkpointed
    shutil.copytree(run, tmp_path / "run")
    done = _resume(config, tmp_path / "run")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["discharges_written"] == 1  # the second counted discharge, after the first
    assert len(read_discharges(tmp_path / "run")) == 3  # and the start-up one


json_values = st.recursive(st.none() | st.booleans() | st.integers(-5, 10**6) | st.floats(allow_nan=False)
                           | st.text(max_size=12), lambda inner: st.lists(inner, max_size=3)
                           | st.dictionaries(st.text(max_size=6), inner, max_size=3), max_leaves=6)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(sorted(_STATE_KEYS) + ["<drop>", "<text>"]), value=json_values,
       drop=st.sampled_from(sorted(_STATE_KEYS)), text=st.text(max_size=30))
@example(key="restart", value="\n", drop="disc", text="")  # found in CI: the name was quoted raw
def test_any_state_json_is_read_or_refused_in_one_line(checkpointed, tmp_path, key, value, drop, text):
    """Any value for any key, a key dropped, or any text at all: the state comes back with every key of
    its type, or an InputError of one line naming state.json; never another exception."""
    _, run = checkpointed
    folder = tmp_path / "ck"
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(run / "checkpoint", folder)
    state = _state(run)
    if key == "<drop>":
        del state[drop]
        body = json.dumps(state)
    elif key == "<text>":
        body = text
    else:
        state[key] = value
        body = json.dumps(state)
    (folder / "state.json").write_text(body)
    try:
        got = read_checkpoint_state(folder)
    except InputError as exc:
        assert str(exc).startswith(f"{folder / 'state.json'}: ") and "\n" not in str(exc)
        assert str(exc).endswith(DAMAGED)
        return
    for name, kind in _STATE_KEYS.items():
        assert isinstance(got[name], kind) and not isinstance(got[name], bool)
    assert (folder / got["restart"]).is_file()
