"""The moment ODEs of the continuous-discrete EKF and UKF, integrated by RK4 (docs/method.md#gaussian-filters).

Between observation times a Gaussian filter carries a mean m (d_x,), a covariance P (d_x, d_x)
and the sensitivity Phi (d_x, d_x) of the mean flow to the window's initial mean, which the RTS
smoother needs (the cross-covariance of X(t_{n-1}) and X(t) is P_{n-1} Phi^T):

    EKF:  dm/dt = a(m, t),        dP/dt = A P + P A^T + s(m) s(m)^T,     A = da/dx (m, t)
    UKF:  dm/dt = sum_i Wm_i a(X_i, t),
          dP/dt = C^T + C + sum_i Wm_i s(X_i) s(X_i)^T,  C = sum_i Wc_i (X_i - m) a(X_i, t)^T,
          A = C^T P^{-1}  (the statistical linearisation of a)
    both: dPhi/dt = A Phi,  Phi(t_{n-1}) = I

with X_i the sigma points of N(m, P). The window [t0, t1] is cut into ceil((t1 - t0) / h) equal
RK4 steps. On a linear model (a(x) = A x, s = B) both are the exact Kalman moment equations
dm/dt = A m, dP/dt = A P + P A^T + B B^T, dPhi/dt = A Phi, so they equal the Kalman filter up to
RK4's error O(h^4).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from cpfw.model import n_steps
from cpfw.obs_models import finite_difference_jacobian
from cpfw.protocols import Model

__all__ = ["diffusion_cov", "drift_jacobian", "integrate_moments"]

#: (m, P, t) -> (dm/dt, dP/dt, A): the right-hand side of a moment ODE and the linearisation A.
MomentRHS = Callable[[np.ndarray, np.ndarray, float], tuple[np.ndarray, np.ndarray, np.ndarray]]


def diffusion_cov(model: Model, x: np.ndarray, t: float) -> np.ndarray:
    """s(x, t) s(x, t)^T for states ``x`` (N, d_x), by the model's noise type; returns (N, d_x, d_x)."""
    N, d = x.shape
    s = np.asarray(model.diffusion(x, t), dtype=float)
    if model.noise_type == "scalar" or s.ndim == 0:
        out = np.zeros((N, d, d))
        out[:, np.arange(d), np.arange(d)] = np.broadcast_to(s * s, (N, d)) if s.ndim else s * s
        return out
    if model.noise_type == "diagonal":
        s2 = np.broadcast_to(s * s, (N, d))
        out = np.zeros((N, d, d))
        out[:, np.arange(d), np.arange(d)] = s2
        return out
    if s.ndim == 2:  # (d_x, d_w), shared by every state
        return np.broadcast_to(s @ s.T, (N, d, d))
    return np.einsum("nij,nkj->nik", s, s)


def drift_jacobian(model: Model, x: np.ndarray, t: float) -> np.ndarray:
    """da/dx at states ``x`` (N, d_x): the model's ``drift_jacobian(x, t)`` when it has one, else
    central finite differences (:func:`cpfw.obs_models.finite_difference_jacobian`); (N, d_x, d_x)."""
    jac = getattr(model, "drift_jacobian", None)
    if callable(jac):
        return np.broadcast_to(np.asarray(jac(x, t), dtype=float), (x.shape[0],) + (model.d_x,) * 2)
    return finite_difference_jacobian(lambda y: model.drift(y, t), x, model.d_x)


def integrate_moments(
    rhs: MomentRHS, m: np.ndarray, P: np.ndarray, t0: float, t1: float, h: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(m, P, Phi) at t1 from (m, P) at t0 by RK4 on ``rhs`` in ceil((t1 - t0) / h) equal steps.

    ``rhs(m, P, t) -> (dm/dt, dP/dt, A)``; Phi solves dPhi/dt = A Phi, Phi(t0) = I. P is
    symmetrised after every step.
    """
    J = n_steps(t0, t1, h)
    dt = (t1 - t0) / J
    Phi = np.eye(m.size)

    def f(mm, PP, FF, t):
        dm, dP, A = rhs(mm, PP, t)
        return dm, dP, A @ FF

    for j in range(J):
        t = t0 + j * dt
        k1 = f(m, P, Phi, t)
        k2 = f(m + 0.5 * dt * k1[0], P + 0.5 * dt * k1[1], Phi + 0.5 * dt * k1[2], t + 0.5 * dt)
        k3 = f(m + 0.5 * dt * k2[0], P + 0.5 * dt * k2[1], Phi + 0.5 * dt * k2[2], t + 0.5 * dt)
        k4 = f(m + dt * k3[0], P + dt * k3[1], Phi + dt * k3[2], t + dt)
        m = m + dt / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        P = P + dt / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        P = 0.5 * (P + P.T)
        Phi = Phi + dt / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
    return m, P, Phi


def ekf_rhs(model: Model) -> MomentRHS:
    """The EKF's moment ODE: the drift, its Jacobian and the diffusion at the mean."""

    def rhs(m, P, t):
        x = m[None]
        A = drift_jacobian(model, x, t)[0]
        dm = np.asarray(model.drift(x, t), dtype=float)[0]
        AP = A @ P
        return dm, AP + AP.T + diffusion_cov(model, x, t)[0], A

    return rhs


def ukf_rhs(model: Model, points) -> MomentRHS:
    """The UKF's moment ODE (Särkkä 2007) with ``points``, a filterpy sigma-point object
    (``sigma_points(m, P)`` (2 d_x + 1, d_x), weights ``Wm``, ``Wc``)."""
    Wm, Wc = np.asarray(points.Wm), np.asarray(points.Wc)

    def rhs(m, P, t):
        X = np.asarray(points.sigma_points(m, P), dtype=float)
        fX = np.asarray(model.drift(X, t), dtype=float)
        dm = Wm @ fX
        C = ((X - m) * Wc[:, None]).T @ fX  # sum_i Wc_i (X_i - m) a(X_i)^T
        Q = np.einsum("i,ijk->jk", Wm, diffusion_cov(model, X, t))
        # A = C^T P^{-1}: statistical linearisation (P singular: least squares)
        try:
            A = np.linalg.solve(P, C).T
        except np.linalg.LinAlgError:
            A = np.linalg.lstsq(P, C, rcond=None)[0].T
        return dm, C + C.T + Q, A

    return rhs
