"""The Gaussian filters ``kalman``, ``ekf``, ``ukf`` against exact answers.

- ``kalman`` equals two independent exact filters to 1e-10 on linear models with irregular times
  and missing components: the joint Gaussian conditioned directly (tests/support/
  gaussian_reference.py: no recursion, transitions from expm and the Lyapunov equation) and
  filterpy's KalmanFilter (tests/support/kalman_reference.py).
- ``ekf`` and ``ukf`` integrate the Kalman moment equations by RK4 on a linear model: they equal
  the exact filter to 1e-8 at h = 0.01 and converge to it with order 4 as h shrinks.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gaussian_reference import JointGaussian
from kalman_reference import kalman_reference

import cpfw

warnings.simplefilter("ignore", cpfw.PluginLoadWarning)

A = np.array([[-0.4, 1.0], [-1.0, -0.3]])
B = np.array([[0.5, 0.0], [0.2, 0.4]])
H = np.array([[1.0, 0.0], [0.3, 1.0]])
R = np.array([[0.1, 0.02], [0.02, 0.2]])


def irregular_times(n: int, seed: int = 3) -> np.ndarray:
    return np.r_[0.0, np.cumsum(np.random.default_rng(seed).uniform(0.05, 0.4, n))]


def linear_case(n_obs: int = 25, **kw):
    """A linear-Gaussian model with irregular times and observations with one missing component
    at some times and no observation at one (NaN row)."""
    model = cpfw.make_model(
        "linear_gaussian", A=A, B=B, H=H, R=R, m0=[0.5, -0.2], P0=[[1.0, 0.3], [0.3, 0.8]],
        times=irregular_times(n_obs), **kw,
    )  # fmt: skip
    ys = cpfw.simulate(model, rng=4)["y"].values[1:].copy()
    ys[3, 0] = ys[7, 1] = ys[n_obs // 2, 0] = np.nan
    ys[n_obs - 2] = np.nan
    return model, ys


def test_kalman_equals_the_joint_gaussian_and_filterpy():
    model, ys = linear_case()
    kf = cpfw.make_filter("kalman", model)
    assert kf.estimates_log_likelihood is True
    out = kf.batch_filter(ys)
    ref = JointGaussian(model, ys)
    mean, cov = ref.filter()
    np.testing.assert_allclose(out["mean"].values, mean, rtol=0, atol=1e-10)
    np.testing.assert_allclose(out["var"].values, np.diagonal(cov, 0, 1, 2), rtol=0, atol=1e-10)
    assert abs(out.attrs["log_likelihood_total"] - ref.log_likelihood()) < 1e-10
    fp = kalman_reference(model, ys)
    np.testing.assert_allclose(out["mean"].values, fp.mean, rtol=0, atol=1e-10)
    np.testing.assert_allclose(out["log_likelihood"].values, fp.loglik, rtol=0, atol=1e-10)
    assert out["log_likelihood"].values[-2] == 0.0  # nothing observed
    assert out.attrs["n_failed"] == 0 and not out["failed"].any()
    assert out["mean"].dims == ("time", "state")
    np.testing.assert_allclose(out["time"].values, model.times[1:])


def test_kalman_on_an_ou_model_with_a_mean():
    # the affine transition (transition_offset) and a two-component observation
    model = cpfw.make_model(
        "ornstein_uhlenbeck", theta=[[1.0, 0.4], [0.0, 2.0]], mu=[1.0, -2.0], sigma=0.7,
        times=irregular_times(20, seed=5), m0=[0.0, 0.0],
    )  # fmt: skip
    ys = cpfw.simulate(model, rng=6)["y"].values[1:].copy()
    ys[4, 1] = np.nan
    out = cpfw.make_filter("kalman", model).batch_filter(ys)
    ref = JointGaussian(model, ys)
    np.testing.assert_allclose(out["mean"].values, ref.filter()[0], rtol=0, atol=1e-10)
    assert abs(out.attrs["log_likelihood_total"] - ref.log_likelihood()) < 1e-10


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_ekf_ukf_equal_the_kalman_filter_on_a_linear_model(name):
    model, ys = linear_case()
    f = cpfw.make_filter(name, model)
    assert f.estimates_log_likelihood is False  # a Gaussian approximation in general
    out = f.batch_filter(ys)
    ref = cpfw.make_filter("kalman", model).batch_filter(ys)
    np.testing.assert_allclose(out["mean"].values, ref["mean"].values, rtol=0, atol=1e-8)
    np.testing.assert_allclose(out["var"].values, ref["var"].values, rtol=0, atol=1e-8)
    assert abs(out.attrs["log_likelihood_total"] - ref.attrs["log_likelihood_total"]) < 1e-8


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_ekf_ukf_converge_with_rk4_order(name):
    # regular windows of 0.4, so that halving h halves every RK4 step
    model = cpfw.make_model("linear_gaussian", A=A, B=B, H=H, R=R, dt_obs=0.4, n_obs=8)
    ys = cpfw.simulate(model, rng=4)["y"].values[1:]
    exact = JointGaussian(model, ys).filter()[0]
    hs = np.array([0.1, 0.05, 0.025])
    err = [
        np.abs(cpfw.make_filter(name, model, h=h).batch_filter(ys)["mean"].values - exact).max()
        for h in hs
    ]
    slope = np.polyfit(np.log(hs), np.log(err), 1)[0]
    assert 3.5 < slope < 4.5, (err, slope)


def test_ekf_with_finite_difference_jacobian_and_a_user_drift():
    # the same linear SDE as a user_sde (no drift_jacobian: central differences, error O(d^2))
    model, ys = linear_case(n_obs=10)
    user = cpfw.make_model(
        "user_sde", drift=lambda x, t: x @ A.T, diffusion=B, d_x=2,
        H=H, R=R, prior_mean=[0.5, -0.2], prior_std=[1.0, 0.8], times=model.times, h=0.01,
    )  # fmt: skip
    lin = cpfw.make_model(
        "linear_gaussian", A=A, B=B, H=H, R=R, m0=[0.5, -0.2], P0=np.diag([1.0, 0.64]),
        times=model.times,
    )  # fmt: skip
    got = cpfw.make_filter("ekf", user).batch_filter(ys)
    ref = cpfw.make_filter("kalman", lin).batch_filter(ys)
    np.testing.assert_allclose(got["mean"].values, ref["mean"].values, rtol=0, atol=1e-7)


def test_nonlinear_model_runs_and_records():
    model = cpfw.make_model("lorenz63", n_obs=15, dt_obs=0.05)
    data = cpfw.simulate(model, rng=1)
    for name in ("ekf", "ukf"):
        out = cpfw.make_filter(name, model).batch_filter(data["y"])
        assert np.isfinite(out["mean"].values).all() and out.attrs["n_failed"] == 0
        # the filter tracks the attractor: error well below the climatological spread (~8)
        assert cpfw.rmse(out["mean"], data["truth"]).mean() < 2.0


def test_bad_input_is_refused_before_any_work():
    model, _ = linear_case(n_obs=10)
    with pytest.raises(cpfw.ParameterError, match="model"):
        cpfw.make_filter("kalman", cpfw.make_model("lorenz63", n_obs=3))
    with pytest.raises(cpfw.ParameterError, match="not a parameter"):
        cpfw.make_filter("kalman", model, N=10)
    with pytest.raises(cpfw.ParameterError, match="kappa"):
        cpfw.make_filter("ukf", model, kappa=-2.0)
    with pytest.raises(cpfw.ParameterError, match="h"):
        cpfw.make_filter("ekf", model, h=0.0)


@pytest.mark.parametrize("name", ["kalman", "ekf", "ukf"])
def test_failed_step_is_recorded_not_raised(name):
    # an observation of 1e200: the innovation log-likelihood overflows, the step fails, the
    # prediction is kept, and the filter goes on at the next observation
    model, ys = linear_case(n_obs=10)
    ys = ys.copy()
    ys[2] = 1e200
    f = cpfw.make_filter(name, model)
    out = f.batch_filter(ys)
    assert out["failed"].values.tolist() == [0, 0, 1] + [0] * 7 and out.attrs["n_failed"] == 1
    assert out["log_likelihood"].values[2] == -np.inf
    assert out.attrs["log_likelihood_total"] == -np.inf
    kf = cpfw.make_filter(name, model)
    for z in ys[:3]:
        kf.predict()
        kf.update(z)
    np.testing.assert_array_equal(kf.x_post, kf.x_prior)  # not assimilated
    np.testing.assert_allclose(out["mean"].values[2], kf.x_prior)
    assert np.isfinite(out["mean"].values).all()


def test_calibration_scores_of_a_gaussian_filter_in_closed_form():
    # the harness's ScoreCollector scores N(x, diag P) per component in closed form
    from scipy.stats import norm

    from cpfw.scores import ScoreCollector, crps_gaussian

    model, ys = linear_case(n_obs=12)
    truth = cpfw.simulate(model, rng=4)["truth"].values[1:]
    sc = ScoreCollector(truth, np.random.default_rng(0))
    out = cpfw.make_filter("kalman", model).batch_filter(ys, step_callback=sc)
    m, s = out["mean"].values, np.sqrt(out["var"].values)
    np.testing.assert_allclose(sc.crps_time, crps_gaussian(m, s, truth).mean(axis=1), rtol=1e-12)
    z = np.abs(truth - m) / s
    ds = sc.dataset()
    for a in (0.5, 0.9):
        got = float(ds["coverage"].sel(level=a))
        assert got == np.mean(z <= norm.ppf(0.5 + a / 2))
    assert int(ds["rank_hist"].sum()) == truth.size
