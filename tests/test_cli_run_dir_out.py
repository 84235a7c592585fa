"""The commands that create a run directory (``bench acquire``, ``rig acquire``, ``sim run``,
``sim sweep``) refuse an ``--out`` they cannot create or write in one line, exit 2, before any work
and without leaving anything behind; ``fileio.check_dir_writable`` against an oracle over random
trees of files and directories (hypothesis)."""

import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hopperlab.cli import main
from hopperlab.errors import InputError
from hopperlab.fileio import check_dir_writable

SAMPLES = Path(__file__).resolve().parents[1] / "data_samples"


def _commands(tmp_path):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'base = "{SAMPLES / "twin" / "tiny.toml"}"\nreplicas = 1\ndischarges_per_point = 1\n'
                     '[[points]]\nname = "a"\n')
    return {
        "bench acquire": ["bench", "acquire", "--config", str(SAMPLES / "bench.toml"), "--simulate", "-q"],
        "rig acquire": ["rig", "acquire", "--config", str(SAMPLES / "rig" / "rig.toml"), "--simulate"],
        "sim run": ["sim", "run", str(SAMPLES / "twin" / "tiny.toml"), "--no-progress"],
        "sim sweep": ["sim", "sweep", str(sweep), "--no-progress"],
    }


@pytest.mark.parametrize("command", ["bench acquire", "rig acquire", "sim run", "sim sweep"])
@pytest.mark.parametrize("where", ["proc", "sys", "file", "under a file"])
def test_an_out_that_cannot_be_a_directory_is_refused_in_one_line(tmp_path, capsys, command, where):
    afile = tmp_path / "afile"
    afile.write_text("not a directory\n")
    out, said = {"proc": ("/proc/hopperlab-nonexistent/run", "cannot write there"),
                 "sys": ("/sys/kernel/hopperlab-run", "cannot write there"),
                 "file": (str(afile), "is a file; give a directory to write into"),
                 "under a file": (str(afile / "run"), f"cannot write: {afile} is not a directory")}[where]
    args = _commands(tmp_path)[command]
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main([*args, "--out", out]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"hopperlab: error: {out}: ") and said in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == before and afile.read_text() == "not a directory\n"
    assert not Path(out).exists() or Path(out) == afile


@settings(max_examples=150, deadline=None)
@given(kinds=st.lists(st.sampled_from(["dir", "file", "missing"]), min_size=1, max_size=4))
def test_check_dir_writable_refuses_exactly_a_path_through_a_file(tmp_path_factory, kinds):
    """A chain of path components, each an existing directory, an existing file or missing (what follows
    a missing one is missing too): refused iff a component that exists is a file, else accepted, and the
    check creates nothing."""
    root = tmp_path_factory.mktemp("tree")
    path, refused = root, False
    for i, kind in enumerate(kinds):
        path = path / f"c{i}"
        if kind == "missing" or not path.parent.is_dir():
            continue
        if kind == "dir":
            path.mkdir()
        else:
            path.write_text("x")
            refused = True
    listing = sorted(root.rglob("*"))
    if refused:
        with pytest.raises(InputError, match="^" + re.escape(f"{path}: ")):
            check_dir_writable(path)
    else:
        check_dir_writable(path)
    assert sorted(root.rglob("*")) == listing


@pytest.mark.parametrize("command", ["bench acquire", "rig acquire"])
def test_a_new_run_is_not_mixed_into_a_directory_of_other_files(tmp_path, capsys, command):
    """--out holding a day's notes and no run: refused in one line, the notes alone as they were
    (an empty directory, or a run to --resume, are what a run goes into)."""
    out = tmp_path / "day1"
    out.mkdir()
    (out / "notes.txt").write_text("rod 0.5 mm, humid\n")
    assert main([*_commands(tmp_path)[command], "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    label = "run" if command == "bench acquire" else "rig run"
    assert len(err) == 1 and err[0].startswith(f"hopperlab: error: {out}: holds other files and no "), err
    assert [p.name for p in out.iterdir()] == ["notes.txt"] and (out / "notes.txt").read_text() == "rod 0.5 mm, humid\n"
    assert label in err[0]
