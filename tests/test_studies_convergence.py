"""``bench/studies/convergence.py``: the preset study's pairs, their repeated intervals over the
planned looks (docs/decisions/0023) and the Thomas-Durian line, against known answers."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from helpers import load_script

SCRIPT = Path(__file__).resolve().parents[1] / "bench" / "studies" / "convergence.py"
RESULTS = SCRIPT.parent / "results"


@pytest.fixture(scope="module")
def conv():
    return load_script(SCRIPT)


def test_repeated_z_is_bonferroni_over_the_looks(conv):
    assert conv.repeated_z(1) == pytest.approx(1.959964, abs=1e-6)
    assert conv.repeated_z(20) == pytest.approx(3.0233, abs=1e-4)  # Φ⁻¹(1 − 0.05/40)
    assert conv.repeated_z(conv.MAX_LOOKS) > conv.repeated_z(conv.MAX_LOOKS // 2) > conv.Z95


def test_repeated_intervals_hold_over_all_looks_where_nominal_ones_do_not(conv):
    """Two arms with the same exponential mean, looked at after every 6 discharges an arm up to the
    planned looks: the nominal 95 % interval excludes 1 at some look in far more than 5 % of studies
    (the trap), the repeated one in at most 5 % (seeded; the binomial error at 4000 studies is 0.35 %)."""
    rng = np.random.default_rng(7)
    studies, looks, step = 4000, conv.MAX_LOOKS, 6
    a = rng.exponential(500.0, size=(studies, looks * step)).cumsum(axis=1)[:, step - 1::step]
    b = rng.exponential(500.0, size=(studies, looks * step)).cumsum(axis=1)[:, step - 1::step]
    d = step * np.arange(1, looks + 1)
    log_ratio = np.log(a / d) - np.log(b / d)
    se = np.sqrt(2.0 / d)
    nominal = (np.abs(log_ratio) > conv.Z95 * se).any(axis=1).mean()
    repeated = (np.abs(log_ratio) > conv.repeated_z() * se).any(axis=1).mean()
    assert nominal > 0.15
    assert repeated <= 0.05


@pytest.mark.parametrize("low,high,expected", [(0.2, 0.9, "differ"), (1.1, 3.0, "differ"),
                                                (0.8, 1.3, "agree within 45 %"), (0.6, 1.3, "undecided"),
                                                (0.9, 1.5, "undecided"), (None, None, "undecided")])
def test_verdict_reads_the_interval(conv, low, high, expected):
    assert conv.verdict(low, high) == expected


def _arm(m, clogs, a=3.0, d_eff=None):
    return {"m": m, "clogs": clogs, "d_eff": clogs if d_eff is None else d_eff, "a": a}


def test_pairs_and_the_enhancement_ratio_by_hand(conv):
    rows = {"soft_ref": _arm(600.0, 100), "paper_ref": _arm(400.0, 50),
            "soft_sphere": _arm(600.0, 100), "paper_sphere": _arm(800.0, 50)}
    pairs = {p["label"]: p for p in conv.pair_rows(rows)}
    stiff = pairs["stiffness, reference"]
    se = math.sqrt(1 / 100 + 1 / 50)
    assert stiff["ratio"] == pytest.approx(1.5)
    assert stiff["low"] == pytest.approx(1.5 * math.exp(-1.959964 * se))
    assert stiff["rep_high"] == pytest.approx(1.5 * math.exp(conv.repeated_z() * se))
    # what the data exclude is read from the interval that holds over the looks, not the nominal one
    assert stiff["excluded"] == pytest.approx(stiff["rep_high"] - 1) and stiff["excluded"] > stiff["high"] - 1
    enh = pairs["enhancement soft / enhancement paper"]
    assert enh["ratio"] == pytest.approx(1.0 / 2.0)  # soft: 600/600, paper: 800/400
    se4 = math.sqrt(2 / 100 + 2 / 50)
    assert enh["rep_low"] == pytest.approx(0.5 * math.exp(-conv.repeated_z() * se4))
    assert enh["verdict"] == ("differ" if enh["rep_high"] < 1 else "undecided")
    assert "size, reference" not in pairs  # an arm that is missing gives no pair


def test_the_size_enhancement_pair_cancels_a_common_size_effect(conv):
    # N = 4000 doubles <m> at the reference and with the sphere: the enhancement does not change
    rows = {"paper_ref": _arm(400.0, 60), "paper_sphere": _arm(900.0, 30),
            "paper4000_ref": _arm(800.0, 20), "paper4000_sphere": _arm(1800.0, 10)}
    pairs = {p["label"]: p for p in conv.pair_rows(rows)}
    assert pairs["size, reference, paper"]["ratio"] == pytest.approx(0.5)
    enh = pairs["size: enhancement N = 1500 / N = 4000, paper"]
    assert enh["ratio"] == pytest.approx(1.0)
    se = math.sqrt(1 / 60 + 1 / 30 + 1 / 20 + 1 / 10)
    assert enh["rep_high"] == pytest.approx(math.exp(conv.repeated_z() * se)) and enh["verdict"] == "undecided"
    rows["paper4000_sphere"] = _arm(None, 0)  # no clog yet: the pair is there, undefined
    pairs = {p["label"]: p for p in conv.pair_rows(rows)}
    assert pairs["size: enhancement N = 1500 / N = 4000, paper"]["ratio"] is None


def test_an_arm_without_clogs_gives_an_undefined_pair(conv):
    rows = {"paper_ref": _arm(400.0, 50), "paper4000_ref": _arm(None, 0)}
    (pair,) = conv.pair_rows(rows)
    assert pair["label"] == "size, reference, paper" and pair["ratio"] is None


def test_looks_are_the_keep_invocations(conv, tmp_path):
    for name, n in (("a", 3), ("b", 5)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "provenance.json").write_text(json.dumps({"invocations": [{}] * n}))
    (tmp_path / "live").mkdir()
    assert conv.looks_made(tmp_path / "a", tmp_path / "b", tmp_path / "live") == 5
    assert conv.looks_made(tmp_path / "live") == 0


def test_thomas_durian_line_is_recovered(conv):
    a = np.array([2.5, 2.75, 3.0])
    m = np.exp(-0.7 + 0.27 * a ** 3)
    fit = conv.thomas_durian_fit([_arm(mi, 60, ai) for mi, ai in zip(m, a)])
    assert fit["c1"] == pytest.approx(0.27, rel=1e-9) and fit["c0"] == pytest.approx(-0.7, abs=1e-9)
    assert fit["chi2"] == pytest.approx(0.0, abs=1e-12) and fit["dof"] == 1
    assert conv.thomas_durian_fit([_arm(mi, 60, ai) for mi, ai in zip(m[:2], a[:2])]) is None


def test_the_shipped_study_table_counts_what_its_tables_hold(conv, capsys):
    from hopperlab.rundir.discharges import read_discharges
    from hopperlab.analysis.stats import usable_discharges
    from hopperlab.rundir.meta import read_run_json

    rows = conv.arm_table(RESULTS / "fast_preset")
    ref = RESULTS / "fast_preset" / "points" / "p002_paper_ref"
    clogs = sum(int(usable_discharges(read_discharges(r))["clogged"].sum())
                for r in sorted(ref.glob("r[0-9]*")) if (r / "discharges.csv").exists())
    assert rows["paper_ref"]["clogs"] == clogs > 0
    usable = sum(len(usable_discharges(read_discharges(r))) for r in sorted(ref.glob("r[0-9]*"))
                 if (r / "discharges.csv").exists())
    assert rows["paper_ref"]["target"] == 120  # fast_preset.toml's discharges_per_point
    reps = [r for r in sorted(ref.glob("r[0-9]*")) if (r / "discharges.csv").exists()]
    perf = [read_run_json(r)["performance"] for r in reps]
    atom_steps = sum(p["steps"] * p["grains"] for p in perf)
    assert rows["paper_ref"]["atom_steps_per_discharge"] == pytest.approx(atom_steps / usable)
    # the CPU-hours to go: the arm's atom-steps to go at one rate for all arms, the pooled one
    rate = conv.pooled_rate(rows)
    all_steps = sum(r["atom_steps"] for r in rows.values())
    assert rate == pytest.approx(all_steps / sum(r["cpu_s"] for r in rows.values()))
    assert rows["paper_ref"]["cpu_h_to_go"] == pytest.approx(max(0, 120 - usable) * atom_steps / usable / rate / 3600)
    assert rows["paper_ref"]["per_cpu_h"] == pytest.approx(3600 * rate * usable / atom_steps)
    # what its next discharge buys (decision 0025): 1/(d_eff^2 c) per G atom-steps, while it is short of its target
    d_eff = rows["paper_ref"]["d_eff"]
    if usable < 120:  # only an arm short of its target can buy anything
        assert rows["paper_ref"]["gain_per_G"] == pytest.approx(1e9 / (d_eff ** 2 * atom_steps / usable))
    else:  # at its 120 since session 17
        assert np.isnan(rows["paper_ref"]["gain_per_G"])
    done = conv.arm_table(RESULTS / "thomas_durian_paper")
    assert done["paper_outlet2_5"]["clogs"] == 60 and np.isnan(done["paper_outlet2_5"]["gain_per_G"])
    assert conv.main([str(RESULTS / "fast_preset")]) == 0
    out = capsys.readouterr().out
    assert f"looks so far: {conv.looks_made(RESULTS / 'fast_preset')} of {conv.MAX_LOOKS}" in out


def _red_pixels(png):
    import cv2

    img = cv2.imread(str(png))  # BGR
    assert img is not None and img.shape[0] > 100 and img.shape[1] > 400
    b, g, r = (img[..., k].astype(int) for k in range(3))
    return int(((r > 180) & (g < 90) & (b < 90)).sum())  # tab:red, the colour of "differ"


def test_the_forest_plot_marks_the_pairs_that_differ(conv, tmp_path):
    rows = {"soft_ref": _arm(600.0, 100), "paper_ref": _arm(600.0, 100),
            "soft_sphere": _arm(600.0, 100), "paper_sphere": _arm(2400.0, 100)}
    pairs = conv.pair_rows(rows)
    assert [p["verdict"] for p in pairs if p["label"].startswith("the physics")] == ["undecided", "differ"]
    conv.plot_pairs(pairs, tmp_path / "differ.png", looks=3)
    calm = conv.pair_rows({k: _arm(600.0, 100) for k in rows})
    assert all(p["verdict"] != "differ" for p in calm)
    conv.plot_pairs(calm, tmp_path / "calm.png", looks=3)
    assert _red_pixels(tmp_path / "differ.png") > 100 and _red_pixels(tmp_path / "calm.png") == 0


def test_0009_holds_the_kept_studies_table_and_the_entry_pages_only_its_verdicts():
    """The study's running numbers have one home, decision 0009's "Results so far": its table must be what
    convergence.py prints from the kept tables by the command 0009 gives (``refresh_docs.py`` re-captures
    it). README.md and docs/twin.md state only the verdicts, which must be the table's: the paper contacts
    show the obstacle's effect, the soft ones lose it, and no size pair of the paper contacts differs
    (the gate ended so at its targets, and the scan runs at N = 1500, decision 0024)."""
    refresh = load_script(SCRIPT.parent / "refresh_docs.py")
    text = refresh.DECISION.read_text(encoding="utf-8")
    block = refresh.block_after(text, refresh.RESULTS_HEADING)
    assert refresh.study_table(text, plot=False) == block, "stale: run bench/studies/refresh_docs.py"

    verdicts = {line.rsplit(",", 5)[0]: line.rsplit(",", 1)[1] for line in block.splitlines()
                if line.count(",") >= 5 and line.split(",")[-1] in ("differ", "undecided", "agree within 45 %")}
    assert verdicts["the physics: sphere h = 3.2 d against the reference, paper"] == "differ"
    assert verdicts["enhancement soft / enhancement paper"] == "differ"
    size = [v for k, v in verdicts.items() if k.startswith("size") and k.endswith("paper")]
    assert len(size) == 3 and "differ" not in size
    readme = (refresh.REPO / "README.md").read_text(encoding="utf-8")
    twin = (refresh.REPO / "docs" / "twin.md").read_text(encoding="utf-8")
    assert "excludes 1 under the 95 % interval repeated" in readme and "ended at its targets\n  showing no difference, undecided" in readme
    assert "excludes 1 under the repeated 95 % interval" in twin and "ended at\nits targets showing no difference, undecided" in twin


def test_a_stale_block_is_replaced_and_nothing_else():
    refresh = load_script(SCRIPT.parent / "refresh_docs.py")
    text = "# t\n\nThe size gate of the preset study, planned:\n\n```text\nold\nlines\n```\n\nafter ```text\nx\n```\n"
    new = refresh.replace_block(text, "The size gate of the preset study", "new\n")
    assert new == text.replace("old\nlines\n", "new\n")
    assert refresh.block_after(new, "The size gate") == "new\n"


@pytest.mark.parametrize("m_a,n_a,target_a,n_b,target_b", [(1.537, 40, 100, 40, 100),  # about even odds
                                                           (1.55, 60, 120, 50, 60),  # one arm nearly done
                                                           (1.75, 30, 90, 30, 90)])  # likely
def test_the_outlook_at_the_targets_is_what_continuing_gives(conv, m_a, n_a, target_a, n_b, target_b):
    """Continue two exponential arms (every discharge a clog, arm b's mean 1) from today's means to
    their targets, with today's means as the truth: the share of continuations whose repeated interval
    excludes 1 at the targets is the outlook's P(differ) (seeded; 20000 continuations, binomial error
    at most 0.0035, first-order error of the log of a mean of >= 10 new clogs about 0.01)."""
    a = {"m": m_a, "clogs": n_a, "d_eff": n_a, "discharges": n_a, "target": target_a}
    b = {"m": 1.0, "clogs": n_b, "d_eff": n_b, "discharges": n_b, "target": target_b}
    ahead = conv.outlook(math.log(m_a), (a, b))
    se_end = math.sqrt(1 / target_a + 1 / target_b)
    assert ahead["se"] == pytest.approx(se_end)
    assert ahead["rep_high"] == pytest.approx(m_a * math.exp(conv.repeated_z() * se_end))
    rng = np.random.default_rng(31)
    runs = 20000
    end_a = (n_a * m_a + rng.gamma(target_a - n_a, m_a, runs)) / target_a
    end_b = (n_b * 1.0 + rng.gamma(target_b - n_b, 1.0, runs)) / target_b
    differ = (np.abs(np.log(end_a / end_b)) > conv.repeated_z() * se_end).mean()
    assert ahead["p_differ"] == pytest.approx(differ, abs=0.015)


def test_an_arm_at_its_target_adds_nothing_to_the_outlook(conv):
    done = {"m": 2.0, "clogs": 50, "d_eff": 40.0, "discharges": 80, "target": 60}
    ref = {"m": 1.0, "clogs": 50, "d_eff": 40.0, "discharges": 70, "target": 70}
    ahead = conv.outlook(math.log(2.0), (done, ref))
    (pair,) = conv.pair_rows({"paper_ref": done, "paper4000_ref": ref})
    # nothing to come: the interval at the targets is today's, and P(differ) is today's verdict
    assert ahead["rep_low"] == pytest.approx(pair["rep_low"]) and ahead["rep_high"] == pytest.approx(pair["rep_high"])
    assert ahead["p_differ"] == (1.0 if pair["verdict"] == "differ" else 0.0)
    assert conv.outlook(0.0, (done, {**ref, "target": None})) is None  # an arm without a target: no outlook
