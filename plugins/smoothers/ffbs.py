"""Forward filtering backward simulation (FFBS) for particle filters (docs/method.md#smoothers).

From the filter's weighted particles {(x_n^i, w_n^i)} at every t_n (after the update, before
resampling), each draw is a path sampled backwards (Godsill, Doucet & West 2004):

    J_M ~ w_M;   J_n | J_{n+1} = j'  ~  w_n^i f_{n+1}(x_{n+1}^{j'} | x_n^i),   i = 1..N

with f the transition density of the filter's kernel (:mod:`cpfw_plugins.smoothers._transition`).
``method="direct"`` computes the N weights of every step and draw, O(N) each and O(N n_draws)
per step (the default). ``method="rejection"`` (Douc, Garivier, Moulines & Olsson 2011) uses
the bound f <= f_max = N(0; 0, Q): propose i ~ w_n, accept with probability
f(x' | x_n^i) / f_max; the accepted index has exactly the backward law, and the expected number of
proposals per draw, f_max / p(x' | y_1:n), does not grow with N: O(N) per step in all, against
O(N n_draws). It pays when N is large and the transition noise is not much smaller than the
filter's spread (the acceptance rate is recorded as ``mean_proposals``, proposals per draw and
step). A draw still pending after ``max_tries`` proposals is drawn by the direct method (the
hybrid of Dau & Chopin 2023), so the cost stays bounded where the acceptance rate is low. ``mean`` and ``var`` are the draws' mean
and variance (ddof = 1); their Monte Carlo error is that of n_draws draws plus the filter's O(1/N).

Example::

    pf = cpfw.make_filter("bootstrap", model, N=500, rng=1)
    ds = cpfw.make_smoother("ffbs", pf, n_draws=100, rng=2).smooth(data["y"])
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cpfw import hookimpl
from cpfw.errors import ParameterError
from cpfw.protocols import PluginSpec
from cpfw.rng import RngLike
from cpfw.smoothing import SmootherBase
from cpfw.validation import check_choice, check_int

from ._transition import transition_density

__all__ = ["FFBS", "check_particle_filter"]


def check_particle_filter(filter, who: str) -> None:
    """Refuse a filter that cannot keep a particle history (a ParameterError naming ``filter``)."""
    if not callable(getattr(filter, "keep_history", None)) or not getattr(
        filter, "keeps_genealogy", True
    ):
        raise ParameterError(
            "filter",
            f"{who} smooths a particle filter with a global genealogy (bootstrap, auxiliary, with "
            f"or without a constraint); {getattr(filter, 'name', filter)!r} keeps no particle "
            "history (for kalman, ekf, ukf use rts)",
        )


def _recorded(filter, out) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(particles (M, N, d_x), log_weights (M, N), ancestors (M, N)) of the filter's run, checked
    to cover every step of ``out``."""
    h = filter.history()
    if h["particles"].shape[0] != out.sizes["time"]:
        raise RuntimeError(
            f"{filter.name!r} recorded {h['particles'].shape[0]} of {out.sizes['time']} steps: "
            "its update does not go through ParticleFilter._finish_update"
        )
    return h["particles"], h["log_weights"], h["ancestors"]


def _draw_index(cw: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Indices i with cumulative weights ``cw`` (N,) at uniforms ``u`` in [0, 1) (inverse CDF)."""
    return np.minimum(np.searchsorted(cw, u * cw[-1], side="right"), cw.size - 1)


class FFBS(SmootherBase):
    """FFBS; see the module docstring.

    Parameters
    ----------
    filter : ParticleFilter
        A fresh particle filter without a constraint whose kernel has a transition density
        (``exact_linear``; ``euler_maruyama`` with one step per window and additive noise).
    n_draws : int >= 2
        Number of backward paths.
    rng : int, SeedSequence or Generator
        The source of the backward draws.
    method : {"direct", "rejection"}
        The backward sampler: all N weights per draw, or proposals from w_n accepted by f / f_max.
    max_tries : int >= 1
        Proposals per draw and step of the rejection sampler before the direct draw.
    """

    name = "ffbs"

    def __init__(
        self,
        filter,
        *,
        n_draws: int = 100,
        rng: RngLike = 0,
        method: str = "direct",
        max_tries: int = 32,
    ):
        self.method = check_choice("method", method, ("rejection", "direct"))
        self.max_tries = check_int("max_tries", max_tries, minimum=1)
        check_int("n_draws", n_draws, minimum=2)  # the variance of the draws needs two
        super().__init__(filter, n_draws=n_draws, rng=rng)

    def _check(self, filter) -> None:
        check_particle_filter(filter, "ffbs")
        t = filter.model.times
        # between t_n and t_{n+1}, n = 1..M-1, checked before any work
        self._transitions = [
            transition_density(filter, t[n], t[n + 1]) for n in range(1, t.size - 1)
        ]

    def _prepare(self) -> None:
        self.filter.keep_history()

    def config(self) -> dict[str, Any]:
        cfg = super().config()
        cfg.update(method=self.method, max_tries=self.max_tries)
        return cfg

    def _backward(self, out):
        X, logw = _recorded(self.filter, out)[:2]
        M, N, d = X.shape
        K, rng = self.n_draws, self.rng
        idx = np.empty((M, K), dtype=np.int64)
        w = np.exp(logw[M - 1])
        idx[M - 1] = _draw_index(np.cumsum(w), rng.random(K))
        proposals, fallback = 0, 0
        for n in range(M - 2, -1, -1):
            tr = self._transitions[n]
            mu = tr.mean(X[n])
            x_next = X[n + 1][idx[n + 1]]
            if self.method == "direct":
                idx[n] = self._direct(logw[n], tr, x_next, mu)
                continue
            got, tries, pending = self._rejection(np.exp(logw[n]), tr, x_next, mu)
            proposals += tries
            if pending.size:
                fallback += pending.size
                got[pending] = self._direct(logw[n], tr, x_next[pending], mu)
            idx[n] = got
        draws = np.transpose(X[np.arange(M)[:, None], idx], (1, 0, 2))  # (K, M, d)
        extra: dict[str, Any] = {"method": self.method}
        if self.method == "rejection" and M > 1:
            extra["mean_proposals"] = proposals / (K * (M - 1))
            extra["n_direct_fallback"] = int(fallback)
        return draws.mean(axis=0), draws.var(axis=0, ddof=1), draws, extra

    def _direct(self, logw, tr, x_next, mu) -> np.ndarray:
        """One index per row of ``x_next`` from w_n^i f(x' | x_n^i), by the Gumbel-max trick."""
        logits = logw[None, :] + tr.logpdf_matrix(x_next, mu)
        return np.argmax(logits + self.rng.gumbel(size=logits.shape), axis=1)

    def _rejection(self, w, tr, x_next, mu):
        """(indices, proposals made, rows still pending after max_tries)."""
        K = x_next.shape[0]
        got = np.zeros(K, dtype=np.int64)
        pending = np.arange(K)
        cw = np.cumsum(w)
        tries = 0
        for _ in range(self.max_tries):
            prop = _draw_index(cw, self.rng.random(pending.size))
            logf = tr.logpdf_pairs(x_next[pending], mu[prop])
            accept = np.log(self.rng.random(pending.size)) < logf - tr.log_bound
            tries += pending.size
            got[pending[accept]] = prop[accept]
            pending = pending[~accept]
            if not pending.size:
                break
        return got, tries, pending


@hookimpl
def cpfw_smoothers():
    return [
        PluginSpec(
            "ffbs",
            FFBS,
            "Forward filtering backward simulation of a particle filter (method: rejection, direct)",
        )
    ]
