"""The docs site's own machinery (docs/_ext/cpfw_sphinx.py): offline maths, docstring links,
plugin tables, and the checks ``.ci/run`` applies to the full build.

A small site is built here with the real ``docs/conf.py`` settings (theme, MyST, MathJax, the
extension; without the gallery and the API pages, which the full build in CI covers), and its
pages are checked to load nothing from outside the build.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[2] / "docs"
sys.path.insert(0, str(DOCS / "_ext"))

pytest.importorskip("sphinx", reason="the docs extra: pip install -e '.[docs]'")
import cpfw_sphinx  # noqa: E402


def test_the_checker_finds_external_and_missing_loads(tmp_path):
    (tmp_path / "_static").mkdir()
    (tmp_path / "_static" / "ok.js").write_text("")
    (tmp_path / "index.html").write_text(
        '<html><head><script src="_static/ok.js"></script>'
        '<script src="https://cdn.jsdelivr.net/npm/mathjax@4/tex-mml-chtml.js"></script>'
        '<link rel="stylesheet" href="//fonts.googleapis.com/css?family=Lato">'
        '<link rel="stylesheet" href="_static/gone.css">'
        '<a href="https://example.org/">a link is not a load</a></head></html>'
    )
    (tmp_path / "_static" / "s.css").write_text("@import 'https://x.org/a.css'; a{b:url(ok.js)}")
    found = cpfw_sphinx.external_resources(tmp_path)
    assert len(found) == 4, found
    assert any("cdn.jsdelivr.net" in f for f in found)
    assert any("fonts.googleapis.com" in f for f in found)
    assert any("gone.css (missing from the build)" in f for f in found)
    assert any("css https://x.org/a.css" in f for f in found)


def test_the_checker_finds_gallery_pages_without_a_figure(tmp_path):
    gal = tmp_path / "auto_examples"
    gal.mkdir()
    (gal / "index.html").write_text("<img src='thumb.png'>")
    (gal / "drawn.html").write_text('<img class="sphx-glr-single-img" src="a.png">')
    (gal / "bare.html").write_text('<img class="logo" src="logo.png">')
    assert cpfw_sphinx.examples_without_figure(tmp_path) == ["bare.html"]


#: a citation of a page that does not exist, split so that tests/docs/test_docs_citations.py
#: (which reads every tracked file) does not take it for a broken citation
NOT_A_PAGE = "docs/" + "nothere.md#x"


def test_docstring_references_become_links():
    lines = [
        "Formulas: docs/method.md#barrier and ``docs/architecture.md#results``.",
        f"Not a page: {NOT_A_PAGE}; a path like src/docs/method.md stays.",
        "Example::",
        "",
        "    see docs/method.md#barrier",  # a literal block shows text as it is
        "After the block: docs/method.md.",
    ]
    uri = {"method": "../method.html", "architecture": "../architecture.html"}
    cpfw_sphinx.link_docs_refs(lines, lambda page: uri[page], {"method", "architecture"})
    assert lines[0] == (
        "Formulas: `docs/method.md#barrier <../method.html#barrier>`__ and "
        "`docs/architecture.md#results <../architecture.html#results>`__."
    )
    assert lines[1] == f"Not a page: {NOT_A_PAGE}; a path like src/docs/method.md stays."
    assert lines[4] == "    see docs/method.md#barrier"
    assert lines[5] == "After the block: `docs/method.md <../method.html>`__."


def test_make_filter_page_lists_every_filter_and_its_parameters():
    import cpfw

    lines = cpfw_sphinx.plugin_table_lines("filters")
    text = "\n".join(lines)
    for spec in cpfw.plugins()["filters"]:
        assert f"``{spec.name}``: " in text, spec.name
    assert "``N`` = " in text and "``resampler`` = " in text


def test_mathjax_is_staged_from_the_installed_bundle(tmp_path):
    staged = cpfw_sphinx.stage_mathjax(tmp_path)
    entry = staged / cpfw_sphinx.MATHJAX_ENTRY
    assert entry.is_file() and entry.stat().st_size > 1_000_000  # the whole SVG bundle
    assert (staged / "mathjax" / "input").is_dir()


@pytest.fixture(scope="module")
def small_site(tmp_path_factory):
    from sphinx.application import Sphinx

    src = tmp_path_factory.mktemp("src")
    (src / "conf.py").write_text(
        f"import sys\n"
        f"_conf = {str(DOCS / 'conf.py')!r}\n"
        "_ns = {'__file__': _conf, '__name__': 'conf'}\n"
        "exec(compile(open(_conf).read(), _conf, 'exec'), _ns)\n"
        "globals().update({k: v for k, v in _ns.items() if not k.startswith('_')})\n"
        "extensions = [e for e in extensions if e not in "
        "('sphinx_gallery.gen_gallery', 'sphinx.ext.autosummary')]\n"
        f"html_static_path = [{str(DOCS / '_static')!r}]\n"
        f"templates_path = [{str(DOCS / '_templates')!r}]\n"
        "exclude_patterns = []\n"
    )
    (src / "index.md").write_text(
        "# A page\n\n```{toctree}\nmaths\n```\n\nInline $g_n(x) \\propto e^{-J}$.\n"
    )
    (src / "maths.md").write_text(
        "# Maths\n\n$$\\log Z_n = \\log \\sum_i w_{n-1}^i g_n(x_n^i)$$\n\n"
        "| a | b |\n|---|---|\n| 1 | 2 |\n"
    )
    out = tmp_path_factory.mktemp("html")
    app = Sphinx(
        str(src),
        str(src),
        str(out),
        str(out / ".doctrees"),
        "html",
        status=None,
        warningiserror=True,
        freshenv=True,
    )
    app.build()
    return out


def test_a_built_page_loads_nothing_from_outside(small_site):
    assert cpfw_sphinx.external_resources(small_site) == []
    page = (small_site / "maths.html").read_text(encoding="utf-8")
    assert "_static/mathjax/tex-svg-full.js" in page
    assert "cdn.jsdelivr.net" not in page and "mathjax@" not in page
    assert (small_site / "_static" / "mathjax" / "tex-svg-full.js").is_file()
    assert (small_site / "_static" / "cpfw.css").is_file()  # wide tables scroll


def test_the_site_navigation_is_on_top_level_pages(small_site):
    page = (small_site / "maths.html").read_text(encoding="utf-8")
    nav = page[page.index('aria-label="Site Navigation"') :]
    assert "maths.html" in nav[:4000] or 'href="#"' in nav[:4000]
    assert "Maths" in nav[:4000]


def test_check_site_passes_the_small_site(small_site, capsys):
    assert cpfw_sphinx.check_site(small_site) == 0
    assert "0 resources loaded from outside the build" in capsys.readouterr().out


def test_conf_points_mathjax_into_the_build():
    spec = importlib.util.spec_from_file_location(
        "cpfw_sphinx_again", DOCS / "_ext" / "cpfw_sphinx.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.MATHJAX_ENTRY == "mathjax/tex-svg-full.js"
    assert "cpfw_sphinx" in (DOCS / "conf.py").read_text(encoding="utf-8")
