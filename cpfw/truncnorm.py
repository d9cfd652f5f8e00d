"""Truncated normal draws from the per-particle streams (docs/method.md#truncated-prior).

The constrained prior pi^_0 of the CPF draws every coordinate from a normal N(m_j, s_j^2)
restricted to the box (l_j, u_j). Here each draw is exact and takes O(1) memory: the standardised
bounds a = (l - m) / s, b = (u - m) / s pick one of three rejection samplers (Robert 1995), each
accepting a candidate with probability bounded away from 0 over its range:

- a <= 0 <= b, b - a >= sqrt(2 pi): standard normals (ziggurat) until one lies in [a, b]
  (acceptance Phi(b) - Phi(a) >= 0.5);
- a <= 0 <= b, narrower: uniform on [a, b], accepted with probability exp(-z^2 / 2)
  (acceptance >= 0.66);
- 0 < a (b < 0 by symmetry): uniform on [a, b] accepted with exp((a^2 - z^2) / 2) when b - a is
  below Robert's bound, else a + Exp(alpha), alpha = (a + sqrt(a^2 + 4)) / 2, kept when <= b and
  accepted with exp(-(z - alpha)^2 / 2) (Robert's optimal exponential proposal).

Row i of a batch draws from stream ``states[i]`` (:mod:`cpfw.streams`) coordinate by coordinate,
so the draws do not depend on threads; one 64-bit seed per row comes from the caller's Generator.
"""

from __future__ import annotations

import math

import numpy as np

from ._jitcache import njit_cached
from .streams import next_double, particle_streams, std_normal

__all__ = ["fill_truncnorm", "std_truncnorm", "truncnorm_rows"]

_SQRT_2PI = math.sqrt(2.0 * math.pi)


@njit_cached
def _uniform_in(a, b, s0, s1, s2, s3):
    u, s0, s1, s2, s3 = next_double(s0, s1, s2, s3)
    return a + (b - a) * u, s0, s1, s2, s3


@njit_cached
def _right_tail(a, b, s0, s1, s2, s3):
    """A standard normal restricted to [a, b], 0 <= a < b (b may be inf)."""
    q = math.sqrt(a * a + 4.0)
    alpha = 0.5 * (a + q)
    # Robert (1995), Prop. 2.3: the uniform proposal beats the exponential one below this width
    if b - a < 2.0 / (a + q) * math.exp(0.25 * (a * a - a * q) + 0.5):
        while True:
            z, s0, s1, s2, s3 = _uniform_in(a, b, s0, s1, s2, s3)
            u, s0, s1, s2, s3 = next_double(s0, s1, s2, s3)
            if u < math.exp(0.5 * (a * a - z * z)):
                return z, s0, s1, s2, s3
    while True:
        e, s0, s1, s2, s3 = next_double(s0, s1, s2, s3)
        z = a - math.log1p(-e) / alpha
        if z > b:
            continue
        u, s0, s1, s2, s3 = next_double(s0, s1, s2, s3)
        d = z - alpha
        if u < math.exp(-0.5 * d * d):
            return z, s0, s1, s2, s3


@njit_cached
def std_truncnorm(a, b, s0, s1, s2, s3):
    """A standard normal restricted to [a, b] (a < b, either may be infinite) and the next state:
    ``(z, s0, s1, s2, s3)``; the sampler by the bounds as in the module docstring."""
    if a >= 0.0:
        return _right_tail(a, b, s0, s1, s2, s3)
    if b <= 0.0:
        z, s0, s1, s2, s3 = _right_tail(-b, -a, s0, s1, s2, s3)
        return -z, s0, s1, s2, s3
    if b - a >= _SQRT_2PI:
        while True:
            z, s0, s1, s2, s3 = std_normal(s0, s1, s2, s3)
            if a <= z <= b:
                return z, s0, s1, s2, s3
    while True:
        z, s0, s1, s2, s3 = _uniform_in(a, b, s0, s1, s2, s3)
        u, s0, s1, s2, s3 = next_double(s0, s1, s2, s3)
        if u < math.exp(-0.5 * z * z):
            return z, s0, s1, s2, s3


@njit_cached
def fill_truncnorm(states, mean, std, lower, upper, live, out):
    """out[i, j] ~ N(mean_j, std_j^2) restricted to (lower_j, upper_j) for every live j.

    ``states`` (n, 4) uint64, row i the stream of row i (updated); ``mean``, ``std``, ``lower``,
    ``upper`` (d,), ``live`` (d,) bool (std > 0 and lower < upper); ``out`` (n, d), its other
    columns left as they are. Row i draws its live coordinates in order from ``states[i]``.
    """
    n, d = out.shape
    a = np.empty(d)
    b = np.empty(d)
    for j in range(d):
        if live[j]:
            a[j] = (lower[j] - mean[j]) / std[j]
            b[j] = (upper[j] - mean[j]) / std[j]
    for i in range(n):
        s0, s1, s2, s3 = states[i, 0], states[i, 1], states[i, 2], states[i, 3]
        for j in range(d):
            if not live[j]:
                continue
            # the box is open: a draw that rounding puts on a bound is drawn again (an interval
            # with no double strictly inside takes its midpoint)
            x = 0.5 * (lower[j] + upper[j])
            for _ in range(64):
                z, s0, s1, s2, s3 = std_truncnorm(a[j], b[j], s0, s1, s2, s3)
                v = mean[j] + std[j] * z
                if lower[j] < v < upper[j]:
                    x = v
                    break
            out[i, j] = x
        states[i, 0], states[i, 1], states[i, 2], states[i, 3] = s0, s1, s2, s3


def truncnorm_rows(
    mean: np.ndarray,
    std: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    live: np.ndarray,
    out: np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    """Fill the ``live`` columns of ``out`` (n, d) with truncated normal draws, one stream a row
    seeded from ``rng`` (:func:`cpfw.streams.particle_streams`); returns ``out``."""
    states = particle_streams(rng, out.shape[0])
    fill_truncnorm(
        states,
        np.ascontiguousarray(mean, dtype=np.float64),
        np.ascontiguousarray(std, dtype=np.float64),
        np.ascontiguousarray(lower, dtype=np.float64),
        np.ascontiguousarray(upper, dtype=np.float64),
        np.ascontiguousarray(live, dtype=np.bool_),
        out,
    )
    return out
