"""Numerical-fault checks shared by every filter (docs/architecture.md#failures).

A filter never reports a non-finite or unresolvable number as a success. The checks here decide
when a step has *failed*; what a filter then does is documented on the filter (a particle filter
keeps its predicted weights, an ensemble filter keeps its forecast members):

- :func:`log_normalise`: exact log-weight normalisation, also when every log-weight is huge and
  the values are nearly tied (the maximum is subtracted *before* the sum is taken, so the
  normalised weights sum to 1 within a few units in the last place);
- :data:`LOGLIK_LIMIT` and :func:`unresolved`: a log-likelihood term larger than 2**45 in
  magnitude is known to float64 only to about 2**45 * 2**-52 = 2**-7 (before the rounding of the
  computation itself), so weight ratios exp(l_i - l_j) built from such terms are rounding noise,
  and a linear (Kalman) analysis would move the members by millions of spreads;
- :func:`nonfinite_rows`: the particles or members that a move made non-finite;
- :func:`check_ancestors`: a resampler's output is N integer indices in [0, N);
- :func:`symmetrise_psd`: a covariance made symmetric positive semi-definite, with the jitter added.
"""

from __future__ import annotations

import numpy as np

from .errors import ParameterError

__all__ = [
    "LOGLIK_LIMIT",
    "check_ancestors",
    "log_normalise",
    "nonfinite_rows",
    "symmetrise_psd",
    "unresolved",
]

#: Largest magnitude of a log-likelihood term (log g_n(x^i), or an ensemble filter's innovation
#: log-likelihood) that float64 resolves to better than 2**-7; beyond it the step fails.
LOGLIK_LIMIT = 2.0**45


def log_normalise(logw: np.ndarray) -> tuple[np.ndarray, float]:
    """(logw - log sum exp(logw), log sum exp(logw)) for a (N,) array with a finite maximum.

    Computed as s = logw - max, l = log sum exp(s), returning (s - l, max + l): the shift is exact
    for nearly tied values (Sterbenz), so exp of the result sums to 1 within about N ulp even
    when every entry is of order 1e40 (where max + l == max and logw - (max + l) would not
    normalise). Entries of -inf stay -inf (weight 0).
    """
    m = float(logw.max())
    s = logw - m
    lse = float(np.log(np.exp(s).sum()))
    return s - lse, m + lse


def unresolved(loglik: np.ndarray | float) -> bool:
    """True when a finite log-likelihood term exceeds :data:`LOGLIK_LIMIT` in magnitude.

    Non-finite entries are ignored (a filter handles them as weight 0 or as a failed step).
    """
    a = np.abs(np.asarray(loglik, dtype=float))
    a = a[np.isfinite(a)]
    return bool(a.size and a.max() > LOGLIK_LIMIT)


def nonfinite_rows(x: np.ndarray) -> np.ndarray:
    """(N,) bool: the rows of ``x`` (N, d_x) with a NaN or infinite entry."""
    return ~np.isfinite(x).all(axis=1)


def check_ancestors(idx, n: int, resampler: str) -> np.ndarray:
    """A resampler's output as (n,) int64 indices in [0, n), else ParameterError("resampler").

    ``resampler`` names the resampler in the message (its plugin name or the callable's name).
    """
    a = np.asarray(idx)
    if not np.issubdtype(a.dtype, np.integer):
        raise ParameterError(
            "resampler",
            f"{resampler} returned {a.dtype} values; a resampler must return {n} integer "
            "ancestor indices",
        )
    if a.shape != (n,):
        raise ParameterError(
            "resampler",
            f"{resampler} returned an array of shape {a.shape}; expected ({n},) ancestor indices",
        )
    if n and (a.min() < 0 or a.max() >= n):
        raise ParameterError(
            "resampler",
            f"{resampler} returned indices in [{a.min()}, {a.max()}]; they must lie in [0, {n})",
        )
    return a.astype(np.int64, copy=False)


def symmetrise_psd(P: np.ndarray) -> tuple[np.ndarray, float]:
    """(P_sym + jitter I, jitter): the symmetric part of ``P`` (d, d), made PSD when it is not.

    jitter = 0 when the smallest eigenvalue of the symmetric part is >= 0; otherwise it is
    -lambda_min plus d ulp of the largest |eigenvalue|, so every eigenvalue becomes >= 0. A
    non-finite P is returned symmetrised, with jitter NaN (the caller fails the step).
    """
    P = 0.5 * (P + P.T)
    if not np.all(np.isfinite(P)):
        return P, float("nan")
    lam = np.linalg.eigvalsh(P)
    if lam.size == 0 or lam[0] >= 0.0:
        return P, 0.0
    scale = max(abs(lam[0]), abs(lam[-1]))
    jitter = float(-lam[0] + P.shape[0] * np.finfo(float).eps * scale)
    return P + jitter * np.eye(P.shape[0]), jitter
