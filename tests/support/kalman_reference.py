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
