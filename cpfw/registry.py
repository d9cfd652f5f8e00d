"""The plugin registry: pluggy, fed from the ``cpfw`` entry-point group and :func:`register`.

Lookups by name build objects through the plugin's factory. A duplicate name is an error naming
both providers; an unknown name is an error listing the registered ones; a plugin module that
fails to import is a :class:`~cpfw.errors.PluginLoadWarning` and everything else keeps working.
"""

from __future__ import annotations

import inspect
import re
import warnings
from dataclasses import dataclass
from importlib import metadata
from typing import Any

import pluggy

from .errors import (
    DuplicatePluginError,
    ParameterError,
    PluginLoadWarning,
    UnknownNameError,
    UnknownPluginError,
)
from .hookspecs import KINDS, PROJECT, CpfwSpecs
from .protocols import PluginSpec
from .references import resolve_references

__all__ = ["Registry", "RegisteredPlugin", "get_registry", "register", "unregister", "plugins"]

ENTRY_POINT_GROUP = "cpfw"
_UNEXPECTED_KEYWORD = re.compile(r"unexpected keyword argument '(\w+)'")


@dataclass(frozen=True)
class RegisteredPlugin:
    """A plugin as listed by :func:`cpfw.plugins`: its spec and who provides it."""

    name: str
    kind: str
    description: str
    provider: str
    factory: Any

    def __repr__(self) -> str:
        return f"<{self.kind[:-1]} {self.name!r} from {self.provider}: {self.description}>"


class Registry:
    """A pluggy PluginManager plus the catalogue of named plugins it provides."""

    def __init__(self, load_entry_points: bool = True):
        self.pm = pluggy.PluginManager(PROJECT)
        self.pm.add_hookspecs(CpfwSpecs)
        self._providers: dict[str, str] = {}  # pluggy plugin name -> provider label
        self._catalogue: dict[str, dict[str, RegisteredPlugin]] | None = None
        #: Entry points that failed to import: (distribution, entry-point name, "Type: message").
        self.load_failures: list[tuple[str, str, str]] = []
        if load_entry_points:
            self.load_entry_points()

    # -- loading -------------------------------------------------------------------------------
    def load_entry_points(self) -> None:
        """Import and register every module of the ``cpfw`` entry-point group."""
        for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
            dist = ep.dist.name if getattr(ep, "dist", None) is not None else "unknown"
            label = f"{dist} (entry point {ep.name!r})"
            try:
                obj = ep.load()
            except Exception as exc:  # a broken plugin must not take the registry down
                self.load_failures.append((dist, ep.name, f"{type(exc).__name__}: {exc}"))
                warnings.warn(
                    f"cpfw plugin {ep.name!r} ({ep.value}, from {dist}) failed to load and is "
                    f"skipped: {type(exc).__name__}: {exc}",
                    PluginLoadWarning,
                    stacklevel=2,
                )
                continue
            self._add(obj, f"{dist}:{ep.name}", label)

    def _add(self, obj: Any, plugin_name: str, label: str) -> None:
        if self.pm.is_registered(obj):
            return
        self.pm.register(obj, name=plugin_name)
        self._providers[plugin_name] = label
        self._catalogue = None

    def register(self, obj: Any, name: str | None = None) -> None:
        """Register a module or object with hook implementations now (a notebook, a test).

        Raises :class:`DuplicatePluginError` at once if it provides a name already taken; the
        registry is then left as it was.
        """
        plugin_name = name or f"runtime:{getattr(obj, '__name__', type(obj).__name__)}:{id(obj)}"
        label = name or f"runtime registration of {getattr(obj, '__name__', repr(obj))}"
        self._add(obj, plugin_name, label)
        try:
            self.catalogue()
        except DuplicatePluginError:
            self.unregister(obj)
            raise

    def unregister(self, obj: Any) -> None:
        """Remove an object registered with :meth:`register`."""
        plugin_name = self.pm.get_name(obj)
        if plugin_name is None:
            return
        self.pm.unregister(obj)
        self._providers.pop(plugin_name, None)
        self._catalogue = None

    # -- the catalogue ---------------------------------------------------------------------------
    def catalogue(self) -> dict[str, dict[str, RegisteredPlugin]]:
        """{kind: {name: RegisteredPlugin}} for every registered plugin."""
        if self._catalogue is not None:
            return self._catalogue
        cat: dict[str, dict[str, RegisteredPlugin]] = {k: {} for k in KINDS}
        for kind, hook_name in KINDS.items():
            hook = getattr(self.pm.hook, hook_name)
            for impl in hook.get_hookimpls():
                provider = self._providers.get(impl.plugin_name, impl.plugin_name)
                specs = impl.function() or []
                for spec in specs:
                    if not isinstance(spec, PluginSpec):
                        raise TypeError(
                            f"{hook_name} of {provider} returned {spec!r}, expected PluginSpec"
                        )
                    if spec.name in cat[kind]:
                        other = cat[kind][spec.name].provider
                        raise DuplicatePluginError(
                            f"{kind[:-1]} {spec.name!r} is registered twice: by {other} and by "
                            f"{provider}"
                        )
                    cat[kind][spec.name] = RegisteredPlugin(
                        spec.name, kind, spec.description, provider, spec.factory
                    )
        self._catalogue = cat
        return cat

    def get(self, kind: str, name: str) -> RegisteredPlugin:
        """The plugin of ``kind`` named ``name``; an unknown name lists the registered ones."""
        if kind not in KINDS:
            raise UnknownPluginError(f"unknown plugin kind {kind!r}; kinds: {', '.join(KINDS)}")
        if not isinstance(name, str):
            raise ParameterError("name", f"a {kind[:-1]} name must be a string, got {name!r}")
        entries = self.catalogue()[kind]
        if name not in entries:
            known = ", ".join(sorted(entries)) or "(none)"
            raise UnknownNameError("name", f"unknown {kind[:-1]} {name!r}; registered: {known}")
        return entries[name]

    def make(self, kind: str, name: str, *args: Any, **params: Any) -> Any:
        """Build the plugin ``name`` of ``kind`` through its factory, checking parameter names first."""
        plugin = self.get(kind, name)
        _check_params(plugin, params)
        if kind == "models" and "rng" in params:  # refused now, not when the truth is drawn
            from .rng import as_generator

            as_generator(params["rng"])
        # "module:attribute" strings of callable parameters (docs/user-guide.md#spec-references)
        params = resolve_references(plugin.factory, params)
        if accepted_parameters(plugin.factory) is not None:
            return plugin.factory(*args, **params)
        try:  # a factory taking **params forwards them: name a key nobody accepted
            return plugin.factory(*args, **params)
        except TypeError as exc:
            m = _UNEXPECTED_KEYWORD.search(str(exc))
            if m is None or m.group(1) not in params:
                raise
            raise ParameterError(
                m.group(1), f"not a parameter of {plugin.kind[:-1]} {plugin.name!r} ({exc})"
            ) from None


_ACCEPTED: dict[Any, tuple[str, ...] | None] = {}


def accepted_parameters(factory: Any) -> list[str] | None:
    """The keyword parameters a plugin factory accepts (None: any, it takes ``**kwargs``);
    read once per factory for the process (several builds a harness cell, issue 23)."""
    try:
        got = _ACCEPTED[factory]
    except KeyError:
        got = _ACCEPTED[factory] = _accepted(factory)
    except TypeError:  # unhashable
        got = _accepted(factory)
    return None if got is None else list(got)


def _accepted(factory: Any) -> tuple[str, ...] | None:
    from .references import cached_signature

    sig = cached_signature(factory)
    if sig is None:
        return None
    ps = sig.parameters.values()
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in ps):
        return None
    return tuple(
        p.name
        for p in ps
        if p.kind in (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    )


def _check_params(plugin: RegisteredPlugin, params: dict[str, Any]) -> None:
    accepted = accepted_parameters(plugin.factory)
    if accepted is None:
        return
    for key in params:
        if key not in accepted:
            raise ParameterError(
                key,
                f"not a parameter of {plugin.kind[:-1]} {plugin.name!r}; accepted: "
                f"{', '.join(a for a in accepted if a != 'model')}",
            )


_REGISTRY: Registry | None = None


def get_registry() -> Registry:
    """The process-wide registry, created (and the entry points loaded) on first use."""
    global _REGISTRY
    if _REGISTRY is None:
        _REGISTRY = Registry()
    return _REGISTRY


def register(obj: Any, name: str | None = None) -> None:
    """Register a module or object with ``@cpfw.hookimpl`` functions at run time."""
    get_registry().register(obj, name)


def unregister(obj: Any) -> None:
    """Undo :func:`register`."""
    get_registry().unregister(obj)


def plugins() -> dict[str, list[RegisteredPlugin]]:
    """Every registered plugin by kind: {kind: [RegisteredPlugin(name, description, provider)]}."""
    return {k: list(v.values()) for k, v in get_registry().catalogue().items()}
