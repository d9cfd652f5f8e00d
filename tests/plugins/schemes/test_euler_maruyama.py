"""Euler-Maruyama against the exact transition of the linear model: first-order weak convergence."""

from __future__ import annotations

import numpy as np

import cpfw


def _model():
    A = np.array([[-0.5, 1.0], [-1.0, -0.5]])
    B = np.array([[0.6, 0.0], [0.3, 0.4]])
    return A, B


def _em_moments(A, B, x0, h, t=1.0):
    """Exact mean and covariance of the EM chain X_{j+1} = (I + hA) X_j + sqrt(h) B Z_j."""
    G = np.eye(2) + h * A
    m, P = x0.copy(), np.zeros((2, 2))
    for _ in range(round(t / h)):
        m, P = G @ m, G @ P @ G.T + h * B @ B.T
    return m, P


def test_em_moments_converge_linearly_in_h():
    A, B = _model()
    m = cpfw.make_model("linear_gaussian", A=A, B=B, h=0.1)
    x0 = np.array([1.0, -0.5])
    F, Q = m.transition(0.0, 1.0)
    hs = np.array([0.1, 0.05, 0.025, 0.0125])
    err = []
    for h in hs:
        me, Pe = _em_moments(A, B, x0, h)
        err.append(np.linalg.norm(me - F @ x0) + np.linalg.norm(Pe - Q))
    slope = np.polyfit(np.log(hs), np.log(err), 1)[0]
    assert 0.9 < slope < 1.1


def test_generic_kernel_draws_the_em_chain_and_approaches_exact():
    """The kernel's sample moments equal the EM chain's (within MC error) and approach the exact ones."""
    A, B = _model()
    x0 = np.array([1.0, -0.5])
    n = 200_000
    exact_err = []
    for i, h in enumerate((0.2, 0.1, 0.05)):
        m = cpfw.make_model("linear_gaussian", A=A, B=B, h=h, scheme="euler_maruyama")
        k = cpfw.make_kernel("euler_maruyama", m)
        out = k.propagate(np.repeat(x0[None], n, 0), 0.0, 1.0, np.random.default_rng(i))
        me, Pe = _em_moments(A, B, x0, h)
        mean = out.mean(0)
        se = np.sqrt(np.diag(Pe) / n)
        assert np.all(np.abs(mean - me) < 4 * se)
        cov = np.cov(out.T)
        se_cov = np.sqrt((Pe**2 + np.outer(np.diag(Pe), np.diag(Pe))) / n)
        assert np.all(np.abs(cov - Pe) < 4 * se_cov)
        F, Q = m.transition(0.0, 1.0)
        exact_err.append(np.linalg.norm(Pe - Q) + np.linalg.norm(me - F @ x0))
    assert exact_err[0] > exact_err[1] > exact_err[2]


def test_extra_drift_is_added():
    A, B = _model()
    m = cpfw.make_model("linear_gaussian", A=A, B=B, h=0.01)
    k = cpfw.make_kernel("euler_maruyama", m)
    x = np.zeros((3, 2))
    out = k.propagate(
        x, 0, 0.5, np.random.default_rng(0), noise=False, extra_drift=lambda x, t: np.ones_like(x)
    )
    ref = np.zeros(2)
    for _ in range(50):
        ref = ref + 0.01 * (A @ ref + 1.0)
    np.testing.assert_allclose(out, np.repeat(ref[None], 3, 0), rtol=1e-12)


def test_general_and_state_dependent_diffusion_shapes():
    A, B = _model()
    m = cpfw.make_model("linear_gaussian", A=A, B=B, h=0.01, scheme="euler_maruyama")
    k = cpfw.make_kernel("euler_maruyama", m)
    out = k.propagate(np.zeros((4, 2)), 0, 0.1, np.random.default_rng(0))
    assert out.shape == (4, 2) and out.flags.c_contiguous
