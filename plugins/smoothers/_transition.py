"""The transition density of a particle filter's kernel, for backward simulation (docs/method.md#smoothers).

FFBS needs f_n(x' | x), the density of the chain the particle filter actually ran, between
consecutive observation times. Two kernels have one in closed form, both Gaussian,
x' ~ N(mu(x), Q) with Q constant and positive definite:

- ``exact_linear`` (a linear model's exact transition): mu(x) = F x + c, Q from Van Loan;
- ``euler_maruyama`` when the window is one Euler step (h >= t_{n+1} - t_n) and the noise is
  additive: mu(x) = x + dt a(x, t_n), Q = dt s s^T.

Any other kernel (several Euler steps per window, RK4, Milstein, a constrained kernel K^_n) has
no transition density that can be evaluated: the density of J > 1 Euler steps is a
(J - 1) d_x-dimensional integral over the intermediate states. :func:`transition_density`
refuses those with a ParameterError naming ``filter`` and the ways out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular

from cpfw.errors import ParameterError

__all__ = ["GaussianTransition", "transition_density"]


@dataclass
class GaussianTransition:
    """x' ~ N(mean(x), Q), Q = L L^T positive definite (L lower triangular)."""

    mean: Callable[[np.ndarray], np.ndarray]
    L: np.ndarray

    def __post_init__(self):
        d = self.L.shape[0]
        self._Linv_T = solve_triangular(self.L, np.eye(d), lower=True).T
        #: log of the density's maximum, log N(0; 0, Q): the bound of the rejection sampler
        self.log_bound = float(-np.log(np.diag(self.L)).sum() - 0.5 * d * np.log(2 * np.pi))

    def _white(self, x: np.ndarray) -> np.ndarray:
        return x @ self._Linv_T

    def logpdf_matrix(self, x_next: np.ndarray, mu: np.ndarray) -> np.ndarray:
        """log f(x_next_k | x_j) for every pair: ``x_next`` (K, d), ``mu`` = mean(x) (N, d); (K, N)."""
        u, v = self._white(x_next), self._white(mu)
        d2 = (u * u).sum(1)[:, None] + (v * v).sum(1)[None, :] - 2.0 * u @ v.T
        return self.log_bound - 0.5 * np.clip(d2, 0.0, None)

    def logpdf_pairs(self, x_next: np.ndarray, mu: np.ndarray) -> np.ndarray:
        """log f(x_next_k | x_k) row by row: both (K, d); returns (K,)."""
        u = self._white(x_next - mu)
        return self.log_bound - 0.5 * (u * u).sum(1)


def _cholesky(Q: np.ndarray, what: str) -> np.ndarray:
    try:
        return np.linalg.cholesky(0.5 * (Q + Q.T))
    except np.linalg.LinAlgError:
        raise ParameterError(
            "filter",
            f"the {what} transition covariance is singular (noise of lower rank than the state): "
            "no transition density for FFBS; use the fixed_lag smoother",
        ) from None


def transition_density(filt, t0: float, t1: float) -> GaussianTransition:
    """The density of ``filt``'s kernel from t0 to t1 (see the module docstring), or a
    ParameterError naming ``filter`` when it has none."""
    if getattr(filt, "constraint", None) is not None:
        raise ParameterError(
            "filter",
            f"a constrained filter moves by K^_n ({filt.constraint.name!r}), whose transition "
            "density is not available: ffbs needs one; use the fixed_lag smoother",
        )
    model, kernel = filt.model, filt.kernel
    kname = getattr(kernel, "name", type(kernel).__name__)
    if kname == "exact_linear":
        F, Q = model.transition(t0, t1)
        offset = getattr(model, "transition_offset", None)
        c = np.zeros(model.d_x) if offset is None else np.asarray(offset(t0, t1), dtype=float)
        return GaussianTransition(lambda x: x @ F.T + c, _cholesky(Q, "exact"))
    if kname == "euler_maruyama":
        J = model.n_steps(t0, t1)
        if J != 1:
            raise ParameterError(
                "filter",
                f"the filter's Euler-Maruyama chain takes {J} steps of h = {model.h:g} in the window "
                f"[{t0:g}, {t1:g}]: the density of several Euler steps is an integral over the "
                "intermediate states, so ffbs cannot use it. Make every Euler step an observation "
                "time (h >= the windows, NaN rows where nothing is observed: the whole Euler path "
                "is then smoothed), or use the fixed_lag smoother",
            )
        if not model.additive:
            raise ParameterError(
                "filter",
                "ffbs's Euler density needs additive noise (a state-dependent covariance has no "
                "common bound for the rejection sampler); use the fixed_lag smoother",
            )
        from cpfw_plugins.filters._moment_odes import diffusion_cov

        dt = t1 - t0
        Q = dt * diffusion_cov(model, np.asarray(model.prior_mean, dtype=float)[None], t0)[0]

        def mean(x, dt=dt, t0=t0):
            return x + dt * np.asarray(model.drift(x, t0), dtype=float)

        return GaussianTransition(mean, _cholesky(Q, "Euler"))
    raise ParameterError(
        "filter",
        f"ffbs needs the transition density of the filter's kernel; {kname!r} has none "
        "(available: exact_linear, and euler_maruyama with one step per window); use the "
        "fixed_lag smoother",
    )
