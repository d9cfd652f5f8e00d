"""A user's numba-compiled drift fused into the Euler-Maruyama window (docs/performance.md#user-drift).

When the drift given to ``user_sde`` is an ``@numba.njit`` function and the noise is additive and
scalar or diagonal, one numba call advances every particle over a whole observation window, the
particles spread over numba's threads (docs/performance.md#threads), instead of a Python loop that
calls the drift once per step. The particles are cut into row blocks, one per thread; a block
runs step-major, calling the drift once per step on its rows, and particle i draws its Gaussians
from its stream ``states[i]`` in the order step, component, as the generic ``euler_maruyama``
kernel draws them: both give the same numbers, for any thread count.

The kernel closes over the user's function, so it is compiled once per drift and process (numba
cannot cache a closure on disk); :func:`user_em_kernel` keeps one per drift.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable

import numpy as np
from numba import njit, prange

from cpfw.streams import std_normal

_KERNELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def is_numba_function(fn: object) -> bool:
    """Whether ``fn`` is a numba-compiled (``@njit``) function."""
    try:
        from numba.extending import is_jitted
    except ImportError:  # pragma: no cover - numba is a core dependency
        return False
    return bool(is_jitted(fn))


def user_em_kernel(drift: Callable) -> Callable:
    """The fused window ``em(x, n_steps, t0, h, s, states, noise, n_tiles)`` for the jitted ``drift``.

    ``x`` (N, d_x) advanced in place over ``n_steps`` steps of ``h`` from ``t0``; ``s`` (d_x,) the
    additive diagonal diffusion; ``states`` (N, 4) the particles' streams (updated). The particles
    are cut into ``n_tiles`` row blocks that run in parallel, one parallel region per window; a
    block runs step-major, calling the drift once per step on its rows. The drift acts row by row
    (the ``user_sde`` contract: vectorised over states), so the blocks change no number.
    """
    got = _KERNELS.get(drift)
    if got is not None:
        return got

    @njit(parallel=True)
    def em(x, n_steps, t0, h, s, states, noise, n_tiles):
        n, d = x.shape
        sq = np.sqrt(h)
        for b in prange(n_tiles):
            lo = b * n // n_tiles
            hi = (b + 1) * n // n_tiles
            xt = np.ascontiguousarray(x[lo:hi])
            for j in range(n_steps):
                a = drift(xt, t0 + j * h)
                for i in range(hi - lo):
                    if noise:
                        r = lo + i
                        s0, s1, s2, s3 = states[r, 0], states[r, 1], states[r, 2], states[r, 3]
                        for k in range(d):
                            z, s0, s1, s2, s3 = std_normal(s0, s1, s2, s3)
                            xt[i, k] += a[i, k] * h + sq * (s[k] * z)
                        states[r, 0], states[r, 1], states[r, 2], states[r, 3] = s0, s1, s2, s3
                    else:
                        for k in range(d):
                            xt[i, k] += a[i, k] * h
            x[lo:hi] = xt

    _KERNELS[drift] = em
    return em
