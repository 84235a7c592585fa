"""A real one-node Slurm cluster for the tests: munged, slurmctld and slurmd on this machine.

Debian's ``slurmctld``, ``slurmd``, ``slurm-client`` and ``munge`` (the Makefile's APT_PKGS) brought
up without systemd and without touching ``/etc``: a fresh munge key, every daemon in the
foreground as a child of the test process, state, spool, logs and sockets in one directory,
ports picked free on 127.0.0.1, and ``SLURM_CONF`` naming the cluster's ``slurm.conf`` for the
client commands (``sbatch``, ``srun``, ``squeue``, ``scancel``, ``sacct``). One node with this
machine's CPUs and memory; ``proctrack/linuxproc`` and ``task/none`` need no cgroups, so it runs
in a container as root. :meth:`SlurmCluster.stop` cancels every job, ends the daemons and any
process still carrying this cluster's ``SLURM_CONF`` (a job's leftovers), also after a failure.
Given the tests' loopback shim, the daemons (and so slurmstepd) run with it, and
:attr:`SlurmCluster.launcher_env` gives it to srun: they bind every interface otherwise, whatever
addresses ``slurm.conf`` names.
"""

import os
import pwd
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

from helpers import descendants, loopback_env

__all__ = ["SlurmCluster", "missing_slurm"]

#: The programs the fixture runs (from Debian's slurmctld, slurmd, slurm-client and munge).
PROGRAMS = ("munged", "slurmctld", "slurmd", "sbatch", "srun", "squeue", "scancel", "sacct", "sinfo", "scontrol")


def missing_slurm():
    """Why a real Slurm cannot be brought up here (None when it can)."""
    missing = [p for p in PROGRAMS if shutil.which(p) is None and not Path("/usr/sbin", p).exists()]
    if missing:
        return (f"Slurm is not installed ({', '.join(missing)} missing): "
                "the Debian packages slurmctld slurmd slurm-client munge (make setup installs them)")
    if os.geteuid() != 0:
        return "a one-node Slurm in the tests runs its daemons as root (slurmd starts jobs as their user)"
    node = socket.gethostname().split(".")[0]
    try:
        address = socket.gethostbyname(node)
    except OSError:
        address = None
    if address is None or not address.startswith("127."):
        # srun and slurmstepd reach each other at the node's name: keep that traffic on the loopback
        return f"this machine's name {node!r} resolves to {address}, not to a loopback address"
    return None


def _which(name):
    found = shutil.which(name)
    return found if found else str(Path("/usr/sbin", name))


def _free_ports(n):
    """``n`` distinct TCP ports free on 127.0.0.1 (all held open while they are picked)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_STREAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _memory_mb():
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemTotal:"):
            return int(line.split()[1]) // 1024
    raise RuntimeError("no MemTotal in /proc/meminfo")


class SlurmCluster:
    """A one-node Slurm cluster rooted at ``root`` (started by :meth:`start`, ended by :meth:`stop`).

    Parameters
    ----------
    root : path
        Empty directory for the key, sockets, state, spool and logs (a short path: the munge
        socket's name must fit a unix socket's 108 bytes).
    loopback : path, optional
        The ``loopback_bind`` fixture's library: preloaded into the daemons and into
        :attr:`launcher_env` (``helpers.loopback_env``). Without it they listen on every interface.
    """

    def __init__(self, root, loopback=None):
        self.root = Path(root)
        self.conf = self.root / "slurm.conf"
        self.node = socket.gethostname().split(".")[0]
        self.cpus = os.cpu_count()
        self.memory_mb = _memory_mb()
        self.partition = "debug"
        self.procs = {}
        self.env = dict(os.environ, SLURM_CONF=str(self.conf))  # the client commands'
        #: for srun (and the daemons): :attr:`env` with the loopback shim, when there is one
        self.launcher_env = loopback_env(loopback, self.env) if loopback else self.env

    def _write_conf(self):
        r = self.root
        user = pwd.getpwuid(os.geteuid()).pw_name
        ctld_port, slurmd_port = _free_ports(2)
        lines = {
            "ClusterName": f"hl{os.getpid()}",
            "SlurmctldHost": f"{self.node}(127.0.0.1)",
            "SlurmctldPort": ctld_port,
            "SlurmdPort": slurmd_port,
            "SlurmUser": user,
            "SlurmdUser": user,
            "AuthType": "auth/munge",
            "CredType": "cred/munge",
            "AuthInfo": f"socket={r / 'munge' / 'socket'}",
            "StateSaveLocation": r / "state",
            "SlurmdSpoolDir": r / "spool",
            "SlurmctldPidFile": r / "slurmctld.pid",
            "SlurmdPidFile": r / "slurmd.pid",
            "SlurmctldLogFile": r / "log" / "slurmctld.log",
            "SlurmdLogFile": r / "log" / "slurmd.log",
            "ProctrackType": "proctrack/linuxproc",
            "TaskPlugin": "task/none",
            "SelectType": "select/cons_tres",
            "SelectTypeParameters": "CR_Core_Memory",
            "DefMemPerCPU": 512,
            "MpiDefault": "none",
            "MailProg": "/bin/true",
            "SchedulerType": "sched/backfill",
            "JobAcctGatherType": "jobacct_gather/linux",
            "JobAcctGatherFrequency": 5,
            "AccountingStorageType": "accounting_storage/none",
            "JobCompType": "jobcomp/filetxt",
            "JobCompLoc": r / "log" / "jobcomp.txt",
            "ReturnToService": 2,
            "KillWait": 5,  # seconds between SIGTERM and SIGKILL at scancel or a time limit
            "InactiveLimit": 0,
            "MinJobAge": 600,
            "SlurmctldTimeout": 30,
            "SlurmdTimeout": 30,
        }
        text = "".join(f"{k}={v}\n" for k, v in lines.items())
        text += (f"NodeName={self.node} NodeAddr=127.0.0.1 CPUs={self.cpus} RealMemory={self.memory_mb} "
                 f"State=UNKNOWN\n"
                 f"PartitionName={self.partition} Nodes={self.node} Default=YES MaxTime=INFINITE State=UP\n")
        self.conf.write_text(text)

    def _spawn(self, name, cmd):
        log = open(self.root / "log" / f"{name}.out", "wb")
        self.procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                            env=self.launcher_env, start_new_session=True)
        log.close()

    def start(self, timeout=60):
        """Write the key and ``slurm.conf``, start the daemons, wait until the node is idle."""
        r = self.root
        for sub in ("munge", "state", "spool", "log"):
            (r / sub).mkdir(parents=True, exist_ok=True)
        os.chmod(r, 0o755)
        os.chmod(r / "munge", 0o755)  # clients reach the socket
        key = r / "munge.key"
        key.write_bytes(os.urandom(1024))
        key.chmod(0o600)
        self._write_conf()
        self._spawn("munged", [_which("munged"), "--foreground", "--force", f"--key-file={key}",
                               f"--socket={r / 'munge' / 'socket'}", f"--pid-file={r / 'munge' / 'pid'}",
                               f"--log-file={r / 'log' / 'munged.log'}", f"--seed-file={r / 'munge' / 'seed'}"])
        self._wait(lambda: (r / "munge" / "socket").exists(), timeout, "munged to open its socket")
        self._spawn("slurmctld", [_which("slurmctld"), "-D", "-f", str(self.conf)])
        self._wait(lambda: self.run("scontrol", "ping", check=False).returncode == 0, timeout,
                   "slurmctld to answer")
        self._spawn("slurmd", [_which("slurmd"), "-D", "-f", str(self.conf)])
        self._wait(lambda: self.run("sinfo", "-h", "-n", self.node, "-o", "%t", check=False).stdout.strip() == "idle",
                   timeout, "the node to be idle")
        return self

    def _wait(self, ready, timeout, what):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            dead = [n for n, p in self.procs.items() if p.poll() is not None]
            if dead:
                raise RuntimeError(f"{dead[0]} exited while waiting for {what}:\n{self.logs()}")
            if ready():
                return
            time.sleep(0.2)
        raise RuntimeError(f"timed out waiting for {what}:\n{self.logs()}")

    def logs(self, tail=3000):
        """The end of every daemon's log (for failure messages)."""
        parts = []
        for f in sorted((self.root / "log").glob("*")):
            if f.is_file():
                parts.append(f"--- {f.name}\n{f.read_text(errors='replace')[-tail:]}")
        return "\n".join(parts)

    def run(self, *cmd, check=True, timeout=60, env=None):
        """Run a Slurm client command against this cluster (in ``env``, default :attr:`env`);
        returns the CompletedProcess."""
        done = subprocess.run(list(map(str, cmd)), capture_output=True, text=True, env=env or self.env,
                              timeout=timeout)
        if check and done.returncode != 0:
            raise RuntimeError(f"{' '.join(map(str, cmd))} failed ({done.returncode}): {done.stderr.strip()}")
        return done

    def jobs(self):
        """``{job_id: state}`` of the jobs slurmctld still lists (pending, running, ended recently)."""
        out = self.run("squeue", "-h", "-t", "all", "-o", "%i %T").stdout
        return {int(i): s for i, s in (line.split() for line in out.splitlines() if line.strip())}

    def job_info(self, job_id):
        """``scontrol show job`` as a dict (``JobState``, ``Reason``, ``TimeLimit``, ``ExitCode``, ...)."""
        out = self.run("scontrol", "-o", "show", "job", str(job_id)).stdout
        return dict(field.split("=", 1) for field in out.split() if "=" in field)

    def _our_processes(self):
        """PIDs of processes (jobs' leftovers, steps) whose environment names this cluster's conf."""
        mark = f"SLURM_CONF={self.conf}".encode()
        pids = []
        for d in Path("/proc").iterdir():
            if not d.name.isdigit() or int(d.name) == os.getpid():
                continue
            try:
                if mark in (d / "environ").read_bytes().split(b"\0"):
                    pids.append(int(d.name))
            except OSError:
                continue
        return pids

    def pids(self):
        """The daemons, their children and every process carrying this cluster's ``SLURM_CONF``
        (slurmstepd, job steps, srun and the other clients while they run)."""
        found = set(self._our_processes())
        for proc in self.procs.values():
            if proc.poll() is None:
                found.update(descendants(proc.pid))
        return found

    def stop(self):
        """Cancel every job, end the daemons and whatever this cluster started; never raises."""
        if "slurmctld" in self.procs and self.procs["slurmctld"].poll() is None:
            try:
                self.run("scancel", "--full", "-u", pwd.getpwuid(os.geteuid()).pw_name, check=False, timeout=20)
                deadline = time.monotonic() + 20
                while time.monotonic() < deadline and any(
                        s in ("PENDING", "RUNNING", "COMPLETING", "CONFIGURING") for s in self.jobs().values()):
                    time.sleep(0.3)
            except (RuntimeError, subprocess.SubprocessError, OSError):
                pass
        for name in ("slurmd", "slurmctld", "munged"):
            proc = self.procs.get(name)
            if proc is None or proc.poll() is not None:
                continue
            proc.terminate()
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=15)
        for pid in self._our_processes():  # slurmstepd and job processes are not the daemons' children
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
