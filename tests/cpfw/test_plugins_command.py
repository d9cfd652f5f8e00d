"""``cpfw plugins`` exits 1 and names the plugin when a plugin of cpfw itself failed to load;
``cpfw.plugins()`` warns (PluginLoadWarning); a third-party failure is a warning line, exit 0."""

from importlib import metadata

import pytest

import cpfw
from cpfw import registry as registry_mod
from cpfw.cli import main
from cpfw.errors import PluginLoadWarning


class _Dist:
    def __init__(self, name):
        self.name = name


class _BrokenEntryPoint:
    def __init__(self, name, value, dist):
        self.name, self.value, self.dist = name, value, _Dist(dist)

    def load(self):
        raise ModuleNotFoundError(f"No module named {self.value.rsplit('.', 1)[0]!r}")


def _with_broken(monkeypatch, dist, keep_builtin=True):
    """Entry points as installed, with the built-in lorenz96 replaced by a broken one of ``dist``."""
    real = metadata.entry_points

    def fake(**kw):
        eps = list(real(**kw))
        if kw.get("group") != "cpfw":
            return eps
        eps = [ep for ep in eps if ep.name != "lorenz96"] if not keep_builtin else eps
        return eps + [_BrokenEntryPoint("lorenz96x", "cpfw_plugins.models.lorenz96x", dist)]

    monkeypatch.setattr(registry_mod.metadata, "entry_points", fake)
    monkeypatch.setattr(registry_mod, "_REGISTRY", None)


def test_builtin_plugin_failure_exits_1_naming_it(monkeypatch, capsys):
    _with_broken(monkeypatch, "cpfw", keep_builtin=False)
    assert main(["plugins"]) == 1
    out, err = capsys.readouterr()
    assert "models:" in out and "lorenz96 " not in out
    lines = err.strip().splitlines()
    assert any(
        "'lorenz96x' of cpfw failed to load" in ln and "ModuleNotFoundError" in ln for ln in lines
    )
    assert "reinstall cpfw" in lines[-1]
    assert "Traceback" not in err and "warnings.warn" not in err


def test_python_api_warns_for_the_same_failure(monkeypatch):
    _with_broken(monkeypatch, "cpfw")
    with pytest.warns(PluginLoadWarning, match="lorenz96x"):
        cpfw.plugins()


def test_third_party_failure_is_a_warning_line_and_exit_0(monkeypatch, capsys):
    _with_broken(monkeypatch, "someone-elses-plugins")
    assert main(["plugins"]) == 0
    err = capsys.readouterr().err
    assert "cpfw: warning: plugin 'lorenz96x' of someone-elses-plugins failed to load" in err


def test_healthy_install_exits_0(monkeypatch, capsys):
    monkeypatch.setattr(registry_mod, "_REGISTRY", None)
    assert main(["plugins"]) == 0
    out, err = capsys.readouterr()
    assert "lorenz96" in out and err == ""
