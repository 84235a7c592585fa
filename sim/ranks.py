"""The MPI ranks one twin runs on: ``mpirun -np K hopperlab sim run`` splits one LAMMPS run over K.

LAMMPS owns the domain decomposition; each rank holds the grains of its sub-domain. The twin's
loop decides in Python (exits, clogs, where re-inserted grains go), so every decision is taken on
global numbers that all ranks agree on: sums, maxima and gathered arrays through :class:`Ranks`.
Files are written by rank 0 only.

On one process (no launcher, or inside an ``mpi4py.futures`` pool worker, one simulation per
worker) :func:`world` returns a :class:`Ranks` without MPI whose reductions return their input,
so the serial twin runs the very same code without importing ``mpi4py``.
"""

import os
import sys

import numpy as np

__all__ = ["Ranks", "world", "launched_size", "launched_rank", "launched"]

# Environment variables by which MPI launchers announce the job's size and a process's rank:
# MPICH/Hydra, Intel MPI and Slurm's ``srun --mpi=pmi2`` (PMI), Open MPI. Not SLURM_NTASKS: a batch
# script's single process sees the allocation's task count there.
_SIZE_VARS = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE")
_RANK_VARS = ("PMI_RANK", "OMPI_COMM_WORLD_RANK")


def _env_int(names):
    for name in names:
        value = os.environ.get(name, "")
        if value.isdigit():
            return int(value)
    return None


#: Any of these says a launcher started the process, PMIx's too (srun --mpi=pmix sets no PMI_SIZE).
_LAUNCHER_VARS = (*_SIZE_VARS, *_RANK_VARS, "PMI_FD", "PMIX_RANK")


def launched():
    """True when an MPI launcher (mpiexec, srun) started this process, even as a single rank."""
    return any(name in os.environ for name in _LAUNCHER_VARS)


def launched_size():
    """Number of processes the MPI launcher started (1 when none did)."""
    return _env_int(_SIZE_VARS) or 1


def launched_rank():
    """This process's rank as announced by the MPI launcher (0 when none did)."""
    return _env_int(_RANK_VARS) or 0


class Ranks:
    """Collective operations over the ranks of one simulation (or none, on one process).

    Parameters
    ----------
    comm : mpi4py.MPI.Comm or None
        The communicator LAMMPS runs on; None for a single process.
    """

    def __init__(self, comm=None):
        self.comm = comm
        self.rank = comm.Get_rank() if comm is not None else 0
        self.size = comm.Get_size() if comm is not None else 1

    @property
    def root(self):
        """True on rank 0, the one that writes files and shows progress."""
        return self.rank == 0

    def sum(self, value):
        return value if self.comm is None else self.comm.allreduce(value)

    def max(self, value):
        if self.comm is None:
            return value
        from mpi4py import MPI

        return self.comm.allreduce(value, op=MPI.MAX)

    def any(self, flag):
        return bool(flag) if self.comm is None else bool(self.max(int(bool(flag))))

    def bcast(self, value):
        """Rank 0's ``value`` on every rank."""
        return value if self.comm is None else self.comm.bcast(value, root=0)

    def allgather(self, array):
        """The ranks' arrays concatenated in rank order (along axis 0), on every rank."""
        array = np.asarray(array)
        if self.comm is None:
            return array
        return np.concatenate(self.comm.allgather(array), axis=0)

    def gather(self, array):
        """Like :meth:`allgather` but only rank 0 gets the result (None elsewhere)."""
        array = np.asarray(array)
        if self.comm is None:
            return array
        parts = self.comm.gather(array, root=0)
        return np.concatenate(parts, axis=0) if parts is not None else None

    def barrier(self):
        if self.comm is not None:
            self.comm.Barrier()

    def on_root(self, fn, *args, **kwargs):
        """Run ``fn`` on rank 0 and give its result, or raise its exception, on every rank.

        For the checks and file work done once (a run directory's state), so that an error
        stops all ranks together instead of leaving the others waiting in a collective.
        """
        if self.comm is None:
            return fn(*args, **kwargs)
        result, error = None, None
        if self.root:
            try:
                result = fn(*args, **kwargs)
            except Exception as exc:  # re-raised below, on every rank
                error = exc
        result, error = self.comm.bcast((result, error), root=0)
        if error is not None:
            raise error
        return result


def world():
    """The :class:`Ranks` of a simulation started in this process.

    COMM_WORLD when an MPI launcher started several processes for one run; no MPI at all for a
    single process or inside an ``mpi4py.futures`` pool worker (a sweep runs one single-rank
    simulation per worker rank).
    """
    if "mpi4py.futures" in sys.modules or launched_size() <= 1:
        return Ranks(None)
    from mpi4py import MPI

    return Ranks(MPI.COMM_WORLD)
