"""Divergence that stays finite is not a success (docs/architecture.md#failures).

A filter whose estimates run off to 1e236 without overflowing completes every step, and its NMSE
is a finite number: without this check the cell counts as a success and a plot's axis spans
hundreds of decades. A cell is therefore failed when its filter mean leaves the sane range
``abs(x_j) <= B`` at some observation time, with B the spec's ``[output] divergence_bound`` or, by
default::

    B = 1000 max(1, max_j abs(m0_j) + 3 max_j s0_j, max abs(y), max abs(X))

from the prior's centre m0 and standard deviation s0, the observations y and (simulated data)
the truth X: an estimate a thousand times beyond everything the model and the data say is no
estimate of a state that produced them. The reason names the first time, the value and the
bound.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["DIVERGENCE_FACTOR", "sane_bound", "divergence_reason"]

#: How far beyond the prior, the observations and the truth an estimate may go.
DIVERGENCE_FACTOR = 1e3


def _max_abs(a: Any) -> float:
    v = np.abs(np.asarray(a, dtype=float))
    v = v[np.isfinite(v)]
    return float(v.max()) if v.size else 0.0


def sane_bound(model: Any, y: Any, truth: Any = None, user: float | None = None) -> float:
    """The bound B on ``abs(mean)`` (see the module docstring); ``user`` (a positive number)
    wins."""
    if user is not None:
        return float(user)
    m0 = getattr(model, "prior_mean", None)
    s0 = getattr(model, "prior_std", None)
    prior = (_max_abs(m0) if m0 is not None else 0.0) + 3.0 * (
        _max_abs(s0) if s0 is not None else 0.0
    )
    scale = max(1.0, prior, _max_abs(y), _max_abs(truth) if truth is not None else 0.0)
    return DIVERGENCE_FACTOR * scale


def divergence_reason(mean: np.ndarray, times: np.ndarray, bound: float, user: bool) -> str:
    """Why the estimates ``mean`` (M, d_x) diverged ("" when ``abs(mean) <= bound`` throughout)."""
    with np.errstate(invalid="ignore"):
        big = np.abs(np.asarray(mean, dtype=float)) > bound
    bad = big.any(axis=1)
    if not bad.any():
        return ""
    first = int(np.flatnonzero(bad)[0])
    value = float(np.abs(mean[first]).max())
    origin = (
        "[output] divergence_bound"
        if user
        else "1000 x the prior, the observations and the truth; set [output] divergence_bound"
    )
    return (
        f"diverged: the filter mean leaves |x| <= {bound:.3g} ({origin}) at {int(bad.sum())} of "
        f"{bad.size} observation times, first at t = {float(times[first]):g} (observation "
        f"{first + 1}, |x| = {value:.3g})"
    )
