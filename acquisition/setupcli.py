"""From the demo to a first bench day: ``hopperlab bench init DIR``, ``bench devices`` and ``bench check --config bench.toml``.

``bench devices`` lists what ``bench init`` finds (serial ports, each probed, audio inputs,
cameras) and writes nothing.

``bench init`` lists the serial ports and audio inputs of this computer, asks every port
(with the project's own drivers, read-only commands only: nothing moves, nothing fires)
whether it is a hopperlab hammer (``PING`` -> ``PONG hopperlab-hammer 1``), a balance
(MT-SICS, A&D or Ohaus: an immediate weight read with that maker's serial settings), a
hopperlab stage board or a Zaber stage, and writes into DIR a commented ``bench.toml`` and
``rig.toml`` (the shipped samples, ``data_samples/bench.toml`` and
``data_samples/rig/rig.toml``, with this computer's ports and devices filled in) plus
``CHECKLIST.md``, what to verify before the first run.

``check`` exercises each device of a ``bench.toml`` once, through the same driver calls as
``hopperlab bench acquire``: one PING of the hammer (``--fire``: one pulse too), one stable balance
reading, two seconds of audio with their level, and says in plain words what works and what
to look at. Exit 0 when every device answered, 1 when one did not.
"""

import contextlib
import glob
import logging
import math
import os
import re
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["register", "list_serial_ports", "list_audio_inputs", "probe_port", "find_devices", "format_devices",
           "init_bench", "check_bench",
           "CheckResult", "audio_level_dbfs", "CLIPPING_DBFS", "SILENT_DBFS"]

CLIPPING_DBFS = -1.0  # a peak above this: the input gain is too high (the strike transient clips)
SILENT_DBFS = -60.0  # an RMS below this: no live microphone (a muted or unplugged input)


# -- what this computer has ---------------------------------------------------------------
def list_serial_ports():
    """The serial ports the OS lists: [{"port", "description", "by_id"}].

    ``by_id`` is the ``/dev/serial/by-id/...`` link of the port when there is one: a name that
    survives replugging (``/dev/ttyACM0`` may become ``/dev/ttyACM1``).
    """
    from serial.tools import list_ports

    links = {}
    for link in glob.glob("/dev/serial/by-id/*"):
        links[os.path.realpath(link)] = link
    return [{"port": p.device, "description": p.description or "", "by_id": links.get(os.path.realpath(p.device))}
            for p in sorted(list_ports.comports(), key=lambda p: p.device)]


def list_audio_inputs():
    """The audio inputs PortAudio sees: ([{"index", "name", "channels", "samplerate", "default"}], problem).

    ``problem`` is None, or one line saying why none could be listed (no PortAudio, no sounddevice).
    """
    try:
        import sounddevice
    except (ImportError, OSError) as exc:
        return [], f"sounddevice/PortAudio unavailable ({exc}); install libportaudio2 and the 'mic' extra"
    try:
        devices = sounddevice.query_devices()
        default_in = sounddevice.default.device[0]
    except Exception as exc:  # PortAudioError
        return [], f"PortAudio cannot list devices ({exc})"
    return [{"index": i, "name": d["name"], "channels": int(d["max_input_channels"]),
             "samplerate": float(d["default_samplerate"]), "default": i == default_in}
            for i, d in enumerate(devices) if d["max_input_channels"] > 0], None


def list_cameras():
    """Video capture nodes (``/dev/video*``), sorted by index."""
    return sorted(glob.glob("/dev/video[0-9]*"), key=lambda p: int(re.sub(r"\D", "", p) or 0))


@contextlib.contextmanager
def _quiet_drivers():
    """Probing a port with the wrong driver makes that driver log its surprise: keep it off the screen."""
    logger = logging.getLogger("hopperlab.acquisition")
    old = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(old)


def probe_port(port, *, timeout_s=0.5, ready_timeout_s=2.5):
    """Which device answers on ``port``: {"port", "kind", "protocol", "detail"}.

    ``kind`` is "hammer", "balance", "stage" (the hopperlab stage board), "zaber" or None.
    Every probe is one of the project's drivers opening the port and sending a query
    (balance: one immediate weight read per protocol, with that maker's serial settings;
    boards: the READY/PING handshake; Zaber: ``get limit.max``); nothing is moved or fired.

    Parameters
    ----------
    timeout_s : float
        Seconds to wait for one reply.
    ready_timeout_s : float
        Seconds to wait for an Arduino's READY banner after opening resets it (an Uno's
        bootloader takes about 1.6 s).
    """
    from hopperlab.acquisition.balance import PROTOCOLS, Balance
    from hopperlab.acquisition.hammer import Hammer
    from hopperlab.acquisition.stage import ArduinoStage
    from hopperlab.acquisition.zaber import ZaberStage
    from hopperlab.errors import DeviceError

    found = {"port": str(port), "kind": None, "protocol": None, "detail": "no hopperlab device answered"}
    with _quiet_drivers():
        for i, name in enumerate(PROTOCOLS):
            if i:  # a late reply to the last query must land (and be discarded) before the next protocol asks
                time.sleep(min(timeout_s, 0.2))
            try:
                with Balance(port, protocol=name, timeout=2 * timeout_s, reply_timeout=timeout_s, probe=False,
                             reconnect_timeout=0.0) as bal:
                    reading = bal.read_immediate()
            except DeviceError:
                continue
            return {**found, "kind": "balance", "protocol": name,
                    "detail": f"{name} balance: {reading.mass_g:g} g ({'stable' if reading.stable else 'unstable'})"}
        for kind, driver in (("hammer", Hammer), ("stage", ArduinoStage)):
            try:
                with driver(port, ready_timeout=ready_timeout_s, timeout=timeout_s, reconnect_timeout=0.0) as dev:
                    banner = dev.ping() if kind == "hammer" else driver.banner
            except DeviceError:
                continue
            return {**found, "kind": kind, "detail": f"hopperlab board: PONG {banner}"}
        try:
            with ZaberStage(port, microstep_um=1.0, timeout=max(timeout_s, 0.5), reconnect_timeout=0.0) as z:
                travel = int(round(z.travel_um))
        except DeviceError:
            pass
        else:
            return {**found, "kind": "zaber", "detail": f"Zaber stage: travel {travel} microsteps (limit.max)"}
    return found


# -- bench init ------------------------------------------------------------------------------
def _set_key(text, section, key, value, note=None, *, commented=False):
    """``text`` (TOML) with ``key = value`` in ``[section]`` (replaced, or added under the header).

    ``value`` is a TOML literal; ``note`` becomes the line's comment; ``commented`` writes the
    line commented out (a key the user must fill in).
    """
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if re.match(rf"\[{re.escape(section)}\]", ln))
    end = next((i for i in range(start + 1, len(lines)) if re.match(r"\[", lines[i])), len(lines))
    new = f"{'# ' if commented else ''}{key} = {value}"
    for i in range(start + 1, end):
        m = re.match(rf"(#\s*)?{re.escape(key)}\s*=\s*\S.*?(\s+#.*)?$", lines[i])
        if m:
            comment = f"# {note}" if note else (m.group(2) or "").strip()
            lines[i] = f"{new:<27} {comment}".rstrip() if comment else new
            return "\n".join(lines) + "\n"
    lines.insert(start + 1, f"{new:<27} # {note}" if note else new)
    return "\n".join(lines) + "\n"


def _toml_str(value):
    return '"' + str(value).replace("\\", "\\\\").replace('"', '\\"') + '"'


def _stable_name(port, ports):
    """The by-id link of ``port`` when the OS listing gives one, else ``port``."""
    for p in ports:
        if p["port"] == port and p["by_id"]:
            return p["by_id"]
    return port


def _bench_toml(found, ports, audio):
    from hopperlab.demo import DATA_SAMPLES

    text = (DATA_SAMPLES / "bench.toml").read_text()
    hammer = next((f for f in found if f["kind"] == "hammer"), None)
    balance = next((f for f in found if f["kind"] == "balance"), None)
    if hammer:
        text = _set_key(text, "hammer", "port", _toml_str(_stable_name(hammer["port"], ports)),
                        "found by bench init (PONG hopperlab-hammer 1)")
    else:
        text = _set_key(text, "hammer", "port", '"/dev/ttyACM0"',
                        "NOT FOUND by bench init: plug the hammer board in, set its port", commented=True)
    if balance:
        text = _set_key(text, "balance", "port", _toml_str(_stable_name(balance["port"], ports)),
                        f"found by bench init ({balance['detail']})")
        text = _set_key(text, "balance", "protocol", _toml_str(balance["protocol"]),
                        "mt-sics | and | ohaus (serial settings default to the maker's)")
    else:
        text = _set_key(text, "balance", "port", '"/dev/ttyUSB0"',
                        "NOT FOUND by bench init: check the cable, the balance's RS-232 settings, set its port",
                        commented=True)
    default = next((a for a in audio if a["default"]), audio[0] if audio else None)
    if default:
        text = _set_key(text, "microphone", "device", _toml_str(default["name"]),
                        f"input {default['index']}, {default['channels']} ch (bench init lists the others)")
    else:
        text = _set_key(text, "microphone", "device", '""', 'no audio input found: the system default is used; '
                        '"none" runs balance-only, "virtual" tests hammer and balance with a synthetic sound')
    head = [f"# Written by `hopperlab bench init` on {time.strftime('%Y-%m-%d %H:%M')} from data_samples/bench.toml,",
            "# with the devices it found. Set [geometry] and [grain] to your hopper, then:",
            "# hopperlab bench check --config bench.toml",
            ""]
    return "\n".join(head) + text


def _rig_toml(found, ports, cameras):
    from hopperlab.demo import DATA_SAMPLES

    text = (DATA_SAMPLES / "rig" / "rig.toml").read_text()
    stage = next((f for f in found if f["kind"] in ("stage", "zaber")), None)
    if stage is None:
        text = _set_key(text, "stage", "port", '"/dev/ttyACM1"',
                        "NOT FOUND by bench init: plug the stage in, set its port (and kind)", commented=True)
    else:
        text = _set_key(text, "stage", "kind", _toml_str("zaber" if stage["kind"] == "zaber" else "arduino"),
                        "found by bench init: " + stage["detail"])
        text = _set_key(text, "stage", "port", _toml_str(_stable_name(stage["port"], ports)))
        if stage["kind"] == "zaber":
            text = _set_key(text, "stage", "microstep_um", "0.1905",
                            "REQUIRED: your stage's microstep from its datasheet (X-LHM 0.1905, X-LSM 0.047625)",
                            commented=True)
    if cameras:
        index = int(re.sub(r"\D", "", cameras[0]))
        text = _set_key(text, "camera", "source", str(index), f"{cameras[0]} (found by bench init)")
    head = ["# Written by `hopperlab bench init` from data_samples/rig/rig.toml, with the devices found.",
            "# Calibrate your camera into calibration.json beside this file (--simulate uses the virtual one's).",
            ""]
    return "\n".join(head) + text


_CHECKLIST = """\
# Before the first bench run

Written by `hopperlab bench init` next to bench.toml and rig.toml. Tick each line.

- [ ] **bench.toml [geometry] and [grain]** describe this hopper: outlet_d, obstacle, obstacle_diameter_d,
      obstacle_height_d (in grain diameters); the grain's diameter_mm, material.
- [ ] **Every device answers**: `hopperlab bench check --config bench.toml` says OK for the hammer,
      the balance and the microphone. Ports that bench init did not find are commented out:
      set them (a /dev/serial/by-id/... name stays the same after a replug).
- [ ] **Hammer fires**: `hopperlab bench check --config bench.toml --fire` gives one audible strike;
      the hopper wall is hit squarely and the coil stays cool.
- [ ] **Balance stable**: with the empty pan under the outlet, check reports a *stable* reading
      (level the balance, shield it from draughts, keep the hammer's vibration off its table).
- [ ] **Microphone level**: run check while tapping the hopper: the peak stays below -1 dBFS
      (no clipping) and the quiet room's RMS is well above -60 dBFS (a live input).
- [ ] **A short dry run**: set [run] strikes = 3, `hopperlab bench acquire --config bench.toml --out dry-run`,
      then `hopperlab bench analyze dry-run` gives 3 discharges. Set strikes back for the real run.
- [ ] **Imaging rig** (if used): rig.toml's stage and camera; calibrate the camera (calibration.json).
"""


@dataclass
class InitResult:
    """What :func:`find_devices` found (and :func:`init_bench` wrote)."""

    ports: list
    audio: list
    audio_problem: str
    cameras: list
    found: list
    written: list = field(default_factory=list)


def _check_named_port(port):
    """A ``--port`` the user named must be a device node: a missing path is an unplugged device or a
    typo, a file or a directory was never a port (probing either would only report silence)."""
    import stat

    from hopperlab.errors import InputError

    try:
        mode = os.stat(port).st_mode
    except FileNotFoundError:
        raise InputError(f"--port {port}: no such port (unplugged, or a typo? `hopperlab bench devices` "
                         "lists what is plugged in)") from None
    except OSError as exc:
        raise InputError(f"--port {port}: cannot be read ({exc.strerror})") from None
    if not stat.S_ISCHR(mode):
        what = "a directory" if stat.S_ISDIR(mode) else "a regular file" if stat.S_ISREG(mode) else "not a device"
        raise InputError(f"--port {port}: {what}, not a serial port (a port is a device such as /dev/ttyUSB0)")


def find_devices(*, extra_ports=(), scan=True, echo=None, timeout_s=0.5, ready_timeout_s=2.5):
    """This computer's serial ports (each probed read-only: what answers, :func:`probe_port`), audio
    inputs and cameras -> :class:`InitResult` (nothing written). Parameters as :func:`init_bench`."""
    for p in extra_ports:
        _check_named_port(p)
    ports = list_serial_ports() if scan else []
    todo = [p["port"] for p in ports] + [str(p) for p in extra_ports if str(p) not in {q["port"] for q in ports}]
    found = []
    for port in todo:
        if echo:
            echo(f"probing {port}")
        found.append(probe_port(port, timeout_s=timeout_s, ready_timeout_s=ready_timeout_s))
    audio, audio_problem = list_audio_inputs()
    listed = ports + [{"port": p, "description": "", "by_id": None} for p in todo[len(ports):]]
    return InitResult(listed, audio, audio_problem, list_cameras(), found)


def init_bench(directory, *, extra_ports=(), scan=True, force=False, echo=None, timeout_s=0.5, ready_timeout_s=2.5):
    """Probe this computer's devices and write ``bench.toml``, ``rig.toml`` and ``CHECKLIST.md`` into ``directory``.

    Parameters
    ----------
    directory : path-like
        Created if missing.
    extra_ports : list of str
        Ports to probe besides (or, with ``scan=False``, instead of) the ones the OS lists,
        e.g. a ``/dev/serial/by-id/...`` link or a virtual device.
    scan : bool
        Probe the ports the OS lists.
    force : bool
        Overwrite existing files (otherwise an existing one is an error, nothing written).
    echo : callable(str), optional
        Progress messages (one per port probed).

    Raises
    ------
    InputError
        A file would be overwritten without ``force``.
    """
    from hopperlab.errors import InputError
    from hopperlab.fileio import atomic_write, check_output_dir

    directory = Path(directory)
    names = ("bench.toml", "rig.toml", "CHECKLIST.md")
    check_output_dir(directory, force=True)  # a file, or an unwritable place: refused before any probing
    if not force:
        exists = [n for n in names if (directory / n).exists()]
        if exists:
            raise InputError(f"{directory}: {', '.join(exists)} exist(s) already; use --force to overwrite")
    result = find_devices(extra_ports=extra_ports, scan=scan, echo=echo, timeout_s=timeout_s,
                          ready_timeout_s=ready_timeout_s)
    directory.mkdir(parents=True, exist_ok=True)
    files = {"bench.toml": _bench_toml(result.found, result.ports, result.audio),
             "rig.toml": _rig_toml(result.found, result.ports, result.cameras), "CHECKLIST.md": _CHECKLIST}
    for name, text in files.items():
        atomic_write(directory / name, text)
        result.written.append(directory / name)
    return result


def format_devices(result):
    """The devices of :func:`find_devices` in plain words, one per line (no trailing newline)."""
    out = ["Serial ports:"]
    by_port = {f["port"]: f for f in result.found}
    for p in result.ports:
        f = by_port.get(p["port"], {})
        what = f.get("detail") if f.get("kind") else "no hopperlab device answered"
        desc = f" ({p['description']})" if p["description"] and p["description"] != "n/a" else ""
        out.append(f"  {p['port']}{desc}: {what}")
    if not result.ports:
        out.append("  none found (plug the devices in, or name a port with --port)")
    out.append("Audio inputs:")
    for a in result.audio:
        out.append(f"  [{a['index']}] {a['name']}: {a['channels']} ch, {a['samplerate']:g} Hz"
                   + (" (default)" if a["default"] else ""))
    if not result.audio:
        out.append(f"  none found{': ' + result.audio_problem if result.audio_problem else ''}")
    out.append(f"Cameras: {', '.join(result.cameras) if result.cameras else 'none found'}")
    return "\n".join(out)


def format_init(result):
    """The plain-words account of :func:`init_bench` for the terminal."""
    out = [format_devices(result)]
    kinds = {f["kind"] for f in result.found}
    missing = [k for k in ("hammer", "balance") if k not in kinds]
    out.append("Wrote " + ", ".join(str(p) for p in result.written))
    if missing:
        out.append(f"Not found: {' and '.join(missing)} (commented out in bench.toml: set the port by hand).")
    bench = next(p for p in result.written if p.name == "bench.toml")
    out.append(f"Next: read {bench.parent / 'CHECKLIST.md'}, then run: hopperlab bench check --config {bench}")
    return "\n".join(out) + "\n"


# -- check -------------------------------------------------------------------------------------
@dataclass
class CheckResult:
    """One device's check: ``ok``, where it is, and what was seen in plain words; ``values`` for programs."""

    device: str
    where: str
    ok: bool
    text: str
    values: dict = field(default_factory=dict)


def audio_level_dbfs(samples):
    """(RMS, peak) of ``samples`` (float, full scale 1.0) in dBFS; -inf for digital silence.

    A full-scale sine has an RMS of -3.01 dBFS and a peak of 0 dBFS.
    """
    import numpy as np

    x = np.asarray(samples, dtype=np.float64)
    if x.size == 0:
        return -math.inf, -math.inf
    rms = float(np.sqrt(np.mean(x * x)))
    peak = float(np.max(np.abs(x)))
    return (20 * math.log10(rms) if rms > 0 else -math.inf), (20 * math.log10(peak) if peak > 0 else -math.inf)


def _open_device(device, port, opener, hint):
    """(driver, None) when ``opener()`` opened the device, else (None, the failed :class:`CheckResult`)."""
    from hopperlab.errors import DeviceError

    if not port:
        return None, CheckResult(device, "not configured", False,
                                 f"no [{device}] port in the config: set it (hopperlab bench init finds it)")
    try:
        return opener(), None
    except DeviceError as exc:
        return None, CheckResult(device, port, False, f"{exc}. {hint}")


def _check_hammer(config, devices, fire):
    from hopperlab.errors import DeviceError

    c = config.hammer
    hammer, failed = _open_device("hammer", c["port"], devices.open_hammer, "Is the board plugged in and flashed "
                                  "with acquisition/firmware/hammer (PING must answer PONG hopperlab-hammer 1)?")
    if failed:
        return failed
    try:
        t0 = time.monotonic()
        banner = hammer.ping()
        ping_ms = (time.monotonic() - t0) * 1000
        st = hammer.status()
        text = (f"answered PING in {ping_ms:.0f} ms (PONG {banner}); {st.fires} pulse(s) since power-up, "
                f"pulses up to {st.pulse_max_ms} ms, at least {st.min_gap_ms} ms apart")
        values = {"ping_ms": ping_ms, "banner": banner}
        if fire:
            pulse = config.run["pulse_ms"]
            strike = hammer.fire(pulse)
            text += f"; fired one {pulse} ms pulse (board pulse #{strike.seq}): did you hear the strike?"
            values["fired_seq"] = strike.seq
        return CheckResult("hammer", c["port"], True, text, values)
    except DeviceError as exc:
        return CheckResult("hammer", c["port"], False, str(exc))
    finally:
        hammer.close()


def _check_balance(config, devices, timeout_s):
    from hopperlab.acquisition.balance import BalanceTimeout
    from hopperlab.errors import DeviceError

    c = config.balance
    bal, failed = _open_device("balance", c["port"], devices.open_balance,
                               "Is the cable in and the balance switched on?")
    if failed:
        return failed
    try:
        t0 = time.monotonic()
        reading = bal.read_stable(timeout_s)
        return CheckResult("balance", c["port"], True,
                           f"stable reading {reading.mass_g:g} g after {time.monotonic() - t0:.1f} s "
                           f"({c['protocol']}: {reading.raw.strip()!r})",
                           {"mass_g": reading.mass_g, "stable": True})
    except BalanceTimeout as exc:
        last = f"; last reading {exc.last.mass_g:g} g, unstable" if exc.last is not None else ""
        hint = (" The balance never settled: level it, shield it from draughts and vibration." if exc.last
                else f" It does not answer: check the port, and that the balance speaks {c['protocol']} with the "
                     "serial settings of bench.toml (baudrate, parity) and its interface switched on.")
        return CheckResult("balance", c["port"], False, f"no stable reading within {timeout_s:g} s{last}.{hint}")
    except DeviceError as exc:
        return CheckResult("balance", c["port"], False, f"{exc}. Is [balance] protocol right for this balance?")
    finally:
        bal.close()


def _check_microphone(config, seconds, device):
    import numpy as np
    import soundfile

    from hopperlab.acquisition.microphone import Microphone
    from hopperlab.errors import DeviceError
    from hopperlab.rundir.benchlogs import segment_paths

    from hopperlab.rundir.meta import NO_MICROPHONE, VIRTUAL_MICROPHONE

    c = config.microphone
    if device == NO_MICROPHONE:
        return CheckResult("microphone", "none", True, '[microphone] device = "none": a balance-only run, no audio '
                           "(bench analyze measures masses only)")
    if device == VIRTUAL_MICROPHONE:  # recorded like a sound card, to check the whole path
        from hopperlab.acquisition.virtual_audio import VirtualAudio

        from dataclasses import replace

        result = _check_microphone(config, seconds, VirtualAudio.from_config(config, latency_s=0.0).microphone)
        return replace(result, where="virtual", text='[microphone] device = "virtual": the virtual hopper\'s '
                       f"synthetic sound, not a measurement (for testing the hammer and balance); {result.text}")
    where = "virtual microphone" if hasattr(device, "open_stream") else (
        f"device {device!r}" if device not in (None, "") else "default input")
    with tempfile.TemporaryDirectory(prefix="hopperlab-check-") as tmp:
        try:
            mic = Microphone(device, c["samplerate"], c["channels"], c["blocksize"], out_dir=tmp).start()
        except DeviceError as exc:
            return CheckResult("microphone", where, False, f"{exc}. Is the microphone plugged in, and is "
                               "[microphone] device one of the inputs `hopperlab bench init` lists?")
        try:
            time.sleep(seconds)
        finally:
            try:
                mic.stop()
            except DeviceError as exc:
                return CheckResult("microphone", where, False, str(exc))
        chunks = [soundfile.read(str(p), dtype="float32", always_2d=True)[0] for p in segment_paths(tmp)]
    audio = np.concatenate(chunks) if chunks else np.zeros((0, c["channels"]), np.float32)
    got_s = len(audio) / c["samplerate"]
    rms, peak = audio_level_dbfs(audio)
    values = {"seconds": got_s, "rms_dbfs": rms, "peak_dbfs": peak, "overflows": mic.overflows}
    level = f"level {rms:.1f} dBFS RMS, peak {peak:.1f} dBFS"
    if got_s < 0.5 * seconds:
        return CheckResult("microphone", where, False, f"only {got_s:.1f} s of audio in {seconds:g} s: the stream "
                           "stalls (another program holding the input?)", values)
    if peak >= CLIPPING_DBFS:
        return CheckResult("microphone", where, False, f"{got_s:.1f} s at {c['samplerate']} Hz, {level}: it clips; "
                           "lower the input gain until a strike peaks below -1 dBFS", values)
    if rms < SILENT_DBFS:
        return CheckResult("microphone", where, False, f"{got_s:.1f} s at {c['samplerate']} Hz, {level}: nearly "
                           "silent; is the microphone connected, powered (phantom power?) and the gain up?", values)
    note = f"; {mic.overflows} input overflow(s): frames were lost" if mic.overflows else ""
    return CheckResult("microphone", where, not mic.overflows,
                       f"{got_s:.1f} s at {c['samplerate']} Hz, {level}{note}", values)


def check_bench(config, *, seconds=2.0, fire=False, microphone=None, balance_timeout_s=None, devices=None):
    """Exercise each device of a bench config once; returns a list of :class:`CheckResult`.

    Parameters
    ----------
    config : BenchConfig or path-like
    seconds : float
        Seconds of audio recorded.
    fire : bool
        Also fire one hammer pulse of ``[run] pulse_ms``.
    microphone : optional
        The audio input, instead of ``[microphone] device`` (a device name or index, or a
        :class:`~hopperlab.acquisition.virtual.microphone.VirtualMicrophone`).
    balance_timeout_s : float, optional
        How long to wait for a stable reading (default: ``[balance] stable_timeout_s``, at least 5 s).
    devices : BenchDevices, optional
        How the devices are opened (default: as ``hopperlab bench acquire`` opens them).
    """
    from hopperlab.acquisition.config import load_bench_config
    from hopperlab.acquisition.bench_devices import BenchDevices

    if not hasattr(config, "hammer"):
        config = load_bench_config(config)
    devices = devices or BenchDevices(config)
    timeout = balance_timeout_s if balance_timeout_s is not None else max(5.0, config.balance["stable_timeout_s"])
    return [_check_hammer(config, devices, fire), _check_balance(config, devices, timeout),
            _check_microphone(config, seconds, microphone if microphone is not None else config.microphone["device"])]


def format_check(results):
    """The check's report: one line per device, then a verdict."""
    out = [f"{r.device:<11} {'OK' if r.ok else 'PROBLEM':<8} {r.where}: {r.text}" for r in results]
    bad = [r.device for r in results if not r.ok]
    out.append(f"{len(bad)} device(s) need attention: {', '.join(bad)}" if bad else
               "every device answered: ready for hopperlab bench acquire --config ... --out RUN")
    return "\n".join(out) + "\n"


# -- command line -----------------------------------------------------------------------------------
def _init_main(args):
    result = init_bench(args.dir, extra_ports=args.port, scan=not args.no_scan, force=args.force,
                        echo=lambda m: print(f"bench init: {m}", file=sys.stderr, flush=True))
    sys.stdout.write(format_init(result))
    return 0


def _devices_main(args):
    result = find_devices(extra_ports=args.port, scan=not args.no_scan,
                          echo=lambda m: print(f"bench devices: {m}", file=sys.stderr, flush=True))
    sys.stdout.write(format_devices(result) + "\n"
                     "Name them in bench.toml: [hammer] port, [balance] port and protocol, [microphone] device "
                     '(a name or [index] above; "none": a balance-only run; "virtual": a synthetic sound, to test the '
                     'hammer and balance without a microphone).\n')
    return 0


def _check_main(args):
    from hopperlab.errors import InputError

    if not args.seconds > 0:
        raise InputError(f"--seconds must be > 0, got {args.seconds}")
    results = check_bench(args.config, seconds=args.seconds, fire=args.fire)
    sys.stdout.write(format_check(results))
    return 0 if all(r.ok for r in results) else 1


def register(bench):
    """Add ``init`` and ``check`` to the ``hopperlab bench`` group; returns their two parsers."""
    p = bench.add_parser(
        "init", help="find this computer's bench devices; write a commented bench.toml, rig.toml, checklist",
        description="List the serial ports and audio inputs, probe each port (read-only) for a hopperlab hammer, "
                    "an MT-SICS/A&D/Ohaus balance, a hopperlab or Zaber stage, and write DIR/bench.toml, "
                    "DIR/rig.toml (the shipped samples with the devices found) and DIR/CHECKLIST.md.")
    p.add_argument("dir", metavar="DIR", help="where to write the files (created if missing)")
    p.add_argument("--port", action="append", default=[], metavar="PATH",
                   help="also probe this port (repeatable), e.g. a /dev/serial/by-id/... link")
    p.add_argument("--no-scan", action="store_true", help="probe only the --port paths, not the ports the OS lists")
    p.add_argument("--force", action="store_true", help="overwrite files already in DIR")
    p.set_defaults(func=_init_main)

    d = bench.add_parser(
        "devices", help="list the serial ports (each asked, read-only, what it is) and the audio inputs",
        description="List this computer's serial ports, asking each (read-only commands: nothing moves, nothing "
                    "fires) whether a hopperlab hammer, an MT-SICS/A&D/Ohaus balance or a stage answers, and its "
                    "audio inputs and cameras; writes nothing.")
    d.add_argument("--port", action="append", default=[], metavar="PATH",
                   help="also probe this port (repeatable), e.g. a /dev/serial/by-id/... link")
    d.add_argument("--no-scan", action="store_true", help="probe only the --port paths, not the ports the OS lists")
    d.set_defaults(func=_devices_main)

    c = bench.add_parser(
        "check", help="exercise each bench device once (PING, a stable reading, 2 s of audio) and say what works",
        description="Open the hammer, the balance and the microphone of a bench.toml as 'bench acquire' does: "
                    "one PING, one stable balance reading, a few seconds of audio with their level. Exit 0 when "
                    "every device answered, 1 when one needs attention.")
    c.add_argument("--config", required=True, metavar="BENCH.toml", help="bench configuration")
    c.add_argument("--seconds", type=float, default=2.0, help="seconds of audio to record (default 2)")
    c.add_argument("--fire", action="store_true", help="also fire the hammer once ([run] pulse_ms)")
    c.set_defaults(func=_check_main)
    return p, c
