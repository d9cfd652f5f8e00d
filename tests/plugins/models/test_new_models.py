"""lorenz63, ornstein_uhlenbeck, gbm: parameters, exact transitions, irregular times."""

from __future__ import annotations

import numpy as np
import pytest

import cpfw
from cpfw.errors import ParameterError

TIMES = [0.0, 0.05, 0.2, 0.25, 0.6]


@pytest.mark.parametrize(
    "name", ["lorenz63", "ornstein_uhlenbeck", "gbm", "lorenz96", "linear_gaussian"]
)
def test_every_model_accepts_irregular_times(name):
    kw = {"d_x": 8} if name == "lorenz96" else {}
    model = cpfw.make_model(name, times=TIMES, **kw)
    np.testing.assert_array_equal(model.times, TIMES)
    data = cpfw.simulate(model, rng=1)
    assert data["truth"].shape == (5, model.d_x)
    assert np.all(np.isfinite(data["y"].values[1:]))


def test_lorenz63_classic_parameters_and_attractor():
    m = cpfw.make_model("lorenz63", sigma_x=0.0, n_obs=50)
    assert (m.sigma, m.rho, m.beta) == (10.0, 28.0, 8.0 / 3.0)
    x = cpfw.simulate(m, rng=0)["truth"].values
    assert 0 < x[:, 2].min() and x[:, 2].max() < 50 and np.abs(x[:, 0]).max() < 25
    with pytest.raises(ParameterError, match="observed"):
        cpfw.make_model("lorenz63", observed=[0, 3])


def test_ou_exact_transition_has_the_exact_moments():
    """From x = mu + 1 over dt = 0.5: mean mu + e^{-theta dt} (x - mu), covariance Q (Van Loan),
    checked against the closed form for a diagonal theta: sigma^2 (1 - e^{-2 theta dt}) / (2 theta)."""
    theta, mu, sigma = np.array([1.0, 3.0]), np.array([2.0, -1.0]), 0.7
    m = cpfw.make_model("ornstein_uhlenbeck", theta=theta, mu=mu, sigma=sigma)
    k = cpfw.make_kernel("exact_linear", m)
    N = 200_000
    out = k.propagate(np.tile(mu + 1.0, (N, 1)), 0.0, 0.5, np.random.default_rng(0))
    e = np.exp(-theta * 0.5)
    var = sigma**2 * (1 - e * e) / (2 * theta)
    assert np.all(np.abs(out.mean(axis=0) - (mu + e)) < 4 * np.sqrt(var / N))
    assert np.all(np.abs(out.var(axis=0) - var) < 4 * var * np.sqrt(2 / N))
    np.testing.assert_allclose(m.stationary_cov(), np.diag(sigma**2 / (2 * theta)))
    # the EM kernel on the same model agrees to O(h) in the mean
    em = cpfw.make_kernel("euler_maruyama", m).propagate(
        np.tile(mu + 1.0, (4, 1)), 0.0, 0.5, None, noise=False
    )
    np.testing.assert_allclose(em[0], mu + e, atol=0.01)


def test_gbm_exact_solution_and_noise_type():
    m = cpfw.make_model("gbm", d_x=2, mu=[0.5, 1.0], sigma=[0.2, 0.4])
    assert m.noise_type == "diagonal" and not m.additive and m.scheme == "milstein"
    x = np.ones((1, 2))
    np.testing.assert_allclose(
        m.exact(x, 1.0, np.array([[0.1, -0.2]])), np.exp([[0.48 + 0.02, 0.92 - 0.08]])
    )
    with pytest.raises(ParameterError, match="sigma"):
        cpfw.make_model("gbm", sigma=-1.0)
