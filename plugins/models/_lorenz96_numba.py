"""Fused numba kernels for stochastic Lorenz-96 (docs/method.md#lorenz96, docs/performance.md#speed).

One call advances every particle over a whole observation window, the particles spread over numba's
threads (docs/performance.md#threads). A particle's state sits in a padded buffer (two halo cells
on the left, one on the right), so the drift loop uses shifted slices and vectorises. Particle i
draws its Gaussians from its own stream ``states[i]`` (:mod:`cpfw.streams`; the caller seeds the
streams from the filter's Generator once per window), so the numbers do not depend on the threads.

The barrier kernels multiply by H over tiles of particles fixed by N alone (:func:`barrier_tiles`):
a tile is one thread's work, and a product over a tile is computed the same way whichever thread
runs it, so the results are the same bits for any thread count.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from cpfw._jitcache import njit_cached
from cpfw.streams import std_normal

from ._sgemm_packed import MR, gemm_packed

#: Fewest particles in a barrier tile: BLAS products over fewer rows lose more speed (measured on 2
#: cores, d_x = 400, float32: 79 GFLOP/s over 100 rows, 60 over 50, 34 over 16) than a thread gains.
TILE_ROWS = 64


#: Entries of R below this go to the float32 product E^T R as 0. A product in the subnormal range
#: (below 1.2e-38) costs a microcode assist per multiply; a particle deep inside the barrier's
#: switch (zeta = expit(k (J - p)) ~ 1e-40) made its whole row of E^T R crawl. The dropped share
#: of E^T R is below R_FLUSH d_o max|E| (5e-21 for the paper's H), far under the double rounding
#: of the drift it is added to, and an E entry above 1.2e-18 times an R entry above R_FLUSH
#: stays normal. D^T R uses the unflushed double R.
R_FLUSH = 1e-20


def barrier_tiles(n: int) -> int:
    """Number of tiles of the barrier kernels for ``n`` particles: n // TILE_ROWS, at least 1."""
    return max(1, n // TILE_ROWS)


@njit_cached
def _fill_halo(buf, d):
    buf[0] = buf[d]
    buf[1] = buf[d + 1]
    buf[d + 2] = buf[2]


@njit_cached
def l96_drift_numba(x, F):
    """Lorenz-96 drift for a batch (N, d); used by tests against the np.roll reference."""
    n, d = x.shape
    out = np.empty_like(x)
    buf = np.empty(d + 3)
    for i in range(n):
        for k in range(d):
            buf[k + 2] = x[i, k]
        _fill_halo(buf, d)
        for k in range(d):
            out[i, k] = buf[k + 1] * (buf[k + 3] - buf[k]) - buf[k + 2] + F
    return out


@njit_cached
def _em_particle(x, states, i, n_steps, h, F, sq, noise):
    """Particle i's Euler-Maruyama window, in place on ``x[i]`` and its stream ``states[i]``."""
    d = x.shape[1]
    buf = np.empty(d + 3)
    a = np.empty(d)
    for k in range(d):  # loops, not slices assigned from arrays: numba compiles those slowly
        buf[k + 2] = x[i, k]
    s0, s1, s2, s3 = states[i, 0], states[i, 1], states[i, 2], states[i, 3]
    for _ in range(n_steps):
        _fill_halo(buf, d)
        for k in range(d):
            a[k] = buf[k + 1] * (buf[k + 3] - buf[k]) - buf[k + 2] + F
        if noise:
            for k in range(d):
                z, s0, s1, s2, s3 = std_normal(s0, s1, s2, s3)
                buf[k + 2] += h * a[k] + sq * z
        else:
            for k in range(d):
                buf[k + 2] += h * a[k]
    for k in range(d):
        x[i, k] = buf[k + 2]
    states[i, 0], states[i, 1], states[i, 2], states[i, 3] = s0, s1, s2, s3


@njit_cached(parallel=True)
def l96_em_window(x, n_steps, h, F, sigma, states, noise):
    """Euler-Maruyama over ``n_steps`` steps of size ``h``, in place on ``x`` (N, d).

    Particles run in parallel (numba threads); particle i draws from its stream ``states[i]``
    (:mod:`cpfw.streams`, updated in place) in the order step, component.
    """
    sq = sigma * np.sqrt(h)
    for i in prange(x.shape[0]):
        _em_particle(x, states, i, n_steps, h, F, sq, noise)


@njit_cached
def l96_em_window_serial(x, n_steps, h, F, sigma, states, noise):
    """:func:`l96_em_window` on the calling thread alone, the same numbers bit for bit: for a
    window too small for threads (docs/performance.md#threads-under-load), without starting
    numba's threading layer."""
    sq = sigma * np.sqrt(h)
    for i in range(x.shape[0]):
        _em_particle(x, states, i, n_steps, h, F, sq, noise)


@njit_cached
def draw_normals(states, m):
    """Draw ``m`` standard normals from each stream of ``states`` (the kernels' RNG cost alone)."""
    s = 0.0
    for i in range(states.shape[0]):
        s0, s1, s2, s3 = states[i, 0], states[i, 1], states[i, 2], states[i, 3]
        for _ in range(m):
            z, s0, s1, s2, s3 = std_normal(s0, s1, s2, s3)
            s += z
        states[i, 0], states[i, 1], states[i, 2], states[i, 3] = s0, s1, s2, s3
    return s


# -- the barrier constraint (docs/method.md#barrier), fused -----------------------------------------
@njit_cached
def _expit(z):
    if z >= 0.0:
        return 1.0 / (1.0 + np.exp(-z))
    e = np.exp(z)
    return e / (1.0 + e)


@njit_cached
def _barrier_force(x, HT, H, w, c, coef, k, p, Q, R, U):
    """U = coef * zeta * H^T W (c - H x) per particle (W = diag(w)), into U (N, d).

    zeta = expit(k (J - p)), J = 1/2 sum_o w_o (c_o - (H x)_o)^2; Q, R are (N, d_o) scratch.
    """
    np.dot(x, HT, Q)
    n, d_o = Q.shape
    for i in range(n):
        J = 0.0
        for o in range(d_o):
            r = c[o] - Q[i, o]
            wr = w[o] * r
            J += r * wr
            R[i, o] = wr
        z = coef * _expit(k * (0.5 * J - p))
        for o in range(d_o):
            R[i, o] *= z
    np.dot(R, H, U)


@njit_cached
def l96_barrier_drift(x, F, H, w, c, coef, k, p):
    """Lorenz-96 drift plus the barrier drift for a batch (N, d) at centre c (d_o,); for tests."""
    n, d = x.shape
    d_o = H.shape[0]
    HT = np.ascontiguousarray(H.T)
    Q = np.empty((n, d_o))
    R = np.empty((n, d_o))
    U = np.empty((n, d))
    _barrier_force(x, HT, H, w, c, coef, k, p, Q, R, U)
    return l96_drift_numba(x, F) + U


@njit_cached
def _draws_minor(states, ZT):
    """Particle i's d Gaussians of one step from its stream ``states[i]``, in order m, into
    column i of ``ZT`` (d, n): the particle-minor kernels' draws."""
    d, n = ZT.shape
    for i in range(n):
        s0, s1, s2, s3 = states[i, 0], states[i, 1], states[i, 2], states[i, 3]
        for m in range(d):
            z, s0, s1, s2, s3 = std_normal(s0, s1, s2, s3)
            ZT[m, i] = z
        states[i, 0], states[i, 1], states[i, 2], states[i, 3] = s0, s1, s2, s3


@njit_cached
def _girsanov_minor(U, ZT, sigma, h, lw, logw):
    """One step's Girsanov term of the barrier drift u = U (d, n), v = u / sigma:
    log w_i -= sum_m sqrt(h) v_mi Z_mi + h v_mi^2 / 2 (docs/method.md#guided-barrier), summed in
    order m; ``lw`` (n,) scratch."""
    d, n = U.shape
    sqh = np.sqrt(h)
    lw[:] = 0.0
    for m in range(d):
        um, zt = U[m], ZT[m]
        for i in range(n):
            v = um[i] / sigma
            lw[i] += sqh * v * zt[i] + 0.5 * h * v * v
    for i in range(n):
        logw[i] -= lw[i]


@njit_cached
def _centre(c, c0, c1, s):
    """c = c0 + s (c1 - c0) in place: the moving centre at the fraction s of the window."""
    for o in range(c.size):
        c[o] = c0[o] + s * (c1[o] - c0[o])


@njit_cached
def _barrier_tile(x, states, n_steps, h, F, sigma, H, HT, w, c0, c1, coef, k, p, noise, logw):
    """One tile's window of :func:`l96_barrier_window` (x, states, logw: the tile's rows).

    Particle-minor as :func:`_mixed_tile`: the states held as ``XT[m, i] = x[i, m]`` (d, n),
    the products ``QT = H X^T`` and ``UT = H^T R^T``, every other pass a loop over particles.
    Each particle's arithmetic is the row-wise form's, term for term and in the same order.
    """
    n, d = x.shape
    d_o = H.shape[0]
    XT = np.empty((d, n))
    for i in range(n):
        for m in range(d):
            XT[m, i] = x[i, m]
    QT = np.empty((d_o, n))
    RT = np.empty((d_o, n))
    UT = np.empty((d, n))
    A = np.empty((d, n))
    ZT = np.empty((d, n))
    J = np.empty(n)
    zeta = np.empty(n)
    lw = np.empty(n)
    c = np.empty(d_o)
    girsanov = logw.size > 0
    sq = sigma * np.sqrt(h)
    for j in range(n_steps):
        _centre(c, c0, c1, j / n_steps)
        np.dot(H, XT, QT)
        J[:] = 0.0
        for o in range(d_o):  # r = c - H x, J = sum_o w_o r_o^2 in order o
            co, wo = c[o], w[o]
            qo, ro = QT[o], RT[o]
            for i in range(n):
                r = co - qo[i]
                wr = wo * r
                J[i] += r * wr
                ro[i] = wr
        for i in range(n):
            zeta[i] = coef * _expit(k * (0.5 * J[i] - p))
        for o in range(d_o):  # R = coef zeta W r
            ro = RT[o]
            for i in range(n):
                ro[i] *= zeta[i]
        np.dot(HT, RT, UT)
        if noise:
            _draws_minor(states, ZT)
        if girsanov:
            _girsanov_minor(UT, ZT, sigma, h, lw, logw)
        for m in range(d):  # the drift plus the barrier's
            xl2 = XT[m - 2 if m >= 2 else m - 2 + d]
            xl1 = XT[m - 1 if m >= 1 else d - 1]
            xr1 = XT[m + 1 if m + 1 < d else 0]
            xm, am, ut = XT[m], A[m], UT[m]
            for i in range(n):
                am[i] = xl1[i] * (xr1[i] - xl2[i]) - xm[i] + F + ut[i]
        for m in range(d):
            xm, am = XT[m], A[m]
            if noise:
                zt = ZT[m]
                for i in range(n):
                    xm[i] = xm[i] + h * am[i] + sq * zt[i]
            else:
                for i in range(n):
                    xm[i] = xm[i] + h * am[i]
    for i in range(n):
        for m in range(d):
            x[i, m] = XT[m, i]


@njit_cached(parallel=True)
def l96_barrier_window(
    x, n_steps, h, F, sigma, H, w, c0, c1, coef, k, p, states, noise, n_tiles, logw
):
    """Euler-Maruyama with the moving-centre barrier over one window, in place on ``x`` (N, d).

    Step j (left end t0 + j h) uses the centre c = c0 + (j / n_steps) (c1 - c0) and the drift
    a(x) + coef * zeta(x) H^T W (c - H x), coef = mu sigma^2. The particles are cut into
    ``n_tiles`` fixed tiles (:func:`barrier_tiles`) that run in parallel; within a tile the loop
    is step-major, with the two products with H as matrix products over the tile (BLAS).
    Particle i draws from ``states[i]`` in the order step, component.

    ``logw`` (N,) or empty: with N entries (the guided barrier, docs/method.md#guided-barrier),
    the Girsanov log-weight of each path, sum_j -sqrt(h) <v_j, Z_j> - h |v_j|^2 / 2 with
    v = u / sigma the barrier drift over sigma, is subtracted from it.
    """
    n = x.shape[0]
    HT = np.ascontiguousarray(H.T)
    for t in prange(n_tiles):
        a = t * n // n_tiles
        b = (t + 1) * n // n_tiles
        lw = logw[a:b] if logw.size else logw
        _barrier_tile(
            x[a:b], states[a:b], n_steps, h, F, sigma, H, HT, w, c0, c1, coef, k, p, noise, lw
        )


@njit_cached
def l96_barrier_window_serial(
    x, n_steps, h, F, sigma, H, w, c0, c1, coef, k, p, states, noise, n_tiles, logw
):
    """:func:`l96_barrier_window` with its tiles one after the other on the calling thread (the
    same numbers bit for bit), without starting numba's threading layer."""
    n = x.shape[0]
    HT = np.ascontiguousarray(H.T)
    for t in range(n_tiles):
        a = t * n // n_tiles
        b = (t + 1) * n // n_tiles
        lw = logw[a:b] if logw.size else logw
        _barrier_tile(
            x[a:b], states[a:b], n_steps, h, F, sigma, H, HT, w, c0, c1, coef, k, p, noise, lw
        )


@njit_cached
def _mixed_tile(
    x, states, n_steps, h, F, sigma, col, dval, E32, ET32, Ep, ETp, w, c0, c1, coef, k, p, noise,
    logw,
):  # fmt: skip
    """One tile's window of :func:`l96_barrier_window_mixed` (x, states, logw: the tile's rows).

    The tile's states are held particle-minor, ``XT[m, i] = x[i, m]`` (d, n), so that every pass
    of a step (the residuals, J, the D gathers and scatters, the Lorenz-96 drift, the update) is a
    loop over the particles on contiguous rows, and the two float32 products are
    ``QT = E X^T`` (d_o, n) and ``UT = E^T R^T`` (d, n): in that layout BLAS packs the small
    varying operand and streams the fixed E, the faster arrangement (docs/performance.md#speed).
    Each particle's arithmetic is that of the row-wise form, term for term and in the same order
    (J summed over o in order, the drift, then E^T R, then D^T R); only the float32 products'
    rounding depends on the layout. Particle i draws its step's d Gaussians from ``states[i]``
    in order m, as every kernel here. With ``Ep``, ``ETp`` (E and E^T packed once,
    :func:`~cpfw_plugins.models._sgemm_packed.pack_rows`) the products run the packed
    micro-kernel (:func:`~cpfw_plugins.models._sgemm_packed.gemm_packed`, QT and UT padded to
    whole row blocks), otherwise (both empty) BLAS.
    """
    n, d = x.shape
    d_o = col.size
    packed = Ep.shape[0] > 0
    rows_q = -(-d_o // MR) * MR if packed else d_o
    rows_u = -(-d // MR) * MR if packed else d
    XT = np.empty((d, n))
    X32 = np.empty((d, n), dtype=np.float32)
    for i in range(n):
        for m in range(d):
            XT[m, i] = x[i, m]
            X32[m, i] = x[i, m]
    QT = np.empty((rows_q, n), dtype=np.float32)
    RT = np.empty((d_o, n))
    R32 = np.empty((d_o, n), dtype=np.float32)
    UT = np.empty((rows_u, n), dtype=np.float32)
    A = np.empty((d, n))
    ZT = np.empty((d, n))
    J = np.empty(n)
    zeta = np.empty(n)
    lw = np.empty(n)
    c = np.empty(d_o)
    girsanov = logw.size > 0
    Ub = np.empty((d, n)) if girsanov else np.empty((0, n))
    sq = sigma * np.sqrt(h)
    for j in range(n_steps):
        _centre(c, c0, c1, j / n_steps)
        if packed:
            gemm_packed(Ep, X32, QT)
        else:
            np.dot(E32, X32, QT)
        J[:] = 0.0
        for o in range(d_o):  # r = c - D x - E x, J = sum_o w_o r_o^2 in order o
            co, dv, wo = c[o], dval[o], w[o]
            xo = XT[col[o]]
            qo = QT[o]
            ro = RT[o]
            for i in range(n):
                r = co - dv * xo[i] - np.float64(qo[i])
                wr = wo * r
                J[i] += r * wr
                ro[i] = wr
        for i in range(n):
            zeta[i] = coef * _expit(k * (0.5 * J[i] - p))
        for o in range(d_o):  # R = coef zeta W r; its float32 copy (R_FLUSH)
            ro = RT[o]
            r32 = R32[o]
            for i in range(n):
                v = zeta[i] * ro[i]
                ro[i] = v
                r32[i] = v if abs(v) >= R_FLUSH else 0.0
        if packed:
            gemm_packed(ETp, R32, UT)
        else:
            np.dot(ET32, R32, UT)
        if noise:
            _draws_minor(states, ZT)
        if girsanov:  # u = E^T R + D^T R alone, then its Girsanov term and a + u
            for m in range(d):
                ub, ut = Ub[m], UT[m]
                for i in range(n):
                    ub[i] = np.float64(ut[i])
            for o in range(d_o):
                ub, ro, dv = Ub[col[o]], RT[o], dval[o]
                for i in range(n):
                    ub[i] += dv * ro[i]
            _girsanov_minor(Ub, ZT, sigma, h, lw, logw)
        for m in range(d):  # the drift (plus E^T R unless guided), particle-minor
            xl2 = XT[m - 2 if m >= 2 else m - 2 + d]
            xl1 = XT[m - 1 if m >= 1 else d - 1]
            xr1 = XT[m + 1 if m + 1 < d else 0]
            xm = XT[m]
            am = A[m]
            if girsanov:
                ub = Ub[m]
                for i in range(n):
                    am[i] = xl1[i] * (xr1[i] - xl2[i]) - xm[i] + F + ub[i]
            else:
                ut = UT[m]
                for i in range(n):
                    am[i] = xl1[i] * (xr1[i] - xl2[i]) - xm[i] + F + np.float64(ut[i])
        if not girsanov:
            for o in range(d_o):  # the D^T R scatter
                am, ro, dv = A[col[o]], RT[o], dval[o]
                for i in range(n):
                    am[i] += dv * ro[i]
        for m in range(d):
            xm, am, x32 = XT[m], A[m], X32[m]
            if noise:
                zt = ZT[m]
                for i in range(n):
                    v = xm[i] + h * am[i] + sq * zt[i]
                    xm[i] = v
                    x32[i] = v
            else:
                for i in range(n):
                    v = xm[i] + h * am[i]
                    xm[i] = v
                    x32[i] = v
    for i in range(n):
        for m in range(d):
            x[i, m] = XT[m, i]


@njit_cached(parallel=True)
def l96_barrier_window_mixed(
    x, n_steps, h, F, sigma, col, dval, E32, ET32, Ep, ETp, w, c0, c1, coef, k, p, states, noise,
    n_tiles, logw,
):  # fmt: skip
    """:func:`l96_barrier_window` with H = D + E split, the E products in float32.

    D keeps one entry per row, ``dval[o]`` at column ``col[o]``; E (``E32`` (d_o, d), ``ET32``
    its transpose, float32, zero at the D entries) is the rest; ``Ep``, ``ETp`` are E and E^T
    packed for the micro-kernel (``_sgemm_packed.pack_rows``), or both empty ((0, 0, MR)) for
    BLAS products. Per step, in double except the two float32 matrix products over the tile:

        r = c - D x - E x,   J = 1/2 sum_o w_o r_o^2,   R = coef expit(k (J - p)) W r,
        u = D^T R + E^T R,

    D x and D^T R as O(d_o) gathers/scatters. Same tiles, threads, draw order and ``logw`` as
    :func:`l96_barrier_window`; the error of the float32 products is bounded in the Barrier
    docstring (``precision``).
    """
    n = x.shape[0]
    for t in prange(n_tiles):
        a = t * n // n_tiles
        b = (t + 1) * n // n_tiles
        lw = logw[a:b] if logw.size else logw
        _mixed_tile(
            x[a:b], states[a:b], n_steps, h, F, sigma, col, dval, E32, ET32, Ep, ETp, w, c0, c1,
            coef, k, p, noise, lw,
        )  # fmt: skip


@njit_cached
def l96_barrier_window_mixed_serial(
    x, n_steps, h, F, sigma, col, dval, E32, ET32, Ep, ETp, w, c0, c1, coef, k, p, states, noise,
    n_tiles, logw,
):  # fmt: skip
    """:func:`l96_barrier_window_mixed` with its tiles one after the other on the calling thread
    (the same numbers bit for bit), without starting numba's threading layer."""
    n = x.shape[0]
    for t in range(n_tiles):
        a = t * n // n_tiles
        b = (t + 1) * n // n_tiles
        lw = logw[a:b] if logw.size else logw
        _mixed_tile(
            x[a:b], states[a:b], n_steps, h, F, sigma, col, dval, E32, ET32, Ep, ETp, w, c0, c1,
            coef, k, p, noise, lw,
        )  # fmt: skip


@njit_cached
def l96_barrier_drift_mixed(x, F, col, dval, E32, ET32, w, c, coef, k, p):
    """:func:`l96_barrier_drift` by the split of :func:`l96_barrier_window_mixed`; for tests."""
    n, d = x.shape
    d_o = col.size
    Q = np.dot(x.astype(np.float32), ET32)
    R = np.empty((n, d_o))
    for i in range(n):
        J = 0.0
        for o in range(d_o):
            r = c[o] - dval[o] * x[i, col[o]] - np.float64(Q[i, o])
            R[i, o] = w[o] * r
            J += r * R[i, o]
        z = coef * _expit(k * (0.5 * J - p))
        for o in range(d_o):
            R[i, o] *= z
    U = np.dot(R.astype(np.float32), E32).astype(np.float64)
    for i in range(n):
        for o in range(d_o):
            U[i, col[o]] += dval[o] * R[i, o]
    return l96_drift_numba(x, F) + U


@njit_cached
def _csr_particle(x, states, i, n_steps, h, F, sq, indptr, indices, data, w, c0, c1, coef, k, p,
                  noise):  # fmt: skip
    """Particle i's window of :func:`l96_barrier_window_csr`, in place on ``x[i]``, ``states[i]``."""
    d = x.shape[1]
    d_o = indptr.size - 1
    buf = np.empty(d + 3)
    u = np.empty(d)
    r = np.empty(d_o)
    for m in range(d):  # loops, not slices assigned from arrays (k is the barrier's steepness)
        buf[m + 2] = x[i, m]
    s0, s1, s2, s3 = states[i, 0], states[i, 1], states[i, 2], states[i, 3]
    for j in range(n_steps):
        s = j / n_steps
        J = 0.0
        for o in range(d_o):
            q = 0.0
            for e in range(indptr[o], indptr[o + 1]):
                q += data[e] * buf[indices[e] + 2]
            ro = c0[o] + s * (c1[o] - c0[o]) - q
            r[o] = w[o] * ro
            J += ro * r[o]
        z = coef * _expit(k * (0.5 * J - p))
        u[:] = 0.0
        for o in range(d_o):
            zr = z * r[o]
            for e in range(indptr[o], indptr[o + 1]):
                u[indices[e]] += data[e] * zr
        _fill_halo(buf, d)
        for m in range(d):
            u[m] += buf[m + 1] * (buf[m + 3] - buf[m]) - buf[m + 2] + F
        if noise:
            for m in range(d):
                g, s0, s1, s2, s3 = std_normal(s0, s1, s2, s3)
                buf[m + 2] += h * u[m] + sq * g
        else:
            for m in range(d):
                buf[m + 2] += h * u[m]
    for m in range(d):
        x[i, m] = buf[m + 2]
    states[i, 0], states[i, 1], states[i, 2], states[i, 3] = s0, s1, s2, s3


@njit_cached(parallel=True)
def l96_barrier_window_csr(
    x, n_steps, h, F, sigma, indptr, indices, data, w, c0, c1, coef, k, p, states, noise
):
    """:func:`l96_barrier_window` for a sparse H in CSR form (indptr, indices, data), d_o rows.

    O(nnz(H)) per particle-step instead of two dense products; particle-major and parallel over
    particles like :func:`l96_em_window`, particle i drawing from ``states[i]``.
    """
    sq = sigma * np.sqrt(h)
    for i in prange(x.shape[0]):
        _csr_particle(
            x, states, i, n_steps, h, F, sq, indptr, indices, data, w, c0, c1, coef, k, p, noise
        )


@njit_cached
def l96_barrier_window_csr_serial(
    x, n_steps, h, F, sigma, indptr, indices, data, w, c0, c1, coef, k, p, states, noise
):
    """:func:`l96_barrier_window_csr` on the calling thread alone (the same numbers bit for bit),
    without starting numba's threading layer."""
    sq = sigma * np.sqrt(h)
    for i in range(x.shape[0]):
        _csr_particle(
            x, states, i, n_steps, h, F, sq, indptr, indices, data, w, c0, c1, coef, k, p, noise
        )


@njit_cached(inline="always")
def _rk4_stage(buf, d, F, h, W, out):
    """out = h a(buf) + W for the state in ``buf`` (halo filled here)."""
    _fill_halo(buf, d)
    for m in range(d):
        out[m] = h * (buf[m + 1] * (buf[m + 3] - buf[m]) - buf[m + 2] + F) + W[m]


@njit_cached
def _rk4_particle(x, states, i, n_steps, h, F, sigma, noise):
    """Particle i's window of :func:`l96_rk4_window`, in place on ``x[i]`` and ``states[i]``."""
    d = x.shape[1]
    sqh = np.sqrt(h)
    X = x[i].copy()
    buf = np.empty(d + 3)
    W = np.zeros(d)
    k = np.empty(d)
    acc = np.empty(d)
    s0, s1, s2, s3 = states[i, 0], states[i, 1], states[i, 2], states[i, 3]
    for _ in range(n_steps):
        if noise:
            for m in range(d):
                z, s0, s1, s2, s3 = std_normal(s0, s1, s2, s3)
                W[m] = sqh * (sigma * z)
        for m in range(d):
            buf[m + 2] = X[m]
        _rk4_stage(buf, d, F, h, W, k)
        for m in range(d):
            acc[m] = k[m]
            buf[m + 2] = X[m] + 0.5 * k[m]
        _rk4_stage(buf, d, F, h, W, k)
        for m in range(d):
            acc[m] += 2.0 * k[m]
            buf[m + 2] = X[m] + 0.5 * k[m]
        _rk4_stage(buf, d, F, h, W, k)
        for m in range(d):
            acc[m] += 2.0 * k[m]
            buf[m + 2] = X[m] + k[m]
        _rk4_stage(buf, d, F, h, W, k)
        for m in range(d):
            acc[m] += k[m]
            X[m] += acc[m] / 6.0
    for m in range(d):
        x[i, m] = X[m]
    states[i, 0], states[i, 1], states[i, 2], states[i, 3] = s0, s1, s2, s3


@njit_cached(parallel=True)
def l96_rk4_window(x, n_steps, h, F, sigma, states, noise):
    """Runge-Kutta 4 over ``n_steps`` steps of size ``h``, in place on ``x`` (N, d).

    With ``noise``, the additive-noise stochastic RK4 (Hansen & Penland): one increment
    W_j = sqrt(h) sigma Z_j per step, added to every stage. Particles run in parallel; particle i
    draws Z_j from ``states[i]`` in the order step, component, as the generic ``rk4`` kernel does.
    """
    for i in prange(x.shape[0]):
        _rk4_particle(x, states, i, n_steps, h, F, sigma, noise)


@njit_cached
def l96_rk4_window_serial(x, n_steps, h, F, sigma, states, noise):
    """:func:`l96_rk4_window` on the calling thread alone (the same numbers bit for bit), without
    starting numba's threading layer."""
    for i in range(x.shape[0]):
        _rk4_particle(x, states, i, n_steps, h, F, sigma, noise)
