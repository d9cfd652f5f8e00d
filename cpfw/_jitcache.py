"""Where numba's on-disk cache of compiled functions goes: a per-user cache folder, never the package.

numba's ``cache=True`` otherwise writes ``*.nbi``/``*.nbc`` files into ``__pycache__`` next to the
module. Inside an installed package that leaves files pip does not own: when pip later swaps the
install (``pip install .`` then ``pip install -e .``), the folder survives, Python takes it for a
namespace package and it hides the editable checkout.

The folder is ``NUMBA_CACHE_DIR`` when the user set it, else the platform's per-user cache folder:
``$XDG_CACHE_HOME/cpfw/numba`` (default ``~/.cache/cpfw/numba``) on Linux and other Unix,
``~/Library/Caches/cpfw/numba`` on macOS, ``%LOCALAPPDATA%\\cpfw\\Cache\\numba`` on Windows (the same
folders platformdirs gives; a dozen lines of the standard library are not worth a dependency).
Inside it numba keeps one sub-folder per source folder (named by a hash of its path), so two
installs never share entries, and each entry is keyed by the source file's content hash.

numba picks a function's cache locator when the decorator runs, from ``numba.config.CACHE_DIR``.
:func:`njit_cached` sets that value only while it decorates, so other numba users in the process
keep their own setting. A cache folder that cannot be created leaves numba without a disk cache
(it compiles in memory), as numba itself does.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["cache_dir", "njit_cached"]


def cache_dir() -> Path:
    """The folder of cpfw's numba cache (``NUMBA_CACHE_DIR`` when set, else the user cache)."""
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user:
        return Path(user).expanduser()
    home = Path.home()
    if sys.platform == "win32":  # pragma: no cover - not run on the CI machine
        base = Path(os.environ.get("LOCALAPPDATA") or home / "AppData" / "Local")
        return base / "cpfw" / "Cache" / "numba"
    if sys.platform == "darwin":  # pragma: no cover
        return home / "Library" / "Caches" / "cpfw" / "numba"
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else home / ".cache"  # XDG base dir spec
    return base / "cpfw" / "numba"


def njit_cached(*args: Any, **options: Any) -> Callable:
    """``numba.njit(cache=True, **options)`` with the cache in :func:`cache_dir`.

    Use it bare (``@njit_cached``) or with options (``@njit_cached(fastmath=True)``).
    """
    from numba import njit
    from numba.core import config

    def decorate(fn: Callable) -> Callable:
        old = config.CACHE_DIR
        config.CACHE_DIR = str(cache_dir())
        try:
            return njit(cache=True, **options)(fn)
        finally:
            config.CACHE_DIR = old

    if len(args) == 1 and callable(args[0]) and not options:
        return decorate(args[0])
    if args:
        raise TypeError("njit_cached takes keyword options only (use it as @njit_cached(...))")
    return decorate
