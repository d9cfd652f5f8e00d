"""The stochastic EnKF (``enkf``) against the Kalman filter; the ensemble filters' constraint= path
and bad-input checks (shared by enkf, etkf and letkf)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from kalman_reference import kalman_reference, replicate_standard_errors

import cpfw
from cpfw.errors import ParameterError
from cpfw.protocols import Propagation

N_MC = 2000


def linear_model(n_obs: int = 30):
    """A damped rotation observed through one mixed component (so both components are learnt)."""
    return cpfw.make_model(
        "linear_gaussian", n_obs=n_obs, H=[[1.0, 0.5]], R=[[0.1]], P0=np.eye(2), rng=0
    )


def kalman(model, z):
    """The Kalman reference: means (M, d_x) and covariances (M, d_x, d_x)."""
    k = kalman_reference(model, z)
    return k.mean, k.cov


def run_stepwise(f, z):
    xs, Ps = [], []
    for zn in z:
        f.predict(zn)
        f.update(zn)
        xs.append(np.array(f.x))
        Ps.append(np.array(f.P))
    return np.array(xs), np.array(Ps)


def standardised_errors(name, m, z, xs, Ps, xk, Pk, N):
    """Errors of the N-member means and covariances in units of their Monte Carlo standard error,
    estimated from 100 independent runs at N = 200 (tests/support: CLT scaling N^-1/2)."""
    sx, sP = replicate_standard_errors(
        lambda seed: run_stepwise(cpfw.make_filter(name, m, N=200, rng=seed), z), xk, Pk, 200, N
    )
    return (xs - xk) / sx, (Ps - Pk) / sP


def assert_matches_kalman(e, v):
    """No entry beyond 4.5 standard errors (Bonferroni over the ~180 entries at family-wise 0.1 %)
    and an RMS near 1 (< 1.5: the RMS of 180 standard normals is 1 +- 0.05, the standard errors
    are estimated to about 7 %)."""
    assert np.abs(e).max() < 4.5, np.abs(e).max()
    assert np.sqrt(np.mean(e**2)) < 1.5, np.sqrt(np.mean(e**2))
    assert np.abs(v).max() < 4.5, np.abs(v).max()
    assert np.sqrt(np.mean(v**2)) < 1.5, np.sqrt(np.mean(v**2))


def exact_ensemble(mean, P, N, rng):
    """N members whose sample mean is ``mean`` and sample covariance (ddof = 1) is ``P`` exactly."""
    Z = rng.standard_normal((N, mean.size))
    Z -= Z.mean(axis=0)
    C = np.linalg.cholesky(Z.T @ Z / (N - 1))
    Z = np.linalg.solve(C, Z.T).T
    return mean + Z @ np.linalg.cholesky(P).T


# -- the Kalman filter as reference --------------------------------------------------------------


def test_enkf_matches_kalman_filter_within_monte_carlo_error():
    m = linear_model()
    z = cpfw.simulate(m, rng=1)["y"].values[1:]
    xk, Pk = kalman(m, z)
    xs, Ps = run_stepwise(cpfw.make_filter("enkf", m, N=N_MC, rng=2), z)
    e, v = standardised_errors("enkf", m, z, xs, Ps, xk, Pk, N_MC)
    assert_matches_kalman(e, v)
    # the test can fail: a filter that ignores the observations is far outside it
    xs0, Ps0 = [], []
    f = cpfw.make_filter("enkf", m, N=N_MC, rng=2)
    for _ in z:
        f.predict()
        f.update(None)
        xs0.append(f.x)
        Ps0.append(f.P)
    assert (
        np.abs((np.array(xs0) - xk) / np.sqrt(np.diagonal(Pk, axis1=1, axis2=2) / N_MC)).max() > 10
    )


def test_enkf_with_missing_components_matches_kalman():
    m = cpfw.make_model(
        "linear_gaussian", n_obs=30, H=[[1.0, 0.0], [0.3, 1.0]], R=[[0.1, 0.02], [0.02, 0.2]], rng=0
    )
    z = cpfw.simulate(m, rng=3)["y"].values[1:].copy()
    z[::3, 0] = np.nan
    z[1::4, 1] = np.nan
    z[5] = np.nan  # no observation at all at t_6
    xk, Pk = kalman(m, z)
    xs, Ps = run_stepwise(cpfw.make_filter("enkf", m, N=N_MC, rng=4), z)
    assert_matches_kalman(*standardised_errors("enkf", m, z, xs, Ps, xk, Pk, N_MC))


def test_enkf_update_is_the_perturbed_observation_kalman_update():
    """With the prior sample covariance as P, every member moves by K (z + eps^i - H x^i), K the
    Kalman gain; the draws eps^i are reproduced from a copy of the filter's Generator."""
    m = cpfw.make_model(
        "linear_gaussian",
        A=-np.eye(3),
        B=np.eye(3),
        H=[[1.0, 0.0, 0.5], [0.0, 1.0, -1.0]],
        R=[[0.2, 0.05], [0.05, 0.1]],
        P0=np.eye(3),
        rng=0,
    )
    f = cpfw.make_filter("enkf", m, N=7, rng=5)
    P = np.array([[1.0, 0.3, 0.1], [0.3, 2.0, -0.4], [0.1, -0.4, 0.5]])
    E = exact_ensemble(np.array([0.5, -1.0, 2.0]), P, 7, np.random.default_rng(6))
    f.ensemble = E
    z = np.array([0.7, -2.2])
    rng_copy = copy.deepcopy(f.rng)
    f.update(z)
    S = m.H @ P @ m.H.T + m.R
    K = P @ m.H.T @ np.linalg.inv(S)
    eps = rng_copy.standard_normal((7, 2)) @ np.linalg.cholesky(m.R).T
    np.testing.assert_allclose(f.ensemble, E + (z + eps - E @ m.H.T) @ K.T, atol=1e-10)
    d = z - m.H @ E.mean(axis=0)
    ll = -0.5 * (d @ np.linalg.solve(S, d) + np.log(np.linalg.det(2 * np.pi * S)))
    assert f.log_likelihood == pytest.approx(ll, abs=1e-10)


def test_centred_perturbations_move_the_mean_by_the_kalman_gain():
    """centre_perturbations=True: the same draws with their ensemble mean removed, so the analysis
    mean is exactly xbar + K (z - H xbar); without it the mean is off by K mean(eps)."""
    m = cpfw.make_model(
        "linear_gaussian",
        A=-np.eye(3),
        B=np.eye(3),
        H=[[1.0, 0.0, 0.5], [0.0, 1.0, -1.0]],
        R=[[0.2, 0.05], [0.05, 0.1]],
        P0=np.eye(3),
        rng=0,
    )
    P = np.array([[1.0, 0.3, 0.1], [0.3, 2.0, -0.4], [0.1, -0.4, 0.5]])
    E = exact_ensemble(np.array([0.5, -1.0, 2.0]), P, 7, np.random.default_rng(6))
    z = np.array([0.7, -2.2])
    S = m.H @ P @ m.H.T + m.R
    K = P @ m.H.T @ np.linalg.inv(S)
    means = {}
    for centre in (True, False):
        f = cpfw.make_filter("enkf", m, N=7, rng=5, centre_perturbations=centre)
        f.ensemble = E.copy()
        rng_copy = copy.deepcopy(f.rng)
        f.update(z)
        eps = rng_copy.standard_normal((7, 2)) @ np.linalg.cholesky(m.R).T
        if centre:
            eps -= eps.mean(axis=0)
        np.testing.assert_allclose(f.ensemble, E + (z + eps - E @ m.H.T) @ K.T, atol=1e-10)
        means[centre] = f.ensemble.mean(axis=0)
    exact = E.mean(axis=0) + K @ (z - m.H @ E.mean(axis=0))
    np.testing.assert_allclose(means[True], exact, atol=1e-10)
    assert np.max(np.abs(means[False] - exact)) > 1e-3
    with pytest.raises(ParameterError) as err:
        cpfw.make_filter("enkf", m, N=7, centre_perturbations=1)
    assert err.value.parameter == "centre_perturbations"


def test_batch_filter_dataset():
    m = linear_model(n_obs=5)
    data = cpfw.simulate(m, rng=1)
    out = cpfw.make_filter("enkf", m, N=50, rng=2).batch_filter(data["y"], keep_particles=[5])
    assert out["mean"].shape == (5, 2) and out["var"].shape == (5, 2)
    assert np.all(out["ess"] == 50) and np.all(out["failed"] == 0)
    assert np.all(np.isfinite(out["log_likelihood"]))
    assert out["particles"].shape == (1, 50, 2)
    assert out.attrs["title"] == "enkf on linear_gaussian"
    again = cpfw.make_filter("enkf", m, N=50, rng=2).batch_filter(data["y"])
    np.testing.assert_array_equal(out["mean"].values, again["mean"].values)


# -- constraint= on the ensemble filters ---------------------------------------------------------


class _ShiftKernel:
    """A constrained kernel for the tests: the plain kernel, then a shift of +0.25 (the forecast
    must come from here); records the windows it was given."""

    def __init__(self, kernel, log_weight=False):
        self.kernel, self.windows, self.log_weight = kernel, [], log_weight

    def propagate_window(self, x, window, rng):
        self.windows.append(window)
        out = self.kernel.propagate(x, window.t0, window.t1, rng) + 0.25
        lw = np.zeros(x.shape[0]) if self.log_weight else None
        return Propagation(out, lw, {"tries": 1.0 + window.n})


class ShiftConstraint:
    name = "shift"
    params = {"shift": 0.25}

    def __init__(self, prior=None, log_weight=False, mask=False):
        self.prior, self.log_weight, self.mask, self.ckernel = prior, log_weight, mask, None

    def constrain(self, kernel, model):
        self.ckernel = _ShiftKernel(kernel, self.log_weight)
        return self.ckernel

    def sample_prior(self, model, n, rng):
        return None if self.prior is None else self.prior[:n].copy()

    def log_weight_mask(self, y, x, model):
        return np.zeros(x.shape[0]) if self.mask else None


def small_l96(**kw):
    params = dict(d_x=8, d_y=4, n_obs=3, spinup=0.5, rng=0)
    params.update(kw)
    return cpfw.make_model("lorenz96", **params)


@pytest.mark.parametrize("name", ["enkf", "etkf", "letkf"])
def test_constraint_drives_the_forecast(name):
    m = small_l96()
    z = cpfw.simulate(m, rng=1)["y"].values[1:]
    prior = m.sample_prior(10, np.random.default_rng(9))
    c = ShiftConstraint(prior=prior)
    f = cpfw.make_filter(name, m, N=10, rng=2, constraint=c)
    np.testing.assert_array_equal(f.ensemble, prior)  # the constrained prior is used
    E0, rng_copy = f.ensemble.copy(), copy.deepcopy(f.rng)
    f.predict(z[0])
    expected = f.kernel.propagate(E0, m.times[0], m.times[1], rng_copy) + 0.25
    np.testing.assert_allclose(f.ensemble, expected, atol=1e-12)
    np.testing.assert_allclose(f.x_prior, expected.mean(axis=0), atol=1e-12)
    f.update(z[0])
    f.predict(z[1])
    w1, w2 = c.ckernel.windows
    assert (w1.n, w1.t0, w1.t1, w1.y_prev) == (1, m.times[0], m.times[1], None)
    np.testing.assert_array_equal(w1.y_next, z[0])
    assert (w2.n, w2.t0, w2.t1) == (2, m.times[1], m.times[2])
    np.testing.assert_array_equal(w2.y_prev, z[0])
    np.testing.assert_array_equal(w2.y_next, z[1])
    out = cpfw.make_filter(name, m, N=10, rng=2, constraint=ShiftConstraint()).batch_filter(z)
    np.testing.assert_array_equal(out["tries"].values, [2.0, 3.0, 4.0])


@pytest.mark.parametrize("kw", [{"log_weight": True}, {"mask": True}])
def test_constraint_with_weights_is_refused(kw):
    m = small_l96()
    z = cpfw.simulate(m, rng=1)["y"].values[1:]
    f = cpfw.make_filter("etkf", m, N=10, rng=2, constraint=ShiftConstraint(**kw))
    with pytest.raises(ParameterError) as err:
        f.predict(z[0])
        f.update(z[0])
    assert err.value.parameter == "constraint"


# -- bad input -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["enkf", "etkf", "letkf", "filterpy_enkf"])
@pytest.mark.parametrize("N", [1, 0, 2.5, "ten"])
def test_bad_ensemble_size(name, N):
    with pytest.raises(ParameterError) as err:
        cpfw.make_filter(name, small_l96(), N=N, rng=0)
    assert err.value.parameter == "N"


@pytest.mark.parametrize("name", ["enkf", "etkf", "letkf"])
@pytest.mark.parametrize("params, param", [
    ({"infl": 0.99}, "infl"),
    ({"infl": float("nan")}, "infl"),
    ({"infl": "x"}, "infl"),
    ({"rot": 1}, "rot"),
    ({"constraint": 3}, "constraint"),
    ({"kernel": 3}, "kernel"),
    ({"rng": -1}, "rng"),
])  # fmt: skip
def test_bad_parameters_are_named(name, params, param):
    with pytest.raises(ParameterError) as err:
        cpfw.make_filter(name, small_l96(), N=10, **params)
    assert err.value.parameter == param


def test_loc_radius_only_for_letkf():
    with pytest.raises(ParameterError) as err:
        cpfw.make_filter("enkf", small_l96(), N=10, loc_radius=3.0)
    assert err.value.parameter == "loc_radius"


# -- an indefinite innovation covariance (docs/architecture.md#failures) ------------------------
def test_cho_factor_jittered_repairs_a_numerically_indefinite_matrix():
    from cpfw_plugins.filters._enkf_analysis import cho_factor_jittered

    S = np.array([[1.0, 1.0], [1.0, 1.0 - 1e-15]])  # det < 0 by rounding: Cholesky fails
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(S)
    (L, lower), jitter = cho_factor_jittered(S)
    assert lower and 0 < jitter < 1e-12
    Lt = np.tril(L)
    np.testing.assert_allclose(Lt @ Lt.T, S + jitter * np.eye(2), rtol=1e-12, atol=1e-15)
    good = np.array([[2.0, 0.5], [0.5, 1.0]])
    assert cho_factor_jittered(good)[1] == 0.0
    with pytest.raises(np.linalg.LinAlgError):
        cho_factor_jittered(np.array([[np.inf, 0.0], [0.0, 1.0]]))


def test_the_jitter_of_a_near_singular_innovation_covariance_is_recorded():
    # three observations of x_0 with 1e-10 noise: S = Y^T Y / (N - 1) + R is singular in float64
    model = cpfw.make_model(
        "linear_gaussian",
        H=[[1.0, 0.0], [1.0, 0.0], [1.0, 1e-9]],
        R=(1e-20 * np.eye(3)).tolist(),
        n_obs=10,
        rng=0,
    )
    data = cpfw.simulate(model, rng=1)
    out = cpfw.make_filter("enkf", model, N=10, rng=2).batch_filter(data["y"])
    jitter = out["jitter"].values
    assert out.attrs["n_jittered"] == np.count_nonzero(jitter) > 0
    assert np.all(jitter < 1e-12) and out["failed"].values.sum() == 0
    assert np.all(np.isfinite(out["mean"].values))
