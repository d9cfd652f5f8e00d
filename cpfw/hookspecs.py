"""pluggy hook specifications of cpfw (docs/architecture.md#hooks).

A plugin module implements any of these with :data:`cpfw.hookimpl`; each returns a list of
:class:`cpfw.protocols.PluginSpec`. Third parties declare their modules in the ``cpfw``
entry-point group, exactly like the built-in plugins.
"""

from __future__ import annotations

import pluggy

from .protocols import PluginSpec

PROJECT = "cpfw"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)

#: plugin kind -> hook name
KINDS = {
    "models": "cpfw_models",
    "schemes": "cpfw_schemes",
    "constraints": "cpfw_constraints",
    "filters": "cpfw_filters",
    "resamplers": "cpfw_resamplers",
    "smoothers": "cpfw_smoothers",
}


class CpfwSpecs:
    @hookspec
    def cpfw_models(self) -> list[PluginSpec]:
        """Models: factory ``(*, rng, **params) -> Model``."""

    @hookspec
    def cpfw_schemes(self) -> list[PluginSpec]:
        """SDE schemes: factory ``(model, **params) -> Kernel``."""

    @hookspec
    def cpfw_constraints(self) -> list[PluginSpec]:
        """Constraints: factory ``(**params) -> Constraint``."""

    @hookspec
    def cpfw_filters(self) -> list[PluginSpec]:
        """Filters: factory ``(model, **params) -> Filter``."""

    @hookspec
    def cpfw_resamplers(self) -> list[PluginSpec]:
        """Resamplers: factory ``(**params) -> Resampler``."""

    @hookspec
    def cpfw_smoothers(self) -> list[PluginSpec]:
        """Smoothers: factory ``(filter, **params) -> Smoother`` (``smooth(zs) -> Dataset``)."""
