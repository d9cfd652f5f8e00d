"""Constraint sets: membership, level functions and gradients, the constrained prior on C_0."""

from __future__ import annotations

import numpy as np
import pytest
from cpfw_plugins.constraints.rejection import Rejection
from cpfw_plugins.constraints.sets import Box, Ellipsoid, LikelihoodFamily, likelihood_set
from scipy import stats

import cpfw


def _fd_grad(f, x, eps=1e-6):
    g = np.empty_like(x)
    for j in range(x.shape[1]):
        e = np.zeros(x.shape[1])
        e[j] = eps
        g[:, j] = (f(x + e) - f(x - e)) / (2 * eps)
    return g


def test_likelihood_set_is_the_superlevel_set_of_log_g():
    rng = np.random.default_rng(0)
    H = rng.normal(size=(3, 4))
    A = rng.normal(size=(3, 3))
    R = A @ A.T + 0.5 * np.eye(3)  # a general (non-diagonal) R
    y = rng.normal(size=3)
    s = likelihood_set(H, R, y, p=2.0)
    x = rng.normal(size=(500, 4))
    r = y - x @ H.T
    J = 0.5 * np.einsum("ij,ij->i", r, np.linalg.solve(R, r.T).T)
    np.testing.assert_allclose(s.level(x), J, rtol=1e-12)
    np.testing.assert_array_equal(s.contains(x), J < 2.0)
    assert 0 < s.contains(x).mean() < 1
    # log g (unnormalised) > -p  <=>  J < p: the model's normalised loglik differs by a constant
    model = cpfw.make_model(
        "linear_gaussian", A=-np.eye(4), B=np.eye(4), H=H, R=R, m0=np.zeros(4), P0=np.eye(4)
    )
    ll = model.loglik(y, x)
    np.testing.assert_allclose(ll + J, (ll + J)[0], rtol=1e-10)
    lev, g = s.level_grad(x[:5])
    np.testing.assert_allclose(g, _fd_grad(s.level, x[:5]), rtol=1e-6, atol=1e-7)


def test_missing_components_are_left_out():
    H, R = np.eye(3), np.diag([0.5, 1.0, 2.0])
    fam = LikelihoodFamily(H, R, p=1.0)
    s = fam.at(np.array([1.0, np.nan, 0.0]))
    np.testing.assert_array_equal(s.idx, [0, 2])
    x = np.array([[1.0, 100.0, 0.0], [1.0, -5.0, 2.0], [2.5, 0.0, 0.0]])
    np.testing.assert_allclose(s.level(x), [0.0, 1.0, 2.25])  # 0.5 * 4 / 2 ; 0.5 * 2.25 / 0.5
    np.testing.assert_array_equal(s.contains(x), [True, False, False])
    with pytest.raises(cpfw.ParameterError) as e:
        fam.at(np.full(3, np.nan))
    assert e.value.parameter == "y"


def test_ellipsoid_and_box():
    rng = np.random.default_rng(1)
    L = np.array([[2.0, 0.3], [0.3, 1.0]])
    e = Ellipsoid([1.0, -1.0], L, bound=0.5)
    x = rng.normal(size=(200, 2))
    d = x - [1.0, -1.0]
    np.testing.assert_allclose(e.level(x), 0.5 * np.einsum("ij,jk,ik->i", d, L, d))
    np.testing.assert_array_equal(e.contains(x), e.level(x) < 0.5)
    np.testing.assert_allclose(e.grad(x[:4]), _fd_grad(e.level, x[:4]), rtol=1e-6, atol=1e-7)
    b = Box.around([0.0, 1.0], [1.0, 2.0], side=3.0)  # half-sides 1.5 and 3
    np.testing.assert_allclose(b.lower, [-1.5, -2.0])
    np.testing.assert_allclose(b.upper, [1.5, 4.0])
    np.testing.assert_array_equal(
        b.contains(np.array([[0.0, 0.0], [1.6, 0.0], [0.0, 4.1]])), [True, False, False]
    )
    assert not b.smooth and e.smooth
    with pytest.raises(cpfw.ParameterError) as err:
        Box([0.0, 1.0], [1.0, 0.0])
    assert err.value.parameter == "upper"
    with pytest.raises(cpfw.ParameterError) as err:
        Ellipsoid([0.0, 0.0], [[1.0, 2.0], [2.0, 1.0]])  # not positive definite
    assert err.value.parameter == "precision"


def test_constrained_prior_is_coordinatewise_truncated_normal():
    """pi^_0 on the box of side 3 sigma_x: each coordinate is N(x0_i, s^2) truncated to +-1.5 s.

    With d_x = 200, joint rejection would accept 0.866^200 = 3e-13 of the draws.
    """
    model = cpfw.make_model("lorenz96", d_x=200, n_obs=2, rng=3)
    c = Rejection()
    x = c.sample_prior(model, 2000, np.random.default_rng(4))
    assert x.shape == (2000, 200)
    box = c.prior_set(model)
    assert box.contains(x).all()
    s = model.prior_std
    z = (x - model.prior_mean) / s
    law = stats.truncnorm(-1.5, 1.5)
    pvals = [stats.kstest(z[:, i], law.cdf).pvalue for i in (0, 57, 199)]
    assert min(pvals) > 0.001, pvals
    pooled = z.ravel()[::37]  # thinned to ~ 10^4 values: the joint marginal law
    assert stats.kstest(pooled, law.cdf).pvalue > 0.001
    np.testing.assert_allclose(z.var(), law.var(), rtol=0.02)


def test_prior_options():
    model = cpfw.make_model("lorenz96", d_x=10, n_obs=2, rng=3)
    rng = np.random.default_rng(0)
    assert Rejection(prior_side=None).sample_prior(model, 5, rng) is None
    lo, hi = model.prior_mean - 0.1, model.prior_mean + 0.2
    x = Rejection(prior_box=(lo, hi)).sample_prior(model, 100, rng)
    assert np.all((x > lo) & (x < hi))
    corr = cpfw.make_model(
        "linear_gaussian",
        A=-np.eye(2),
        B=np.eye(2),
        H=np.eye(2),
        R=np.eye(2),
        m0=[0, 0],
        P0=[[1.0, 0.5], [0.5, 1.0]],
    )
    with pytest.raises(cpfw.ParameterError) as e:  # not a product prior: say so, don't fake it
        Rejection().sample_prior(corr, 10, rng)
    assert e.value.parameter == "prior_side"
