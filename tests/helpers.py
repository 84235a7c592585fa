"""Helpers shared by several test modules (not a test module: test files do not import each other).

- :func:`build_run`: a hand-built bench run directory whose every answer is known (the
  ``analyze`` tests and the re-processing tests).
- :data:`SMALL_TOML`: the smallest twin config that clogs and releases in seconds.
- :func:`build_twin_point`: a hand-built twin run with clog snapshots of known structure (the
  scan-structure and the bad-input tests).
- :func:`start_acquire`, :func:`wait_for`: the real ``bench acquire`` CLI as a child process (crash and
  Ctrl-C tests).
- :func:`check_snapshots_carry_the_weight`: the force balance of a twin run's clog snapshots
  (one rank and two MPI ranks must both pass it).
- :func:`load_script`: a script of the checkout that is not a package module (``bench/``,
  ``data_samples/``) imported from its path.
- :func:`replay_transcript`: a firmware transcript (acquisition/firmware/transcripts) replayed over
  a serial port to a virtual device.
- :func:`listening_sockets`: the TCP sockets listening on this machine, from /proc (the tests that
  services bind 127.0.0.1 only); :func:`descendants` and :func:`listening_of`: those a process
  tree holds.
- :func:`loopback_env`: the environment for a child that launches services (mpiexec, the test
  Slurm's daemons and srun), whose listeners then bind the loopback only.
- :func:`write_tiny_sweep`: a sweep file over the tiny twin (``data_samples/twin/tiny.toml``).
"""

import importlib.util
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from hopperlab.audio.synth import Scene
from hopperlab.rundir.benchlogs import open_bench_log
from hopperlab.rundir.meta import new_run_meta, write_run_json
from hopperlab.rundir.discharges import write_discharges
from hopperlab.rundir.snapshots import list_snapshots, read_snapshot, snapshot_path, write_snapshot

SR = 16000
STRIKES = [1.0, 3.0, 5.0, 7.0]  # audio time; session 1 starts at 6 s
FLOWS = [(1.0, 1.5), (3.0, 3.8), (5.0, 6.0), (7.0, 7.6)]


def host_of(audio_t):
    return 100.0 + audio_t if audio_t < 6.0 else 200.0 + (audio_t - 6.0)


def build_run(tmp_path, offset_s=0.0, flows=FLOWS, masses=(10.00, 10.48, 11.12)):
    """``flows``: the audible flows (audio time); ``masses``: the pre-strike readings of strikes 0-2 [g]."""
    import soundfile as sf

    run = tmp_path / "run"
    (run / "audio").mkdir(parents=True)
    scene = Scene([(a + offset_s, b + offset_s) for a, b in flows], [t + offset_s for t in STRIKES], SR, seed=3,
                  duration_s=9.0, ring_decay_s=0.01)
    sf.write(str(run / "audio" / "audio_0000.wav"), scene.render(0, 6 * SR), SR, subtype="PCM_16")
    sf.write(str(run / "audio" / "audio_0001.wav"), scene.render(6 * SR, 9 * SR), SR, subtype="PCM_16")
    meta = new_run_meta("bench", {"outlet_d": 3.2, "obstacle": "none"},
                        {"diameter_mm": 2.5, "density_kg_m3": 2500, "material": "glass"},
                        bench={"grain_mass_g": 0.02}, strikes_planned=4, status="complete", sessions=2,
                        audio_sessions=[{"session": 0, "first_frame": 0, "first_segment": 0},
                                        {"session": 1, "first_frame": 6 * SR, "first_segment": 1}])
    write_run_json(run, meta)
    with open_bench_log(run, "clock.csv") as clock:
        for t in (0.5 * i for i in range(18)):
            clock.write({"host_time_s": host_of(t), "stream_time_s": t, "frame": int(t * SR),
                         "session": int(t >= 6.0)})
    with open_bench_log(run, "hammer.csv") as hammer:
        for k, t in enumerate(STRIKES):
            hammer.write({"strike": k, "seq": k + 1, "host_time_s": host_of(t), "audio_time_s": t, "pulse_ms": 40,
                          "status": "ok", "session": int(t >= 6.0)})
    readings = [  # (strike, purpose, mass, session)
        (0, "pre-strike", masses[0], 0), (1, "pre-strike", masses[1], 0), (2, "pre-strike", masses[2], 0),
        (2, "refill", 0.05, 0), (3, "pre-strike", 0.90, 0), (3, "resume", 1.00, 1), (4, "final", 1.55, 1)]
    with open_bench_log(run, "balance.csv") as balance:
        for k, purpose, mass, session in readings:
            balance.write({"strike": k, "purpose": purpose, "mass_g": mass, "stable": True, "status": "ok",
                           "session": session, "host_time_s": 0.0})
    return run



SMALL_TOML = """\
[geometry]
outlet_d = 2.5
cylinder_radius_d = 3.0

[grain]
count = 250

[contacts]
kn_N_m = 1400.0
kt_N_m = 1800.0
gamma_n_per_s = 1.13e5
gamma_t_per_s = 5.65e4
timestep_s = 1.2e-5

[protocol]
discharges = {discharges}
settle_tau = 1.0
"""


def check_snapshots_carry_the_weight(run_dir, discharges, grains=250):
    """Every clog snapshot of ``run_dir`` holds all grains once, and its forces balance gravity."""
    files = list_snapshots(run_dir)
    assert [f.name for f in files] == [f"clog_{i:05d}.npz" for i in range(discharges + 1)]
    ratios, residuals = [], []
    for f in files:
        s = read_snapshot(f)
        assert len(s["id"]) == grains and sorted(s["id"]) == list(range(1, grains + 1))
        pairs = {tuple(sorted(p)) for p in s["pair_id"].tolist()}
        assert len(pairs) == len(s["pair_id"])  # each contact once
        mass = (2 * s["radius"]) ** 3
        # A clog is (nearly) static: the walls carry the weight of all grains.
        ratios.append(s["wall_f"][:, 2].sum() / mass.sum())
        # Per grain: contact forces (pair, action = -reaction; walls) + gravity ~ 0 for grains at rest.
        row = {int(i): k for k, i in enumerate(s["id"])}
        force = np.zeros((len(mass), 3))
        force[:, 2] -= mass
        for (i, j), fn, ft in zip(s["pair_id"], s["pair_fn"], s["pair_ft"]):
            force[row[int(i)]] += fn + ft
            force[row[int(j)]] -= fn + ft
        for i, fw in zip(s["wall_id"], s["wall_f"]):
            force[row[int(i)]] += fw
        still = np.linalg.norm(s["v"], axis=1) < 0.02
        residuals.append(np.median(np.linalg.norm(force[still], axis=1)))
        # Nothing falls through the outlet at a clog: a grain below its plane rests in the arch, on the rim.
        below = s["x"][:, 2] < 0
        assert np.all(s["x"][below, 2] > -0.3) and np.all(np.linalg.norm(s["v"][below], axis=1) < 0.02)
    # The start-up clog (snapshot 0) is caught just after the floor opened, the bed still ringing
    # on its rebound (the walls no longer stick): a looser bound there.
    assert 0.85 < ratios[0] < 1.1 and all(0.9 < r < 1.05 for r in ratios[1:]), ratios
    assert min(abs(r - 1) for r in ratios) < 0.02, ratios
    # Net force on a still grain: a fraction of its weight (the bed still rings a little); with the
    # tangential forces of the wrong sign it would be ~1.3 weights.
    assert max(residuals) < 0.25, residuals  # in units of one grain weight


TWIN_GRAIN = {"diameter_mm": 2.0, "density_kg_m3": 2500, "material": "glass"}
# Three arch grains over the outlet (r = 0.9 < a/2) and three beside it; six grains of weight 1.
_OTHERS = [[3.0, 0.0, 3.0], [-3.0, 0.0, 3.0], [0.0, 3.0, 3.0]]


def twin_geometry(h):
    base = {"outlet_d": 3.0, "cylinder_radius_d": 5.0, "cone_half_angle_deg": 30.0}
    if h is None:
        return {**base, "obstacle": "none", "obstacle_diameter_d": None, "obstacle_height_d": None}
    return {**base, "obstacle": "sphere", "obstacle_diameter_d": 2.0, "obstacle_height_d": h}


def build_twin_point(root, h, *, on_obstacle, load, arch_z, masses, analyze=True):
    """A twin-like run: discharges (row 0 the excluded start-up) and clogs 1-4, in ``on_obstacle``
    of which arch grain 1 touches the obstacle; the obstacle pushes up ``load`` × the weight.
    With ``analyze`` its reduced structure is written too (``analysis/``)."""
    run = root / ("ref" if h is None else f"h{h:g}")
    geo = twin_geometry(h)
    meta = new_run_meta("sim", {k: v for k, v in geo.items() if k != "cylinder_radius_d"}, TWIN_GRAIN)
    meta["geometry"]["cylinder_radius_d"] = 5.0
    write_run_json(run, meta)
    rows = [{"index": i, "start_s": float(i), "duration_s": 1.0, "mass_g": m * 1e-5, "grains": float(m),
             "clogged": True, "source": "test", "excluded": i == 0} for i, m in enumerate([1.0] + masses)]
    write_discharges(run, rows)
    for i in range(1, 5):
        x = np.array([[0.9, 0.0, arch_z], [-0.9, 0.0, arch_z + 0.1], [0.0, 0.9, arch_z + 0.05]] + _OTHERS)
        touching = i <= on_obstacle
        wall_id = [1, 4, 5] if touching else [4, 5, 6]
        wall_part = [2, 0, 0] if touching else [0, 0, 0]
        wall_f = np.zeros((3, 3))
        if touching and load:
            wall_f[0, 2] = 6 * load  # the obstacle's push; the cone's rest is irrelevant here
        if geo["obstacle"] == "sphere" and not touching and load:  # the load on a grain beside the arch
            wall_id, wall_part = [4, 5, 6], [2, 0, 0]  # grain 4 is not in the arch
            wall_f[0, 2] = 6 * load
        write_snapshot(snapshot_path(run, i), index=i, time_tau=float(i), geometry=geo, id=np.arange(1, 7), x=x,
                       radius=np.full(6, 0.5), v=np.zeros((6, 3)), pair_id=np.zeros((0, 2), int),
                       pair_fn=np.zeros((0, 3)), pair_ft=np.zeros((0, 3)), wall_id=np.array(wall_id),
                       wall_part=np.array(wall_part), wall_f=wall_f)
    if analyze:
        from hopperlab.analysis.clog_structure import analyze_clog_structure

        analyze_clog_structure(run)
    return run


def start_acquire(config, run, *extra):
    """`hopperlab bench acquire --simulate` on ``config`` into ``run`` as a child process (pipes, text)."""
    # SIGINT back to its default in the child (a test run in the background inherits it ignored)
    return subprocess.Popen([sys.executable, "-m", "hopperlab", "bench", "acquire", "--config", str(config),
                             "--simulate", "--out", str(run), "-q", *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def wait_for(path, text, proc, timeout=60):
    """Poll until ``text`` is in the file ``path`` (``proc`` must stay alive meanwhile)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.002)
    raise AssertionError(f"{text!r} never appeared in {path}")


def listening_sockets(inodes=None):
    """``(address, port, inode)`` of every TCP socket in LISTEN, IPv4 and IPv6, read from /proc.

    ``inodes`` (a set of socket inode strings, as ``/proc/PID/fd`` links name them) keeps only
    those sockets.
    """
    found = []
    for table, family in (("/proc/self/net/tcp", socket.AF_INET), ("/proc/self/net/tcp6", socket.AF_INET6)):
        try:
            with open(table) as fh:
                lines = fh.read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if f[3] != "0A" or (inodes is not None and f[9] not in inodes):  # 0A: LISTEN
                continue
            hexaddr, hexport = f[1].split(":")
            raw = bytes.fromhex(hexaddr)
            # /proc prints the address as host-order 32-bit words
            raw = b"".join(struct.pack("<I", struct.unpack(">I", raw[i:i + 4])[0]) for i in range(0, len(raw), 4))
            found.append((socket.inet_ntop(family, raw), int(hexport, 16), f[9]))
    return found


def descendants(pid):
    """``pid`` and every live process below it (from /proc's parent links)."""
    children = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            # the command name is in parentheses and may hold spaces: the parent is after the last ")"
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(d.name))
    found, todo = [], [pid]
    while todo:
        p = todo.pop()
        found.append(p)
        todo.extend(children.get(p, ()))
    return found


def listening_of(pids):
    """``{(command, address, port)}`` of the TCP sockets in LISTEN held open by the processes ``pids``."""
    holders = {}  # inode -> commands (a listener's fd is often inherited by the children)
    for pid in pids:
        try:
            comm = Path(f"/proc/{pid}/comm").read_text().strip()
            fds = list(Path(f"/proc/{pid}/fd").iterdir())
        except OSError:  # ended meanwhile
            continue
        for fd in fds:
            try:
                link = os.readlink(fd)
            except OSError:
                continue
            if link.startswith("socket:["):
                holders.setdefault(link[8:-1], set()).add(comm)
    return {(comm, address, port) for address, port, inode in listening_sockets(set(holders))
            for comm in holders[inode]}


def listeners_until_exit(proc, pids):
    """Sample ``listening_of(pids())`` every 20 ms until ``proc`` exits (killed if the test fails).

    Returns ``(seen, samples, err)``: the union of what was seen, how many samples, and the
    process's stderr (it must have run with ``stderr=PIPE``, text)."""
    seen, samples = set(), 0
    try:
        while proc.poll() is None:
            seen |= listening_of(pids())
            samples += 1
            time.sleep(0.02)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return seen, samples, err


def loopback_env(shim, env=None):
    """``env`` (default: this process's) for a child that launches services, listening on the loopback only.

    ``shim`` is the ``loopback_bind`` fixture's library, put first in ``LD_PRELOAD``: Hydra's and
    Slurm's listeners bind every interface and have no option against it. ``UCX_NET_DEVICES=lo``
    because launched ranks are left to their launcher (``sim.lmp``), and UCX binds each network
    device's own address, which the shim does not rewrite.
    """
    env = dict(os.environ if env is None else env)
    env["LD_PRELOAD"] = " ".join(p for p in (str(shim), env.get("LD_PRELOAD", "")) if p)
    env["UCX_NET_DEVICES"] = "lo"
    return env


def replay_transcript(path, ser, read_reply, directives):
    """Replay the firmware transcript ``path`` over the open serial port ``ser``; returns the checks made.

    ``> line`` is written to the device, ``< line`` must be what ``read_reply(ser)`` returns next;
    any other directive ``X arg`` calls ``directives["X"](arg, where)``, which returns True when it
    checked something. Blank lines and ``#`` comments are skipped; an unknown directive fails.
    """
    checks = 0
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        where = f"{path.name}:{lineno}"
        if not line or line.startswith("#"):
            continue
        op, arg = line[0], line[2:]
        if op == ">":
            ser.write(arg.encode("ascii") + b"\n")
        elif op == "<":
            assert read_reply(ser) == arg, where
            checks += 1
        elif op in directives:
            checks += bool(directives[op](arg, where))
        else:
            raise AssertionError(f"{where}: unknown directive {line!r}")
    return checks


def load_script(path, name=None):
    """The script at ``path`` (a ``bench/`` or ``data_samples/`` file, not a package module) as a module."""
    spec = importlib.util.spec_from_file_location(name or f"script_{Path(path).stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def write_tiny_sweep(tmp_path, body):
    """``tmp_path/sweep.toml``: ``body`` over the tiny twin (copied beside it); returns its path."""
    tiny = Path(__file__).resolve().parent.parent / "data_samples" / "twin" / "tiny.toml"
    (tmp_path / "tiny.toml").write_text(tiny.read_text())
    path = tmp_path / "sweep.toml"
    path.write_text('base = "tiny.toml"\n' + body)
    return path
