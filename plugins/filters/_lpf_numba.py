"""numba kernels of the local particle filter (docs/method.md#local-particle-filter).

Shapes: N particles, d_x components, d_y observations, m the longest local observation set.
Every kernel runs its outer loop (components or particles) with ``prange``; no kernel draws from a
shared generator (the jitter reads one stream per particle), so the numbers do not depend on the
thread count.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from cpfw._jitcache import njit_cached
from cpfw.streams import std_normal

__all__ = ["local_weights_resample", "local_assemble", "local_jitter", "minimise_adjustment"]
# each has a ``..._serial`` twin: the same per-component or per-particle helper in a plain loop,
# for a filter on one thread (the harness's cells, its warm-up), without numba's threading layer


@njit_cached(inline="always")
def _inverse_cdf(c, u):
    """The index i with c[i-1] <= u < c[i] (binary search; c increasing, c[-1] = 1)."""
    lo, hi = 0, c.size
    while lo < hi:
        mid = (lo + hi) // 2
        if c[mid] <= u:
            lo = mid + 1
        else:
            hi = mid
    return min(lo, c.size - 1)


@njit_cached
def _weights_at(x, ll, dead, idx, rho, u, limit, anc, mean, var, ess, logz, var_f, i):
    """Component i of :func:`local_weights_resample`."""
    N = x.shape[0]
    m = idx.shape[1]
    lam = np.empty(N)
    top = -np.inf
    bad = False
    n_live = 0
    f_mu = 0.0
    for j in range(N):
        if not dead[j]:
            n_live += 1
            f_mu += x[j, i]
    f_v = 0.0
    if n_live > 0:
        f_mu /= n_live
        for j in range(N):
            if not dead[j]:
                d = x[j, i] - f_mu
                f_v += d * d
        f_v /= n_live
    var_f[i] = f_v
    for j in range(N):
        if dead[j]:
            lam[j] = -np.inf
            continue
        s = 0.0
        for k in range(m):
            r = rho[i, k]
            if r > 0.0:
                s += r * ll[j, idx[i, k]]
        if np.isnan(s):
            s = -np.inf
        elif np.isfinite(s) and abs(s) > limit:
            bad = True
        lam[j] = s
        if s > top:
            top = s
    if bad or not np.isfinite(top):
        ess[i] = 0.0
        mean[i] = np.nan
        var[i] = np.nan
        logz[i] = -np.inf
        for j in range(N):
            anc[i, j] = j
        return
    w = np.empty(N)
    total = 0.0
    for j in range(N):
        w[j] = np.exp(lam[j] - top)
        total += w[j]
    mu = 0.0
    sq = 0.0
    for j in range(N):
        w[j] /= total
        sq += w[j] * w[j]
        if w[j] > 0.0:
            mu += w[j] * x[j, i]
    v = 0.0
    for j in range(N):
        if w[j] > 0.0:
            d = x[j, i] - mu
            v += w[j] * d * d
    flat = True  # every live particle has the same local weight (no observation near i)
    for j in range(N):
        if not dead[j] and lam[j] != top:
            flat = False
            break
    if flat:  # the equal weights' estimates, exactly: var = var_f, ess = the live count
        mu = f_mu
        v = f_v
        sq = 1.0 / n_live
    mean[i] = mu
    var[i] = v
    ess[i] = 1.0 / sq
    logz[i] = top + np.log(total) - np.log(N)
    c = np.empty(N)
    acc = 0.0
    for j in range(N):
        acc += w[j]
        c[j] = acc
    last = c[N - 1]
    for j in range(N):
        c[j] /= last
    for j in range(N):
        anc[i, j] = _inverse_cdf(c, u[j])


@njit_cached(parallel=True)
def local_weights_resample(x, ll, dead, idx, rho, u, limit, anc, mean, var, ess, logz, var_f):
    """Local weights, the local estimate and the local ancestors of every component.

    For component i (docs/method.md#local-particle-filter)::

        lambda_i^j = sum_m rho[i, m] ll[j, idx[i, m]]       (the tapered local log-likelihood)
        w_i^j      = exp(lambda_i^j) / sum_k exp(lambda_i^k)
        anc[i, j]  = F_i^{-1}(u_j),  F_i the CDF of w_i      (one set of uniforms u for every i)

    Parameters
    ----------
    x : (N, d_x) forecast particles.
    ll : (N, d_y) per-observation log-likelihood terms log g_k(y_k | x^j) (0 for a missing y_k).
    dead : (N,) bool, particles that get weight 0 everywhere (non-finite after the move).
    idx, rho : (d_x, m) local observation indices and taper weights (rho = 0: padding).
    u : (N,) uniforms in [0, 1) of the resampler.
    limit : a finite |lambda| above it is not resolved in float64 (the component fails).

    Outputs (written): ``anc`` (d_x, N) int64; ``mean``, ``var`` (d_x,) the locally weighted mean
    and variance of x[:, i]; ``var_f`` (d_x,) the equally weighted (forecast) variance of the
    live particles' x[:, i] (where the live weights are all equal, ``var`` and ``mean`` are
    exactly ``var_f`` and that mean, and ``ess`` the number of live particles); ``ess`` (d_x,) 1 / sum_j (w_i^j)^2, 0 where the component failed
    (no particle with a positive finite weight, or |lambda| > limit); ``logz`` (d_x,)
    log (1/N) sum_j exp(lambda_i^j), the local log normaliser (a diagnostic, not a likelihood).
    """
    for i in prange(x.shape[1]):
        _weights_at(x, ll, dead, idx, rho, u, limit, anc, mean, var, ess, logz, var_f, i)


@njit_cached
def local_weights_resample_serial(x, ll, dead, idx, rho, u, limit, anc, mean, var, ess, logz,
                                  var_f):  # fmt: skip
    """:func:`local_weights_resample` on the calling thread (the same numbers bit for bit),
    without starting numba's threading layer."""
    for i in range(x.shape[1]):
        _weights_at(x, ll, dead, idx, rho, u, limit, anc, mean, var, ess, logz, var_f, i)


@njit_cached
def _assemble_at(x, anc, half, ring, out, j):
    """Particle j of :func:`local_assemble`."""
    d_x = x.shape[1]
    for i in range(d_x):
        a0 = anc[i, j]
        if half == 0:
            out[j, i] = x[a0, i]
            continue
        s = 0.0
        n = 0
        same = True
        for off in range(-half, half + 1):
            l = i + off
            if ring:
                l %= d_x
            elif l < 0 or l >= d_x:
                continue
            a = anc[l, j]
            if a != a0:
                same = False
            s += x[a, i]
            n += 1
        out[j, i] = x[a0, i] if same else s / n


@njit_cached(parallel=True)
def local_assemble(x, anc, half, ring, out):
    """The analysis particles from the local ancestors, smoothed over 2 ``half`` + 1 components.

    out[j, i] = mean over l in {i - half, ..., i + half} of x[anc[l, j], i]; neighbours l wrap on
    a ring and are clipped on a line. Where every l names the same ancestor a, out[j, i] is
    x[a, i] itself (so equal ancestors everywhere give exactly the global resampling). ``half`` = 0
    is plain local resampling, out[j, i] = x[anc[i, j], i].
    x (N, d_x), anc (d_x, N) int64, out (N, d_x).
    """
    for j in prange(x.shape[0]):
        _assemble_at(x, anc, half, ring, out, j)


@njit_cached
def local_assemble_serial(x, anc, half, ring, out):
    """:func:`local_assemble` on the calling thread (the same numbers bit for bit)."""
    for j in range(x.shape[0]):
        _assemble_at(x, anc, half, ring, out, j)


@njit_cached
def _jitter_at(out, sd, states, j):
    """Particle j of :func:`local_jitter`."""
    s0, s1, s2, s3 = states[j, 0], states[j, 1], states[j, 2], states[j, 3]
    for i in range(out.shape[1]):
        z, s0, s1, s2, s3 = std_normal(s0, s1, s2, s3)
        out[j, i] += sd[i] * z
    states[j, 0], states[j, 1], states[j, 2], states[j, 3] = s0, s1, s2, s3


@njit_cached(parallel=True)
def local_jitter(out, sd, states):
    """out[j, i] += sd[i] * xi_{j,i}, xi standard normals from particle j's stream states[j]."""
    for j in prange(out.shape[0]):
        _jitter_at(out, sd, states, j)


@njit_cached
def local_jitter_serial(out, sd, states):
    """:func:`local_jitter` on the calling thread (the same numbers bit for bit)."""
    for j in range(out.shape[0]):
        _jitter_at(out, sd, states, j)


@njit_cached
def _adjust_at(anc, i):
    """Component i of :func:`minimise_adjustment`."""
    N = anc.shape[1]
    c = np.zeros(N, dtype=np.int64)
    for j in range(N):
        c[anc[i, j]] += 1
    a = 0  # the next ancestor with a spare copy
    spare = c[0] - 1 if c[0] > 0 else 0
    for s in range(N):
        if c[s] > 0:
            anc[i, s] = s
            continue
        while spare <= 0:
            a += 1
            spare = c[a] - 1 if c[a] > 0 else 0
        anc[i, s] = a
        spare -= 1


@njit_cached(parallel=True)
def minimise_adjustment(anc):
    """Reassign each component's ancestors so that every surviving particle keeps its own slot.

    For component i with ancestor counts c_a = #{j : anc[i, j] = a} (docs/method.md#lpf-ancestry)::

        anc[i, a] = a                 for every a with c_a >= 1
        the c_a - 1 further copies of each a (a increasing) fill the slots s with c_s = 0
        (s increasing)

    The multiset of ancestors, hence the local analysis, is unchanged; the assignment depends on
    the counts only, so neighbouring components with equal counts get the same ancestors, and a
    component whose weights are equal (all c_a = 1 under systematic resampling) keeps every
    particle in place. anc (d_x, N) int64, rewritten in place.
    """
    for i in prange(anc.shape[0]):
        _adjust_at(anc, i)


@njit_cached
def minimise_adjustment_serial(anc):
    """:func:`minimise_adjustment` on the calling thread (the same numbers bit for bit)."""
    for i in range(anc.shape[0]):
        _adjust_at(anc, i)
