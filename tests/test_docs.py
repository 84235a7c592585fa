"""README.md and docs/*.md as they are read: every command block runs, every relative link resolves.

Each fenced block says what it is (```sh, ```python, ```toml or ```text). The ```sh and ```python
blocks of a page run in order, as a reader would type them, in a fresh copy of the checkout (so
``data_samples/...`` paths work and nothing is written into the real one) with ``hopperlab`` and
``python`` of this environment on PATH; each must exit 0. A block that cannot run here carries,
on the line just above it, ``<!-- needs: KIND: reason -->`` with KIND one of :data:`NEEDS_KINDS`
and a reason in words; nothing else is left out. ```toml blocks must parse. docs/decisions/ are
records of what was decided and measured: their links are checked, their blocks are not run.
"""

import os
import re
import shutil
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
LINKED = PAGES + sorted((REPO / "docs" / "decisions").glob("*.md"))
LANGS = {"sh", "python", "toml", "text"}
RUN = {"sh", "python"}
#: why a block may not run in the test: a device, minutes of CPU, a cluster, or the user's own files.
NEEDS_KINDS = ("hardware", "long", "cluster", "input")
_NEEDS = re.compile(r"^<!-- needs: (?P<kind>[a-z]+): (?P<reason>.*\S.*?) -->$")
_FENCE = re.compile(r"^(?P<indent>\s*)(?P<fence>```+|~~~+)(?P<info>.*)$")
#: what a copy of the checkout leaves out: this environment, caches, build and demo outputs.
_NOT_COPIED = shutil.ignore_patterns(".git", ".venv", "__pycache__", "*.egg-info", "build", ".pytest_cache",
                                     ".hypothesis", "demo_out", "out")


@dataclass
class Block:
    page: Path
    line: int  # 1-based line of the opening fence
    lang: str
    text: str
    needs: str = None  # the marker's kind, or None
    reason: str = None

    def where(self):
        return f"{self.page.relative_to(REPO)}:{self.line}"


def blocks(page):
    """The fenced blocks of ``page``, each with the ``needs`` marker written just above it."""
    lines = page.read_text().splitlines()
    out, i = [], 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        end = next(j for j in range(i + 1, len(lines)) if lines[j].strip() == m["fence"])
        body = [line[len(m["indent"]):] if line.startswith(m["indent"]) else line for line in lines[i + 1:end]]
        block = Block(page, i + 1, m["info"].strip(), "\n".join(body) + "\n")
        above = lines[i - 1].strip() if i else ""
        if above.startswith("<!-- needs"):
            marker = _NEEDS.match(above)
            assert marker, f"{block.where()}: malformed marker {above!r} (<!-- needs: KIND: reason -->)"
            block.needs, block.reason = marker["kind"], marker["reason"]
        out.append(block)
        i = end + 1
    return out


def _id(page):
    return str(page.relative_to(REPO))


def test_every_block_says_what_it_is_and_every_marker_why():
    found = [b for page in PAGES for b in blocks(page)]
    assert len(found) > 30  # the pages have blocks (the parser finds them: 33 when written)
    bad = [f"{b.where()}: ```{b.lang}" for b in found if b.lang not in LANGS]
    assert not bad, f"blocks without one of {sorted(LANGS)} after the fence: {bad}"
    for b in found:
        if b.needs:
            assert b.needs in NEEDS_KINDS, f"{b.where()}: needs {b.needs!r}: not one of {NEEDS_KINDS}"
            assert b.lang in RUN, f"{b.where()}: a needs marker on a ```{b.lang} block, which never runs"
            assert len(b.reason.split()) >= 3, f"{b.where()}: say why in words: {b.reason!r}"
    stray = []
    for page in PAGES:
        lines = page.read_text().splitlines()
        stray += [f"{_id(page)}:{n + 1}" for n, line in enumerate(lines)
                  if "<!-- needs" in line and not (n + 1 < len(lines) and _FENCE.match(lines[n + 1]))]
    assert not stray, f"needs markers not just above a block: {stray}"


def test_toml_blocks_parse():
    for page in PAGES:
        for b in blocks(page):
            if b.lang == "toml":
                try:
                    tomllib.loads(b.text)
                except tomllib.TOMLDecodeError as exc:
                    pytest.fail(f"{b.where()}: {exc}")


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES, ids=_id)
def test_the_commands_of_each_page_run(page, tmp_path):
    todo = [b for b in blocks(page) if b.lang in RUN and not b.needs]
    if not todo:
        assert any(b.needs for b in blocks(page)) or not any(b.lang in RUN for b in blocks(page))
        return
    checkout = tmp_path / "checkout"
    shutil.copytree(REPO, checkout, ignore=_NOT_COPIED)
    bindir = Path(sys.executable).parent
    assert (bindir / "hopperlab").exists(), f"no hopperlab script next to {sys.executable}: run make setup"
    env = {**os.environ, "PATH": f"{bindir}{os.pathsep}{os.environ.get('PATH', '')}", "MPLBACKEND": "Agg"}
    for b in todo:
        cmd = ["bash", "-e", "-o", "pipefail", "-c", b.text] if b.lang == "sh" else [sys.executable, "-c", b.text]
        done = subprocess.run(cmd, cwd=checkout, env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, (f"{b.where()} exited {done.returncode}:\n{b.text}\n-- stdout:\n"
                                      f"{done.stdout[-3000:]}\n-- stderr:\n{done.stderr[-3000:]}")


_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def test_relative_links_point_to_files_in_the_checkout():
    bad = []
    for page in LINKED:
        text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)  # links are in the prose, not in code
        for target in _LINK.findall(text):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue  # a URL or an anchor of the same page
            path = (page.parent / target.split("#")[0]).resolve()
            if not path.exists() or REPO not in path.parents:
                bad.append(f"{_id(page)}: {target}")
    assert not bad, f"links to no file of the checkout: {bad}"


def test_readme_is_an_entry():
    lines = (REPO / "README.md").read_text().splitlines()
    assert len(lines) < 200
    links = set(_LINK.findall((REPO / "README.md").read_text()))
    for page in sorted((REPO / "docs").glob("*.md")):
        assert f"docs/{page.name}" in links, f"README does not link to docs/{page.name}"
