import json
import math
from pathlib import Path

import numpy as np
import pytest

from hopperlab.errors import InputError
from hopperlab.fileio import AppendCSV, atomic_write, atomic_write_json


def test_atomic_write_leaves_no_temp(tmp_path):
    atomic_write(tmp_path / "a.txt", "hello")
    atomic_write(tmp_path / "a.txt", "world")
    assert (tmp_path / "a.txt").read_text() == "world"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_atomic_json_nan_becomes_null(tmp_path):
    atomic_write_json(tmp_path / "x.json", {"a": math.nan, "b": np.float64(2.5), "c": np.arange(2)})
    assert json.loads((tmp_path / "x.json").read_text()) == {"a": None, "b": 2.5, "c": [0, 1]}


def test_append_csv_resume_and_header_check(tmp_path):
    p = tmp_path / "log.csv"
    with AppendCSV(p, ["a", "b"]) as log:
        log.write({"a": 1, "b": True})
    with open(p, "a") as fh:
        fh.write("2,tr")  # torn row from a crash
    with AppendCSV(p, ["a", "b"]) as log:
        log.write({"a": 3})
        log.write({"a": np.float64(1.5), "b": np.bool_(False)})
    assert p.read_text() == "a,b\n1,true\n3,\n1.5,false\n"
    with pytest.raises(InputError, match="header"):
        AppendCSV(p, ["x"])
    with AppendCSV(p, ["a", "b"]) as log, pytest.raises(KeyError):
        log.write({"zz": 1})


def test_check_outputs_refuses_what_cannot_or_must_not_be_written(tmp_path):
    from hopperlab.errors import InputError
    from hopperlab.fileio import check_outputs

    data = tmp_path / "rec.wav"
    data.write_bytes(b"RIFF")
    (tmp_path / "alias.wav").symlink_to(data)
    old = tmp_path / "old.csv"
    old.write_text("a\n")
    cases = [(tmp_path, "is a directory"), (data, "also an input"), (tmp_path / "alias.wav", "also an input"),
             (old, "exists; use --force"), (tmp_path / "no" / "x.csv", "is not a directory"),
             (Path("/proc/x.csv"), "cannot write there")]
    for out, words in cases:
        with pytest.raises(InputError, match=words):
            check_outputs([out], inputs=[data])
    with pytest.raises(InputError, match="also an input"):
        check_outputs([data], inputs=[data], force=True)  # --force never allows writing over an input
    check_outputs([old, tmp_path / "new.csv", None, "-"], inputs=[data], force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["alias.wav", "old.csv", "rec.wav"]  # no probe left


def test_a_failed_atomic_write_leaves_no_temp_file(tmp_path):
    from hopperlab.fileio import atomic_write

    target = tmp_path / "out"
    target.mkdir()  # the rename onto a directory fails after the temp file was written
    with pytest.raises(OSError):
        atomic_write(target, "text")
    assert [p.name for p in tmp_path.iterdir()] == ["out"] and list(target.iterdir()) == []


def test_read_text_says_a_directory_is_one():
    from hopperlab.errors import ConfigError
    from hopperlab.fileio import read_json_object, read_text

    with pytest.raises(InputError, match=r"^\S+: is a directory, not a text CSV file$"):
        read_text(tmp := Path(__file__).parent, "a text CSV file")
    with pytest.raises(ConfigError, match=f"^{tmp}: is a directory, not a UTF-8 JSON file$"):
        read_json_object(tmp, error=ConfigError)
    with pytest.raises(InputError, match=r": no such config file$"):
        read_text(tmp / "nothing.toml", noun="config file")
