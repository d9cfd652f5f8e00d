"""``cpfw new plugin NAME``: write a ready third-party plugin package.

The skeleton (templates in ``cpfw/templates/plugin``) is a complete package::

    NAME/pyproject.toml          entry points in the ``cpfw`` group, one per plugin module
    NAME/README.md
    NAME/NAME/__init__.py
    NAME/NAME/model.py           model plugin NAME_ou (an SDEModel subclass)
    NAME/NAME/scheme.py          scheme plugin NAME_heun (a Kernel)
    NAME/NAME/constraint.py      constraint plugin NAME_box (a Constraint and its ConstrainedKernel)
    NAME/NAME/spec.toml          a harness spec that uses the three by name
    NAME/tests/test_plugins.py

``pip install -e NAME`` and ``pytest`` in it pass as generated. The plugin author's guide
(docs/plugins.md) explains each file.
"""

from __future__ import annotations

import functools
import importlib.machinery
import importlib.metadata
import keyword
import os
import re
import sys
from importlib import resources
from pathlib import Path

from .errors import ParameterError

__all__ = ["TEMPLATES", "render_plugin", "write_plugin", "add_commands", "check_name_is_free"]

#: template file (under cpfw/templates/plugin) -> output path; ``{package}`` is the package name.
TEMPLATES = {
    "pyproject.toml.tmpl": "pyproject.toml",
    "README.md.tmpl": "README.md",
    "__init__.py.tmpl": "{package}/__init__.py",
    "model.py.tmpl": "{package}/model.py",
    "scheme.py.tmpl": "{package}/scheme.py",
    "constraint.py.tmpl": "{package}/constraint.py",
    "spec.toml.tmpl": "{package}/spec.toml",
    "tests/test_plugins.py.tmpl": "tests/test_plugins.py",
}

_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")


def check_package_name(name: str, parameter: str = "name") -> str:
    """Return ``name`` if it is a lower-case Python identifier usable as a package name."""
    if not isinstance(name, str) or not _NAME_RE.match(name) or keyword.iskeyword(name):
        raise ParameterError(
            parameter,
            f"must be a lower-case Python identifier (letters, digits, '_'; starting with a "
            f"letter), e.g. 'mylab'; got {name!r}",
        )
    if name in ("cpfw", "cpfw_plugins", "test", "tests"):
        raise ParameterError(parameter, f"{name!r} is taken; choose another package name")
    return name


def _canonical(dist: str) -> str:
    return re.sub(r"[-_.]+", "-", dist).lower()


@functools.lru_cache(maxsize=1)
def _installed() -> tuple[dict[str, list[str]], dict[str, str]]:
    """({top-level module: [distributions]}, {canonical distribution name: name}), read once."""
    dists = {}
    for dist in importlib.metadata.distributions():
        dname = dist.metadata["Name"] or ""
        dists.setdefault(_canonical(dname), dname)
    return importlib.metadata.packages_distributions(), dists


def name_owner(name: str) -> str | None:
    """What already owns the import or distribution name ``name``, or None when it is free.

    Looked at: the standard library and the built-in modules, the top-level modules of every
    installed distribution, the installed distribution names (``_`` and ``-`` alike), and any
    module importable from ``sys.path`` without the current directory (where the skeleton goes).
    """
    if name in sys.stdlib_module_names or name in sys.builtin_module_names:
        return "a module of Python's standard library"
    modules, dists = _installed()
    if modules.get(name):
        return f"a module of the installed distribution {modules[name][0]!r}"
    if _canonical(name) in dists:
        return f"the installed distribution {dists[_canonical(name)]!r}"
    here = {"", ".", os.getcwd()}
    path = [p for p in sys.path if p not in here and os.path.abspath(p) != os.getcwd()]
    spec = importlib.machinery.PathFinder.find_spec(name, path)
    if spec is not None:
        where = spec.origin or next(iter(spec.submodule_search_locations or []), "?")
        return f"an importable module ({where})"
    return None


def check_name_is_free(name: str, parameter: str = "name") -> str:
    """Refuse (ParameterError) a package name that an importable module or an installed
    distribution already has: ``pip install -e NAME`` would shadow or replace it (``cpfw new
    plugin pytest`` would replace the user's pytest)."""
    owner = name_owner(name)
    if owner is not None:
        raise ParameterError(
            parameter,
            f"{name!r} is taken: it is {owner}; installing the skeleton would shadow or replace "
            "it. Choose another package name (e.g. 'mylab')",
        )
    return name


def render_plugin(
    package: str, *, prefix: str | None = None, dist: str | None = None
) -> dict[str, str]:
    """The skeleton's files as {relative path: text}.

    Parameters
    ----------
    package : str
        The import name of the package (a lower-case identifier).
    prefix : str, optional
        Prefix of the plugin names (``<prefix>_ou``, ``<prefix>_heun``, ``<prefix>_box``) and of
        the entry-point names; default ``package``.
    dist : str, optional
        The distribution name in pyproject.toml; default ``package`` with '_' replaced by '-'.
    """
    package = check_package_name(package, "package")
    prefix = check_package_name(prefix or package, "prefix")
    dist = dist or package.replace("_", "-")
    base = resources.files("cpfw") / "templates" / "plugin"
    out = {}
    for src, dst in TEMPLATES.items():
        text = (base / src).read_text(encoding="utf-8")
        for key, value in (("package", package), ("prefix", prefix), ("dist", dist)):
            text = text.replace("{{" + key + "}}", value)
        out[dst.format(package=package)] = text
    return out


def write_plugin(name: str, out: str | Path = ".") -> Path:
    """Write the skeleton of package ``name`` into ``out/name`` and return that directory.

    Refuses (ParameterError) a directory that exists and is not empty, and a name that an
    importable module or an installed distribution has (:func:`check_name_is_free`).
    """
    files = render_plugin(check_name_is_free(check_package_name(name, "name")))
    root = Path(out) / name
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise ParameterError("out", f"{root} exists and is not empty; choose another --out")
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    return root


def _cmd_new_plugin(args) -> int:
    root = write_plugin(args.name, args.out)
    print(f"wrote {root}: plugins {args.name}_ou, {args.name}_heun, {args.name}_box")
    print(f"next: pip install -e {root} && (cd {root} && pytest)")
    return 0


def add_commands(sub) -> None:
    """Add ``new plugin NAME [--out DIR]`` to the ``cpfw`` subcommands."""
    new = sub.add_parser("new", help="write a new project skeleton (e.g. a plugin package)")
    what = new.add_subparsers(
        dest="template", metavar="plugin", required=True, parser_class=type(new)
    )
    p = what.add_parser(
        "plugin", help="a third-party plugin package: a model, a scheme, a constraint"
    )
    p.add_argument("name", help="the package name, a lower-case identifier (e.g. mylab)")
    p.add_argument("--out", default=".", help="parent directory (default: the current one)")
    p.set_defaults(func=_cmd_new_plugin)
