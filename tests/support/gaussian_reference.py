"""An exact reference for linear-Gaussian models that shares no code with any filter: the joint
Gaussian of (X(t_1), ..., X(t_M), observed y's) written down in one covariance matrix and
conditioned directly (no recursion).

Transitions come from scipy's ``expm`` and the stationary Lyapunov equation,
Q = P_inf - F P_inf F^T with A P_inf + P_inf A^T + B B^T = 0 (A stable), not from Van Loan's
block exponential. Filter, fixed-lag and smoother moments are Gaussian conditionals of the joint;
the log-likelihood is the log density of the observed vector.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov


class JointGaussian:
    """The joint law of the states at t_1..t_M and the observed components of ``ys`` (M, d_y).

    ``model`` is a ``linear_gaussian`` or ``ornstein_uhlenbeck`` model (A, B, H, R, m0, P0,
    times; an OU model's mean ``mu``). ``transition(dt) -> (F, Q)`` replaces the exact one (e.g.
    one Euler step, F = I + dt A, Q = dt B B^T; then mu must be 0).
    """

    def __init__(self, model, ys: np.ndarray, transition=None):
        A, B, H, R = model.A, model.B, model.H, model.R
        d, M = model.d_x, model.times.size - 1
        mu = getattr(model, "mu", np.zeros(d))
        P_inf = solve_continuous_lyapunov(A, -B @ B.T)
        # means and covariances of X(t_0..t_M), recursively on the exact transitions
        Fs, mean, cov = [], [np.asarray(model.m0, float)], [np.asarray(model.P0, float)]
        for n in range(M):
            dt = model.times[n + 1] - model.times[n]
            if transition is None:
                F = expm(A * dt)
                Q = P_inf - F @ P_inf @ F.T
            else:
                F, Q = transition(dt)
            Fs.append(F)
            mean.append(mu + F @ (mean[-1] - mu))
            cov.append(F @ cov[-1] @ F.T + Q)
        # Cov(X_i, X_j) = Phi(j, i) Cov(X_i) for i <= j, Phi(j, i) = F_j ... F_{i+1}
        big = np.zeros((M * d, M * d))
        for i in range(1, M + 1):
            Phi = np.eye(d)
            for j in range(i, M + 1):
                if j > i:
                    Phi = Fs[j - 1] @ Phi
                blk = Phi @ cov[i]
                big[(j - 1) * d : j * d, (i - 1) * d : i * d] = blk
                big[(i - 1) * d : i * d, (j - 1) * d : j * d] = blk.T
        self.d, self.M = d, M
        self.mx = np.concatenate(mean[1:])
        self.Sxx = big
        ys = np.asarray(ys, dtype=float)
        rows, self.obs_time, y = [], [], []
        for n in range(M):
            for k in np.flatnonzero(~np.isnan(ys[n])):
                row = np.zeros(M * d)
                row[n * d : (n + 1) * d] = H[k]
                rows.append(row)
                self.obs_time.append(n)
                y.append(ys[n, k])
        self.G = np.array(rows)  # y = G X + v
        self.y = np.array(y)
        self.obs_time = np.array(self.obs_time)
        keys = [(n, k) for n in range(M) for k in np.flatnonzero(~np.isnan(ys[n]))]
        self.Rv = np.array([[R[k1, k2] if n1 == n2 else 0.0 for n2, k2 in keys] for n1, k1 in keys])

    def _condition(self, upto: int) -> tuple[np.ndarray, np.ndarray]:
        """Mean (M d,) and covariance (M d, M d) of the states given the y's at t_1..t_upto."""
        sel = self.obs_time < upto
        if not sel.any():
            return self.mx, self.Sxx
        G, y, Rv = self.G[sel], self.y[sel], self.Rv[np.ix_(sel, sel)]
        Syy = G @ self.Sxx @ G.T + Rv
        Sxy = self.Sxx @ G.T
        K = np.linalg.solve(Syy, Sxy.T).T
        return self.mx + K @ (y - G @ self.mx), self.Sxx - K @ Sxy.T

    def _block(self, mean, cov, n):
        s = slice(n * self.d, (n + 1) * self.d)
        return mean[s], cov[s, s]

    def filter(self) -> tuple[np.ndarray, np.ndarray]:
        """Filter means (M, d) and covariances (M, d, d): X(t_n) given y_1..y_n."""
        out = [self._block(*self._condition(n + 1), n) for n in range(self.M)]
        return np.array([o[0] for o in out]), np.array([o[1] for o in out])

    def fixed_lag(self, lag: int) -> tuple[np.ndarray, np.ndarray]:
        """Means (M, d) and covariances (M, d, d) of X(t_n) given y_1..y_{min(n + lag, M)}."""
        out = [self._block(*self._condition(min(n + 1 + lag, self.M)), n) for n in range(self.M)]
        return np.array([o[0] for o in out]), np.array([o[1] for o in out])

    def smoother(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Smoothed means (M, d), covariances (M, d, d) and the full joint covariance (M d, M d)."""
        mean, cov = self._condition(self.M)
        blocks = [self._block(mean, cov, n) for n in range(self.M)]
        return np.array([b[0] for b in blocks]), np.array([b[1] for b in blocks]), cov

    def log_likelihood(self) -> float:
        """log p(observed y's), the density of the observed vector."""
        S = self.G @ self.Sxx @ self.G.T + self.Rv
        v = self.y - self.G @ self.mx
        L = np.linalg.cholesky(S)
        u = np.linalg.solve(L, v)
        return float(-0.5 * u @ u - np.log(np.diag(L)).sum() - 0.5 * v.size * np.log(2 * np.pi))
