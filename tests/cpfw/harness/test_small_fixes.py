"""Small things users hit (issue 21, item 5): the ``kernel`` coordinate of a model plugin with no
``scheme`` parameter, and load_estimates without dask."""

import sys

import pytest
from cpfw_plugins.models.ornstein_uhlenbeck import OrnsteinUhlenbeck

import cpfw
from cpfw.harness.filter_coords import filter_coords
from cpfw.harness.spec import Spec


class NoSchemeParam(OrnsteinUhlenbeck):
    """A model plugin whose factory takes no ``scheme`` (its class says which it uses)."""

    name = "ou_fixed_scheme"
    scheme = "exact_linear"

    def __init__(self, *, rng=0, n_obs: int = 3):
        super().__init__(rng=rng, n_obs=n_obs)


class Plugin:
    @cpfw.hookimpl
    def cpfw_models(self):
        return [
            cpfw.PluginSpec("ou_fixed_scheme", NoSchemeParam, "OU without a scheme parameter"),
            cpfw.PluginSpec(
                "ou_factory", lambda *, rng=0: OrnsteinUhlenbeck(rng=rng), "a bare function"
            ),
        ]


@pytest.fixture
def registered():
    plugin = Plugin()
    cpfw.register(plugin)
    yield
    cpfw.unregister(plugin)


def test_kernel_coordinate_is_never_the_string_none(registered):
    for model, expected in (
        ("ou_fixed_scheme", NoSchemeParam.scheme),
        ("ou_factory", "model default"),
    ):
        spec = Spec.from_dict(
            {"model": {"name": model}, "filters": {"PF": {"filter": "bootstrap", "N": 10}}}
        )
        kernel = filter_coords(spec)["kernel"][1]
        assert list(kernel) == [expected]
        assert "None" not in kernel


def test_load_estimates_without_dask_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.array", None)  # import dask.array -> ImportError
    with pytest.raises(cpfw.MissingDependencyError, match=r"pip install 'cpfw\[dask\]'") as err:
        cpfw.load_estimates(tmp_path)
    assert isinstance(err.value, ImportError)
    assert len(str(err.value).splitlines()) == 1
