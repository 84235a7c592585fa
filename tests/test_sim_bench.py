"""bench/sim.py runs (tiny sizes; its numbers are printed, never asserted against wall time)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench" / "sim.py"


def bench(*args):
    return subprocess.run([sys.executable, str(BENCH), *map(str, args)], capture_output=True, text=True, timeout=600)


def test_bench_ratio_and_loop_print_ratios():
    done = bench("ratio", "--grains", 100, "--steps", 200, "--repeats", 1)
    assert done.returncode == 0, done.stderr
    m = re.search(r"hopperlab ([0-9.e+-]+) s, lmp binary ([0-9.e+-]+) s, ratio ([0-9.]+) \(target <= 1.05\); "
                  r"CPU time \(whole deck\) ([0-9.e+-]+) s vs ([0-9.e+-]+) s, ratio ([0-9.]+); "
                  r"walls \+ integration \('Modify'\) ([0-9]+) %", done.stdout)
    assert m, done.stdout
    a, b, ratio, ca, cb, cpu_ratio, modify = map(float, m.groups())
    # Each ratio is the quotient of the two times it prints (times to 3 digits, ratios to 0.001).
    for num, den, q in ((a, b, ratio), (ca, cb, cpu_ratio)):
        assert num > 0 and den > 0 and abs(q - num / den) <= 0.01 * q + 5e-4
    assert 0 < modify < 100
    done = bench("loop", "--grains", 100, "--steps", 500)
    assert done.returncode == 0, done.stderr
    m = re.search(r"in the loop ([0-9.e+]+) atom-steps/s, plain run ([0-9.e+]+) atom-steps/s, ratio ([0-9.]+) "
                  r"\(target >= 0.95\)", done.stdout)
    assert m, done.stdout
    loop, plain, ratio = map(float, m.groups())
    assert loop > 0 and plain > 0 and abs(ratio - loop / plain) < 0.01 * ratio  # rates printed to 3 digits


def test_bench_beverloo_flow_grows_with_the_outlet(tmp_path):
    """Two windows a outlet at twice the paper timestep (the timestep check's run, decision 0028):
    W is their mean, its error theirs, and ``compare --beverloo`` still reads the lines."""
    from hopperlab.analysis.beverloo import read_beverloo_log

    done = bench("beverloo", "--outlets", 4, 6, "--grains", 400, "--radius", 4.5, "--warmup-tau", 0.5,
                 "--measure-tau", 1.0, "--windows", 2, "--timestep-factor", 2)
    assert done.returncode == 0, done.stderr
    rows = re.findall(r"W = ([0-9.]+) grains/tau \+- ([0-9.]+) over 2 windows of 1 tau \(([0-9.]+), ([0-9.]+)\) "
                      r"\(paper contacts, dt x2\)", done.stdout)
    assert len(rows) == 2, done.stdout
    for w, se, x1, x2 in (map(float, r) for r in rows):
        assert w == pytest.approx((x1 + x2) / 2, abs=0.006)
        assert se == pytest.approx(abs(x1 - x2) / 2, abs=0.006)  # the standard error of two values
    assert 0 < float(rows[0][0]) < float(rows[1][0])
    assert "k = " in done.stdout
    log = tmp_path / "beverloo.log"
    log.write_text(done.stdout)
    table = read_beverloo_log(log)
    assert list(table["outlet_d"]) == [4.0, 6.0] and list(table["w_grains_per_tau"]) == [float(r[0]) for r in rows]


def test_bench_ranks_prints_the_ratio_of_two_ranks_to_one():
    done = bench("ranks", "--grains", 300, "--steps", 300, "--ranks", 2)
    assert done.returncode == 0, done.stderr
    m = re.search(r"1 rank ([0-9.e+]+) atom-steps/s, 2 ranks ([0-9.e+]+) atom-steps/s, ratio ([0-9.]+) \(ideal 2\)",
                  done.stdout)
    assert m, done.stdout
    one, two, ratio = map(float, m.groups())
    # each rate is printed to 3 significant digits (±0.5 %, so two / one is off by up to ~1 %) and
    # the ratio to 2 decimals (±0.005): the two errors add (pytest.approx takes the larger of rel and abs)
    assert one > 0 and two > 0 and abs(ratio - two / one) <= 0.005 + 0.0101 * two / one


def test_bench_walls_prints_each_deck_against_the_straightforward_one():
    done = bench("walls", "--grains", 450, "--radius", 4.0, "--steps", 300, "--repeats", 1)
    assert done.returncode == 0, done.stderr
    rows = re.findall(r"walls: (.+?): ([0-9.e+]+) atom-steps per CPU-s, ratio ([0-9.]+)", done.stdout)
    assert [r[0] for r in rows] == ["straightforward (granular pair, region walls)", "classic pair, region walls",
                                    "classic pair, analytic cylinder, walls test every grain",
                                    "twin (classic pair, analytic cylinder, walls test their near grains)"]
    base = float(rows[0][1])
    for _, rate, ratio in rows:  # rates are printed to 3 significant figures, ratios to 0.01
        assert float(ratio) == pytest.approx(float(rate) / base, rel=0.01, abs=0.01)
    near = re.search(r"walls testing their near grains against every grain: ratio ([0-9.]+)", done.stdout)
    assert float(near.group(1)) == pytest.approx(float(rows[3][1]) / float(rows[2][1]), rel=0.01, abs=0.01)
    shares = dict((k, float(v)) for k, v in re.findall(r"(Pair|Neigh|Comm|Output|Modify|Other) ([0-9.]+) %", done.stdout))
    assert set(shares) >= {"Pair", "Neigh", "Modify"} and abs(sum(shares.values()) - 100) < 1.5


def test_bench_size_prints_each_size_against_the_first():
    done = bench("size", "--sizes", "400:3.5", "600:4.5", "--steps", 300, "--repeats", 1)
    assert done.returncode == 0, done.stderr
    rows = re.findall(r"size: N = (\d+), R = ([0-9.]+) d: ([0-9.e+]+) atom-steps per CPU-s, ratio ([0-9.]+)", done.stdout)
    assert [(int(n), float(r)) for n, r, _, _ in rows] == [(400, 3.5), (600, 4.5)]
    base = float(rows[0][2])
    assert float(rows[0][3]) == 1.0
    assert float(rows[1][3]) == pytest.approx(float(rows[1][2]) / base, rel=0.01, abs=0.01)
    timers = re.findall(r"size: N = (\d+), R = [0-9.]+ d: LAMMPS's timer (.+); (\d+) neighbour-list builds per 1000 steps",
                        done.stdout)
    assert [int(n) for n, _, _ in timers] == [400, 600]
    for _, shares, builds in timers:
        pct = [float(v) for v in re.findall(r"([0-9.]+) %", shares)]
        assert abs(sum(pct) - 100) < 1.5 and 0 < int(builds) <= 1000


def test_bench_contacts_reproduces_decision_0008s_table():
    """``bench/sim.py contacts`` is the measurement behind docs/decisions/0008: at v = 1 sqrt(gd) it
    prints the restitution of every surface that the decision records (soft: grain 0.158, floor
    0.159, cone 0.156, cylinder 0.157, sphere 0.174, rod 0.159; paper: 0.241, 0.242, 0.238, 0.239,
    0.262, 0.242), and no surface pulls."""
    r = bench("contacts", "--speeds", "1.0")
    assert r.returncode == 0, r.stderr[-2000:]
    recorded = {"soft": [0.158, 0.159, 0.156, 0.157, 0.174, 0.159], "paper": [0.241, 0.242, 0.238, 0.239, 0.262, 0.242]}
    for name, expected in recorded.items():
        line = next(line for line in r.stdout.splitlines() if line.startswith(f"contacts: {name}, v = 1.0"))
        measured = [float(e) for e in re.findall(r"e=([\d.]+)", line)]
        assert measured == pytest.approx(expected, abs=0.002), line
        assert re.findall(r"pull=(\S+?)(?:;|$)", line) == ["0"] * 6, line
