import numpy as np
import pytest

import cpfw
from cpfw.errors import ParameterError


def test_exact_kernel_moments():
    m = cpfw.make_model("linear_gaussian")
    k = cpfw.make_kernel("exact_linear", m)
    x0 = np.array([1.0, 2.0])
    n = 100_000
    out = k.propagate(np.repeat(x0[None], n, 0), 0.0, 0.5, np.random.default_rng(0))
    F, Q = m.transition(0.0, 0.5)
    se = np.sqrt(np.diag(Q) / n)
    assert np.all(np.abs(out.mean(0) - F @ x0) < 4 * se)
    se_cov = np.sqrt((Q**2 + np.outer(np.diag(Q), np.diag(Q))) / n)
    assert np.all(np.abs(np.cov(out.T) - Q) < 4 * se_cov)


def test_exact_linear_refuses_nonlinear_model_and_extra_drift():
    with pytest.raises(ParameterError, match="model"):
        cpfw.make_kernel("exact_linear", cpfw.make_model("lorenz96", d_x=8, n_obs=2, rng=0))
    k = cpfw.make_kernel("exact_linear", cpfw.make_model("linear_gaussian"))
    with pytest.raises(ParameterError, match="extra_drift"):
        k.propagate(np.zeros((1, 2)), 0, 1, np.random.default_rng(0), extra_drift=lambda x, t: x)
