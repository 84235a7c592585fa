"""Every example in a docstring runs: each module of the package that has one is doctested here.

The modules are found by their text (a line starting ``>>>`` that is not ``+SKIP``: the hardware
examples are), so a module that gains an example is tested without editing this file.
"""

import doctest
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SKIP = {"tests", "bench", "data_samples", "docs", ".venv"}


def _modules_with_examples():
    names = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        if rel.parts[0] in SKIP or rel.parts[0].startswith("."):
            continue
        if re.search(r"^\s*>>> (?!.*doctest: \+SKIP)", path.read_text(encoding="utf-8"), re.MULTILINE):
            names.append(".".join(("hopperlab", *rel.with_suffix("").parts)))
    return names


MODULES = _modules_with_examples()


def test_the_modules_with_examples_are_found():
    # the ones known when this test was written; more are welcome
    assert {"hopperlab.analysis.geometry", "hopperlab.analysis.stats", "hopperlab.analysis.scan",
            "hopperlab.analysis.beverloo", "hopperlab.acquisition.virtual_hopper"} <= set(MODULES)
    assert "hopperlab.acquisition.balance" not in MODULES  # its one example needs the balance


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
