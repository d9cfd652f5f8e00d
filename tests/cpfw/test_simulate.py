import numpy as np
import xarray as xr

import cpfw


def test_one_seed_gives_an_identical_dataset_twice():
    a = cpfw.simulate(cpfw.make_model("lorenz96", d_x=12, n_obs=5, rng=3), rng=4)
    b = cpfw.simulate(cpfw.make_model("lorenz96", d_x=12, n_obs=5, rng=3), rng=4)
    xr.testing.assert_identical(a, b)
    c = cpfw.simulate(cpfw.make_model("lorenz96", d_x=12, n_obs=5, rng=3), rng=5)
    assert not np.allclose(a["truth"][1:], c["truth"][1:])


def test_dataset_layout_and_attributes():
    m = cpfw.make_model("lorenz96", d_x=10, n_obs=4, rng=0)
    ds = cpfw.simulate(m, rng=1)
    assert ds["truth"].dims == ("time", "state") and ds["truth"].shape == (5, 10)
    assert ds["y"].dims == ("time", "obs") and ds["y"].shape == (5, m.d_y)
    assert np.all(np.isnan(ds["y"][0])) and not np.any(np.isnan(ds["y"][1:]))
    np.testing.assert_allclose(ds["time"], [0, 0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(ds["obs"], m.observed)
    np.testing.assert_array_equal(ds["truth"][0], m.x0)
    for key in ("Conventions", "title", "source", "history", "config"):
        assert key in ds.attrs
    assert ds.attrs["source"] == f"cpfw {cpfw.__version__}"


def test_netcdf_round_trip(tmp_path):
    ds = cpfw.simulate(cpfw.make_model("linear_gaussian", n_obs=3), rng=0)
    ds.to_netcdf(tmp_path / "d.nc")
    with xr.open_dataset(tmp_path / "d.nc") as back:
        xr.testing.assert_identical(ds, back.load())


def test_observation_noise_has_covariance_R():
    m = cpfw.make_model("linear_gaussian", n_obs=4000, dt_obs=0.05)
    ds = cpfw.simulate(m, rng=2)
    resid = ds["y"].values[1:] - ds["truth"].values[1:] @ m.H.T
    n = resid.shape[0]
    var = resid.var()
    # sample variance of n normals: sd = sigma^2 sqrt(2 / n); 4 standard errors
    assert abs(var - m.R[0, 0]) < 4 * m.R[0, 0] * np.sqrt(2 / n)
