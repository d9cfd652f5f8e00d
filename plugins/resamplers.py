"""Resampling schemes: normalised weights (N,) and a Generator in, ancestor indices (N,) out.

All are unbiased (E[offspring_i] = N w_i); systematic, stratified and residual resampling have a
lower offspring variance than multinomial. Vectorised: no Python loop over particles.
"""

from __future__ import annotations

import numpy as np

from cpfw import hookimpl
from cpfw.errors import ParameterError
from cpfw.protocols import PluginSpec


def check_weights(weights: np.ndarray) -> np.ndarray:
    """``weights`` as a finite non-negative 1-D array that sums to 1 (to 1e-8)."""
    w = np.asarray(weights, dtype=float)
    if w.ndim != 1 or w.size == 0:
        raise ParameterError("weights", f"expected a non-empty 1-D array, got shape {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ParameterError("weights", "must be finite and non-negative")
    s = w.sum()
    if abs(s - 1.0) > 1e-8:
        raise ParameterError("weights", f"must be normalised (sum to 1), they sum to {s!r}")
    return w


def _inverse_cdf(w: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Indices i with c[i-1] <= u < c[i], c = cumsum(w) / sum(w), for u in [0, 1).

    Dividing by the last partial sum makes c[-1] exactly 1, so every u < 1 finds an index, and
    c[i] > u >= c[i-1] implies w_i > 0: a particle of weight 0 is never drawn.
    """
    c = np.cumsum(w)
    c /= c[-1]
    return np.searchsorted(c, u, side="right").astype(np.int64, copy=False)


def multinomial(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """N i.i.d. draws from the categorical distribution w."""
    w = check_weights(weights)
    return _inverse_cdf(w, rng.random(w.size))


def systematic(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One uniform U; points (U + i) / N, i = 0..N-1."""
    w = check_weights(weights)
    n = w.size
    return _inverse_cdf(w, (rng.random() + np.arange(n)) / n)


def stratified(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One uniform per stratum: points (U_i + i) / N."""
    w = check_weights(weights)
    n = w.size
    return _inverse_cdf(w, (rng.random(n) + np.arange(n)) / n)


def residual(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """floor(N w_i) copies of each i, the remaining R particles multinomially from the residuals."""
    w = check_weights(weights)
    n = w.size
    counts = np.floor(n * w).astype(np.int64)
    det = np.repeat(np.arange(n, dtype=np.int64), counts)
    r = n - det.size
    if r == 0:
        return det
    res = n * w - counts
    res /= res.sum()
    return np.concatenate([det, _inverse_cdf(res, rng.random(r))])


def _factory(fn):
    def make():
        return fn

    make.__doc__ = fn.__doc__
    return make


@hookimpl
def cpfw_resamplers():
    return [
        PluginSpec("multinomial", _factory(multinomial), "N i.i.d. categorical draws"),
        PluginSpec("systematic", _factory(systematic), "one uniform, N evenly spaced points"),
        PluginSpec("stratified", _factory(stratified), "one uniform per stratum of width 1/N"),
        PluginSpec("residual", _factory(residual), "floor(N w) copies, multinomial on the rest"),
    ]
