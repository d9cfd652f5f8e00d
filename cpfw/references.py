"""``module:attribute`` references to user code in specs (docs/user-guide.md#spec-references).

A TOML spec cannot hold a Python function, so a callable parameter of a plugin (for example
``user_sde``'s ``drift``) may be given as the string ``"mymodule:drift"`` (or
``"pkg.mod:Class.method"``): the module is imported and the attribute looked up when the plugin
is built, in every process that builds it (each harness worker resolves it again). A parameter
counts as callable when its annotation in the factory's signature names ``Callable``.

The spec's own directory is put on ``sys.path`` (:func:`add_search_path`) before its ``plugins``
and references are imported, so ``plugins = ["fhn"]`` and ``drift = "fhn:drift"`` find ``fhn.py``
next to the spec without ``PYTHONPATH``. :func:`code_digest` gives the SHA-256 of a module's
source file, which the harness stores in the results' provenance (``code`` attribute).
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .errors import ParameterError

__all__ = [
    "REFERENCE_RE",
    "is_reference",
    "callable_parameters",
    "resolve_reference",
    "resolve_references",
    "add_search_path",
    "code_digest",
]

#: ``module.path:attribute.path``: dotted Python identifiers on both sides of one colon.
REFERENCE_RE = re.compile(r"^([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*):([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*)$")


def is_reference(value: Any) -> bool:
    """Whether ``value`` is a ``"module:attribute"`` string."""
    return isinstance(value, str) and REFERENCE_RE.match(value) is not None


_SIGNATURES: dict[Any, inspect.Signature | None] = {}


def cached_signature(func: Any) -> inspect.Signature | None:
    """``inspect.signature(func)``, None where it has none; kept per function for the process.

    A plugin factory's signature is read on every build (parameter names, references), 15-20
    ``inspect.signature`` calls a harness cell: about 1 ms of a small cell (issue 23). An
    unhashable callable is not kept.
    """
    try:
        return _SIGNATURES[func]
    except KeyError:
        pass
    except TypeError:  # unhashable
        return _signature(func)
    sig = _SIGNATURES[func] = _signature(func)
    return sig


def _signature(func: Any) -> inspect.Signature | None:
    try:
        return inspect.signature(func)
    except (TypeError, ValueError):
        return None


_CALLABLE_PARAMETERS: dict[Any, frozenset[str]] = {}


def callable_parameters(factory: Any) -> frozenset[str]:
    """Names of the factory's parameters whose annotation names ``Callable`` (may be empty);
    read once per factory for the process."""
    try:
        return _CALLABLE_PARAMETERS[factory]
    except KeyError:
        got = _CALLABLE_PARAMETERS[factory] = _callable_parameters(factory)
        return got
    except TypeError:  # unhashable
        return _callable_parameters(factory)


def _callable_parameters(factory: Any) -> frozenset[str]:
    sig = cached_signature(factory)
    if sig is None:
        return frozenset()
    out = set()
    for p in sig.parameters.values():
        ann = p.annotation
        if ann is inspect.Parameter.empty:
            continue
        text = ann if isinstance(ann, str) else repr(ann)
        if "Callable" in text:
            out.add(p.name)
    return frozenset(out)


def add_search_path(directory: str | Path | None) -> None:
    """Put ``directory`` first on ``sys.path`` (once), so modules next to a spec import."""
    if directory is None:
        return
    d = str(Path(directory).resolve())
    if d not in sys.path:
        sys.path.insert(0, d)
        importlib.invalidate_caches()


def resolve_reference(parameter: str, ref: str) -> Any:
    """The object that ``ref`` (``"module:attribute"``) names; a ParameterError naming
    ``parameter`` when the module does not import or has no such attribute."""
    m = REFERENCE_RE.match(ref) if isinstance(ref, str) else None
    if m is None:
        raise ParameterError(
            parameter, f"expected a 'module:attribute' reference (e.g. 'fhn:drift'), got {ref!r}"
        )
    module_name, attr = m.groups()
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001  (any failure of the user's module)
        raise ParameterError(
            parameter,
            f"cannot import module {module_name!r} of the reference {ref!r}: "
            f"{type(exc).__name__}: {exc} (a spec's own directory is importable; else put the "
            "module on PYTHONPATH)",
        ) from None
    obj: Any = module
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ParameterError(
                parameter, f"module {module_name!r} has no attribute {attr!r} (reference {ref!r})"
            ) from None
    return obj


def resolve_references(factory: Any, params: Mapping[str, Any]) -> dict[str, Any]:
    """``params`` with every reference string of a callable parameter replaced by its object.

    A resolved object that is not callable is a ParameterError naming the parameter.
    """
    names = callable_parameters(factory)
    out = dict(params)
    for name in names & set(out):
        value = out[name]
        if is_reference(value):
            obj = resolve_reference(name, value)
            if not callable(obj):
                raise ParameterError(
                    name, f"the reference {value!r} names a {type(obj).__name__}, not a callable"
                )
            out[name] = obj
    return out


def code_digest(module_name: str) -> dict[str, str] | None:
    """``{"file": path, "sha256": hex}`` of an imported module's source file (None: no file)."""
    module = sys.modules.get(module_name)
    path = getattr(module, "__file__", None)
    if not path:
        return None
    try:
        data = Path(path).read_bytes()
    except OSError:
        return None
    return {"file": str(Path(path).resolve()), "sha256": hashlib.sha256(data).hexdigest()}
