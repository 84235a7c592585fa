"""A twin process no MPI launcher started listens on the loopback only (MPICH's UCX would
otherwise open a TCP port on every network interface at MPI_Init); a launcher's ranks and a
UCX_NET_DEVICES the user set are left alone. Real LAMMPS and MPICH, the listening sockets read
from /proc. Also the tests' own loopback shim (``tests/loopback_bind.c``), which keeps the
launchers' listeners (Hydra, Slurm) on the loopback: what it rewrites and what it leaves."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

# Runs in a fresh interpreter: MPI_Init happens once per process.
PROBE = r"""
import json, os, sys
sys.path.insert(0, os.environ["HOPPERLAB_TESTS"])
from helpers import listening_sockets
from hopperlab.sim.lmp import open_lammps
lmp = open_lammps()
lmp.command("units lj")
inodes = set()
for fd in os.listdir("/proc/self/fd"):
    try:
        link = os.readlink(f"/proc/self/fd/{fd}")
    except OSError:
        continue
    if link.startswith("socket:["):
        inodes.add(link[8:-1])
listening = [address for address, _, _ in listening_sockets(inodes)]
print(json.dumps({"listening": listening, "ucx": os.environ.get("UCX_NET_DEVICES")}))
"""


def probe(**env):
    clean = {k: v for k, v in os.environ.items() if k not in ("UCX_NET_DEVICES", "PMI_RANK", "PMI_SIZE", "PMI_FD", "PMIX_RANK")}
    env = {**clean, "HOPPERLAB_TESTS": str(Path(__file__).resolve().parent), **env}
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_a_lone_twin_process_listens_on_the_loopback_only():
    seen = probe()
    assert seen["ucx"] is None  # taken back after MPI_Init: programs it starts do not inherit it
    assert seen["listening"]  # UCX's own listener is seen: the probe is not blind
    assert all(a in ("127.0.0.1", "::1") for a in seen["listening"]), seen


def test_the_users_choice_is_kept():
    seen = probe(UCX_NET_DEVICES="all")
    assert seen["ucx"] == "all"


@pytest.mark.parametrize("var", ["PMI_RANK", "PMIX_RANK", None])
def test_a_launched_rank_is_left_to_its_launcher(var, monkeypatch):
    from hopperlab.sim import lmp, ranks

    for name in ("UCX_NET_DEVICES", "PMI_RANK", "PMI_SIZE", "PMI_FD", "PMIX_RANK", "OMPI_COMM_WORLD_SIZE",
                 "OMPI_COMM_WORLD_RANK"):
        monkeypatch.delenv(name, raising=False)
    if var is not None:
        monkeypatch.setenv(var, "0")
    assert ranks.launched() == (var is not None)
    with lmp._loopback_for_a_lone_rank():
        assert os.environ.get("UCX_NET_DEVICES") == (None if var else "lo")
    assert "UCX_NET_DEVICES" not in os.environ


SHIM_PROBE = r"""
import json, os, socket
names = {}
def bound(family, address):
    s = socket.socket(family, socket.SOCK_STREAM)
    if address is not None:
        s.bind((address, 0))
    s.listen()
    return s.getsockname()[0]
names["any4"] = bound(socket.AF_INET, "0.0.0.0")
names["any6"] = bound(socket.AF_INET6, "::")
names["unbound4"] = bound(socket.AF_INET, None)  # listen() alone: the kernel would pick every interface
names["unbound6"] = bound(socket.AF_INET6, None)
names["loopback4"] = bound(socket.AF_INET, "127.0.0.2")
u = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
u.bind(os.environ["UNIX_PATH"])
u.listen()
names["unix"] = u.getsockname()
print(json.dumps(names))
"""


def test_the_shim_binds_the_wildcard_to_the_loopback_and_leaves_the_rest(tmp_path, loopback_bind):
    from helpers import loopback_env

    env = {**loopback_env(loopback_bind), "UNIX_PATH": str(tmp_path / "s")}
    r = subprocess.run([sys.executable, "-c", SHIM_PROBE], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout) == {"any4": "127.0.0.1", "any6": "::1", "unbound4": "127.0.0.1",
                                    "unbound6": "::1", "loopback4": "127.0.0.2", "unix": str(tmp_path / "s")}
    plain = subprocess.run([sys.executable, "-c", SHIM_PROBE], capture_output=True, text=True, timeout=60,
                           env={**os.environ, "UNIX_PATH": str(tmp_path / "t")})
    assert json.loads(plain.stdout)["any4"] == "0.0.0.0"  # the probe sees what the shim changes
