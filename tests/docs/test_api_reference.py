"""The API reference lists every public function of :mod:`cpfw` in its top-level table.

``docs/api/index.rst`` is written by hand; this keeps it whole as the public API grows (a function
added to ``cpfw.__all__`` without a line there fails here, naming it).
"""

from __future__ import annotations

import inspect
import re
from pathlib import Path

import cpfw

INDEX = Path(__file__).resolve().parents[2] / "docs" / "api" / "index.rst"
# documented under another name on that page (the text says so)
ELSEWHERE = {"simulate": "cpfw.simulate.simulate"}


def top_level_table() -> set[str]:
    text = INDEX.read_text(encoding="utf-8")
    head = text.index("The top-level functions")
    block = text[head : text.index("The core modules")]
    return set(re.findall(r"^   cpfw\.(\w+)$", block, re.M))


def test_every_public_function_is_in_the_top_level_table():
    listed = top_level_table()
    public = {n for n in cpfw.__all__ if inspect.isfunction(getattr(cpfw, n))}
    missing = sorted(public - listed - set(ELSEWHERE))
    assert not missing, f"docs/api/index.rst lacks {missing} in 'The top-level functions'"
    text = INDEX.read_text(encoding="utf-8")
    for name, target in ELSEWHERE.items():
        assert target in text, name
    assert "load_estimates" in listed  # the one a user missed


def test_the_table_names_only_what_exists():
    for name in top_level_table():
        assert hasattr(cpfw, name), f"docs/api/index.rst lists cpfw.{name}, which does not exist"
