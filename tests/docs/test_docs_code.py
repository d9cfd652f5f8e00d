"""The Python code blocks of the docs pages run as written (in a scratch directory).

Every block fenced as ``python`` in these pages is executed, in page order, in one namespace per
page, so a page that the API has drifted away from fails here.
"""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib
import pytest

import cpfw

matplotlib.use("Agg")

DOCS = Path(__file__).resolve().parents[2] / "docs"
BLOCK = re.compile(r"^```python\n(.*?)^```", re.MULTILINE | re.DOTALL)
PAGES = ["getting-started.md", "user-guide.md", "plugins.md"]


def blocks(page: str) -> list[str]:
    return BLOCK.findall((DOCS / page).read_text(encoding="utf-8"))


@pytest.mark.parametrize("page", PAGES)
def test_code_blocks_run(page, tmp_path, monkeypatch, capsys):
    code = blocks(page)
    assert code, f"{page} has no python blocks"
    monkeypatch.chdir(tmp_path)
    before = {k: {p.name for p in v} for k, v in cpfw.plugins().items()}
    ns: dict = {"__name__": "__docs__"}
    for i, src in enumerate(code):
        if "@cpfw.hookimpl\ndef " in src:  # a module-level hook shown for its form only
            continue
        try:
            exec(compile(src, f"{page}[block {i}]", "exec"), ns)
        except Exception as exc:
            raise AssertionError(f"{page}, python block {i} failed:\n{src}") from exc
    after = {k: {p.name for p in v} for k, v in cpfw.plugins().items()}
    assert after == before, "a page left a runtime registration behind"
    assert capsys.readouterr().out  # the blocks print what they show


def test_the_block_pattern_finds_fenced_python():
    text = "x\n```python\nprint(1)\n```\n```toml\na = 1\n```\n"
    assert BLOCK.findall(text) == ["print(1)\n"]
