"""Open a LAMMPS instance from the PyPI ``lammps`` wheel, with its MPICH found from inside.

The ``lammps[mpi]`` wheel links ``liblammps.so`` against MPICH's ``libmpi.so.12``, which the
``mpich`` wheel installs into ``<venv>/lib``: not on the loader's path. Loading it first with
``RTLD_GLOBAL`` satisfies ``liblammps``'s dependency, so no user ever sets ``LD_LIBRARY_PATH``.
"""

import ctypes
import os
import re
import sys
from contextlib import contextmanager
from pathlib import Path

from hopperlab.errors import ConfigError

__all__ = ["mpi_library_dir", "open_lammps", "lmp_executable", "lammps_input_error", "lammps_message"]

_PRELOADED = []


def mpi_library_dir():
    """Directory holding MPICH's ``libmpi.so.12`` (venv ``lib/``, or the ``mpich`` dist), or None."""
    candidates = [Path(sys.prefix) / "lib"]
    try:
        from importlib import metadata

        for f in metadata.files("mpich") or []:
            if f.name.startswith("libmpi.so"):
                candidates.append(Path(f.locate()).parent)
    except Exception:  # mpich not installed as a wheel: the system MPI may still serve
        pass
    for directory in candidates:
        if (directory / "libmpi.so.12").exists():
            return directory
    return None


@contextmanager
def _loopback_for_a_lone_rank():
    """Around the first ``MPI_Init`` of a rank no launcher started (``sim run`` alone, a process-pool
    or dask worker): such a rank never talks to another process, yet MPICH's UCX transport listens
    on every network interface from ``MPI_Init``, so UCX gets ``UCX_NET_DEVICES=lo`` for it. The
    variable is taken back afterwards (UCX has read it), so programs this process starts, an
    ``mpiexec`` across nodes say, do not inherit it. Ranks under a launcher, and a
    UCX_NET_DEVICES the user set, are left alone (across nodes they need the network)."""
    from hopperlab.sim.ranks import launched

    mine = not launched() and "UCX_NET_DEVICES" not in os.environ
    if mine:
        os.environ["UCX_NET_DEVICES"] = "lo"
    try:
        yield
    finally:
        if mine:
            os.environ.pop("UCX_NET_DEVICES", None)


def _preload_mpi():
    if _PRELOADED:
        return
    directory = mpi_library_dir()
    if directory is not None:
        _PRELOADED.append(ctypes.CDLL(str(directory / "libmpi.so.12"), mode=ctypes.RTLD_GLOBAL))


def open_lammps(log_path=None, comm=None):
    """Create a ``lammps.lammps`` instance, one thread per rank, silent on screen.

    Parameters
    ----------
    log_path : path-like, optional
        LAMMPS log file (appended to; LAMMPS writes it from rank 0); None writes no log.
    comm : mpi4py.MPI.Comm, optional
        Communicator of a run split over several ranks (:func:`hopperlab.sim.ranks.world`);
        None runs on one rank.
    """
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _preload_mpi()
    try:
        import lammps
    except ImportError as exc:
        raise ConfigError(f"the LAMMPS Python module is not usable ({exc}); install 'lammps[mpi]'") from None
    args = ["-screen", "none", "-nocite", "-log", "none"]
    with _loopback_for_a_lone_rank():  # MPI_Init happens in here, the first time
        lmp = lammps.lammps(cmdargs=args, comm=comm if comm is not None else _pool_worker_comm())
    if log_path is not None:
        lmp.command(f"log {Path(log_path)} append")
    return lmp


def _pool_worker_comm():
    """MPI_COMM_SELF inside an ``mpi4py.futures`` pool worker, else None (LAMMPS's default, COMM_WORLD).

    A sweep under ``mpirun python -m mpi4py.futures`` runs one single-rank simulation per
    worker rank; on COMM_WORLD each LAMMPS instance would wait for every other rank.
    """
    if "mpi4py.futures" not in sys.modules:
        return None
    from mpi4py import MPI

    return MPI.COMM_SELF


def lmp_executable():
    """Path of the wheel's ``lmp`` binary and the environment it needs (LD_LIBRARY_PATH to MPICH)."""
    import lammps

    exe = Path(lammps.__file__).with_name("lmp")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    directory = mpi_library_dir()
    if directory is not None:
        env["LD_LIBRARY_PATH"] = os.pathsep.join(p for p in (str(directory), env.get("LD_LIBRARY_PATH", "")) if p)
    return exe, env


def _lammps_text(exc):
    """A LAMMPS exception's whole text (the Python module's ``message``, else ``str``), unquoted."""
    return str(getattr(exc, "message", exc)).strip().strip("'\"")


def lammps_message(exc):
    """The first line of a LAMMPS exception's text, without its ``ERROR:`` (or ``ERROR on proc N:``)
    prefix and LAMMPS's source location: what a one-line error quotes."""
    text = _lammps_text(exc)
    first = re.sub(r"^ERROR( on proc \d+)?:\s*", "", text.splitlines()[0] if text else "")
    return first.split(" (src/", 1)[0].strip()


def lammps_input_error(exc, cfg, where="config"):
    """A one-line :class:`~hopperlab.errors.InputError` for a LAMMPS error raised by a config, or None.

    LAMMPS reports a run that its input made impossible as an exception whose text starts with
    ``ERROR``; the user needs to know which setting caused it, not LAMMPS's source line. Lost
    grains mean the time step is too long for the contacts; other errors are named as LAMMPS
    gives them, first line only.
    """
    from hopperlab.errors import InputError

    if not _lammps_text(exc).startswith("ERROR"):
        return None
    first = lammps_message(exc)
    if "Lost atoms" in first:
        from hopperlab.sim.config import PRESETS

        c = cfg["contacts"]
        reference = PRESETS.get(c["preset"], PRESETS["paper"])["timestep_s"]
        return InputError(f"{where}: LAMMPS lost grains ({first}): contacts.timestep_s = {c['timestep_s']:g} s is "
                          f"too long for these contacts (the paper preset uses {reference:g} s)")
    return InputError(f"{where}: LAMMPS refused this config: {first}")
