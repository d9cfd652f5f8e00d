"""Every citation of the docs in the repository points at a page and an anchor that exist.

A citation is ``docs/<page>.md#<anchor>`` in any tracked text file (docstrings, comments, specs,
tests, README, CONTRIBUTING); the anchor is a MyST explicit target ``(anchor)=`` on its own line
in that page. No file may point outside the repository (the founding design notes or the
shared folder beside it).
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CITATION = re.compile(r"docs/([A-Za-z0-9_\-]+)\.md#([A-Za-z0-9_\-]+)")
TARGET = re.compile(r"^\(([A-Za-z0-9_\-]+)\)=\s*$", re.MULTILINE)
# written in two pieces so that this file does not match itself
FORBIDDEN = ("DESIGN" + ".md", "../" + "shared", "shared" + "/DESIGN", "/work/" + "shared")
TEXT_SUFFIXES = {".py", ".md", ".toml", ".txt", ".rst", ".cfg", ".tmpl", ".yml", ".yaml", ""}


def tracked_files() -> list[Path]:
    try:
        out = subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        names = out.splitlines()
    except (OSError, subprocess.CalledProcessError):  # not a git checkout (an sdist)
        names = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*") if p.is_file()]
        names = [n for n in names if not n.startswith((".git", "docs/_build", "docs/auto_"))]
    files = [ROOT / n for n in names]
    return [p for p in files if p.is_file() and p.suffix in TEXT_SUFFIXES]


def read(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        return ""


def anchors_of(page: Path) -> set[str]:
    return set(TARGET.findall(read(page)))


def citations() -> list[tuple[str, int, str, str]]:
    found = []
    for path in tracked_files():
        for lineno, line in enumerate(read(path).splitlines(), start=1):
            for m in CITATION.finditer(line):
                found.append((str(path.relative_to(ROOT)), lineno, m.group(1), m.group(2)))
    return found


def test_the_repository_cites_the_docs():
    # the rewrite from the old design notes left many citations; losing them all is a bug too
    assert len(citations()) > 40


def test_every_cited_page_and_anchor_exists():
    cache: dict[str, set[str] | None] = {}
    broken = []
    for where, lineno, page, anchor in citations():
        if page not in cache:
            p = ROOT / "docs" / f"{page}.md"
            cache[page] = anchors_of(p) if p.is_file() else None
        targets = cache[page]
        if targets is None:
            broken.append(f"{where}:{lineno}: docs/{page}.md does not exist")
        elif anchor not in targets:
            broken.append(
                f"{where}:{lineno}: docs/{page}.md has no target ({anchor})=; "
                f"it has {', '.join(sorted(targets))}"
            )
    assert not broken, "\n".join(broken)


def test_no_file_points_outside_the_repository():
    bad = []
    for path in tracked_files():
        for lineno, line in enumerate(read(path).splitlines(), start=1):
            for word in FORBIDDEN:
                if word in line:
                    bad.append(f"{path.relative_to(ROOT)}:{lineno}: mentions {word!r}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize(
    "page, anchors",
    [
        (
            "method",
            "continuous-discrete-model constrained-model constraint-sets rejection barrier "
            "guided-barrier truncated-likelihood auxiliary-pf ensemble-filters lorenz96 "
            "nonlinear-observations sde-schemes calibration-scores",
        ),
        (
            "architecture",
            "layout protocols hooks shapes-and-seeding results running-at-scale public-api "
            "failures storage",
        ),
        ("performance", "speed"),
    ],
)
def test_the_agreed_anchors_exist(page, anchors):
    have = anchors_of(ROOT / "docs" / f"{page}.md")
    assert set(anchors.split()) <= have, set(anchors.split()) - have


def test_the_checker_catches_a_broken_citation(tmp_path):
    page = tmp_path / "method.md"
    page.write_text("(barrier)=\n## The barrier\n", encoding="utf-8")
    assert anchors_of(page) == {"barrier"}
    text = "see docs/method.md#barrier and docs/" + "method.md#no-such-anchor"
    cited = [m.groups() for m in CITATION.finditer(text)]
    assert cited == [("method", "barrier"), ("method", "no-such-anchor")]
    assert [a for _, a in cited if a not in anchors_of(page)] == ["no-such-anchor"]
