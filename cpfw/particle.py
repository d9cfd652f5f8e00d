"""The particle-filter base class (DESIGN.md sections 1-3).

:class:`ParticleFilter` owns what every particle filter shares: particles (N, d_x) and normalised
log-weights (N,), the weighted estimates, ESS-triggered resampling, the log marginal likelihood
estimate, weight collapse as a recorded state, and the ``constraint=`` plumbing. The bootstrap PF
(plugin ``bootstrap``) is this class as it is; the constrained PF is the same class with a
constraint, which turns the kernel into K^_n and may replace the prior by pi^_0.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.special import logsumexp

from .errors import ParameterError
from .filtering import FilterBase
from .protocols import Constraint, Kernel, Model, Resampler, Window
from .registry import get_registry
from .rng import RngLike
from .validation import check_int, check_unit_interval

__all__ = ["ParticleFilter", "weighted_mean_var", "weighted_cov"]


def weighted_mean_var(x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean (d_x,) and per-component variance (d_x,) of particles x (N, d_x), weights w (N,)."""
    mean = w @ x
    var = w @ (x * x) - mean * mean
    return mean, np.maximum(var, 0.0)


def weighted_cov(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted covariance (d_x, d_x) of particles x (N, d_x) with normalised weights w (N,)."""
    d = x - w @ x
    return (d * w[:, None]).T @ d


def resolve_resampler(resampler: str | Resampler) -> Resampler:
    if isinstance(resampler, str):
        return get_registry().make("resamplers", resampler)
    if not callable(resampler):
        raise ParameterError(
            "resampler", f"expected a resampler name or callable, got {resampler!r}"
        )
    return resampler


def resolve_constraint(constraint: str | Constraint | None) -> Constraint | None:
    if constraint is None:
        return None
    if isinstance(constraint, str):
        return get_registry().make("constraints", constraint)
    if not callable(getattr(constraint, "constrain", None)):
        raise ParameterError(
            "constraint", f"expected None, a constraint name or a Constraint, got {constraint!r}"
        )
    return constraint


class ParticleFilter(FilterBase):
    """A particle filter with ESS-triggered resampling; as it is, the bootstrap PF.

    Parameters
    ----------
    model : Model
    N : int
        Number of particles (>= 1).
    rng : int, SeedSequence or Generator
        The source of every random draw of this filter.
    kernel : None, str or Kernel
        None: the model's default scheme.
    constraint : None, str or Constraint
        Restrict the dynamics to sets C_n (the constrained PF); a name is built with defaults.
    resampler : str or callable
        A resampler plugin name ("multinomial", "systematic", "stratified", "residual") or a
        callable ``(weights, rng) -> ancestors``.
    ess_threshold : float in (0, 1]
        Resample when ESS / N < ess_threshold (1.0 resamples every step).
    """

    name = "bootstrap"

    def __init__(
        self,
        model: Model,
        *,
        N: int = 100,
        rng: RngLike = 0,
        kernel: str | Kernel | None = None,
        constraint: str | Constraint | None = None,
        resampler: str | Resampler = "multinomial",
        ess_threshold: float = 0.7,
    ):
        self.N = check_int("N", N, minimum=1)
        self.ess_threshold = check_unit_interval("ess_threshold", ess_threshold)
        self.resampler_name = resampler if isinstance(resampler, str) else repr(resampler)
        self.resampler = resolve_resampler(resampler)
        self.constraint = resolve_constraint(constraint)
        super().__init__(model, rng=rng, kernel=kernel)
        self.ckernel = (
            None if self.constraint is None else self.constraint.constrain(self.kernel, model)
        )
        prior = None
        if self.constraint is not None:
            prior = self.constraint.sample_prior(model, self.N, self.rng)
        if prior is None:
            prior = model.sample_prior(self.N, self.rng)
        self.particles = np.ascontiguousarray(prior, dtype=np.float64)
        self.log_weights = np.full(self.N, -np.log(self.N))
        self.ess = float(self.N)
        self.resampled = False
        self.failed = False
        self.n_failed = 0
        self.diagnostics: dict[str, float] = {}
        self._proposal_logw: np.ndarray | None = None
        self._set_estimate(prior=True, post=True)

    # -- estimates -------------------------------------------------------------------------------
    @property
    def weights(self) -> np.ndarray:
        """Normalised weights (N,)."""
        return np.exp(self.log_weights)

    def _set_estimate(self, prior: bool = False, post: bool = False) -> None:
        w = self.weights
        mean, var = weighted_mean_var(self.particles, w)
        self.x, self.var = mean, var
        self._P_src = (self.particles, w)
        if prior:
            self.x_prior, self._P_prior_src = mean, self._P_src
        if post:
            self.x_post, self._P_post_src = mean, self._P_src

    @property
    def P(self) -> np.ndarray:
        """Weighted covariance (d_x, d_x) of the current particles (computed on demand)."""
        return weighted_cov(*self._P_src)

    @property
    def P_prior(self) -> np.ndarray:
        return weighted_cov(*self._P_prior_src)

    @property
    def P_post(self) -> np.ndarray:
        return weighted_cov(*self._P_post_src)

    # -- the steps -----------------------------------------------------------------------------
    def _propagate(self, z_next: np.ndarray | None) -> None:
        """Move the particles to t_{n+1} through K (or K^ with a constraint)."""
        t0, t1 = self._next_window()
        self._proposal_logw = None
        self.diagnostics = {}
        if self.ckernel is not None:
            window = Window(self.n + 1, t0, t1, self._z_prev, z_next)
            out = self.ckernel.propagate_window(self.particles, window, self.rng)
            self.particles = out.x
            self._proposal_logw = out.log_weight
            self.diagnostics = dict(out.diagnostics)
        else:
            self.particles = self.kernel.propagate(self.particles, t0, t1, self.rng)

    def predict(self, z_next: np.ndarray | None = None) -> None:
        """Propagate to t_{n+1}; a constrained kernel reads ``z_next`` (y_{n+1})."""
        z_next = self._check_z(z_next, "z_next")
        self._propagate(z_next)
        self.n += 1
        self._set_estimate(prior=True)

    def _log_increment(self, z: np.ndarray) -> np.ndarray:
        """log g_n(x^i) plus any proposal or truncation term; (N,)."""
        inc = self.model.loglik(z, self.particles)
        if self._proposal_logw is not None:
            inc = inc + self._proposal_logw
        if self.constraint is not None:
            mask = self.constraint.log_weight_mask(z, self.particles, self.model)
            if mask is not None:
                inc = inc + mask
        return inc

    def update(self, z: np.ndarray | None) -> None:
        """Weight by g_n(z | x), estimate (weighted mean before resampling), resample when due."""
        z = self._check_z(z)
        self.resampled = False
        self.failed = False
        if z is None:
            self.log_likelihood = 0.0
        else:
            self._reweight(self._log_increment(z))
        self._z_prev = z
        self.ess = float(1.0 / np.sum(self.weights**2))
        last_x, last_var = self.x_post, self.var
        self._set_estimate(post=True)
        if not np.all(np.isfinite(self.x)):  # keep the last finite estimate
            self.x = self.x_post = last_x
            self.var = last_var
        if self.ess < self.ess_threshold * self.N:
            self._resample()

    def _reweight(self, inc: np.ndarray) -> None:
        """Add the log-weight increment ``inc`` (N,); record collapse instead of crashing."""
        logw = self.log_weights + inc
        ok = np.isfinite(logw)
        if not ok.any():
            self.failed = True
            self.n_failed += 1
            self.log_likelihood = float("nan")
            self.log_weights = np.full(self.N, -np.log(self.N))
            return
        logw = np.where(ok, logw, -np.inf)
        total = logsumexp(logw)
        self.log_likelihood = float(total)  # log_weights were normalised: sum_i w_i g(x_i)
        self.log_likelihood_total += self.log_likelihood
        self.log_weights = logw - total

    def _resample(self) -> None:
        idx = self.resampler(self.weights, self.rng)
        self.particles = np.ascontiguousarray(self.particles[idx])
        self.log_weights = np.full(self.N, -np.log(self.N))
        self.resampled = True

    # -- output ------------------------------------------------------------------------------
    def _record(self) -> dict[str, Any]:
        rec: dict[str, Any] = {
            "mean": self.x_post.copy(),
            "var": self.var.copy(),
            "ess": self.ess,
            "resampled": int(self.resampled),
            "failed": int(self.failed),
        }
        rec.update(self.diagnostics)
        return rec

    def _kept(self) -> dict[str, np.ndarray]:
        particles, w = self._P_post_src
        return {"particles": particles, "log_weights": np.log(w)}

    def config(self) -> dict[str, Any]:
        return {
            "filter": self.name,
            "N": self.N,
            "ess_threshold": self.ess_threshold,
            "resampler": self.resampler_name,
            "kernel": getattr(self.kernel, "name", type(self.kernel).__name__),
            "constraint": None if self.constraint is None else self.constraint.name,
            "constraint_params": getattr(self.constraint, "params", None),
        }
