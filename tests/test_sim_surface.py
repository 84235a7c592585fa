"""The bed's free surface that grains are put back above (:func:`hopperlab.sim.hopper.free_surface`):
known answers on lattice beds, the rain of put-back grains ignored, and the old rule's value kept
wherever it finds a dense layer."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hopperlab.sim.hopper import free_surface


def bed(layers, per_layer, rng=None):
    """Heights of a lattice bed: ``per_layer`` grains at each of z = 0.5, 1.5, ... [d]."""
    z = np.repeat(np.arange(layers) + 0.5, per_layer)
    if rng is not None:
        z = z + rng.uniform(-0.05, 0.05, size=len(z))
    return z


def old_rule(z, k):
    """The rule before the rain check: the (k+1)-th highest grain."""
    z = np.sort(z)
    return float(z[-1 - min(len(z) - 1, k)])


def test_a_bed_without_rain_is_its_top_layer():
    z = bed(10, 40)
    assert free_surface(z, 20) == pytest.approx(9.5)
    assert free_surface(z, 20) == old_rule(z, 20)
    assert free_surface(np.array([]), 5) == 0.0
    assert free_surface(np.array([2.0, 1.0]), 5) == 1.0  # fewer grains than k: the lowest, as before


def test_rain_above_the_bed_does_not_lift_the_surface():
    """30 grains falling one diameter and more apart (as put-back grains rain in a fast flow): the
    old rule put the surface on one of them, 21 grains down from the top, here at 20.5 d."""
    z = np.concatenate([bed(10, 40), 11.5 + 1.1 * np.arange(30)])
    assert old_rule(z, 20) == pytest.approx(11.5 + 1.1 * 9)
    assert free_surface(z, 20) == pytest.approx(9.5)


@settings(max_examples=200, deadline=None)
@given(layers=st.integers(3, 30), k=st.integers(3, 30), dense=st.floats(1.1, 3.0), seed=st.integers(0, 2**32 - 1),
       rain=st.lists(st.integers(0, 30), max_size=40), gap=st.floats(1.05, 3.0))
def test_sparse_rain_never_lifts_the_surface_off_the_bed(layers, k, dense, seed, rain, gap):
    """A bed (at least 2 d deep) of evenly spaced heights, ``dense`` (k + 1) grains within every
    diameter, rain above it in levels more than a diameter apart, each holding at most k // 2 grains.
    For the bed alone the surface is the old rule's; with the rain it stays in the bed, no lower
    than the bed's own, and it is the old rule's whenever that rule finds the bed (so runs whose
    rain is light, like the studies' at a = 3 d, are unchanged)."""
    rng = np.random.default_rng(seed)
    z_bed = np.linspace(0.5, layers - 0.5, int(np.ceil(dense * (k + 1) * (layers - 1))) + 1)
    assert free_surface(z_bed, k) == old_rule(z_bed, k)
    top = z_bed.max()
    drops = [top + 1.5 + gap * j + rng.uniform(-0.01, 0.01, size=min(c, k // 2)) for j, c in enumerate(rain)]
    z = np.concatenate([z_bed, *drops])
    rng.shuffle(z)
    surface = free_surface(z, k)
    assert old_rule(z_bed, k) <= surface <= top
    if old_rule(z, k) <= top:
        assert surface == old_rule(z, k)


TINY = Path(__file__).resolve().parents[1] / "data_samples" / "twin" / "tiny.toml"


def fast_config(path, outlet, radius, count):
    """tiny.toml (soft contacts) with a wider outlet, another hopper and bed, and 60 tau of flow at most."""
    text = TINY.read_text()
    for old, new in (("outlet_d = 2.5", f"outlet_d = {outlet}"), ("cylinder_radius_d = 3.0", f"cylinder_radius_d = {radius}"),
                     ("count = 250", f"count = {count}")):
        assert old in text
        text = text.replace(old, new)
    path.write_text(text + "max_flow_tau = 60.0\ndischarges = 1\n")
    return path


def test_a_long_fast_flow_keeps_its_grains_in_the_hopper(tmp_path, capsys):
    """a = 3.6 d in R = 4 d never clogs: 60 tau of flow (about 400 grains out and put back). Under the
    old rule the put-back grains' rain lifted the surface to the top of the box and the run stopped
    with "no room left above the bed" after the start-up discharge; now the flow is released at
    max_flow_tau, censored, as the protocol says."""
    from hopperlab.cli import main
    from hopperlab.rundir.discharges import read_discharges

    config = fast_config(tmp_path / "fast.toml", 3.6, 4.0, 500)
    assert main(["sim", "run", str(config), "--out", str(tmp_path / "run"), "--no-progress"]) == 0, \
        capsys.readouterr().err[-2000:]
    table = read_discharges(tmp_path / "run")
    assert len(table) == 2 and bool(table["excluded"].iloc[0]) and not bool(table["clogged"].iloc[1])
    assert float(table["duration_tau"].iloc[1]) >= 55.0 and table["grains"].iloc[1] > 300


def test_a_flow_that_outruns_the_put_back_grains_is_one_line(tmp_path, capsys):
    """An outlet of 4 d in a hopper 6 d across empties faster than the grains put back can settle
    (no bed surface exists): one line naming the setting to change, exit 2, no traceback."""
    from hopperlab.cli import main

    config = fast_config(tmp_path / "wide.toml", 4.0, 3.0, 250)
    capsys.readouterr()
    assert main(["sim", "run", str(config), "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("hopperlab")]
    assert len(err) == 1 and "the flow outran the grains put back" in err[0] and "cylinder_radius_d" in err[0]
