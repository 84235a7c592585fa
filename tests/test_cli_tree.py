"""The command tree (docs/decisions/0018-command-tree.md): commands grouped by task, the old names kept
for one release as aliases built from the same parser, which run the same and print one deprecation line."""

import argparse
import json
import shutil

import pandas as pd
import pytest

import hopperlab.cli as hopperlab_cli

from helpers import build_run

#: old name -> the command it now is (the table of decision 0018).
ALIASES = {"init-bench": ("bench", "init"), "check": ("bench", "check"), "acquire": ("bench", "acquire"),
           "analyze": ("bench", "analyze"), "acquire-images": ("rig", "acquire"), "rig-hclog": ("rig", "hclog")}
#: every group and its commands, in --help order.
GROUPS = {"bench": ["init", "devices", "check", "acquire", "watch", "analyze"], "rig": ["acquire", "hclog"],
          "sim": ["run", "sweep", "analyze"], "audio": ["durations"], "imaging": ["hclog"], "friction": ["mu"]}
TOP = ["demo", "bench", "rig", "summarize", "compare", "sim", "audio", "imaging", "friction"]


def _subparsers(parser):
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return action


def _deprecation(old):
    new = " ".join(ALIASES[old])
    return (f"hopperlab: warning: 'hopperlab {old}' is deprecated and goes in the next release; "
            f"use 'hopperlab {new}'\n")


def _without_deprecation(err, old):
    """``err`` with its deprecation line removed; fails unless there was exactly one, first."""
    assert err.startswith(_deprecation(old)), err
    assert err.count("deprecated") == 1, err
    return err[len(_deprecation(old)):]


def _steady(err):
    """``err`` without progress lines (written every 10 s when stderr is not a terminal: how many
    depends on the machine's load, not on the command)."""
    return "".join(line for line in err.splitlines(keepends=True) if "elapsed" not in line)


def test_top_level_help_lists_the_groups_and_names_the_old_names_apart(hopperlab):
    with pytest.raises(SystemExit) as exit_:
        hopperlab("--help")
    assert exit_.value.code == 0
    parser = hopperlab_cli.build_parser()
    listed = [a.dest for a in _subparsers(parser)._choices_actions]
    assert listed == TOP  # the old names are not in the command list ...
    epilog = parser.epilog.splitlines()
    assert epilog[0] == "old names, accepted for this release (each prints its new name):"
    # ... they are in the epilog, one line each, with the command they now are
    assert sorted(line.split()[0] for line in epilog[1:]) == sorted(ALIASES)
    for line in epilog[1:]:
        old, arrow, *new = line.split()
        assert arrow == "->" and new == ["hopperlab", *ALIASES[old]]


@pytest.mark.parametrize("group", GROUPS)
def test_help_of_every_group_and_command(hopperlab, group):
    parser = hopperlab_cli.build_parser()
    sub = _subparsers(_subparsers(parser).choices[group])
    assert [a.dest for a in sub._choices_actions] == GROUPS[group]
    with pytest.raises(SystemExit) as exit_:
        hopperlab(group, "--help")
    assert exit_.value.code == 0
    for command in GROUPS[group]:
        with pytest.raises(SystemExit) as exit_:
            hopperlab(group, command, "--help")
        assert exit_.value.code == 0
    # a group alone is a usage error that names its commands
    with pytest.raises(SystemExit) as exit_:
        hopperlab(group)
    assert exit_.value.code == 2


def test_help_texts(cli):
    r = cli("bench", "--help")
    assert r.returncode == 0 and r.stderr == ""
    for command in GROUPS["bench"]:
        assert f"\n    {command} " in r.stdout
    r = cli("acquire", "--help")  # an alias's help is its command's, saying it is an old name
    assert r.returncode == 0 and r.stdout.startswith("usage: hopperlab acquire [-h] --config BENCH.toml")
    assert "Deprecated name of 'hopperlab bench acquire' (removed in the next release)." in r.stdout


@pytest.mark.parametrize("old", ALIASES)
def test_an_alias_is_its_command_s_own_parser(old):
    """Same options (the same argparse actions: names, defaults, choices, required) and the same function."""
    parser = hopperlab_cli.build_parser()
    top = _subparsers(parser).choices
    group, command = ALIASES[old]
    new = _subparsers(top[group]).choices[command]
    alias = top[old]
    assert alias._actions == new._actions  # the very same objects, so the same options
    assert alias.get_default("func") is new.get_default("func")
    assert alias.get_default("replaced_by") == f"hopperlab {group} {command}"
    assert new.get_default("replaced_by") is None


def test_init_bench_and_check_aliases(hopperlab, tmp_path):
    results = {}
    for argv in (("bench", "init"), ("init-bench",)):
        results[argv] = hopperlab(*argv, tmp_path, "--no-scan", "--force")
    (rc, out, err), (rc_old, out_old, err_old) = results.values()
    assert rc == rc_old == 0 and "Wrote " in out and out_old == out
    assert _without_deprecation(err_old, "init-bench") == err
    config = tmp_path / "bench.toml"
    config.write_text(config.read_text().replace('device = ""', 'device = "no-such-input"'))
    rc, out, err = hopperlab("bench", "check", "--config", config, "--seconds", "0.2")
    rc_old, out_old, err_old = hopperlab("check", "--config", config, "--seconds", "0.2")
    assert rc == rc_old == 1  # no device configured: the exit code of a problem, for both names
    assert out_old == out and out.splitlines()[-1] == "3 device(s) need attention: hammer, balance, microphone"
    assert _without_deprecation(err_old, "check") == err


def test_acquire_alias_same_errors(hopperlab, data_samples, tmp_path):
    for args, words in ((("--config", data_samples / "bench.toml", "--resume"), "--resume needs --out RUN"),
                        (("--config", tmp_path / "missing.toml", "--simulate"), "missing.toml")):
        rc, out, err = hopperlab("bench", "acquire", *args)
        rc_old, out_old, err_old = hopperlab("acquire", *args)
        assert rc == rc_old == 2 and out == out_old == ""
        assert err.startswith("hopperlab: error: ") and words in err and err.count("\n") == 1
        assert _without_deprecation(err_old, "acquire") == err
    with pytest.raises(SystemExit) as exit_:  # a usage error stays a usage error (exit 2), the alias's usage
        hopperlab("acquire", "--simulate")
    assert exit_.value.code == 2


def test_analyze_alias_same_result(hopperlab, tmp_path):
    run = build_run(tmp_path / "a")
    old = tmp_path / "b"
    shutil.copytree(run, old)
    rc, out, err = hopperlab("bench", "analyze", run, "--format", "json", "-q")
    rc_old, out_old, err_old = hopperlab("analyze", old, "--format", "json", "-q")
    assert rc == rc_old == 0 and err == ""
    assert _without_deprecation(err_old, "analyze") == ""
    doc = json.loads(out)
    assert doc["params"]["run"] == str(run) and doc["n_strikes"] == 4 and doc["n_flows"] == 4
    assert json.loads(out_old.replace(str(old), str(run))) == doc  # the same summary, but for the run's path
    assert (old / "discharges.csv").read_text() == (run / "discharges.csv").read_text()


def test_rig_aliases_same_result(hopperlab, data_samples, tmp_path):
    config = data_samples / "rig" / "rig.toml"
    new, old = tmp_path / "new", tmp_path / "old"
    rc, out, err = hopperlab("rig", "acquire", "--config", config, "--simulate", "--out", new)
    rc_old, out_old, err_old = hopperlab("acquire-images", "--config", config, "--simulate", "--out", old)
    assert rc == rc_old == 0
    assert out == f"{new}: complete, 12 image(s) over 3 height(s)\n" and out_old == out.replace(str(new), str(old))
    assert _steady(_without_deprecation(err_old, "acquire-images")).replace(str(old), str(new)) == _steady(err)
    clock = ["host_time_s", "utc"]  # when each image was taken: the only columns that differ
    images, images_old = (pd.read_csv(d / "images.csv").drop(columns=clock) for d in (new, old))
    assert len(images) == 12 and images_old.equals(images)
    rc, out, err = hopperlab("rig", "hclog", new)
    rc_old, out_old, err_old = hopperlab("rig-hclog", old)
    assert rc == rc_old == 0 and out_old == out and out.startswith("obstacle_height_d,")
    assert _steady(_without_deprecation(err_old, "rig-hclog")) == _steady(err)
    for name in ("hclog_images.csv", "hclog_by_height.csv", "p_hclog_by_height.csv"):
        assert (old / name).read_text() == (new / name).read_text()
