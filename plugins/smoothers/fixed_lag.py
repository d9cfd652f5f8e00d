"""The fixed-lag smoother of a particle filter, from its genealogy (docs/method.md#smoothers).

X(t_n) given y_1..y_{n+L} is estimated by the particles of step n + L traced back L steps through
their ancestors (Kitagawa & Sato 2001): with a_{s->n}(i) the ancestor at step n of particle i of
step s = min(n + L, M),

    E[f(X_n) | y_1:s] ~ sum_i w_s^i f(x_n^{a_{s->n}(i)}).

It needs no transition density, so it applies to every particle filter and kernel (several Euler
steps per window, RK4, a constrained kernel, whose model it then smooths). The price is path
degeneracy: after many resampling steps the traced-back particles share few ancestors, so a lag
of a few decorrelation times is the useful range (lag 0 is the filter). ``draws`` are marginal
draws per time (i ~ w_s, then x_n^{a(i)}), not joint paths.

Example::

    pf = cpfw.make_filter("bootstrap", model, N=500, rng=1)
    ds = cpfw.make_smoother("fixed_lag", pf, lag=5, rng=2).smooth(data["y"])
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cpfw import hookimpl
from cpfw.particle import weighted_mean_var
from cpfw.protocols import PluginSpec
from cpfw.rng import RngLike
from cpfw.smoothing import SmootherBase
from cpfw.validation import check_int

from .ffbs import _draw_index, _recorded, check_particle_filter

__all__ = ["FixedLag"]


class FixedLag(SmootherBase):
    """The fixed-lag smoother; see the module docstring.

    Parameters
    ----------
    filter : ParticleFilter
        A fresh particle filter (any kernel, with or without a constraint).
    lag : int >= 0
        The lag L in observation steps (0: the filter).
    n_draws : int >= 1
        Marginal draws per time in ``draws``.
    rng : int, SeedSequence or Generator
        The source of the draws.
    """

    name = "fixed_lag"
    draws_are_paths = False

    def __init__(self, filter, *, lag: int = 5, n_draws: int = 100, rng: RngLike = 0):
        self.lag = check_int("lag", lag, minimum=0)
        super().__init__(filter, n_draws=n_draws, rng=rng)

    def _check(self, filter) -> None:
        check_particle_filter(filter, "fixed_lag")

    def _prepare(self) -> None:
        self.filter.keep_history()

    def config(self) -> dict[str, Any]:
        cfg = super().config()
        cfg["lag"] = self.lag
        return cfg

    def _backward(self, out):
        X, logw, anc = _recorded(self.filter, out)
        M, N, d = X.shape
        mean, var = np.empty((M, d)), np.empty((M, d))
        draws = np.empty((self.n_draws, M, d))
        for n in range(M):
            s = min(n + self.lag, M - 1)
            a = np.arange(N)
            for k in range(s, n, -1):  # the parent at step k - 1 of each traced particle
                a = anc[k][a]
            xs, w = X[n][a], np.exp(logw[s])
            mean[n], var[n] = weighted_mean_var(xs, w)
            draws[:, n] = xs[_draw_index(np.cumsum(w), self.rng.random(self.n_draws))]
        return mean, var, draws, {"lag": self.lag}


@hookimpl
def cpfw_smoothers():
    return [
        PluginSpec(
            "fixed_lag",
            FixedLag,
            "Fixed-lag smoother of a particle filter from its genealogy (lag), any kernel",
        )
    ]
