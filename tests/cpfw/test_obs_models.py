"""Nonlinear and Student-t observation models: Jacobians, densities, level functions."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from cpfw.errors import ParameterError
from cpfw.obs_models import (
    MomentMatchWarning,
    Observation,
    ObservationJacobianWarning,
    finite_difference_jacobian,
    gaussian_R,
)

A = 4.0


def sat(x):
    return A * np.tanh(x[:, :3] / A)


def sat_jac(x):
    J = np.zeros((x.shape[0], 3, x.shape[1]))
    for o in range(3):
        J[:, o, o] = 1.0 / np.cosh(x[:, o] / A) ** 2
    return J


def test_finite_difference_jacobian_matches_the_analytic_one():
    x = np.random.default_rng(0).normal(0, 3, (7, 5))
    np.testing.assert_allclose(finite_difference_jacobian(sat, x, 3), sat_jac(x), atol=1e-8)


def test_missing_jacobian_warns_once_and_uses_finite_differences():
    obs = Observation(sat, 0.5 * np.eye(3), 5, 3, name="toy")
    x = np.random.default_rng(1).normal(0, 3, (4, 5))
    with pytest.warns(ObservationJacobianWarning, match="finite-difference"):
        J = obs.jacobian(x)
    np.testing.assert_allclose(J, sat_jac(x), atol=1e-8)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        obs.jacobian(x)  # no second warning


@pytest.mark.parametrize("noise", ["gaussian", "student_t"])
def test_loglik_is_the_normalised_density_with_missing_components(noise):
    rng = np.random.default_rng(2)
    R = np.diag([0.5, 1.0, 2.0])
    obs = Observation(sat, R, 5, 3, jacobian=sat_jac, noise=noise, nu=3.0)
    x = rng.normal(0, 3, (6, 5))
    y = np.array([1.0, np.nan, -2.0])
    r = y[[0, 2]] - sat(x)[:, [0, 2]]
    s = np.sqrt(np.diag(R))[[0, 2]]
    if noise == "gaussian":
        ref = stats.norm.logpdf(r, scale=s).sum(axis=1)
    else:
        ref = stats.t.logpdf(r, df=3.0, scale=s).sum(axis=1)
    np.testing.assert_allclose(obs.loglik(y, x), ref, rtol=1e-12)


@pytest.mark.parametrize("noise", ["gaussian", "student_t"])
def test_level_is_minus_loglik_up_to_a_constant_and_grad_matches(noise):
    rng = np.random.default_rng(3)
    R = np.diag([0.5, 1.0, 2.0])
    obs = Observation(sat, R, 5, 3, jacobian=sat_jac, noise=noise, nu=3.0)
    x = rng.normal(0, 3, (6, 5))
    y = np.array([1.0, 0.3, -2.0])
    idx = np.arange(3)
    J, phi = obs.level(y - obs.obs_mean(x), idx)
    ll = obs.loglik(y, x)
    np.testing.assert_allclose(J + ll, (J + ll)[0], rtol=1e-12)  # J = -log g + const
    np.testing.assert_allclose(obs.level(np.zeros((1, 3)), idx)[0], 0.0)

    def J_of(xx):
        return obs.level(y - obs.obs_mean(xx), idx)[0][:, None]

    grad = -obs.vjp(x, phi, idx)
    fd = finite_difference_jacobian(J_of, x, 1)[:, 0, :]
    np.testing.assert_allclose(grad, fd, atol=1e-7)


def test_student_t_needs_a_diagonal_scale_and_moment_match_needs_nu_above_2():
    with pytest.raises(ParameterError, match="R"):
        Observation(sat, [[1, 0.5, 0], [0.5, 1, 0], [0, 0, 1]], 5, 3, noise="student_t")
    obs = Observation(sat, np.eye(3), 5, 3, noise="student_t", nu=2.0)
    with pytest.raises(ParameterError, match="nu"):
        obs.moment_R  # noqa: B018
    with pytest.raises(ParameterError, match="obs_noise"):
        Observation(sat, np.eye(3), 5, 3, noise="cauchy")


def test_gaussian_R_warns_for_student_t():
    class M:
        name = "toy"
        obs = Observation(sat, 0.5 * np.eye(3), 5, 3, noise="student_t", nu=5.0)
        R = obs.R

    with pytest.warns(MomentMatchWarning, match="moment match"):
        R = gaussian_R(M)
    np.testing.assert_allclose(R, 0.5 * np.eye(3) * 5.0 / 3.0)


def test_student_t_samples_have_the_t_law():
    obs = Observation(None, 0.25 * np.eye(2), 2, 2, H=np.eye(2), noise="student_t", nu=5.0)
    y = obs.sample(np.zeros((20000, 2)), np.random.default_rng(4))
    # Var of t_5 with scale 0.5: 0.25 * 5 / 3; the sample variance's standard error is about
    # Var * sqrt((kurtosis - 1) / n) with excess kurtosis 6 for nu = 5: ~ 0.42 * 0.019 = 0.008
    np.testing.assert_allclose(y.var(axis=0), 0.25 * 5 / 3, atol=5 * 0.42 * np.sqrt(8 / 20000))
