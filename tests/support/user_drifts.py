"""A Lorenz-96 drift written as a user of ``user_sde`` writes it: a plain loop over the states
(N, d) with the ring closed by ``%`` and negative indices (docs/plugins.md). The user-SDE tests
jit it themselves (``numba.njit(l96_ring)``) or use it as it is (the generic path)."""

from __future__ import annotations

import numpy as np


def l96_ring(x, t):
    """dx/dt of Lorenz-96 with F = 8 for each row of ``x`` (N, d); ``t`` is not used."""
    n, d = x.shape
    out = np.empty_like(x)
    for i in range(n):
        for k in range(d):
            out[i, k] = (x[i, (k + 1) % d] - x[i, k - 2]) * x[i, k - 1] - x[i, k] + 8.0
    return out
