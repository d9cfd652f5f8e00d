"""Fused numba kernels for stochastic Lorenz-96 (DESIGN.md sections 2 and 7).

One call advances every particle over a whole observation window. Particles are processed one by
one with their state in a padded buffer (two halo cells on the left, one on the right), so the
drift loop uses shifted slices and vectorises; the Gaussian draws come from the numpy Generator
passed in, in the order particle, step, component.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _fill_halo(buf, d):
    buf[0] = buf[d]
    buf[1] = buf[d + 1]
    buf[d + 2] = buf[2]


@njit(cache=True)
def l96_drift_numba(x, F):
    """Lorenz-96 drift for a batch (N, d); used by tests against the np.roll reference."""
    n, d = x.shape
    out = np.empty_like(x)
    buf = np.empty(d + 3)
    for i in range(n):
        buf[2 : d + 2] = x[i]
        _fill_halo(buf, d)
        for k in range(d):
            out[i, k] = buf[k + 1] * (buf[k + 3] - buf[k]) - buf[k + 2] + F
    return out


@njit(cache=True)
def l96_em_window(x, n_steps, h, F, sigma, rng, noise):
    """Euler-Maruyama over ``n_steps`` steps of size ``h``, in place on ``x`` (N, d)."""
    n, d = x.shape
    buf = np.empty(d + 3)
    a = np.empty(d)
    sq = sigma * np.sqrt(h)
    for i in range(n):
        buf[2 : d + 2] = x[i]
        for _ in range(n_steps):
            _fill_halo(buf, d)
            for k in range(d):
                a[k] = buf[k + 1] * (buf[k + 3] - buf[k]) - buf[k + 2] + F
            if noise:
                for k in range(d):
                    buf[k + 2] += h * a[k] + sq * rng.standard_normal()
            else:
                for k in range(d):
                    buf[k + 2] += h * a[k]
        x[i] = buf[2 : d + 2]


@njit(cache=True)
def draw_normals(n, rng):
    """Draw ``n`` standard normals one by one from ``rng`` (the kernel's RNG path alone)."""
    s = 0.0
    for _ in range(n):
        s += rng.standard_normal()
    return s
