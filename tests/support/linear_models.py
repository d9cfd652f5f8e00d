"""The linear-Gaussian test model of the particle-filter tests (d_x = 4, d_y = 2).

Two damped rotations, observed through a correlated R; H Q H^T stays well below R over a window of
DT, so the APF's second-stage weights have finite variance.
"""

from __future__ import annotations

import numpy as np
from kalman_reference import kalman_reference

import cpfw

A = np.array([[-0.3, 1.0, 0, 0], [-1.0, -0.3, 0, 0], [0, 0, -0.5, 0.5], [0, 0, -0.5, -0.5]])
B = 0.3 * np.eye(4)
H = np.array([[1.0, 0.0, 0.5, 0.0], [0.0, 0.0, 1.0, 0.3]])
R = np.array([[0.2, 0.05], [0.05, 0.3]])
DT = 0.2
#: Bonferroni over 2 x 4 x 50 points at family-wise 0.1 %: Phi^-1(1 - 0.001 / 800) ~ 4.5
C = 4.5


def lg_model(n_obs: int = 50, H: np.ndarray = H, R: np.ndarray = R):
    """The model with observations every DT, exact transition (the ``exact_linear`` kernel)."""
    return cpfw.make_model(
        "linear_gaussian", A=A, B=B, H=H, R=R, m0=np.zeros(4), P0=np.eye(4), dt_obs=DT, n_obs=n_obs
    )


def kalman(model, ys):
    """The Kalman reference: means (M, d_x), variances (M, d_x), log-likelihoods (M,)."""
    k = kalman_reference(model, ys)
    return k.mean, k.var, k.loglik


def lg_case():
    """(model, ys (M, d_y), kalman(model, ys)) for the default model and data seed 1."""
    model = lg_model()
    ys = cpfw.simulate(model, rng=1)["y"].values[1:]
    return model, ys, kalman(model, ys)


def run_filter(name, model, ys, N, seed, **kw):
    """Means (M, d_x), variances (M, d_x), ESS (M, 1) and the Dataset of one batch_filter run."""
    out = cpfw.make_filter(name, model, N=N, rng=seed, **kw).batch_filter(ys)
    return out["mean"].values, out["var"].values, out["ess"].values[:, None], out
