"""Optional dependencies: one clear line naming the extra instead of a raw ModuleNotFoundError."""

from __future__ import annotations

import importlib
from types import ModuleType

from .errors import MissingDependencyError

__all__ = ["require"]


def require(module: str, extra: str, what: str) -> ModuleType:
    """Import ``module`` or raise :class:`MissingDependencyError` naming the pip ``extra``.

    ``what`` says what needs it, e.g. ``"cpfw.load_estimates"``.
    """
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingDependencyError(
            f"{what} needs {module}, which is not installed: pip install 'cpfw[{extra}]'"
        ) from None
