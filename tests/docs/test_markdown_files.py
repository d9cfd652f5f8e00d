"""The Markdown files outside docs/ are Markdown, not reStructuredText written into a ``.md`` file.

These are the files a user reads on a forge or in an editor and copies commands from (README,
CONTRIBUTING, the example plugin package, and the README that ``cpfw new plugin`` writes, from its
template). reStructuredText in them renders as one paragraph, with ``--out`` typeset as an en dash
that cannot be pasted into a shell. Checked: no reStructuredText literals (double backticks), no
directives or ``::`` literal-block markers, no setext headings, and commands in fenced blocks.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from cpfw.scaffold import render_plugin

ROOT = Path(__file__).resolve().parents[2]


def markdown_files() -> list[Path]:
    out = subprocess.run(
        ["git", "ls-files", "*.md", "*.md.tmpl"], cwd=ROOT, capture_output=True, text=True
    )
    names = out.stdout.split() if out.returncode == 0 else []
    if not names:  # not a git checkout: the files a user's clone has
        names = ["README.md", "CONTRIBUTING.md", "examples/cpfw_example_plugin/README.md"]
    return [ROOT / n for n in names if not n.startswith("docs/")]


def rst_constructs(text: str) -> list[str]:
    """Lines of ``text`` (outside fenced code) written in reStructuredText rather than Markdown."""
    problems: list[str] = []
    fenced = False
    lines = text.splitlines()
    for i, line in enumerate(lines, 1):
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        if fenced:
            continue
        if "``" in line:
            problems.append(
                f"line {i}: reStructuredText literal (double backticks): {line.strip()}"
            )
        if re.match(r"^\s*\.\. [\w-]+::", line) or line.rstrip().endswith("::"):
            problems.append(
                f"line {i}: reStructuredText directive or literal block: {line.strip()}"
            )
        if i > 1 and re.fullmatch(r"[=\-~^]{3,}", line.strip()) and lines[i - 2].strip():
            problems.append(f"line {i}: setext/reStructuredText heading underline")
        if re.match(r"^ {4}(pip|cpfw|pytest|python) ", line) and not _in_list(lines, i - 1):
            problems.append(
                f"line {i}: a command in an indented block, not a fenced one: {line.strip()}"
            )
    return problems


def _in_list(lines: list[str], idx: int) -> bool:
    """Whether line ``idx`` (0-based) continues a list item (indented under '- ' or '1. ')."""
    for j in range(idx - 1, -1, -1):
        s = lines[j]
        if not s.strip():
            continue
        if re.match(r"^\s*([-*+]|\d+\.)\s", s):
            return True
        if not s.startswith(" "):
            return False
    return False


def test_the_checker_sees_restructuredtext():
    rst = "Title\n=====\n\nUse ``cpfw``::\n\n    cpfw run spec.toml --out results/\n"
    found = rst_constructs(rst)
    assert len(found) == 4, found
    md = "# Title\n\nUse `cpfw`:\n\n```bash\ncpfw run spec.toml --out results/\n```\n"
    assert rst_constructs(md) == []


@pytest.mark.parametrize("path", markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_markdown_files_are_markdown(path):
    assert rst_constructs(path.read_text(encoding="utf-8")) == []


def test_the_plugin_skeleton_readme_is_markdown():
    text = render_plugin("my_plugin", prefix="my", dist="my-plugin")["README.md"]
    assert rst_constructs(text) == []
    assert "```bash\npip install -e .\n" in text
