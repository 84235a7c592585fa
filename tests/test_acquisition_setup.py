"""``hopperlab bench init`` and ``hopperlab bench check`` against virtual devices on real pseudo-terminals."""

import math
import re

import numpy as np
import pytest

from hopperlab.acquisition.config import load_bench_config, parse_config
from hopperlab.acquisition.rigconfig import load_rig_config
from hopperlab.acquisition.setupcli import audio_level_dbfs, check_bench, init_bench
from hopperlab.acquisition.virtual.balance import VirtualBalance
from hopperlab.acquisition.virtual.hammer import VirtualHammer
from hopperlab.acquisition.virtual.microphone import VirtualMicrophone
from hopperlab.acquisition.virtual.ptydevice import PtyDevice
from hopperlab.acquisition.virtual.stage import VirtualStage
from hopperlab.acquisition.virtual.zaber import VirtualZaber
from hopperlab.errors import ConfigError

SR, BLOCK = 8000, 256
FAST = {"timeout_s": 0.2, "ready_timeout_s": 0.4}  # virtual boards boot in 0.05 s


def _sine(amplitude, freq_hz=440.0):
    def source(frame0, n):
        t = (frame0 + np.arange(n)) / SR
        return (amplitude * np.sin(2 * np.pi * freq_hz * t)).astype(np.float32)[:, None]
    return source


def _config(hammer_port, balance_port, protocol="mt-sics"):
    return parse_config({"run": {"strikes": 3, "pulse_ms": 20},
                         "hammer": {"port": hammer_port},
                         "balance": {"port": balance_port, "protocol": protocol, "stable_timeout_s": 0.5,
                                     "read_lead_s": 1.0},
                         "microphone": {"samplerate": SR, "blocksize": BLOCK},
                         "geometry": {"outlet_d": 3.2, "obstacle": "none"}}, "bench.toml")


def test_audio_level_of_known_signals():
    t = np.arange(8000) / 8000
    rms, peak = audio_level_dbfs(np.sin(2 * np.pi * 50 * t))  # full-scale sine: RMS 1/sqrt(2)
    assert rms == pytest.approx(20 * math.log10(1 / math.sqrt(2)), abs=1e-3) and peak == pytest.approx(0, abs=1e-3)
    assert audio_level_dbfs(np.full(100, 0.01)) == pytest.approx((-40.0, -40.0))
    assert audio_level_dbfs(np.zeros(10)) == (-math.inf, -math.inf)


def test_init_bench_finds_each_virtual_device_and_writes_configs_that_load(tmp_path):
    with VirtualHammer() as hammer, VirtualBalance("and", lambda: (123.45, True)) as balance, \
            VirtualStage() as stage, PtyDevice("silent").start() as silent:
        result = init_bench(tmp_path / "bench", extra_ports=[silent.port, balance.port, hammer.port, stage.port],
                            scan=False, **FAST)
        ports = {"silent": silent.port, "balance": balance.port, "hammer": hammer.port, "stage": stage.port}
    kinds = {f["port"]: (f["kind"], f["protocol"]) for f in result.found}
    assert kinds == {ports["silent"]: (None, None), ports["balance"]: ("balance", "and"),
                     ports["hammer"]: ("hammer", None), ports["stage"]: ("stage", None)}
    assert hammer.fires == 0 and stage.steps_issued == 0  # probing fires nothing and moves nothing
    bench = load_bench_config(tmp_path / "bench" / "bench.toml")
    assert bench.hammer["port"] == ports["hammer"]
    assert (bench.balance["port"], bench.balance["protocol"]) == (ports["balance"], "and")
    rig = load_rig_config(tmp_path / "bench" / "rig.toml")
    assert (rig.stage["kind"], rig.stage["port"]) == ("arduino", ports["stage"])
    text = (tmp_path / "bench" / "bench.toml").read_text()
    assert "found by bench init (PONG hopperlab-hammer 1)" in text and "and balance: 123.45 g (stable)" in text
    checklist = (tmp_path / "bench" / "CHECKLIST.md").read_text()
    for item in ("Hammer fires", "Balance stable", "Microphone level", "hopperlab bench check --config bench.toml"):
        assert item in checklist


def test_init_bench_finds_a_zaber_stage_and_asks_for_its_microstep(tmp_path):
    with VirtualZaber(limit_max=123456) as zaber:
        result = init_bench(tmp_path, extra_ports=[zaber.port], scan=False, **FAST)
        port = zaber.port
    assert [(f["kind"], f["detail"]) for f in result.found] == [("zaber", "Zaber stage: travel 123456 microsteps "
                                                                          "(limit.max)")]
    text = (tmp_path / "rig.toml").read_text()
    assert f'port = "{port}"' in text and re.search(r'^kind = "zaber"', text, flags=re.M)
    with pytest.raises(ConfigError, match="microstep_um"):  # a Zaber's microstep is on its datasheet, not guessed
        load_rig_config(tmp_path / "rig.toml")
    bench = load_bench_config(tmp_path / "bench.toml")  # no hammer, no balance: ports left to the user
    assert bench.hammer["port"] is None and bench.balance["port"] is None
    assert '# port = "/dev/ttyACM0"' in (tmp_path / "bench.toml").read_text()


def test_check_exercises_each_device_once():
    with VirtualHammer() as hammer, VirtualBalance("mt-sics", lambda: (250.0, True)) as balance:
        mic = VirtualMicrophone(_sine(0.1), SR, 1, BLOCK)
        results = check_bench(_config(hammer.port, balance.port), seconds=1.0, fire=True, microphone=mic)
        fired = hammer.fires
    by = {r.device: r for r in results}
    assert [r.device for r in results] == ["hammer", "balance", "microphone"]
    assert all(r.ok for r in results), [r.text for r in results]
    assert by["hammer"].values["banner"] == "hopperlab-hammer 1" and fired == 1 == by["hammer"].values["fired_seq"]
    assert by["balance"].values["mass_g"] == 250.0 and "stable reading 250 g" in by["balance"].text
    # a sine of amplitude 0.1: RMS 0.1/sqrt(2) = -23.0 dBFS, peak -20.0 dBFS
    assert by["microphone"].values["rms_dbfs"] == pytest.approx(20 * math.log10(0.1 / math.sqrt(2)), abs=0.05)
    assert by["microphone"].values["peak_dbfs"] == pytest.approx(-20.0, abs=0.05)
    assert by["microphone"].values["seconds"] >= 0.9
    assert "-23.0 dBFS RMS, peak -20.0 dBFS" in by["microphone"].text


@pytest.mark.parametrize("amplitude, words", [(0.0, "nearly silent"), (1.2, "it clips")])
def test_check_says_what_is_wrong(amplitude, words):
    with VirtualHammer() as hammer, VirtualBalance("mt-sics", lambda: (80.0, False)) as balance:
        hammer_port = hammer.port + "-unplugged"  # a port that is not there
        mic = VirtualMicrophone(_sine(amplitude), SR, 1, BLOCK)
        results = check_bench(_config(hammer_port, balance.port), seconds=0.5, microphone=mic,
                              balance_timeout_s=0.5)
    by = {r.device: r for r in results}
    assert not any(r.ok for r in results)
    assert "cannot open" in by["hammer"].text and "flashed" in by["hammer"].text
    assert "no stable reading within 0.5 s; last reading 80 g, unstable" in by["balance"].text
    assert "never settled" in by["balance"].text
    assert words in by["microphone"].text


def test_cli_init_bench_then_check(hopperlab, tmp_path):
    with VirtualHammer() as hammer, VirtualBalance("ohaus", lambda: (12.5, True)) as balance:
        rc, out, err = hopperlab("bench", "init", tmp_path, "--no-scan", "--port", hammer.port, "--port", balance.port)
        assert rc == 0, err
        assert f"{hammer.port}: hopperlab board: PONG hopperlab-hammer 1" in out
        assert f"{balance.port}: ohaus balance: 12.5 g (stable)" in out
        assert f"probing {hammer.port}" in err
        rc, out, err = hopperlab("bench", "init", tmp_path, "--no-scan")  # never overwrites silently
        assert rc == 2 and err.startswith("hopperlab: error: ") and "--force" in err
        # no audio input on this machine: check says so and exits 1; the serial devices pass
        config = tmp_path / "bench.toml"
        config.write_text(config.read_text().replace('device = ""', 'device = "no-such-input"'))
        rc, out, err = hopperlab("bench", "check", "--config", config, "--seconds", "0.5")
    lines = out.splitlines()
    assert rc == 1, out + err
    assert lines[0].startswith(f"hammer      OK       {hammer.port}: answered PING")
    assert lines[1].startswith(f"balance     OK       {balance.port}: stable reading 12.5 g")
    assert lines[2].startswith("microphone  PROBLEM  device 'no-such-input': microphone: cannot open input device")
    assert lines[3] == "1 device(s) need attention: microphone"
