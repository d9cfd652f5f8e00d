import numpy as np
import pytest
import xarray as xr

import cpfw
from cpfw.cli import main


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


# -- divergence is an error, never NaN data (docs/architecture.md#failures) ---------------------
DIVERGING = {
    "huge F": {"F": 1e6},
    "huge sigma_x": {"sigma_x": 1e100},  # 1e200 is refused at creation (variance overflows)
    "huge F, late": {"F": 60.0},
}


@pytest.mark.parametrize("case", DIVERGING)
def test_a_diverging_truth_raises_naming_parameters_and_time(case):
    params = DIVERGING[case]
    m = cpfw.make_model(
        "lorenz96", d_x=8, n_obs=40, spinup=0, x0=[1.0] * 8, h=0.02, rng=0, **params
    )
    with pytest.raises(cpfw.NumericalError) as err:
        cpfw.simulate(m, rng=1)
    msg = str(err.value)
    key, value = next(iter(params.items()))
    assert f"{key}={value!r}" in msg and "'lorenz96'" in msg and "h = 0.02" in msg
    # the time named is the first t_n whose truth is not finite: re-run step by step to find it
    k = cpfw.make_kernel("euler_maruyama", m)
    gen = np.random.default_rng(1)
    x = m.initial_truth(gen).reshape(1, -1)
    for n in range(1, m.n_obs + 1):
        with np.errstate(over="ignore", invalid="ignore"):
            x = k.propagate(x, m.times[n - 1], m.times[n], gen)
        if not np.all(np.isfinite(x)):
            break
        m.sample_obs(x, gen)
    assert f"t = {m.times[n]:g} (observation time {n} of 40)" in msg


def test_cli_simulate_of_a_diverging_model_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "data.nc"
    argv = ["simulate", "--model", "lorenz96", "--param", "d_x=8", "--param", "F=1e6"]
    argv += ["--param", "spinup=0", "--param", "x0=[1,1,1,1,1,1,1,1]", "--out", str(out)]
    assert main(argv) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "non-finite at t = 0.1" in err and "F=1000000.0" in err
    assert not out.exists()


def test_the_small_array_finiteness_check_is_numpys():
    """simulate's _all_finite (math.isfinite over a small state's items, round 6 of issue 23)
    answers as np.isfinite(a).all() for small and big arrays, float32, ints and each of NaN,
    +inf and -inf in any position."""
    from cpfw.simulate import _all_finite

    rng = np.random.default_rng(0)
    cases = [np.zeros((1, 2)), np.arange(5), np.ones(3, dtype=np.float32), np.zeros((1, 40))]
    for size in (1, 2, 16, 17, 100):
        for bad in (np.nan, np.inf, -np.inf):
            a = rng.standard_normal((1, size))
            a[0, rng.integers(size)] = bad
            cases += [a, a.astype(np.float32), a.ravel()]
    for a in cases:
        assert _all_finite(a) == bool(np.isfinite(a).all())
    assert not _all_finite(cases[-1]) and _all_finite(cases[0])
