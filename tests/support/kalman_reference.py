"""The reference every filter test compares against: filterpy's KalmanFilter on a linear model.

Importable from any test: pyproject's pytest ``pythonpath`` puts tests/support on sys.path
(not tests/ itself, whose cpfw/ folder would shadow the package).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter


@dataclass
class KalmanResult:
    """Filter means (M, d_x), covariances (M, d_x, d_x), variances (M, d_x), log-likelihood
    increments (M,) (0 where nothing was observed)."""

    mean: np.ndarray
    cov: np.ndarray
    var: np.ndarray
    loglik: np.ndarray


def kalman_reference(model, ys: np.ndarray, transition: Callable | None = None) -> KalmanResult:
    """filterpy's KalmanFilter on ``ys`` (M, d_y) for a linear-Gaussian ``model``.

    ``transition(t0, t1) -> (F, Q)`` defaults to the model's exact one; a row's NaN components are
    assimilated with those rows of H and R removed (all NaN: no update).
    """
    transition = model.transition if transition is None else transition
    kf = KalmanFilter(dim_x=model.d_x, dim_z=model.d_y)
    kf.x, kf.P = model.m0.copy(), model.P0.copy()
    kf.H, kf.R = model.H.copy(), model.R.copy()
    means, covs, ll = [], [], []
    for n, y in enumerate(np.asarray(ys, dtype=float)):
        kf.F, kf.Q = transition(model.times[n], model.times[n + 1])
        kf.predict()
        o = ~np.isnan(y)
        if o.any():
            kf.dim_z = int(o.sum())
            kf.update(y[o], R=model.R[np.ix_(o, o)], H=model.H[o])
            ll.append(float(kf.log_likelihood))
        else:
            ll.append(0.0)
        means.append(kf.x.copy())
        covs.append(kf.P.copy())
    cov = np.array(covs)
    return KalmanResult(
        np.array(means), cov, np.diagonal(cov, axis1=1, axis2=2).copy(), np.array(ll)
    )


def replicate_standard_errors(
    run: Callable[[int], tuple[np.ndarray, np.ndarray]],
    mean: np.ndarray,
    cov: np.ndarray,
    n_small: int,
    n_target: int,
    reps: int = 100,
) -> tuple[np.ndarray, np.ndarray]:
    """Monte Carlo standard errors of a filter's means and covariances at ensemble size ``n_target``.

    ``run(seed)`` runs the filter with ``n_small`` members and returns its means (M, d) and
    covariances (M, d, d). The RMS error about the reference (``mean``, ``cov``) over ``reps``
    independent seeds, scaled by sqrt(n_small / n_target), is the standard error at n_target:
    ensemble errors are O(N^-1/2) (CLT), and any O(1/N) bias at n_small only makes the bound
    conservative. With 100 replicates the standard errors themselves are known to about 7 %.
    """
    ex = np.empty((reps,) + mean.shape)
    ec = np.empty((reps,) + cov.shape)
    for r in range(reps):
        xs, Ps = run(10_000 + r)
        ex[r], ec[r] = xs - mean, Ps - cov
    scale = np.sqrt(n_small / n_target)
    return scale * np.sqrt(np.mean(ex**2, axis=0)), scale * np.sqrt(np.mean(ec**2, axis=0))


def euler_chain_reference(model, ys: np.ndarray) -> KalmanResult:
    """The exact filter of the Euler-Maruyama chain of an affine SDE dX = (A X + b) dt + B dW.

    Each window [t_{n-1}, t_n] takes J = model.n_steps steps of size h = (t_n - t_{n-1}) / J,
    X_{k+1} = X_k + h (A X_k + b) + sqrt(h) B xi_k, composed into one Gaussian transition; A and b
    are read from ``model.drift`` (affine), so an OU drift Theta (mu - x) is covered. Textbook
    Kalman formulas (no filterpy), every row of ``ys`` (M, d_y) observed.
    """
    d = model.d_x
    t = float(model.times[0])
    b = model.drift(np.zeros((1, d)), t)[0]
    A = (model.drift(np.eye(d), t) - b).T  # column i: drift(e_i) - b
    BBt = model.B @ model.B.T
    H, R = model.H, model.R
    x, P = model.m0.astype(float).copy(), model.P0.astype(float).copy()
    means, covs, ll = [], [], []
    for n, y in enumerate(np.asarray(ys, dtype=float)):
        t0, t1 = float(model.times[n]), float(model.times[n + 1])
        J = model.n_steps(t0, t1)
        h = (t1 - t0) / J
        G = np.eye(d) + h * A
        for _ in range(J):
            x = G @ x + h * b
            P = G @ P @ G.T + h * BBt
        S = H @ P @ H.T + R
        r = y - H @ x
        K = np.linalg.solve(S, H @ P).T
        ll.append(-0.5 * (r @ np.linalg.solve(S, r) + np.linalg.slogdet(2 * np.pi * S)[1]))
        x, P = x + K @ r, P - K @ S @ K.T
        means.append(x.copy())
        covs.append(P.copy())
    cov = np.array(covs)
    return KalmanResult(
        np.array(means), cov, np.diagonal(cov, axis1=1, axis2=2).copy(), np.array(ll)
    )
