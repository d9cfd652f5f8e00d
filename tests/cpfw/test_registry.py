"""The pluggy registry: entry points, runtime registration, duplicates, unknown and broken plugins."""

from __future__ import annotations

import types
import warnings
from importlib import metadata

import pytest

import cpfw
from cpfw import registry as registry_mod
from cpfw.errors import DuplicatePluginError, PluginLoadWarning, UnknownPluginError
from cpfw.protocols import PluginSpec


def _plugin_module(kind_hook: str, name: str, factory, description="a test plugin"):
    mod = types.ModuleType(f"cpfw_test_plugin_{name}")

    def hook():
        return [PluginSpec(name, factory, description)]

    hook.__name__ = kind_hook
    setattr(mod, kind_hook, cpfw.hookimpl(hook))
    return mod


def test_builtin_plugins_come_from_entry_points():
    listing = cpfw.plugins()
    assert set(listing) == {
        "models",
        "schemes",
        "constraints",
        "filters",
        "resamplers",
        "smoothers",
    }
    models = {p.name: p for p in listing["models"]}
    assert {"lorenz96", "linear_gaussian"} <= set(models)
    assert "cpfw" in models["lorenz96"].provider  # the distribution, via the entry point
    assert models["lorenz96"].description
    schemes = {p.name for p in listing["schemes"]}
    assert {"euler_maruyama", "exact_linear"} <= schemes
    eps = {ep.name for ep in metadata.entry_points(group="cpfw")}
    assert {"lorenz96", "linear_gaussian", "euler_maruyama", "exact_linear"} <= eps


def test_runtime_registration_is_listed_and_usable():
    made = {}

    def factory(*, rng=0, scale=1.0):
        made["scale"] = scale
        return cpfw.make_model("linear_gaussian", rng=rng)

    mod = _plugin_module("cpfw_models", "toy_runtime", factory, "toy model for the test")
    cpfw.register(mod)
    try:
        names = {p.name: p for p in cpfw.plugins()["models"]}
        assert "toy_runtime" in names
        assert names["toy_runtime"].description == "toy model for the test"
        assert "runtime" in names["toy_runtime"].provider
        m = cpfw.make_model("toy_runtime", scale=3.0)
        assert made["scale"] == 3.0 and m.d_x == 2
    finally:
        cpfw.unregister(mod)
    assert "toy_runtime" not in {p.name for p in cpfw.plugins()["models"]}


def test_duplicate_name_names_both_providers():
    mod = _plugin_module("cpfw_models", "lorenz96", lambda *, rng=0: None)
    with pytest.raises(DuplicatePluginError) as err:
        cpfw.register(mod)
    msg = str(err.value)
    assert "lorenz96" in msg and "cpfw (entry point 'lorenz96')" in msg and "runtime" in msg
    # the registry is left as it was
    assert cpfw.make_model("lorenz96", d_x=8, n_obs=2, spinup=0.1, rng=0).d_x == 8


def test_unknown_name_lists_registered():
    with pytest.raises(UnknownPluginError) as err:
        cpfw.make_model("no_such_model")
    msg = str(err.value)
    assert "no_such_model" in msg and "lorenz96" in msg and "linear_gaussian" in msg
    with pytest.raises(UnknownPluginError, match="euler_maruyama"):
        cpfw.make_kernel("no_such_scheme", cpfw.make_model("linear_gaussian"))


def test_unknown_parameter_names_it_and_the_accepted_ones():
    with pytest.raises(cpfw.ParameterError) as err:
        cpfw.make_model("lorenz96", dx=10)
    assert err.value.parameter == "dx"
    assert "d_x" in str(err.value) and "sigma_x" in str(err.value)


class _FakeDist:
    name = "broken-dist"


class _FakeEntryPoint:
    def __init__(self, name, value, target=None, exc=None):
        self.name, self.value, self.group = name, value, "cpfw"
        self.dist = _FakeDist()
        self._target, self._exc = target, exc

    def load(self):
        if self._exc is not None:
            raise self._exc
        return self._target


def test_broken_plugin_warns_and_the_rest_works(monkeypatch):
    good = _plugin_module("cpfw_filters", "good_filter", lambda model, **kw: None)
    eps = [
        _FakeEntryPoint("broken", "broken_pkg.plugin", exc=ImportError("No module named 'scipyx'")),
        _FakeEntryPoint("good", "good_pkg.plugin", target=good),
    ]
    real = metadata.entry_points

    def fake_entry_points(**kw):
        return list(real(**kw)) + eps if kw.get("group") == "cpfw" else real(**kw)

    monkeypatch.setattr(registry_mod.metadata, "entry_points", fake_entry_points)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reg = registry_mod.Registry()
    mine = [
        w
        for w in caught
        if issubclass(w.category, PluginLoadWarning) and "broken" in str(w.message)
    ]
    assert len(mine) == 1
    assert "broken_pkg.plugin" in str(mine[0].message) and "scipyx" in str(mine[0].message)
    assert reg.get("filters", "good_filter").provider.startswith("broken-dist")
    assert reg.get("models", "lorenz96").name == "lorenz96"
