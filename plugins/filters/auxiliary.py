"""The auxiliary particle filter (Pitt & Shephard) for continuous-discrete models (docs/method.md#auxiliary-pf).

One cycle, from particles x_{n-1}^i with normalised weights w_{n-1}^i (uniform after the previous
step's first stage unless the second-stage weights are uneven):

1. noise-free path: mu^i = kernel.propagate(x_{n-1}^i, t_{n-1}, t_n, noise=False)
   (the deterministic Euler-Maruyama prediction, or F x for the exact linear kernel);
2. first-stage weights: lambda^i ∝ w_{n-1}^i g_n(mu^i)  (log domain, max subtracted);
3. ancestors a_i ~ lambda (the resampler; every step with an observation);
4. fresh stochastic paths: x_n^i ~ K_n(x_{n-1}^{a_i}, .)  (K^_n with a constraint);
5. second-stage weights: log w_n^i = log g_n(x_n^i) - log g_n(mu^{a_i}) (+ a proposal's
   log-weight, + a truncation mask), normalised.

The estimate is the weighted mean after step 5. The log-likelihood increment is the standard APF
estimator, unbiased for p(y_n | y_{1:n-1}) in the product over n:

    log Z_n = log sum_i w_{n-1}^i g_n(mu^i) + log (1/N) sum_i g_n(x_n^i) / g_n(mu^{a_i}).

``update(z)`` uses the first-stage values g_n(mu^{a_i}) that ``predict`` computed from ``z_next``;
should z differ from z_next the weights stay exact (the first stage only shapes the proposal).
``x_prior`` after predict is the predictive mean, weighted by 1 / g_n(mu^{a_i}) to undo the
look-ahead. ``predict()`` without ``z_next`` (no look-ahead available) moves as the bootstrap PF
does and the following ``update`` is a bootstrap update (resampling when ESS / N <
``ess_threshold``, 1.0 by default). A constraint acts as in any particle filter: the moves of
step 4 go through the constrained kernel K^_n (the Window carries y_{n-1} and y_n), the prior may be
pi^_0 and a truncation mask is added to the weights; the first stage keeps the noise-free path
of the unconstrained kernel. The filter is then the APF for the constrained model S^ (the
first-stage weights only shape the proposal, so any positive choice keeps it consistent).

Rejuvenation (:mod:`cpfw.rejuvenation`): ``regularise`` jitters the first-stage draws
x_{n-1}^{a_i} before step 4, with the bandwidth's covariance from the lambda-weighted particles
(docs/method.md#regularisation); ``move="imh"`` ends each update with a resampling by the
second-stage weights and the IMH move of the end points given their parents (a resample-move APF,
docs/method.md#resample-move), so the next first stage starts from equal weights.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cpfw import hookimpl
from cpfw.numerics import log_normalise, unresolved
from cpfw.particle import ParticleFilter
from cpfw.protocols import Constraint, Kernel, Model, PluginSpec, Resampler
from cpfw.rng import RngLike
from cpfw.threads import thread_limit


class AuxiliaryPF(ParticleFilter):
    """The auxiliary PF; parameters as :class:`cpfw.particle.ParticleFilter`.

    ``ess_threshold`` (default 1.0) only applies to steps without look-ahead (``predict()``
    given no ``z_next``); with look-ahead the ancestors are resampled at every step.

    Extra attributes: ``first_stage_log_likelihood`` (log sum_i w_{n-1}^i g_n(mu^i) of the last
    step, or None without look-ahead) and ``first_stage_ess`` (ESS of lambda).
    """

    name = "auxiliary"

    def __init__(
        self,
        model: Model,
        *,
        N: int = 100,
        rng: RngLike = 0,
        kernel: str | Kernel | None = None,
        constraint: str | Constraint | None = None,
        resampler: str | Resampler = "multinomial",
        ess_threshold: float = 1.0,
        threads: int | None = None,
        regularise: float = 0.0,
        regularise_which: str = "all",
        move: str | None = None,
        move_steps: int = 1,
    ):
        super().__init__(
            model,
            N=N,
            rng=rng,
            kernel=kernel,
            constraint=constraint,
            resampler=resampler,
            ess_threshold=ess_threshold,
            threads=threads,
            regularise=regularise,
            regularise_which=regularise_which,
            move=move,
            move_steps=move_steps,
        )
        self.first_stage_log_likelihood: float | None = None
        self.first_stage_ess = float("nan")
        self._log_lambda: np.ndarray | None = None  # log g_n(mu^{a_i}) per particle
        self._first_resampled = False

    def predict(self, z_next: np.ndarray | None = None) -> None:
        """Steps 1-4 with look-ahead on ``z_next`` = y_{n+1}; a bootstrap move without it."""
        z_next = self._check_z(z_next, "z_next")
        t0, t1 = self._next_window()
        self._log_lambda = None
        self.first_stage_log_likelihood = None
        self.first_stage_ess = float("nan")
        self._first_resampled = False
        stage = None if z_next is None else self._first_stage(z_next, t0, t1)
        if stage is None:  # no look-ahead, or it collapsed / is unresolved: a bootstrap move
            self._propagate(z_next)
            self.n += 1
            self._set_prior(self.log_weights)
            return
        first, log_g_mu = stage
        first, self.first_stage_log_likelihood = log_normalise(first)
        lam = np.exp(first)
        self.first_stage_ess = float(1.0 / (lam @ lam))
        a = self._ancestors(lam)
        self._log_lambda = log_g_mu[a]
        x = self.particles[a]
        if self.rejuvenation.regularise > 0:  # jitter the first-stage draws (bandwidth from lambda)
            x = self._rejuvenate(x, a, self.particles, lam)
        self._move(x, z_next)
        self._set_log_weights(self._uniform_logw)
        self._first_resampled = True
        self.n += 1
        # predictive weights: the look-ahead is undone by weights ∝ 1 / g_n(mu^{a_i})
        self._set_prior(log_normalise(-self._log_lambda)[0])

    def _first_stage(
        self, z_next: np.ndarray, t0: float, t1: float
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """(log w_{n-1} + log g_n(mu), log g_n(mu)), both (N,), with -inf where not finite; None
        when no entry is finite or log g_n(mu) is unresolved (beyond LOGLIK_LIMIT)."""
        with thread_limit(self.threads), np.errstate(over="ignore", invalid="ignore"):
            mu = self.kernel.propagate(self.particles, t0, t1, self.rng, noise=False)
            log_g_mu = np.asarray(self.model.loglik(z_next, mu), dtype=float)
        first = self.log_weights + log_g_mu
        ok = np.isfinite(first)
        if not ok.any() or unresolved(log_g_mu[ok]):
            return None
        return (first if ok.all() else np.where(ok, first, -np.inf)), log_g_mu

    def update(self, z: np.ndarray | None) -> None:
        """Step 5: second-stage weights g_n(x_n) / g_n(mu^{a}); no second resampling."""
        if self._log_lambda is None:
            super().update(z)
            return
        z = self._check_z(z)
        self.resampled = self._first_resampled
        self.failed = False
        inc = self._log_increment(z)
        inc = -self._log_lambda if inc is None else inc - self._log_lambda
        second = self._reweight(inc)  # log (1/N) sum_i exp(inc_i): the weights were uniform
        if self.failed:
            self.log_likelihood = float("-inf")
        elif z is None:
            self.log_likelihood = 0.0  # no observation: nothing to estimate
        else:
            self.log_likelihood = self.first_stage_log_likelihood + second
        self._log_lambda = None
        # with move: resample by the second-stage weights and move (a resample-move APF)
        self._finish_update(z, resample=self.rejuvenation.moves and not self.failed)

    def _record(self) -> dict[str, Any]:
        rec = super()._record()
        rec["first_stage_ess"] = self.first_stage_ess
        return rec


@hookimpl
def cpfw_filters():
    return [
        PluginSpec(
            "auxiliary",
            AuxiliaryPF,
            "Auxiliary PF: first stage on the noise-free drift path, resampling every step",
        ),
    ]
