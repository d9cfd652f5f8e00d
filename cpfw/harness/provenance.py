"""Provenance of a results Dataset: what ran it, where and how (docs/architecture.md#results).

:func:`provenance_attrs` gives global attributes (strings and ints, so they survive netCDF):
``cpfw_version``, ``git_commit`` (with ``-dirty`` when the checkout has uncommitted changes; only
when cpfw is imported from a git checkout), ``python_version``, ``numpy_version``,
``numba_version``, ``xarray_version``, ``platform``, ``cpu_count``, ``executor`` and ``workers``;
:func:`code_provenance` adds ``code``: JSON naming, for every ``plugins`` module and every
``"module:attribute"`` reference of the spec, the module's source file and its SHA-256, so a
result says which version of the user's code made it (docs/user-guide.md#spec-references).
"""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path
from typing import Any

__all__ = ["provenance_attrs", "git_commit", "executor_name", "code_provenance"]


def git_commit(path: str | Path | None = None) -> str | None:
    """HEAD of the git checkout holding ``path`` (default: the cpfw package), or None."""
    here = Path(path) if path is not None else Path(__file__).resolve().parents[2]
    if not (here / ".git").exists():
        return None
    try:
        head = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("-dirty" if dirty else "") if head else None


def executor_name(executor: Any) -> str:
    """ "processes", "serial", "dask", "dask (<address>)" or "dask (Client)"."""
    if isinstance(executor, str):
        return executor if "://" not in executor else f"dask ({executor})"
    return f"dask ({type(executor).__name__})"


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def provenance_attrs(executor: Any, workers: int | None, threads: int = 1) -> dict[str, Any]:
    """Global attributes recording the software, the machine and the executor of a run.

    ``workers``: the worker processes used (1 for ``serial``; -1 when unknown, e.g. a remote
    cluster); ``threads``: numba threads per cell.
    """
    import numba
    import numpy
    import xarray

    from .._version import __version__

    attrs: dict[str, Any] = {
        "cpfw_version": __version__,
        "python_version": platform.python_version(),
        "numpy_version": numpy.__version__,
        "numba_version": numba.__version__,
        "xarray_version": xarray.__version__,
        "platform": platform.platform(),
        "cpu_count": _cpu_count(),
        "executor": executor_name(executor),
        "workers": int(workers) if workers is not None else -1,
        "threads": int(threads),
    }
    commit = git_commit()
    if commit:
        attrs["git_commit"] = commit
    return attrs


def code_provenance(spec: Any) -> dict[str, Any]:
    """``{"code": JSON}`` for the spec's user code (``{}`` when it names none).

    The JSON maps a dotted key (``model.drift``, ``plugins.fhn``) to ``{"ref", "file",
    "sha256"}``; the modules are imported (the spec's directory first on ``sys.path``), as
    every worker imports them.
    """
    import importlib
    import json

    from ..references import REFERENCE_RE, add_search_path, code_digest

    add_search_path(spec.import_path())
    found: dict[str, Any] = {}
    named = [(("plugins", m), m, m) for m in spec.plugins]
    named += [(path, ref, REFERENCE_RE.match(ref).group(1)) for path, ref in spec.references()]
    for path, ref, module in named:
        try:
            importlib.import_module(module)
        except Exception:  # noqa: BLE001  (not importable: the cell records the error)
            continue
        digest = code_digest(module)
        if digest is not None:
            found[".".join(path)] = {"ref": ref, **digest}
    return {"code": json.dumps(found, sort_keys=True)} if found else {}
