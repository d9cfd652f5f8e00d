"""examples/cpfw_example_plugin: a third-party package adding a scheme, a model and a constraint.

Installed (editable, no dependencies) into a throw-away environment that sees this one: ``cpfw
plugins`` lists the three plugins with their distribution, and a harness spec uses them by name,
in spawned worker processes (which find them through the entry points, not a runtime registration).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from plugin_venv import PluginVenv

import cpfw
from cpfw.scaffold import render_plugin

PACKAGE = Path(__file__).parents[2] / "examples" / "cpfw_example_plugin"


def test_the_example_package_is_the_skeleton_of_cpfw_new_plugin():
    # the example is what `cpfw new plugin` writes (with the prefix "example"): one source of truth
    files = render_plugin("cpfw_example_plugin", prefix="example", dist="cpfw-example-plugin")
    for rel, text in files.items():
        assert (PACKAGE / rel).read_text(encoding="utf-8") == text, rel


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    venv = PluginVenv(tmp_path_factory.mktemp("example_plugin"))
    venv.install(PACKAGE)
    return venv


def test_cpfw_plugins_lists_all_three(env):
    listing = env.cpfw("plugins")
    for name in ("example_ou", "example_heun", "example_box"):
        line = next(ln for ln in listing.splitlines() if ln.strip().startswith(name + " "))
        assert "[cpfw-example-plugin (entry point" in line
    # and this environment does not have them: the install went into the throw-away one only
    assert "example_ou" not in {p.name for p in cpfw.plugins()["models"]}


def test_a_harness_spec_uses_them_by_name(env, tmp_path):
    out = tmp_path / "res"
    spec = PACKAGE / "cpfw_example_plugin" / "spec.toml"
    printed = env.cpfw("run", str(spec), "--out", str(out), "--workers", "2", "--quiet")
    assert "8 cells: 8 computed, 0 skipped (resumed), 0 failed; wall " in printed
    res = cpfw.load(out)
    assert list(res["filter"].values) == ["PF", "PF_em", "BoxPF", "CPF"]
    assert int(res["failed"].sum()) == 0
    # every filter beats the raw observations (RMSE sigma_y = 0.3) on the fully observed OU model
    assert float(res["rmse"].mean(("run", "time")).max()) < 0.3
