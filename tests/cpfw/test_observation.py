import numpy as np
import pytest
from scipy.stats import multivariate_normal

from cpfw.errors import ParameterError
from cpfw.observation import LinearGaussianObservation


def test_loglik_is_the_normalised_gaussian_density():
    rng = np.random.default_rng(0)
    H = rng.standard_normal((3, 4))
    L = rng.standard_normal((3, 3))
    R = L @ L.T + 0.5 * np.eye(3)
    obs = LinearGaussianObservation(H, R)
    x = rng.standard_normal((5, 4))
    y = rng.standard_normal(3)
    want = [multivariate_normal(H @ xi, R).logpdf(y) for xi in x]
    np.testing.assert_allclose(obs.loglik(y, x), want, rtol=1e-12)


def test_missing_components_equal_deleting_rows():
    rng = np.random.default_rng(1)
    H = rng.standard_normal((4, 3))
    R = np.diag([0.5, 1.0, 2.0, 0.3]) + 0.1
    obs = LinearGaussianObservation(H, R)
    x = rng.standard_normal((6, 3))
    y = rng.standard_normal(4)
    y[[1, 3]] = np.nan
    keep = [0, 2]
    ref = LinearGaussianObservation(H[keep], R[np.ix_(keep, keep)])
    np.testing.assert_allclose(obs.loglik(y, x), ref.loglik(y[keep], x), rtol=1e-12)
    np.testing.assert_array_equal(obs.loglik(np.full(4, np.nan), x), np.zeros(6))


def test_bad_R_and_H():
    with pytest.raises(ParameterError, match="R"):
        LinearGaussianObservation(np.eye(2), -np.eye(2))
    with pytest.raises(ParameterError, match="R"):
        LinearGaussianObservation(np.eye(2), np.eye(3))
    with pytest.raises(ParameterError, match="H"):
        LinearGaussianObservation(np.eye(2), np.eye(2), d_x=3)
