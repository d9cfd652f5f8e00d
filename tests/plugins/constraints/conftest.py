"""Shared fixtures of the constraint tests: a 1-D linear-Gaussian model and its exact filter.

The barrier needs an Euler-Maruyama kernel, so the reference is the Kalman filter of the
*EM-discretised* model (step h): X_{j+1} = (I + h A) X_j + sqrt(h) B Z_j, which is linear-Gaussian
with F_h = (I + h A)^J and Q_h = sum_j (I + h A)^j h B B^T (I + h A)^{jT}. Against it a particle
filter's error is Monte Carlo error only.
"""

from __future__ import annotations

import numpy as np
import pytest

import cpfw


def em_transition(model, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    """(F_h, Q_h) of J Euler-Maruyama steps of dX = A X dt + B dW over [t0, t1]."""
    J = model.n_steps(t0, t1)
    h = (t1 - t0) / J
    G = np.eye(model.d_x) + h * model.A
    BBt = model.B @ model.B.T
    F, Q = np.eye(model.d_x), np.zeros((model.d_x, model.d_x))
    for _ in range(J):
        F = G @ F
        Q = G @ Q @ G.T + h * BBt
    return F, Q


def kalman(model, ys: np.ndarray, exact: bool = False) -> dict[str, np.ndarray | float]:
    """Kalman filter of the EM-discretised model (``exact``: of the SDE's exact transition).

    Returns means (M, d_x), variances (M, d_x) and the log marginal likelihood.
    """
    m, P = model.m0.copy(), model.P0.copy()
    H, R = model.H, model.R
    means, varis, ll = [], [], 0.0
    for n in range(1, model.times.size):
        step = model.transition if exact else lambda a, b: em_transition(model, a, b)
        F, Q = step(model.times[n - 1], model.times[n])
        m, P = F @ m, F @ P @ F.T + Q
        y = ys[n - 1]
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        r = y - H @ m
        ll += -0.5 * (r @ np.linalg.solve(S, r) + np.linalg.slogdet(2 * np.pi * S)[1])
        m, P = m + K @ r, P - K @ S @ K.T
        means.append(m.copy())
        varis.append(np.diag(P).copy())
    return {"mean": np.array(means), "var": np.array(varis), "loglik": float(ll)}


@pytest.fixture(scope="session")
def lg1d():
    """1-D OU model dX = -X dt + dW, y = X + N(0, 0.5), observed every 0.1, h = 0.01, M = 60."""
    model = cpfw.make_model(
        "linear_gaussian",
        A=[[-1.0]],
        B=[[1.0]],
        H=[[1.0]],
        R=[[0.5]],
        m0=[0.0],
        P0=[[1.0]],
        dt_obs=0.1,
        n_obs=60,
        h=0.01,
        scheme="euler_maruyama",
        rng=0,
    )
    data = cpfw.simulate(model, rng=11)
    ys = data["y"].values[1:]
    return model, data, ys, kalman(model, ys)


@pytest.fixture(scope="session")
def lg1d_exact(lg1d):
    """The Kalman filter of the same data with the exact transition (for exact_linear kernels)."""
    model, data, ys, _ = lg1d
    return kalman(model, ys, exact=True)


@pytest.fixture(scope="session")
def kalman_filter():
    return kalman


@pytest.fixture(scope="session")
def em_step():
    return em_transition
