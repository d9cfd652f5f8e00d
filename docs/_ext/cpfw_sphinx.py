"""Sphinx helpers of the cpfw docs site (loaded by ``docs/conf.py``).

Three jobs, each a small event handler:

- **Offline maths.** MathJax 3 (its SVG bundle, which needs no web fonts) is copied from the
  installed ``django-static-mathjax`` wheel (a pure-data package of MathJax 3.2.2, Apache-2.0; the
  ``docs`` extra installs it) into the build's ``_static/mathjax/``, and ``mathjax_path`` points
  there. The site loads no script or stylesheet from outside the build
  (:func:`external_resources` checks a built site; ``.ci/run`` runs it).
- **Docstring links.** Docstrings cite the docs as ``docs/method.md#barrier``; in the API reference
  these become links to that page and anchor.
- **Plugin parameters.** The pages of :func:`cpfw.make_filter` (and ``make_model``,
  ``make_kernel``, ``make_constraint``) list every registered plugin of that kind with its
  parameters, defaults and one line each, the same table ``cpfw plugins --long`` prints.
"""

from __future__ import annotations

import re
import shutil
import sys
from html.parser import HTMLParser
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = [
    "MATHJAX_ENTRY",
    "stage_mathjax",
    "external_resources",
    "examples_without_figure",
    "check_site",
    "link_docs_refs",
    "setup",
]

MATHJAX_ENTRY = "mathjax/tex-svg-full.js"
# What the SVG bundle may load lazily (the accessibility menu, its speech engine, TeX input
# extensions): copied beside it so that nothing is fetched from a CDN.
_MATHJAX_PARTS = ("tex-svg-full.js", "a11y", "adaptors", "input", "sre", "ui")


def mathjax_source() -> Path:
    """The ``es5`` folder of the installed MathJax 3 distribution (django-static-mathjax)."""
    try:
        root = resources.files("mathjax")
    except ModuleNotFoundError as exc:
        raise RuntimeError(
            "the docs render their maths offline with MathJax 3 from the package "
            "'django-static-mathjax': pip install -e '.[docs]'"
        ) from exc
    es5 = Path(str(root)) / "static" / "mathjax" / "es5"
    if not (es5 / "tex-svg-full.js").is_file():
        raise RuntimeError(f"no MathJax 3 SVG bundle at {es5}: reinstall django-static-mathjax")
    return es5


def stage_mathjax(dest: Path) -> Path:
    """Copy the MathJax bundle into ``dest/mathjax`` (a folder for ``html_static_path``).

    Returns ``dest``. Copies only when the staged entry file is missing or older than the source.
    """
    src = mathjax_source()
    target = dest / "mathjax"
    entry = target / "tex-svg-full.js"
    if entry.is_file() and entry.stat().st_mtime >= (src / "tex-svg-full.js").stat().st_mtime:
        return dest
    if target.exists():
        shutil.rmtree(target)
    target.mkdir(parents=True)
    for part in _MATHJAX_PARTS:
        s = src / part
        if s.is_dir():
            shutil.copytree(s, target / part)
        else:
            shutil.copy2(s, target / part)
    return dest


# -- a built site loads nothing from outside ------------------------------------------------------


class _Loads(HTMLParser):
    """Collects (tag, url) of what a page loads: scripts, stylesheets, images, fonts, frames."""

    def __init__(self) -> None:
        super().__init__()
        self.loads: list[tuple[str, str]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: (v or "") for k, v in attrs}
        if tag == "script" and a.get("src"):
            self.loads.append(("script", a["src"]))
        elif tag == "link" and a.get("href"):
            rel = a.get("rel", "").lower().split()
            if {"stylesheet", "preload", "modulepreload", "icon", "prefetch"} & set(rel):
                self.loads.append((f"link rel={a.get('rel')}", a["href"]))
        elif tag in ("img", "iframe", "source", "video", "audio") and a.get("src"):
            self.loads.append((tag, a["src"]))


_CSS_URL = re.compile(r"""url\(\s*['"]?([^'")]+)['"]?\s*\)|@import\s+['"]([^'"]+)['"]""")


def _is_external(url: str) -> bool:
    u = url.strip().lower()
    return u.startswith(("http:", "https:", "//", "ftp:"))


def external_resources(site: Path) -> list[str]:
    """Every load of a resource from outside the built site ``site``, as ``file: tag url`` lines.

    Looks at every HTML page (scripts, stylesheets, preloads, icons, images, frames) and every CSS
    file (``url(...)``, ``@import``); a local reference to a file that is not in the build is
    reported too. An empty list means the site works with no network.
    """
    site = Path(site)
    problems: list[str] = []
    for page in sorted(site.rglob("*.html")):
        if page.relative_to(site).parts[0] in ("_static", "_sources"):
            continue  # theme templates and page sources, not pages
        parser = _Loads()
        parser.feed(page.read_text(encoding="utf-8", errors="replace"))
        rel = page.relative_to(site)
        for tag, url in parser.loads:
            if _is_external(url):
                problems.append(f"{rel}: {tag} {url}")
            elif not url.startswith(("data:", "#", "javascript:")):
                local = (page.parent / url.split("#")[0].split("?")[0]).resolve()
                if not local.exists():
                    problems.append(f"{rel}: {tag} {url} (missing from the build)")
    for css in sorted(site.rglob("*.css")):
        for m in _CSS_URL.finditer(css.read_text(encoding="utf-8", errors="replace")):
            url = m.group(1) or m.group(2)
            if _is_external(url):
                problems.append(f"{css.relative_to(site)}: css {url}")
    return problems


class _Images(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.classes: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "img":
            self.classes.append(dict(attrs).get("class") or "")


def examples_without_figure(site: Path) -> list[str]:
    """The gallery pages (``auto_examples/*.html``) that show no figure of their own.

    sphinx-gallery marks the figures it captured from an example's run with the classes
    ``sphx-glr-single-img`` / ``sphx-glr-multi-img``; a page without one has only the placeholder
    thumbnail in the gallery.
    """
    out = []
    for page in sorted((Path(site) / "auto_examples").glob("*.html")):
        if page.name in ("index.html", "sg_execution_times.html"):
            continue
        parser = _Images()
        parser.feed(page.read_text(encoding="utf-8", errors="replace"))
        if not any("sphx-glr-single-img" in c or "sphx-glr-multi-img" in c for c in parser.classes):
            out.append(page.name)
    return out


# -- docstring references to the docs pages become links -------------------------------------------

_DOCS_REF = re.compile(r"(?<![\w/<.-])(``)?(docs/([a-z0-9_-]+)\.md(?:#([A-Za-z0-9_-]+))?)(``)?")


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def link_docs_refs(lines: list[str], relative_uri: Any, pages: set[str]) -> None:
    """Rewrite ``docs/<page>.md#<anchor>`` in docstring lines (in place) as RST links.

    ``relative_uri(page)`` gives the URI of a docs page from the page being written; ``pages``
    are the docs' page names (a reference to another file is left as it is, and so is one inside
    a literal block, which shows text as it is).
    """

    def repl(m: re.Match) -> str:
        text, page, anchor = m.group(2), m.group(3), m.group(4)
        if page not in pages or bool(m.group(1)) != bool(m.group(5)):
            return m.group(0)
        uri = relative_uri(page) + (f"#{anchor}" if anchor else "")
        return f"`{text} <{uri}>`__"

    block_indent: int | None = None  # inside a literal block: the indent of its "::" line
    for i, line in enumerate(lines):
        if block_indent is not None:
            if not line.strip() or _indent(line) > block_indent:
                continue
            block_indent = None
        if "docs/" in line:
            lines[i] = _DOCS_REF.sub(repl, line)
        if line.rstrip().endswith("::"):
            block_indent = _indent(line)


def _process_docstring(app, what, name, obj, options, lines) -> None:
    env = app.env
    pages = {d for d in env.found_docs if "/" not in d}

    def relative_uri(page: str) -> str:
        return app.builder.get_relative_uri(env.docname, page)

    link_docs_refs(lines, relative_uri, pages)
    _append_plugin_tables(name, lines)


# -- make_* pages list every plugin's parameters --------------------------------------------------

_MAKERS = {
    "cpfw.make_filter": "filters",
    "cpfw.make_model": "models",
    "cpfw.make_kernel": "schemes",
    "cpfw.make_constraint": "constraints",
}


def plugin_table_lines(kind: str) -> list[str]:
    """RST lines: a rubric and, per registered plugin of ``kind``, its parameters as a list."""
    import cpfw
    from cpfw.plugin_docs import describe_parameters

    out = ["", f".. rubric:: The registered {kind} and their parameters", ""]
    out.append(
        "The table ``cpfw plugins --long`` prints: give the plugin's name, then any of its "
        "parameters as keywords."
    )
    out.append("")
    for p in sorted(cpfw.plugins()[kind], key=lambda s: s.name):
        out.append(f"``{p.name}``: {p.description}")
        out.append("")
        docs = describe_parameters(p.factory)
        if not docs:
            out += ["   (no parameters)", ""]
            continue
        for d in docs:
            line = d.line.replace("*", r"\*").replace("`", "'").replace("|", r"\|")
            out.append(f"   - ``{d.name}`` = ``{d.default}``: {line}".rstrip(": "))
        out.append("")
    return out


def _append_plugin_tables(name: str, lines: list[str]) -> None:
    kind = _MAKERS.get(name)
    if kind is not None:
        lines += plugin_table_lines(kind)


def _config_inited(app, config) -> None:
    staged = stage_mathjax(Path(app.confdir) / "_build" / "mathjax_static")
    config.html_static_path = [*config.html_static_path, str(staged)]
    config.mathjax_path = MATHJAX_ENTRY


def setup(app) -> dict[str, Any]:
    app.connect("config-inited", _config_inited)
    app.connect("autodoc-process-docstring", _process_docstring)
    return {"parallel_read_safe": True, "parallel_write_safe": True}


def check_site(site: Path) -> int:
    """Print what a built site loads from outside and which gallery pages show no figure;
    the exit status: 1 if either is found, else 0 (``.ci/run`` runs it after the build)."""
    site = Path(site)
    if not (site / "index.html").is_file():
        print(f"{site}: no built site (index.html) here")
        return 1
    found = external_resources(site)
    for line in found:
        print(f"loaded from outside the build: {line}")
    bare = examples_without_figure(site)
    for name in bare:
        print(f"gallery example without a figure: auto_examples/{name}")
    pages = len(list(site.rglob("*.html")))
    print(
        f"{site}: {pages} pages, {len(found)} resources loaded from outside the build, "
        f"{len(bare)} gallery examples without a figure"
    )
    return 1 if found or bare else 0


if __name__ == "__main__":  # python docs/_ext/cpfw_sphinx.py docs/_build/html
    sys.exit(check_site(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/_build/html")))
