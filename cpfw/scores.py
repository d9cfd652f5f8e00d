"""Calibration and probabilistic scores of a weighted sample against the truth.

A particle filter's marginal at t_n is the weighted sample {(x^i, w^i)}, i = 1..N (normalised
weights, taken after the update and before resampling); an ensemble filter's is its members with
w^i = 1/N. Each score below is one small function of that sample and the true state y, computed
per state component (vectorised over particles and components: no Python loop over particles).
Formulas: docs/method.md#calibration-scores.

- :func:`crps`: the continuous ranked probability score of the weighted empirical measure::

      CRPS(F_w, y) = sum_i w_i |x_i - y| - 1/2 sum_{i,j} w_i w_j |x_i - x_j|

  (exact for the weighted sample; lower is better; units of the state). The double sum is
  O(N log N): sort the sample, x_(1) <= ... <= x_(N) with weights w_(k) and cumulative weights
  C_k = w_(1) + ... + w_(k) (C_N = 1); then::

      1/2 sum_{i,j} w_i w_j |x_i - x_j| = sum_k w_(k) x_(k) (2 C_k - w_(k) - 1),

  since the pairs below x_(k) carry weight C_k - w_(k) and those above 1 - C_k.
- :func:`pit`: the probability integral transform of y, F_w(y-) + U F_w({y}), U ~ U(0, 1)
  (the sum of the weights below the truth, randomised at ties). Uniform on (0, 1) when the
  truth is a draw from the marginal.
- :func:`central_interval` / :func:`covered`: the central interval of level a,
  [q_{(1-a)/2}, q_{(1+a)/2}], from the weighted quantiles q_p = min{x_(k) : C_k >= p}, and
  whether it contains y.
- :func:`rank_histogram`: counts of PIT values in equal bins of (0, 1).

:class:`ScoreCollector` accumulates these per step while a filter runs (``batch_filter``'s
``step_callback``): per-step CRPS, interval hits and PIT counts, never the particle history.

Example::

    import numpy as np
    from cpfw import scores
    rng = np.random.default_rng(0)
    s = scores.WeightedSample(rng.standard_normal((1000, 3)), np.full(1000, 1e-3))
    scores.crps(s, np.zeros(3))          # about 0.234 = (sqrt(2) - 1) / sqrt(pi) per component
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import xarray as xr

from ._scores_numba import score_step
from .errors import ParameterError

__all__ = [
    "LEVELS",
    "PIT_BINS",
    "WeightedSample",
    "crps",
    "crps_gaussian",
    "pit",
    "central_interval",
    "covered",
    "covered_levels",
    "rank_histogram",
    "ScoreCollector",
    "warm_scores",
]

#: Nominal levels of the central intervals whose coverage is recorded.
LEVELS = (0.5, 0.9)
#: Bins of the rank (PIT) histogram.
PIT_BINS = 10


def _sample_arrays(x, w) -> tuple[np.ndarray, np.ndarray]:
    """A weighted sample as float arrays: members x (N, d) (a 1-D x is one component) and
    contiguous weights w (N,); a ParameterError naming ``w`` when the shapes do not match."""
    x = np.asarray(x, dtype=float)
    w = np.ascontiguousarray(w, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or w.shape != (x.shape[0],):
        raise ParameterError("w", f"expected x (N, d) and w (N,), got {x.shape} and {w.shape}")
    return x, w


@dataclass(frozen=True)
class WeightedSample:
    """A weighted sample sorted per component (built once per step, shared by every score).

    Parameters
    ----------
    x : ndarray (N, d)
        Particles or members (the filters' layout).
    w : ndarray (N,)
        Non-negative weights; they are normalised here (sum 1).

    Attributes
    ----------
    xs : ndarray (d, N)
        Component-major: row j is component j of the sample, sorted ascending (a contiguous
        row sort is about twice as fast as a strided column sort).
    ws, cdf : ndarray (d, N)
        The weights in that order and their cumulative sums (last column 1).
    """

    xs: np.ndarray
    ws: np.ndarray
    cdf: np.ndarray

    def __init__(self, x: np.ndarray, w: np.ndarray):
        x, w = _sample_arrays(x, w)
        total = w.sum()
        if not np.isfinite(total) or total <= 0 or np.any(w < 0):
            raise ParameterError("w", "weights must be non-negative with a positive finite sum")
        xt = np.ascontiguousarray(x.T)
        order = np.argsort(xt, axis=1)  # the order among ties does not change any score
        xs = np.take_along_axis(xt, order, axis=1)
        ws = (w / total)[order]
        cdf = np.cumsum(ws, axis=1)
        cdf[:, -1] = 1.0
        object.__setattr__(self, "xs", xs)
        object.__setattr__(self, "ws", ws)
        object.__setattr__(self, "cdf", cdf)


def crps(s: WeightedSample, y: np.ndarray) -> np.ndarray:
    """CRPS (d,) of the weighted sample ``s`` at the truth ``y`` (d,), per component (state units).

    ``sum_i w_i |x_i - y| - sum_k w_(k) x_(k) (2 C_k - w_(k) - 1)`` (see the module docstring).
    """
    y = np.asarray(y, dtype=float)[:, None]
    spread = np.sum(s.ws * s.xs * (2.0 * s.cdf - s.ws - 1.0), axis=1)
    return np.sum(s.ws * np.abs(s.xs - y), axis=1) - spread


def crps_gaussian(mean, std, y) -> np.ndarray:
    """Closed-form CRPS of N(mean, std^2) at y: std [z (2 Phi(z) - 1) + 2 phi(z) - 1/sqrt(pi)]."""
    from scipy.stats import norm

    z = (np.asarray(y, dtype=float) - mean) / std
    return std * (z * (2.0 * norm.cdf(z) - 1.0) + 2.0 * norm.pdf(z) - 1.0 / np.sqrt(np.pi))


def pit(s: WeightedSample, y: np.ndarray, u: np.ndarray) -> np.ndarray:
    """PIT values (d,): weight strictly below ``y`` plus ``u`` (d,) times the weight equal to it."""
    y = np.asarray(y, dtype=float)[:, None]
    below = np.sum(s.ws * (s.xs < y), axis=1)
    tied = np.sum(s.ws * (s.xs == y), axis=1)
    return below + u * tied


def _quantile(s: WeightedSample, p: float) -> np.ndarray:
    """Weighted quantile (d,): min{x_(k) : C_k >= p} (the generalised inverse of the CDF)."""
    k = np.minimum(np.sum(s.cdf < p - 1e-12, axis=1), s.xs.shape[1] - 1)
    return np.take_along_axis(s.xs, k[:, None], axis=1)[:, 0]


def central_interval(s: WeightedSample, level: float) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) (d,) ends of the central interval of nominal ``level`` in (0, 1)."""
    if not 0.0 < level < 1.0:
        raise ParameterError("level", f"must lie in (0, 1), got {level!r}")
    return _quantile(s, 0.5 * (1.0 - level)), _quantile(s, 0.5 * (1.0 + level))


def covered(s: WeightedSample, y: np.ndarray, level: float) -> np.ndarray:
    """Booleans (d,): the central interval of ``level`` contains ``y`` (ends included)."""
    lo, hi = central_interval(s, level)
    return (lo <= y) & (y <= hi)


def covered_levels(s: WeightedSample, y: np.ndarray, levels: Sequence[float]) -> np.ndarray:
    """Booleans (L, d): :func:`covered` of ``y`` (d,) for each of ``levels`` (L,), in one pass
    over the weights (the same quantiles, min{x_(k) : C_k >= p}, at every end at once)."""
    lv = np.asarray(levels, dtype=float)
    if not np.all((lv > 0.0) & (lv < 1.0)):
        raise ParameterError("levels", f"must lie in (0, 1), got {list(levels)!r}")
    ps = np.concatenate([0.5 * (1.0 - lv), 0.5 * (1.0 + lv)])
    k = np.sum(s.cdf[:, None, :] < (ps - 1e-12)[None, :, None], axis=2)
    ends = np.take_along_axis(s.xs, np.minimum(k, s.xs.shape[1] - 1), axis=1)  # (d, 2L)
    y = np.asarray(y, dtype=float)[:, None]
    return ((ends[:, : lv.size] <= y) & (y <= ends[:, lv.size :])).T


def rank_histogram(pit_values: np.ndarray, bins: int = PIT_BINS) -> np.ndarray:
    """Counts (bins,) of PIT values in the equal bins [0, 1/bins), ..., [1 - 1/bins, 1].

    Non-finite values are left out.
    """
    v = np.asarray(pit_values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    idx = np.minimum((v * bins).astype(np.int64), bins - 1)
    return np.bincount(idx, minlength=bins)


_WARM: list[bool] = []


def warm_scores() -> None:
    """Compile (or load from numba's cache) the collector's kernel once per process, on a
    two-member sample: the harness's JIT warm-up calls it, so that worker processes forked
    after the warm-up start with it loaded (docs/performance.md#per-cell-overhead)."""
    if _WARM:
        return
    xt = np.array([[0.0, 1.0]])
    hits = np.zeros(1, dtype=np.int64)
    counts = np.zeros(PIT_BINS, dtype=np.int64)
    ends = np.array([0.25, 0.75]) - 1e-12
    score_step(xt, np.argsort(xt, axis=1), np.full(2, 0.5), np.zeros(1), np.full(1, 0.5), ends,
               PIT_BINS, hits, counts)  # fmt: skip
    _WARM.append(True)


_ENDS: dict[tuple[float, ...], np.ndarray] = {}


def _interval_ends(levels: tuple[float, ...], given: Any) -> np.ndarray:
    """The central intervals' end levels as covered_levels compares them, (1 -+ a) / 2 - 1e-12
    (kept per ``levels``: a harness makes a collector a cell); a ParameterError
    naming ``levels`` (as ``given``) unless every level lies in (0, 1)."""
    ends = _ENDS.get(levels)
    if ends is None:
        lv = np.asarray(levels, dtype=float)
        if not np.all((lv > 0.0) & (lv < 1.0)):
            raise ParameterError("levels", f"must lie in (0, 1), got {list(given)!r}")
        # writable (a read-only array is another numba type: another compilation); score_step
        # only reads it, and no collector writes it
        ends = np.concatenate([0.5 * (1.0 - lv), 0.5 * (1.0 + lv)]) - 1e-12
        if len(_ENDS) < 64:
            _ENDS[levels] = ends
    return ends


class ScoreCollector:
    """Scores of a filter's marginals against the truth, accumulated step by step.

    Pass it as ``batch_filter(zs, step_callback=collector)``: after each update it reads the
    filter's :meth:`~cpfw.filtering.FilterBase.weighted_sample` (a Gaussian filter without one:
    its ``gaussian_marginal()``, the mean and standard deviation, scored in closed form) and the
    truth at that step, and
    keeps only per-step sums (memory O(M + bins), not O(M N d_x)).

    Parameters
    ----------
    truth : ndarray (M, d_x)
        The true states at t_1..t_M.
    rng : numpy.random.Generator
        For the PIT's tie-breaking uniforms (its own stream: the filter's numbers do not change).
    levels : nominal levels of the central intervals; bins : PIT histogram bins.
    """

    def __init__(
        self,
        truth: np.ndarray,
        rng: np.random.Generator,
        levels: Sequence[float] = LEVELS,
        bins: int = PIT_BINS,
    ):
        self.truth = np.asarray(truth, dtype=float)
        self.rng = rng
        self.levels = tuple(float(a) for a in levels)
        self.bins = int(bins)
        self._ends = _interval_ends(self.levels, levels)
        M = self.truth.shape[0]
        self.crps_time = np.full(M, np.nan)
        self.hits = np.zeros((len(self.levels), M), dtype=np.int64)
        self.pit_counts = np.zeros(self.bins, dtype=np.int64)
        self.n_scored = np.zeros(M, dtype=np.int64)
        #: Wall time spent scoring (s), so a caller can leave it out of the filter's runtime.
        self.seconds = 0.0
        self._step = 0

    def __call__(self, filt) -> None:
        t0 = time.perf_counter()
        try:
            self._score(filt)
        finally:
            self.seconds += time.perf_counter() - t0

    def _score(self, filt) -> None:
        n = self._step
        self._step += 1
        sample = filt.weighted_sample()
        if n >= self.truth.shape[0]:
            return
        if sample is None:
            gaussian = getattr(filt, "gaussian_marginal", None)
            if callable(gaussian):
                self._score_gaussian(n, *gaussian())
            return
        x, w = sample
        y = self.truth[n]
        u = self.rng.random(y.shape[0])
        x, w = _sample_arrays(x, w)
        # crps, covered_levels, pit and rank_histogram of WeightedSample(x, w) in one compiled
        # pass, the same operations in the same order (cpfw._scores_numba); numpy's sort order
        xt = np.ascontiguousarray(x.T)
        hits = np.zeros(len(self.levels), dtype=np.int64)
        scored, value = score_step(
            xt, np.argsort(xt, axis=1), w, y, u, self._ends, self.bins, hits, self.pit_counts
        )
        if not scored:
            return  # a non-finite marginal is not scored (the step stays NaN / uncounted)
        self.crps_time[n] = value
        self.hits[:, n] = hits
        self.n_scored[n] = y.shape[0]

    def _score_gaussian(self, n: int, mean: np.ndarray, std: np.ndarray) -> None:
        """Step ``n`` of a Gaussian filter, whose marginal is N(mean, std^2) per component: the
        closed-form CRPS, PIT = Phi(z) and the central intervals mean +- Phi^-1((1 + a)/2) std."""
        from scipy.stats import norm

        y = self.truth[n]
        mean, std = np.asarray(mean, dtype=float), np.asarray(std, dtype=float)
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
            return  # not finite, or a degenerate marginal: not scored
        z = (y - mean) / std
        self.crps_time[n] = float(np.mean(crps_gaussian(mean, std, y)))
        for j, a in enumerate(self.levels):
            self.hits[j, n] = int(np.count_nonzero(np.abs(z) <= norm.ppf(0.5 * (1.0 + a))))
        self.pit_counts += rank_histogram(norm.cdf(z), self.bins)
        self.n_scored[n] = y.shape[0]

    def arrays(self) -> tuple[dict[str, tuple], dict[str, np.ndarray]]:
        """The scores of :meth:`dataset` as plain arrays: ({name: (dims, values)}, {coordinate:
        values}), for a caller that builds no Dataset (the harness's cells)."""
        total = self.n_scored.sum()
        with np.errstate(invalid="ignore", divide="ignore"):
            cov = self.hits.sum(axis=1) / total if total else np.full(len(self.levels), np.nan)
            # np.nanmean's own steps (the NaNs set to 0, their sum over the count of the
            # others): the same number in a third of its calls (a harness reads it every cell)
            scored = ~np.isnan(self.crps_time)
            crps = np.where(scored, self.crps_time, 0.0).sum() / np.count_nonzero(scored)
        variables = {
            "crps": ((), np.asarray(float(crps) if total else np.nan)),
            "crps_time": (("time",), self.crps_time),
            "coverage": (("level",), np.asarray(cov, dtype=float)),
            "rank_hist": (("pit_bin",), self.pit_counts),
        }
        coords = {
            "level": np.asarray(self.levels),
            "pit_bin": (np.arange(self.bins) + 0.5) / self.bins,
        }
        return variables, coords

    def dataset(self) -> xr.Dataset:
        """``crps`` (mean over components and scored steps), ``crps_time`` (time,),
        ``coverage`` (level,), ``rank_hist`` (pit_bin,) counts; no ``time`` coordinate
        (the caller's Dataset has it)."""
        variables, coords = self.arrays()
        return xr.Dataset(variables, coords=coords)
