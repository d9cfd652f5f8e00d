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


def test_transitions_kept_per_process_are_the_computed_ones():
    """van_loan and the noise factor are kept per matrices for the process (issue 23): the kept
    arrays are the numbers computed afresh, read-only, and new matrices or a new dt get their
    own."""
    from cpfw_plugins.models.linear_gaussian import _van_loan, van_loan
    from cpfw_plugins.schemes.exact_linear import noise_factor

    A = np.array([[-0.3, 1.0], [-1.0, -0.2]])
    BBt = np.array([[0.25, 0.05], [0.05, 0.16]])
    F, Q = van_loan(A, BBt, 0.1)
    F0, Q0 = _van_loan(A, BBt, 0.1)
    np.testing.assert_array_equal(F, F0)
    np.testing.assert_array_equal(Q, Q0)
    assert van_loan(A, BBt, 0.1)[0] is F and not F.flags.writeable
    assert not np.array_equal(van_loan(A, BBt, 0.2)[0], F)
    assert not np.array_equal(van_loan(A + 0.01, BBt, 0.1)[0], F)
    w, V = np.linalg.eigh(Q)
    L = noise_factor(Q)
    np.testing.assert_array_equal(L, V * np.sqrt(np.clip(w, 0.0, None)))
    np.testing.assert_allclose(L @ L.T, Q, rtol=1e-12, atol=1e-15)
    assert noise_factor(Q.copy()) is L and not L.flags.writeable


@pytest.mark.parametrize(
    "name, params",
    [("linear_gaussian", {"n_obs": 7}), ("ornstein_uhlenbeck", {"d_x": 3, "mu": 1.5, "n_obs": 6})],
)
def test_trusted_propagate_and_simulate_give_the_checked_numbers(name, params, monkeypatch):
    """exact_linear's trusted_propagate (propagate without its input checks, issue 23 round 7)
    gives propagate's bits for particle sets and a one-particle path, with an affine offset
    too; simulate_arrays, which uses it, gives the truth and observations it gave through
    propagate, bit for bit."""
    from cpfw.simulate import simulate_arrays

    m = cpfw.make_model(name, rng=0, **params)
    k = cpfw.make_kernel("exact_linear", m)
    for n in (1, 50):
        x = np.random.default_rng(n).normal(size=(n, m.d_x))
        a = k.propagate(x, 0.1, 0.35, np.random.default_rng(4))
        b = k.trusted_propagate(x, 0.1, 0.35, np.random.default_rng(4))
        assert a.dtype == b.dtype and a.flags.c_contiguous and a.tobytes() == b.tobytes()
    fast = simulate_arrays(m, np.random.default_rng(9))
    monkeypatch.delattr(type(k), "trusted_propagate")  # simulate's kernel is of this class
    assert not hasattr(cpfw.make_kernel("exact_linear", m), "trusted_propagate")
    slow = simulate_arrays(m, np.random.default_rng(9))
    assert all(f.tobytes() == s.tobytes() for f, s in zip(fast, slow, strict=True))
    assert np.isfinite(fast[1][1:]).all()
