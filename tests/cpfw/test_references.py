"""``module:attribute`` references (cpfw.references) and a spec's own directory on sys.path."""

import json
import sys

import numpy as np
import pytest

import cpfw
from cpfw.harness.spec import Spec
from cpfw.references import callable_parameters, is_reference, resolve_reference

FHN = """
import numpy as np


def drift(x, t):
    v, w = x[:, 0], x[:, 1]
    return np.stack([v - v**3 / 3 - w + 0.5, 0.08 * (v + 0.7 - 0.8 * w)], axis=1)


def sensor(x):
    return np.tanh(x)


NOT_CALLABLE = 3
"""

SPEC = """
seed = 0
n_runs = 1
[model]
name = "user_sde"
drift = "{module}:drift"
obs = "{module}:sensor"
d_x = 2
diffusion = {{value = [0.3, 0.1]}}
sigma_y = 0.1
x0 = {{value = [0.0, 0.0]}}
prior_std = 0.5
n_obs = 5
dt_obs = 0.2
h = 0.01
[filters.PF]
filter = "bootstrap"
N = 50
"""


@pytest.fixture
def spec_dir(tmp_path, monkeypatch):
    """A folder with a user module (a unique name per test) and a spec naming it."""
    name = f"fhn_{tmp_path.name.replace('-', '_')}"
    (tmp_path / f"{name}.py").write_text(FHN)
    (tmp_path / "spec.toml").write_text(SPEC.format(module=name))
    monkeypatch.chdir(tmp_path.parent)  # the spec's folder is not the working directory
    yield tmp_path, name
    sys.modules.pop(name, None)
    sys.path[:] = [p for p in sys.path if p != str(tmp_path.resolve())]


def test_reference_syntax():
    assert is_reference("fhn:drift") and is_reference("a.b:C.method")
    for bad in ("fhn", "fhn:", ":drift", "a b:c", "fhn:drift:x", 3, None):
        assert not is_reference(bad)


def test_callable_parameters_of_user_sde_include_every_function():
    plugin = cpfw.registry.get_registry().get("models", "user_sde")
    names = callable_parameters(plugin.factory)
    assert {"drift", "diffusion", "diffusion_dx", "obs", "obs_jacobian", "obs_vjp"} <= names
    assert "d_x" not in names and "sigma_y" not in names


def test_bad_references_name_the_parameter(spec_dir):
    folder, name = spec_dir
    sys.path.insert(0, str(folder.resolve()))
    with pytest.raises(cpfw.ParameterError, match="cannot import module 'no_such_mod'") as err:
        resolve_reference("drift", "no_such_mod:drift")
    assert err.value.parameter == "drift"
    with pytest.raises(cpfw.ParameterError, match="has no attribute 'nope'"):
        resolve_reference("drift", f"{name}:nope")
    with pytest.raises(cpfw.ParameterError, match="not a callable") as err:
        cpfw.make_model(
            "user_sde",
            drift=f"{name}:NOT_CALLABLE",
            d_x=2,
            H=np.eye(2),
            sigma_y=0.1,
            x0=np.zeros(2),
        )
    assert err.value.parameter == "drift"


def test_a_spec_with_references_runs_from_another_directory(spec_dir, tmp_path):
    """drift and obs as references, the module next to the spec and not on PYTHONPATH; the
    results record the module file's SHA-256, and a worker process resolves them again."""
    import hashlib

    folder, name = spec_dir
    assert str(folder.resolve()) not in sys.path
    spec = Spec.from_toml(folder / "spec.toml")
    assert spec.base_dir == str(folder.resolve())
    res = cpfw.compare(spec, out=tmp_path / "out", executor="processes", max_workers=1, quiet=True)
    assert int(res["failed"].sum()) == 0, str(res["error"].values)
    code = json.loads(res.attrs["code"])
    digest = hashlib.sha256((folder / f"{name}.py").read_bytes()).hexdigest()
    assert code["model.drift"] == {
        "ref": f"{name}:drift",
        "file": str((folder / f"{name}.py").resolve()),
        "sha256": digest,
    }
    assert code["model.obs"]["sha256"] == digest
    # the same numbers as the functions passed from Python
    mod = sys.modules[name]
    assert spec.hash == Spec.from_dict(spec.to_dict()).hash  # base_dir is not in the hash
    model = cpfw.make_model(
        "user_sde",
        drift=mod.drift,
        obs=mod.sensor,
        d_x=2,
        diffusion=[0.3, 0.1],
        sigma_y=0.1,
        x0=[0.0, 0.0],
        prior_std=0.5,
        n_obs=5,
        dt_obs=0.2,
        h=0.01,
        rng=0,
    )
    assert model.params["drift"] == f"{name}.drift"


def test_spec_plugins_import_from_the_spec_directory(tmp_path, monkeypatch):
    name = f"plug_{tmp_path.name.replace('-', '_')}"
    (tmp_path / f"{name}.py").write_text(
        "import cpfw\n"
        "@cpfw.hookimpl\n"
        "def cpfw_filters():\n"
        "    from cpfw_plugins.filters.bootstrap import BootstrapPF\n"
        f"    return [cpfw.PluginSpec('{name}_pf', BootstrapPF, 'a renamed PF')]\n"
    )
    (tmp_path / "spec.toml").write_text(
        f'plugins = ["{name}"]\n[model]\nname = "ornstein_uhlenbeck"\nn_obs = 3\n'
        f'[filters.A]\nfilter = "{name}_pf"\nN = 20\n'
    )
    monkeypatch.chdir(tmp_path.parent)
    try:
        res = cpfw.compare(tmp_path / "spec.toml", executor="serial", quiet=True)
        assert int(res["failed"].sum()) == 0
        assert name in json.loads(res.attrs["code"])[f"plugins.{name}"]["file"]
    finally:
        sys.path[:] = [p for p in sys.path if p != str(tmp_path.resolve())]
