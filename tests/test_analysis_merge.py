"""merge_runs pools twin runs only when they are one sample (decision 0033): one configuration but
for the keys replicas may differ in, every seed once."""

import copy

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from hopperlab.analysis.merge import check_one_sample, merge_runs
from hopperlab.errors import InputError
from hopperlab.rundir.discharges import load_run, write_discharges
from hopperlab.rundir.meta import new_run_meta, write_run_json
from hopperlab.sim.config import REPLICA_KEYS, sampled_config, validate_config

CONFIG = validate_config({"geometry": {"outlet_d": 3.0, "cylinder_radius_d": 6.5, "obstacle": "sphere",
                                       "obstacle_diameter_d": 2.0, "obstacle_height_d": 3.2},
                          "grain": {"count": 1500}, "protocol": {"release_height_d": 9.6}})
KEYS = [(section, key) for section, values in CONFIG.items() for key in values]


def twin_run(path, config, grains, geometry=None):
    """A twin run directory whose run.json echoes ``config``; one discharge per entry of ``grains``.
    Its own geometry and grain tables are ``CONFIG``'s (``geometry`` replaces the first): only the
    echoed config carries a changed key, which need not be a value the tables would accept."""
    geo = dict(geometry or CONFIG["geometry"])
    meta = new_run_meta("sim", {k: v for k, v in geo.items() if k != "cylinder_radius_d"},
                        {k: v for k, v in CONFIG["grains"].items() if k != "count"}, config=config)
    meta["geometry"]["cylinder_radius_d"] = geo["cylinder_radius_d"]
    write_run_json(path, meta)
    write_discharges(path, [{"index": i, "start_s": float(i), "duration_s": 1.0, "mass_g": g * 1e-5,
                             "grains": float(g), "clogged": True, "source": "sim"} for i, g in enumerate(grains)])
    return path


def with_value(config, section, key, value):
    out = copy.deepcopy(config)
    out[section][key] = value
    return out


def other_value(value):
    """A value unequal to ``value`` of a kind a run.json could hold there."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, (int, float)):
        return value + 1
    if value is None:
        return 1.0
    return value + "x"


def test_replicas_of_one_configuration_merge_in_order(tmp_path):
    a = twin_run(tmp_path / "a", with_value(CONFIG, "protocol", "seed", 1), [10, 20])
    b = twin_run(tmp_path / "b", with_value(with_value(CONFIG, "protocol", "seed", 2), "protocol", "snapshots", False),
                 [30, 40, 50])
    run = merge_runs([a, b], tmp_path / "merged")
    assert list(run.discharges["grains"]) == [10, 20, 30, 40, 50]
    assert list(run.discharges["replica"].astype(int)) == [0, 0, 1, 1, 1] and list(run.discharges["index"]) == list(range(5))
    assert run.meta["merged_from"] == [str(a), str(b)]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(KEYS))
def test_any_difference_but_the_replica_keys_is_refused_naming_it(tmp_path_factory, section_key):
    section, key = section_key
    root = tmp_path_factory.mktemp("m")
    a = twin_run(root / "a", with_value(CONFIG, "protocol", "seed", 1), [10])
    changed = with_value(with_value(CONFIG, "protocol", "seed", 2), section, key, other_value(CONFIG[section][key]))
    if section == "protocol" and key == "seed":
        changed = with_value(CONFIG, "protocol", "seed", 3)
    b = twin_run(root / "b", changed, [20])
    if section == "protocol" and key in REPLICA_KEYS:
        assert len(merge_runs([a, b], root / "merged").discharges) == 2
    else:
        with pytest.raises(InputError, match=rf"config {section}\.{key} = .*replicas must differ only in"):
            merge_runs([a, b], root / "merged")
        assert not (root / "merged").exists()  # refused before anything is written


def test_a_seed_given_twice_another_geometry_and_a_bench_run_are_refused(tmp_path):
    a = twin_run(tmp_path / "a", CONFIG, [10])
    b = twin_run(tmp_path / "b", with_value(CONFIG, "protocol", "discharges", 7), [20])
    with pytest.raises(InputError, match="seed 1 again .*the same discharges would count twice"):
        check_one_sample([load_run(a), load_run(b)])
    with pytest.raises(InputError, match="seed 1 again"):
        merge_runs([a, a], tmp_path / "merged")
    higher = with_value(with_value(CONFIG, "geometry", "obstacle_height_d", 3.5), "protocol", "seed", 2)
    c = twin_run(tmp_path / "c", higher, [20], geometry=higher["geometry"])
    with pytest.raises(InputError, match="geometry differs"):
        merge_runs([a, c], tmp_path / "merged")
    bench = tmp_path / "bench"
    meta = new_run_meta("bench", {k: v for k, v in CONFIG["geometry"].items() if k != "cylinder_radius_d"},
                        {k: v for k, v in CONFIG["grains"].items() if k != "count"})
    meta["geometry"]["cylinder_radius_d"] = 6.5
    write_run_json(bench, meta)
    write_discharges(bench, [{"index": 0, "start_s": 0.0, "duration_s": 1.0, "mass_g": 1.0, "grains": 10.0,
                              "clogged": True, "source": "bench"}])
    with pytest.raises(InputError, match="not a twin run like"):
        merge_runs([a, bench], tmp_path / "merged")


def test_sampled_config_drops_only_the_replica_keys():
    kept = sampled_config(CONFIG)
    assert {k for values in kept.values() for k in values} | set(REPLICA_KEYS) == {k for _, k in KEYS}
    assert all(k not in kept["protocol"] for k in REPLICA_KEYS) and CONFIG["protocol"]["seed"] == 1  # not mutated
