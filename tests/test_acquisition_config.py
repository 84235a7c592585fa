"""bench.toml parsing: the sample config, the makers' serial defaults, one-line errors naming the key."""

import math
from pathlib import Path

import pytest

from hopperlab.acquisition.config import load_bench_config, parse_config, simulated
from hopperlab.errors import ConfigError

SAMPLE = Path(__file__).resolve().parents[1] / "data_samples" / "bench.toml"


def minimal(**sections):
    raw = {"run": {"strikes": 3}, "balance": {"protocol": "mt-sics"}, "geometry": {"outlet_d": 3.2, "obstacle": "none"}}
    for name, values in sections.items():
        raw.setdefault(name, {}).update(values)
    return raw


def test_sample_config_loads_with_its_values():
    c = load_bench_config(SAMPLE)
    assert c.run["strikes"] == 30 and c.run["strike_period_s"] == 20.0
    assert c.balance["protocol"] == "mt-sics" and c.balance["baudrate"] is None  # the maker's default
    assert c.geometry == {"outlet_d": 3.2, "cone_half_angle_deg": 30.0, "obstacle": "rod",
                          "obstacle_diameter_d": 0.5, "obstacle_height_d": 2.5}
    # one glass sphere of 2.5 mm: 2500 kg/m3 * pi/6 * (2.5e-3 m)^3 = 2.045e-5 kg
    assert c.grain_mass_g == pytest.approx(2500 * math.pi / 6 * 2.5e-3 ** 3 * 1e3)
    assert c.simulate["seed"] == 1 and c.simulate["strike_period_s"] == 0.7


def test_serial_settings_override_the_makers_defaults():
    c = parse_config(minimal(balance={"protocol": "ohaus", "baudrate": 4800, "parity": "E"}))
    assert (c.balance["baudrate"], c.balance["parity"], c.balance["bytesize"]) == (4800, "E", None)


def test_simulated_config_takes_the_fast_time_base():
    c = simulated(parse_config(minimal(run={"strike_period_s": 20}, simulate={"strike_period_s": 0.5})))
    assert c.run["strike_period_s"] == 0.5 and c.microphone["samplerate"] == 8000


def test_overrides_are_validated_again():
    c = parse_config(minimal(geometry={"obstacle": "rod", "obstacle_diameter_d": 0.5, "obstacle_height_d": 2.0}))
    assert c.with_overrides(geometry={"obstacle_height_d": 3.5}).geometry["obstacle_height_d"] == 3.5
    with pytest.raises(ConfigError, match=r"geometry\.obstacle must be one of"):
        c.with_overrides(geometry={"obstacle": "cube"})


@pytest.mark.parametrize("raw, message", [
    ({"balance": {"protocol": "mt-sics"}, "geometry": {"outlet_d": 3, "obstacle": "none"}}, r"\[run\] strikes: required key missing"),
    (minimal(balance={"protocol": "sartorius"}), r"\[balance\] protocol: must be one of mt-sics, and, ohaus"),
    (minimal(run={"strikes": 0}), r"\[run\] strikes: must be > 0"),
    # a config cut short before its obstacle lines must not become a reference run
    ({"run": {"strikes": 3}, "balance": {"protocol": "mt-sics"}, "geometry": {"outlet_d": 3.2}},
     r"geometry\.obstacle: required key missing"),
    (minimal(run={"strikes": 2.5}), r"\[run\] strikes: expected an integer"),
    (minimal(run={"pulse_ms": "40"}), r"\[run\] pulse_ms: expected a number"),
    (minimal(run={"strike_perod_s": 5}), r"\[run\] strike_perod_s: unknown key"),
    (minimal(geometry={"obstacle": "rod", "obstacle_height_d": 2.0}),
     r"geometry\.obstacle_diameter_d is required with obstacle = 'rod'"),
    (minimal(geometry={"obstacle": "rod", "obstacle_diameter_d": 0.5}), r"geometry\.obstacle_height_d is required"),
    (minimal(geometry={"obstacle": "sphere", "obstacle_diameter_d": 0.5, "obstacle_height_d": -1.0}),
     r"geometry\.obstacle_height_d must be > 0"),
    (minimal(geometry={"cylinder_radius_d": 5.0}), r"unknown key geometry\.cylinder_radius_d"),
    (minimal(grain={"diameter_mm": 0}), r"grain\.diameter_mm must be > 0"),
    (minimal(refill={"column_mass_g": 100, "refill_below_g": 200}), r"\[refill\] refill_below_g"),
    (minimal(balance={"read_lead_s": 1.0, "stable_timeout_s": 2.0}), r"\[balance\] stable_timeout_s"),
    (minimal(simulate={"p_break": 1.5}), r"\[simulate\] p_break: must be a probability"),
    (minimal(simulate={"faults": [{"device": "balance", "kind": "melt", "at_strike": 1}]}),
     r"\[simulate.faults\[0\]\] kind: must be one of silence"),
    ({**minimal(), "camera": {}}, r"unknown section \[camera\]"),
    (minimal(run={"pulse_ms": 5000}), r"\[run\] pulse_ms: 5000 ms exceeds the hammer firmware's limit of 100 ms"),
    (minimal(microphone={"samplerate": 100}), r"\[microphone\] samplerate: must be >= 8000"),
    (minimal(run={"strike_period_s": 2.0}, balance={"read_lead_s": 3.0}),
     r"\[balance\] read_lead_s: 3.0 s is not shorter than run.strike_period_s"),
    (minimal(geometry={"outlet_d": 2.5, "obstacle": "rod", "obstacle_diameter_d": 2.2, "obstacle_height_d": -0.5}),
     r"geometry\.obstacle_height_d = -0.5|must be > 0"),
    (minimal(geometry={"outlet_d": 3.2, "obstacle": "rod", "obstacle_diameter_d": 50.0, "obstacle_height_d": 2.0}),
     r"geometry\.obstacle_diameter_d = 50: the rod at h = 2 d cuts the hopper wall"),
])
def test_bad_values_raise_one_line_errors_naming_the_key(raw, message):
    with pytest.raises(ConfigError, match=message) as info:
        parse_config(raw, "bench.toml")
    assert "\n" not in str(info.value) and str(info.value).startswith("bench.toml: ")


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="no such config file"):
        load_bench_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[run\nstrikes = 3\n")
    with pytest.raises(ConfigError, match=r"bad.toml: not valid TOML"):
        load_bench_config(bad)


def test_old_metadata_layout_is_read_with_a_warning(capsys):
    old = {"run": {"strikes": 3}, "balance": {"protocol": "mt-sics"},
           "metadata": {"outlet_d": 3.2, "obstacle": "rod", "obstacle_diameter_d": 0.5, "obstacle_height_d": 2.5,
                        "grain_diameter_mm": 2.0, "grain_material": "steel", "operator": "ab"}}
    c = parse_config(old, "old.toml")
    assert c.geometry == load_bench_config(SAMPLE).geometry
    assert c.grain == {"diameter_mm": 2.0, "density_kg_m3": 2500.0, "material": "steel"}
    assert c.metadata["operator"] == "ab" and "outlet_d" not in c.metadata
    err = capsys.readouterr().err
    assert err.startswith("hopperlab: warning: old.toml: geometry and grain keys in [metadata] is deprecated")
    assert len(err.splitlines()) == 1
    # the echo is in the new layout, and reads back without a warning
    assert parse_config(c.as_dict(), "echo.toml").geometry == c.geometry
    assert capsys.readouterr().err == ""
    with pytest.raises(ConfigError, match=r"\[metadata\] outlet_d: give the geometry and grain in \[geometry\]"):
        parse_config({**old, "geometry": {"outlet_d": 3.2, "obstacle": "none"}})
