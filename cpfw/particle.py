"""The particle-filter base class (docs/method.md#continuous-discrete-model, docs/method.md#constrained-model).

:class:`ParticleFilter` owns what every particle filter shares: particles (N, d_x) and normalised
log-weights (N,), the weighted estimates, ESS-triggered resampling, the log marginal likelihood
estimate, weight collapse as a recorded state, and the ``constraint=`` plumbing. The bootstrap PF
(plugin ``bootstrap``) is this class as it is; the constrained PF is the same class with a
constraint, which turns the kernel into K^_n and may replace the prior by pi^_0. The auxiliary PF
(plugin ``auxiliary``) subclasses it and reuses its moves, weighting and bookkeeping.

One observation cycle of the bootstrap PF (docs/method.md#continuous-discrete-model), with w_{n-1} the normalised weights::

    predict:  x_n^i ~ K_n(x_{n-1}^i, .)           (or K^_n with a constraint; Window carries y_{n-1}, y_n)
    update:   log w_n^i = log w_{n-1}^i + log g_n(x_n^i) [+ proposal / truncation terms] - log Z_n
              log Z_n   = log sum_i w_{n-1}^i g_n(x_n^i)     (the log-likelihood increment)
              estimate  = sum_i w_n^i x_n^i                  (weighted mean before resampling)
              resample when ESS / N < ess_threshold, ESS = 1 / sum_i (w_n^i)^2; with ess_threshold = 1
              every step with an observation is resampled (the seed paper's Algorithm 1).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import ParameterError
from .filtering import FilterBase, resolve_constraint
from .protocols import Constraint, Kernel, Model, Resampler
from .registry import get_registry
from .rng import RngLike
from .validation import check_int, check_unit_interval

__all__ = [
    "ParticleFilter",
    "weighted_mean_var",
    "weighted_cov",
    "log_normalise",
    "resolve_resampler",
    "resolve_constraint",
]


def weighted_mean_var(x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean (d_x,) and per-component variance (d_x,) of particles x (N, d_x), weights w (N,)."""
    mean = w @ x
    d = x - mean
    d *= d
    return mean, w @ d


def weighted_cov(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted covariance (d_x, d_x) of particles x (N, d_x) with normalised weights w (N,)."""
    d = x - w @ x
    return (d * w[:, None]).T @ d


def log_normalise(logw: np.ndarray) -> tuple[np.ndarray, float]:
    """(logw - log sum exp(logw), log sum exp(logw)) for a (N,) array with a finite maximum.

    The maximum is subtracted before exponentiating (docs/method.md#continuous-discrete-model: weights in log space).
    """
    m = float(logw.max())
    total = m + float(np.log(np.exp(logw - m).sum()))
    return logw - total, total


def resolve_resampler(resampler: str | Resampler) -> Resampler:
    """A resampler plugin by name, or a callable ``(weights, rng) -> ancestors`` as given."""
    if isinstance(resampler, str):
        return get_registry().make("resamplers", resampler)
    if not callable(resampler):
        raise ParameterError(
            "resampler", f"expected a resampler name or callable, got {resampler!r}"
        )
    return resampler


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
        ``constraint.constrain(kernel, model)`` gives the ConstrainedKernel used for every move,
        ``constraint.sample_prior`` may replace pi_0 by pi^_0, and ``constraint.log_weight_mask``
        (likelihood truncation) and a Propagation's ``log_weight`` are added to log g_n.
    resampler : str or callable
        A resampler plugin name ("multinomial", "systematic", "stratified", "residual") or a
        callable ``(weights, rng) -> ancestors``.
    ess_threshold : float in (0, 1]
        Resample when ESS / N < ess_threshold; 1.0 resamples at every step that has an
        observation (0.7 is the authors' choice).

    Attributes
    ----------
    particles : ndarray (N, d_x)
    log_weights, weights : ndarray (N,)
        Normalised log-weights and weights.
    ess : float
        1 / sum w^2 after the last update, before resampling (0 at a weight collapse).
    x, var, P : the current weighted mean (d_x,), variance (d_x,) and covariance (d_x, d_x);
        ``x_prior``/``P_prior`` after predict, ``x_post``/``P_post`` after update.
    log_likelihood, log_likelihood_total : float
        This step's increment log Z_n of the log marginal likelihood estimate, and the running sum
        (-inf from a weight collapse on).
    resampled, failed : bool
        Whether the last update resampled, and whether its weights collapsed.
    n_failed : int
        Number of steps whose weights collapsed.
    diagnostics : dict[str, float]
        The constrained kernel's figures for the last window (recorded per step).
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
        super().__init__(model, rng=rng, kernel=kernel)
        self.particles = self._setup_constraint(constraint, self.N)
        self._uniform_logw = np.full(self.N, -np.log(self.N))
        self._set_log_weights(self._uniform_logw)
        self.ess = float(self.N)
        self.resampled = False
        self.failed = False
        self.n_failed = 0
        self.diagnostics: dict[str, float] = {}
        self._proposal_logw: np.ndarray | None = None
        self._kept_src = (self.particles, self.log_weights)
        self._set_estimate(prior=True, post=True)

    # -- weights and estimates -------------------------------------------------------------------
    def _set_log_weights(self, logw: np.ndarray) -> None:
        """Store normalised log-weights and their exponentials (computed once per change)."""
        self.log_weights = logw
        self._w = np.exp(logw)

    @property
    def weights(self) -> np.ndarray:
        """Normalised weights (N,)."""
        return self._w

    def _set_estimate(
        self, prior: bool = False, post: bool = False, w: np.ndarray | None = None
    ) -> None:
        """x = sum_i w_i x_i of the current particles (``w``: other normalised weights).

        The variance and covariance are computed on first use from the stored (particles, w).
        """
        w = self._w if w is None else w
        x = self.particles
        mean = w @ x
        if not np.all(np.isfinite(mean)):  # 0 * NaN: leave out the particles of weight 0
            keep = w > 0
            x, w = x[keep], w[keep]
            mean = w @ x
        self.x = mean
        self._src = (x, w, mean)
        self._var: np.ndarray | None = None
        if prior:
            self.x_prior, self._prior_src = self.x, self._src
        if post:
            self.x_post, self._post_src = self.x, self._src

    @property
    def var(self) -> np.ndarray:
        """Weighted per-component variance (d_x,) of the current particles."""
        if self._var is None:
            x, w, mean = self._src
            d = x - mean
            d *= d
            self._var = w @ d
        return self._var

    @var.setter
    def var(self, value: np.ndarray) -> None:
        self._var = np.asarray(value, dtype=float)

    @property
    def P(self) -> np.ndarray:
        """Weighted covariance (d_x, d_x) of the current particles (computed on demand)."""
        return weighted_cov(*self._src[:2])

    @property
    def P_prior(self) -> np.ndarray:
        """Weighted covariance (d_x, d_x) after the last predict."""
        return weighted_cov(*self._prior_src[:2])

    @property
    def P_post(self) -> np.ndarray:
        """Weighted covariance (d_x, d_x) after the last update (before resampling)."""
        return weighted_cov(*self._post_src[:2])

    # -- moves -----------------------------------------------------------------------------------
    def _move(self, x: np.ndarray, z_next: np.ndarray | None) -> None:
        """Move ``x`` (N, d_x) from t_n to t_{n+1} through K (or K^ with a constraint).

        Sets ``particles``, ``_proposal_logw`` (a Propagation's log-weight, or None) and
        ``diagnostics``.
        """
        out = self._window_move(x, z_next)
        self.particles = out.x
        self._proposal_logw = out.log_weight
        self.diagnostics = dict(out.diagnostics)

    def _propagate(self, z_next: np.ndarray | None) -> None:
        """Move the current particles to t_{n+1}."""
        self._move(self.particles, z_next)

    def predict(self, z_next: np.ndarray | None = None) -> None:
        """Propagate to t_{n+1}; a constrained kernel reads ``z_next`` (y_{n+1}, None: none)."""
        z_next = self._check_z(z_next, "z_next")
        self._next_window()
        self._propagate(z_next)
        self.n += 1
        self._set_estimate(prior=True)

    # -- weighting -------------------------------------------------------------------------------
    def _log_increment(self, z: np.ndarray | None) -> np.ndarray | None:
        """log g_n(x^i) plus any proposal or truncation term, (N,); None when there is nothing."""
        inc = None if z is None else self.model.loglik(z, self.particles)
        if self._proposal_logw is not None:
            p = np.asarray(self._proposal_logw, dtype=float)
            inc = p if inc is None else inc + p
        if z is not None and self.constraint is not None:
            mask = self.constraint.log_weight_mask(z, self.particles, self.model)
            if mask is not None:
                inc = inc + mask
        return inc

    def _reweight(self, inc: np.ndarray) -> float:
        """Add ``inc`` (N,) to the log-weights and normalise; returns log sum_i w_i exp(inc_i).

        A collapse (every new log-weight -inf or NaN) is recorded instead of raised: ``failed``
        is set, ``n_failed`` counted, the weights reset to uniform, and -inf returned (the
        likelihood estimate of this step is 0).
        """
        logw = self.log_weights + inc
        ok = np.isfinite(logw)
        if not ok.any():
            self.failed = True
            self.n_failed += 1
            self._set_log_weights(self._uniform_logw)
            return float("-inf")
        if not ok.all():
            logw = np.where(ok, logw, -np.inf)
        logw, total = log_normalise(logw)
        self._set_log_weights(logw)
        return total

    def _resample_due(self, z: np.ndarray | None) -> bool:
        if self.failed:
            return False  # uniform weights: resampling would only lose diversity
        if self.ess_threshold >= 1.0:
            return z is not None or self._proposal_logw is not None
        return self.ess < self.ess_threshold * self.N

    def update(self, z: np.ndarray | None) -> None:
        """Weight by g_n(z | x), estimate (weighted mean before resampling), resample when due.

        ``z`` (d_y,): NaN entries are missing components; None (or all NaN) is no observation,
        which leaves the weights as they are (bar a proposal's log-weight) and adds 0 to the
        log-likelihood.
        """
        z = self._check_z(z)
        self.resampled = False
        self.failed = False
        inc = self._log_increment(z)
        self.log_likelihood = 0.0 if inc is None else self._reweight(inc)
        self._finish_update(z)

    def _finish_update(self, z: np.ndarray | None, *, resample: bool | None = None) -> None:
        """Running total, ESS, the posterior estimate, then resampling.

        ``resample``: None decides by the ESS rule (:meth:`_resample_due`, after the ESS is
        computed); True or False forces it.
        """
        self.log_likelihood_total += self.log_likelihood
        self._z_prev = z
        w = self._w
        if self.failed:
            self.ess = 0.0
            # keep the last finite estimate: this step's prediction, else the previous posterior
            if np.all(np.isfinite(self.x_prior)):
                self.x, self._src = self.x_prior, self._prior_src
                self._var = None
            else:
                self.x, self._src, self._var = self.x_post, self._post_src, None
            self.x_post, self._post_src = self.x, self._src
        else:
            self.ess = float(1.0 / (w @ w))
            last = self.x_post, self._post_src
            self._set_estimate(post=True)
            if not np.all(np.isfinite(self.x)):  # a particle of positive weight is not finite
                self.x_post, self._post_src = last
                self.x, self._src, self._var = last[0], last[1], None
        self._kept_src = (self.particles, self.log_weights)
        if resample is None:
            resample = self._resample_due(z)
        if resample:
            self._resample()

    def _resample(self) -> None:
        idx = self.resampler(self._w, self.rng)
        self.particles = self.particles[idx]
        self._set_log_weights(self._uniform_logw)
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
        particles, logw = self._kept_src
        return {"particles": particles, "log_weights": logw}

    def _summary(self) -> dict[str, Any]:
        out = super()._summary()
        out["n_failed"] = int(self.n_failed)
        return out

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
