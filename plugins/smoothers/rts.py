"""The Rauch-Tung-Striebel smoother of the Gaussian filters ``kalman``, ``ekf``, ``ukf`` (docs/method.md#smoothers).

From the filter's per-step moments (x_n^-, P_n^-: prediction; x_n, P_n: update; Phi_n: the
sensitivity of the window ending at t_n), backwards from m^s_M = x_M, P^s_M = P_M:

    G_n   = P_n Phi_{n+1}^T (P_{n+1}^-)^{-1}
    m^s_n = x_n + G_n (m^s_{n+1} - x_{n+1}^-)
    P^s_n = P_n + G_n (P^s_{n+1} - P_{n+1}^-) G_n^T

Draws are joint paths by backward simulation: X_M ~ N(x_M, P_M), then
X_n | X_{n+1} ~ N(x_n + G_n (X_{n+1} - x_{n+1}^-), P_n - G_n P_{n+1}^- G_n^T). For ``kalman`` on a
linear-Gaussian model all of it is exact (the smoothing distribution); for ``ekf`` and ``ukf`` it
is the Gaussian approximation of the continuous-discrete smoother at the observation times
(Särkkä & Solin 2019, §10), with the cross-covariance P_n Phi_{n+1}^T of the linearised flow.

Example::

    sm = cpfw.make_smoother("rts", cpfw.make_filter("kalman", model), n_draws=200, rng=0)
    ds = sm.smooth(data["y"])   # mean, var (time, state); draws (draw, time, state)
"""

from __future__ import annotations

import numpy as np

from cpfw import hookimpl
from cpfw.errors import ParameterError
from cpfw.protocols import PluginSpec
from cpfw.smoothing import SmootherBase

__all__ = ["RTSSmoother", "psd_sqrt"]


def psd_sqrt(S: np.ndarray) -> np.ndarray:
    """A square root L (d, d) of a symmetric positive semi-definite S, L L^T = S (eigenvalues
    below 0 from rounding are set to 0)."""
    w, V = np.linalg.eigh(0.5 * (S + S.T))
    return V * np.sqrt(np.clip(w, 0.0, None))


def _solve_right(C: np.ndarray, P: np.ndarray) -> np.ndarray:
    """C P^{-1} for a symmetric P (least squares when P is singular)."""
    try:
        return np.linalg.solve(P, C.T).T
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(P, C.T, rcond=None)[0].T


class RTSSmoother(SmootherBase):
    """The RTS smoother; see the module docstring. Parameters: ``filter`` (a fresh ``kalman``,
    ``ekf`` or ``ukf``), ``n_draws``, ``rng``."""

    name = "rts"

    def _check(self, filter) -> None:
        if not callable(getattr(filter, "gaussian_history", None)):
            raise ParameterError(
                "filter",
                f"rts smooths a Gaussian filter (kalman, ekf, ukf); "
                f"{getattr(filter, 'name', filter)!r} is not one (for a particle filter use "
                "ffbs or fixed_lag)",
            )

    def _backward(self, out):
        h = self.filter.gaussian_history()
        xp, Pp, Phi, xf, Pf = h["x_prior"], h["P_prior"], h["Phi"], h["x_post"], h["P_post"]
        M, d = xf.shape
        ms, Ps = xf.copy(), Pf.copy()
        gains = np.zeros((M, d, d))
        roots = np.zeros((M, d, d))
        roots[M - 1] = psd_sqrt(Pf[M - 1])
        for n in range(M - 2, -1, -1):
            G = _solve_right(Pf[n] @ Phi[n + 1].T, Pp[n + 1])
            ms[n] = xf[n] + G @ (ms[n + 1] - xp[n + 1])
            P = Pf[n] + G @ (Ps[n + 1] - Pp[n + 1]) @ G.T
            Ps[n] = 0.5 * (P + P.T)
            gains[n] = G
            roots[n] = psd_sqrt(Pf[n] - G @ Pp[n + 1] @ G.T)
        K = self.n_draws
        draws = np.empty((K, M, d))
        z = self.rng.standard_normal((K, M, d))
        draws[:, M - 1] = xf[M - 1] + z[:, M - 1] @ roots[M - 1].T
        for n in range(M - 2, -1, -1):
            mean = xf[n] + (draws[:, n + 1] - xp[n + 1]) @ gains[n].T
            draws[:, n] = mean + z[:, n] @ roots[n].T
        var = np.diagonal(Ps, axis1=1, axis2=2).copy()
        self.cov = Ps  # (M, d_x, d_x): the smoothed covariances
        return ms, var, draws, {}


@hookimpl
def cpfw_smoothers():
    return [
        PluginSpec(
            "rts",
            RTSSmoother,
            "Rauch-Tung-Striebel smoother of kalman, ekf, ukf, with joint draws (n_draws)",
        )
    ]
