import importlib.util
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import hopperlab.cli as hopperlab_cli

REPO = Path(__file__).resolve().parent.parent


def run_cli(*args, cwd=None, timeout=600):
    """Run ``python -m hopperlab ARGS`` as a user would; returns CompletedProcess (text)."""
    return subprocess.run([sys.executable, "-m", "hopperlab", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)


@pytest.fixture
def cli():
    return run_cli


@pytest.fixture(scope="session")
def loopback_bind(tmp_path_factory):
    """Path of ``tests/loopback_bind.c`` built as a shared library, for ``LD_PRELOAD``.

    Programs whose listeners the tests cannot keep off the network by their own options (MPICH's
    Hydra, Slurm's daemons and srun bind every interface) get it through ``helpers.loopback_env``.
    Built once per session (per xdist worker); without gcc the tests that need it fail, they do not
    skip: they would otherwise pass while listening on every interface.
    """
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.fail("gcc is missing: it builds tests/loopback_bind.c (make setup installs it, with g++)")
    lib = tmp_path_factory.mktemp("loopback") / "loopback_bind.so"
    done = subprocess.run([gcc, "-shared", "-fPIC", "-O2", "-Wall", "-o", str(lib),
                           str(REPO / "tests" / "loopback_bind.c"), "-ldl"], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.fail(f"gcc could not build tests/loopback_bind.c:\n{done.stderr}")
    return lib


@pytest.fixture(scope="session")
def data_samples():
    return REPO / "data_samples"


@pytest.fixture
def hopperlab(monkeypatch, capsys):
    """Run the real ``hopperlab`` entry point in-process (no interpreter start-up per call).

    Returns ``run(*argv) -> (rc, stdout, stderr)``. Command modules not present in this
    checkout are left out of the parser, so a branch can test its commands before a merge.
    """
    present = [m for m in hopperlab_cli.COMMAND_MODULES if importlib.util.find_spec(m) is not None]
    monkeypatch.setattr(hopperlab_cli, "COMMAND_MODULES", present)

    def run(*argv):
        rc = hopperlab_cli.main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return rc, out, err

    return run


def pytest_configure(config):
    """Ctrl-C as a terminal delivers it, however the suite was started: a shell's background job
    (``make test &``, a CI runner without job control) starts with SIGINT ignored, which every
    process the tests start would inherit, and then no Ctrl-C test could stop anything."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_collection_modifyitems(config, items):
    """Order and group the tests for ``make test``'s two xdist workers (docs/decisions/0022).

    - A test that uses a module-scoped fixture (a virtual-bench run, the Slurm cluster, a LAMMPS
      run shared by a module's tests) goes into its module's ``xdist_group``: under
      ``--dist loadgroup`` those tests run on one worker, so the fixture is made once, not once per
      worker (two Slurm clusters, the same 20 s bench run twice).
    - Tests marked ``slow``, and every test of a group holding one, are collected first (otherwise
      in their order): the workers take work in collection order, so the long ones start at once
      and the run does not end with one worker busy for minutes and the other idle.

    Without xdist the groups are inert and only the order changes.
    """
    groups = {}
    for item in items:
        defs = getattr(item, "_fixtureinfo", None)
        defs = defs.name2fixturedefs.values() if defs is not None else ()
        if any(d and d[-1].scope == "module" for d in defs):
            group = item.module.__name__
            item.add_marker(pytest.mark.xdist_group(group))
            groups.setdefault(group, []).append(item)
    slow_groups = {g for g, members in groups.items() if any(m.get_closest_marker("slow") for m in members)}

    def first(item):
        if item.get_closest_marker("slow"):
            return 0
        mark = item.get_closest_marker("xdist_group")
        return 0 if mark is not None and mark.args and mark.args[0] in slow_groups else 1

    items.sort(key=first)  # stable: the rest keeps its order
