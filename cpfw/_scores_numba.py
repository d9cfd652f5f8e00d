"""One compiled pass over a weighted sample for the calibration scores of a step
(docs/method.md#calibration-scores; :class:`cpfw.scores.ScoreCollector`).

:func:`score_step` computes what :func:`cpfw.scores.crps`, :func:`~cpfw.scores.covered_levels`,
:func:`~cpfw.scores.pit` and :func:`~cpfw.scores.rank_histogram` compute from a
:class:`~cpfw.scores.WeightedSample`, with the same floating-point operations in the same order,
so the numbers are the same bits: every sum is numpy's pairwise summation (:func:`pairwise_sum`,
the order ``np.sum`` adds a contiguous row in), the cumulative weights a running sum as
``np.cumsum``, and the sort order numpy's own (the caller passes ``np.argsort``'s). A small cell
spent more in the numpy calls of these functions (about 40 a step) than in its filter (issue 23).
"""

from __future__ import annotations

import numpy as np

from ._jitcache import njit_cached

__all__ = ["pairwise_sum", "score_step"]

#: numpy's block of the pairwise summation (``PW_BLOCKSIZE`` in its loops).
_BLOCK = 128


@njit_cached
def _block_sum(a, lo, n):
    """numpy's sum of ``a[lo : lo + n]`` for n <= 128: below 8 terms a running sum, else eight
    interleaved partial sums combined as ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7)), then
    the tail."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    stop = n - n % 8
    while i < stop:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit_cached
def _left(n):
    """The length of the first half numpy's pairwise sum splits n > 128 terms into."""
    n2 = n // 2
    return n2 - n2 % 8


@njit_cached
def pairwise_sum(a, lo, n):
    """Sum of ``a[lo : lo + n]`` in numpy's pairwise order (``np.sum`` of a contiguous float64
    array): blocks of up to 128 terms as :func:`_block_sum`, a longer range as the sum of its
    two halves (the first a multiple of 8 long), each summed this way.

    The halves are walked with an explicit stack (numba's disk cache does not load recursive
    functions reliably); each range is summed left half, right half, then added, as numpy does.
    """
    if n <= _BLOCK:
        return _block_sum(a, lo, n)
    depth = 64  # ranges halve at each level: far more than any array's
    los = np.empty(depth, dtype=np.int64)
    ns = np.empty(depth, dtype=np.int64)
    left_done = np.zeros(depth, dtype=np.bool_)
    acc = np.empty(depth)
    top = 0
    los[0], ns[0] = lo, n
    while True:
        m = ns[top]
        if m > _BLOCK:  # descend into the left half
            left_done[top] = False
            top += 1
            los[top], ns[top] = los[top - 1], _left(m)
            continue
        v = _block_sum(a, los[top], m)
        top -= 1
        while top >= 0 and left_done[top]:  # a right half: finish its parent, and upwards
            v = acc[top] + v
            top -= 1
        if top < 0:
            return v
        acc[top] = v  # a left half: keep it, then the right half
        left_done[top] = True
        half = _left(ns[top])
        top += 1
        los[top], ns[top] = los[top - 1] + half, ns[top - 1] - half


@njit_cached
def score_step(xt, order, w, y, u, ends, bins, hits, pit_counts):
    """The scores of one step of a weighted sample against the truth: (scored, CRPS).

    ``scored`` is False, and nothing is added, when the sample is not scored (a non-finite
    member or weight, weights summing to <= 0, a negative weight).

    ``xt`` (d, N) the members component-major, ``order`` (d, N) ``np.argsort(xt, axis=1)``,
    ``w`` (N,) the weights (normalised here), ``y`` (d,) the truth, ``u`` (d,) the PIT's
    tie-breaking uniforms, ``ends`` (2L,) the CDF levels of the central intervals' ends less
    1e-12 (the L lower ends, then the L upper ones), ``bins`` the PIT histogram's bins. Adds
    to ``hits`` (L,) the components each interval covers and to ``pit_counts`` (bins,) the PIT
    values' bins; the CRPS is averaged over the components.
    """
    d, n = xt.shape
    for j in range(d):
        for i in range(n):
            if not np.isfinite(xt[j, i]):
                return False, np.nan
    wmin = np.inf
    for i in range(n):
        if not np.isfinite(w[i]):
            return False, np.nan
        wmin = min(wmin, w[i])
    total = pairwise_sum(w, 0, n)
    if not total > 0.0 or wmin < 0.0:
        return False, np.nan
    n_levels = ends.size // 2
    wn = w / total
    xs = np.empty(n)
    ws = np.empty(n)
    cdf = np.empty(n)
    terms = np.empty(n)
    crps = np.empty(d)
    bin_of = np.empty(d, dtype=np.int64)
    for j in range(d):
        yj = y[j]
        c = 0.0
        for k in range(n):
            i = order[j, k]
            xs[k] = xt[j, i]
            ws[k] = wn[i]
            c = ws[k] if k == 0 else c + ws[k]
            cdf[k] = c
        cdf[n - 1] = 1.0
        # CRPS: sum_k w_(k) |x_(k) - y| - sum_k w_(k) x_(k) (2 C_k - w_(k) - 1)
        for k in range(n):
            terms[k] = ws[k] * xs[k] * (2.0 * cdf[k] - ws[k] - 1.0)
        spread = pairwise_sum(terms, 0, n)
        for k in range(n):
            terms[k] = ws[k] * np.abs(xs[k] - yj)
        crps[j] = pairwise_sum(terms, 0, n) - spread
        # the central intervals: ends at min{x_(k) : C_k >= p}
        for m in range(n_levels):
            lo_k = 0
            hi_k = 0
            for k in range(n):
                if cdf[k] < ends[m]:
                    lo_k += 1
                if cdf[k] < ends[n_levels + m]:
                    hi_k += 1
            lo = xs[min(lo_k, n - 1)]
            hi = xs[min(hi_k, n - 1)]
            if lo <= yj and yj <= hi:
                hits[m] += 1
        # PIT: the weight below y plus u times the weight at y
        for k in range(n):
            terms[k] = ws[k] * (1.0 if xs[k] < yj else 0.0)
        below = pairwise_sum(terms, 0, n)
        for k in range(n):
            terms[k] = ws[k] * (1.0 if xs[k] == yj else 0.0)
        v = below + u[j] * pairwise_sum(terms, 0, n)
        bin_of[j] = min(np.int64(v * bins), bins - 1) if np.isfinite(v) else -1
    for j in range(d):
        if bin_of[j] >= 0:
            pit_counts[bin_of[j]] += 1
    return True, pairwise_sum(crps, 0, d) / d
