"""Sphinx configuration of the cpfw docs: sphinx-build -W -b html docs docs/_build/html."""

from __future__ import annotations

import os
import sys
from pathlib import Path

# The gallery runs every example in its fast mode, headless, one BLAS thread (before numpy).
os.environ.setdefault("CPFW_EXAMPLES_FAST", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

HERE = Path(__file__).resolve().parent
sys.path.insert(
    0, str(HERE / "_ext")
)  # cpfw_sphinx: offline MathJax, docstring links, plugin tables

import cpfw  # noqa: E402  (the installed package: pip install -e ".[docs]")

project = "cpfw"
author = "cpfw developers"
copyright = "cpfw developers"  # noqa: A001
release = cpfw.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "sphinx_gallery.gen_gallery",
    "cpfw_sphinx",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = [
    "_build",
    "_drafts",
    "auto_examples/*.ipynb",
    "auto_examples/*.py",
    "auto_examples/*.zip",
    "auto_examples/*.json",
    "auto_examples/*.md5",
    "sg_execution_times.rst",
]

# -- MyST: $...$ and $$...$$ math, ::: fences, (target)= labels ---------------------------------
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3

# -- API reference: autosummary stubs, numpydoc docstrings --------------------------------------
autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_typehints = "none"  # the numpydoc sections carry the types
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_validation_checks: set[str] = set()

# -- the gallery of examples/ ---------------------------------------------------------------------
sphinx_gallery_conf = {
    "examples_dirs": str(HERE.parent / "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"\.py$",  # run every example (in its fast mode, see above)
    "ignore_pattern": r"cpfw_example_plugin|__init__\.py",
    "within_subsection_order": "FileNameSortKey",
    "download_all_examples": False,
    "abort_on_example_error": True,
    "remove_config_comments": True,
    "show_memory": False,
    "write_computation_times": False,
}

# -- HTML -----------------------------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"cpfw {release}"
templates_path = ["_templates"]
# The left sidebar shows the whole site on every page (the theme's section navigation is empty on
# top-level pages).
html_sidebars = {"**": ["sidebar-site-nav"]}
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
}
html_static_path: list[str] = ["_static"]  # cpfw_sphinx adds the staged MathJax
html_css_files = ["cpfw.css"]
# MathJax 3 from the build itself (docs/_ext/cpfw_sphinx.py); the SVG output needs no web fonts.
mathjax3_config = {"svg": {"fontCache": "global"}}
