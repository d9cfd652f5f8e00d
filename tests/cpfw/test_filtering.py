"""FilterBase: observations in, the results Dataset out (docs/architecture.md#results)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import xarray as xr

import cpfw
from cpfw.errors import ParameterError
from cpfw.filtering import FilterBase, observations_array
from cpfw.particle import ParticleFilter

warnings.simplefilter("ignore", cpfw.PluginLoadWarning)


class MeanOnly(FilterBase):
    """A minimal filter: the noise-free prediction of the prior mean, a fake likelihood 1 per step."""

    name = "mean_only"

    def __init__(self, model, rng=0):
        super().__init__(model, rng=rng)
        self.x, self.P = model.prior_mean.copy(), np.eye(model.d_x)
        self.seen: list = []

    def predict(self, z_next=None):
        t0, t1 = self._next_window()
        self.x = self.kernel.propagate(self.x[None], t0, t1, self.rng, noise=False)[0]
        self.n += 1

    def update(self, z):
        z = self._check_z(z)
        self.seen.append(z)
        self.log_likelihood = 0.0 if z is None else 1.0
        self.log_likelihood_total += self.log_likelihood

    def _record(self):
        rec = super()._record()
        if self.n % 2 == 0:
            rec["even"] = float(self.n)
        return rec


@pytest.fixture(scope="module")
def model():
    return cpfw.make_model(
        "linear_gaussian", H=[[1.0, 0.0], [0.0, 1.0]], R=0.1 * np.eye(2), n_obs=6
    )


@pytest.fixture(scope="module")
def data(model):
    return cpfw.simulate(model, rng=1)


def test_observations_array_forms(model, data):
    y = data["y"]
    a = observations_array(model, y)
    assert a.shape == (6, 2) and a.flags.c_contiguous
    np.testing.assert_array_equal(a, y.values[1:])
    np.testing.assert_array_equal(observations_array(model, data), a)  # the Dataset's y
    np.testing.assert_array_equal(observations_array(model, y.values), a)  # (M + 1) rows, t_0 NaN
    np.testing.assert_array_equal(observations_array(model, y.values[1:]), a)
    np.testing.assert_array_equal(observations_array(model, y.transpose("obs", "time")), a)


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((6, 3)),
        np.zeros((5, 2)),
        np.zeros(6),
        xr.DataArray(np.zeros((6, 2)), dims=("t", "obs")),
    ],
)
def test_observations_array_refuses(model, bad):
    with pytest.raises(ParameterError) as err:
        observations_array(model, bad)
    assert err.value.parameter == "zs"


def test_observations_array_wrong_times(model, data):
    y = data["y"].assign_coords(time=data["time"].values + 0.05)
    with pytest.raises(ParameterError, match="zs"):
        observations_array(model, y)


def test_batch_filter_dataset(model, data):
    zs = data["y"].values.copy()
    zs[3] = np.nan  # no observation at t_3
    f = MeanOnly(model)
    out = f.batch_filter(zs)
    assert f.seen[2] is None and all(s is not None for i, s in enumerate(f.seen) if i != 2)
    np.testing.assert_allclose(out["time"].values, model.times[1:])
    assert out["mean"].dims == ("time", "state") and out["var"].dims == ("time", "state")
    np.testing.assert_array_equal(out["log_likelihood"].values, [1, 1, 0, 1, 1, 1])
    assert out.attrs["log_likelihood_total"] == 5.0
    assert "n_failed" not in out.attrs  # a particle-filter figure
    # a figure reported at some steps only is NaN at the others
    np.testing.assert_array_equal(out["even"].values, [np.nan, 2, np.nan, 4, np.nan, 6])
    assert (
        out.attrs["source"].startswith("cpfw ") and '"filter": "mean_only"' in out.attrs["config"]
    )
    # the deterministic mean: x_n = F x_{n-1}
    F, _ = model.transition(0.0, 0.1)
    np.testing.assert_allclose(out["mean"].values[1], F @ F @ model.prior_mean)
    with pytest.raises(RuntimeError, match="new filter"):
        f.batch_filter(zs)


def test_keep_particles(model, data, tmp_path):
    pf = ParticleFilter(model, N=30, rng=0, ess_threshold=1.0)
    out = pf.batch_filter(data["y"], keep_particles=[2, 6])
    assert out["particles"].dims == ("kept_time", "particle", "state")
    assert out["log_weights"].dims == ("kept_time", "particle")
    np.testing.assert_allclose(out["kept_time"].values, model.times[[2, 6]])
    # kept after the update, before resampling: the weights are not uniform, and the estimate
    # is their weighted mean
    w = np.exp(out["log_weights"].values)
    assert np.all(w.std(axis=1) > 0)
    np.testing.assert_allclose(
        np.einsum("kp,kpd->kd", w, out["particles"].values), out["mean"].values[[1, 5]]
    )
    one = ParticleFilter(model, N=30, rng=0).batch_filter(data["y"], keep_particles=3)
    assert one.sizes["kept_time"] == 1
    none = ParticleFilter(model, N=30, rng=0).batch_filter(data["y"])
    assert "particles" not in none and "kept_time" not in none.dims
    # round trip through netCDF keeps values and attributes
    path = tmp_path / "pf.nc"
    out.to_netcdf(path)
    back = xr.load_dataset(path)
    np.testing.assert_array_equal(back["mean"].values, out["mean"].values)
    assert back.attrs["n_failed"] == 0
    assert back.attrs["log_likelihood_total"] == pytest.approx(out.attrs["log_likelihood_total"])


@pytest.mark.parametrize("bad", [[0, 2], [7], ["a"], 3.5j])
def test_keep_particles_refuses(model, data, bad):
    pf = ParticleFilter(model, N=10, rng=0)
    with pytest.raises(ParameterError) as err:
        pf.batch_filter(data["y"], keep_particles=bad)
    assert err.value.parameter == "keep_particles"
    assert pf.n == 0  # before any work


def test_past_the_last_time(model, data):
    f = MeanOnly(model)
    f.batch_filter(data["y"])
    with pytest.raises(RuntimeError, match="last observation time"):
        f.predict()


def test_scalar_observation_for_d_y_1():
    m = cpfw.make_model("linear_gaussian", n_obs=3)  # d_y = 1
    f = MeanOnly(m)
    f.predict()
    f.update(0.3)
    assert f.seen[0].shape == (1,)
    out = MeanOnly(m).batch_filter(np.array([0.1, 0.2, 0.3]))
    assert out.sizes["time"] == 3
