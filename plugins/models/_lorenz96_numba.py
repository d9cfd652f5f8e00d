"""Fused numba kernels for stochastic Lorenz-96 (docs/method.md#lorenz96, docs/performance.md#speed).

One call advances every particle over a whole observation window. Particles are processed one by
one with their state in a padded buffer (two halo cells on the left, one on the right), so the
drift loop uses shifted slices and vectorises; the Gaussian draws come from the numpy Generator
passed in, in the order particle, step, component.
"""

from __future__ import annotations

import numpy as np

from cpfw._jitcache import njit_cached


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
        buf[2 : d + 2] = x[i]
        _fill_halo(buf, d)
        for k in range(d):
            out[i, k] = buf[k + 1] * (buf[k + 3] - buf[k]) - buf[k + 2] + F
    return out


@njit_cached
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


@njit_cached
def draw_normals(n, rng):
    """Draw ``n`` standard normals one by one from ``rng`` (the kernel's RNG path alone)."""
    s = 0.0
    for _ in range(n):
        s += rng.standard_normal()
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
def l96_barrier_window(x, n_steps, h, F, sigma, H, w, c0, c1, coef, k, p, rng, noise):
    """Euler-Maruyama with the moving-centre barrier over one window, in place on ``x`` (N, d).

    Step j (left end t0 + j h) uses the centre c = c0 + (j / n_steps) (c1 - c0) and the drift
    a(x) + coef * zeta(x) H^T W (c - H x), coef = mu sigma^2. The two products with H run as
    matrix products over all particles (BLAS), so the loop is step-major; the Gaussian draws come
    from ``rng`` in the order step, particle, component.
    """
    n, d = x.shape
    d_o = H.shape[0]
    HT = np.ascontiguousarray(H.T)
    Q = np.empty((n, d_o))
    R = np.empty((n, d_o))
    U = np.empty((n, d))
    c = np.empty(d_o)
    buf = np.empty(d + 3)
    sq = sigma * np.sqrt(h)
    for j in range(n_steps):
        s = j / n_steps
        for o in range(d_o):
            c[o] = c0[o] + s * (c1[o] - c0[o])
        _barrier_force(x, HT, H, w, c, coef, k, p, Q, R, U)
        for i in range(n):
            buf[2 : d + 2] = x[i]
            _fill_halo(buf, d)
            if noise:
                for m in range(d):
                    a = buf[m + 1] * (buf[m + 3] - buf[m]) - buf[m + 2] + F + U[i, m]
                    x[i, m] = buf[m + 2] + h * a + sq * rng.standard_normal()
            else:
                for m in range(d):
                    a = buf[m + 1] * (buf[m + 3] - buf[m]) - buf[m + 2] + F + U[i, m]
                    x[i, m] = buf[m + 2] + h * a


@njit_cached
def l96_barrier_window_mixed(
    x, n_steps, h, F, sigma, col, dval, E32, ET32, w, c0, c1, coef, k, p, rng, noise
):
    """:func:`l96_barrier_window` with H = D + E split, the E products in float32.

    D keeps one entry per row, ``dval[o]`` at column ``col[o]``; E (``E32`` (d_o, d), ``ET32``
    its transpose, float32, zero at the D entries) is the rest. Per step, in double except the
    two float32 matrix products over all particles:

        r = c - D x - E x,   J = 1/2 sum_o w_o r_o^2,   R = coef expit(k (J - p)) W r,
        u = D^T R + E^T R,

    D x and D^T R as O(d_o) gathers/scatters. Same step-major loop and draw order (step,
    particle, component) as :func:`l96_barrier_window`; the error of the float32 products is
    bounded in the Barrier docstring (``precision``).
    """
    n, d = x.shape
    d_o = col.size
    X32 = np.empty((n, d), dtype=np.float32)
    Q = np.empty((n, d_o), dtype=np.float32)
    R32 = np.empty((n, d_o), dtype=np.float32)
    U = np.empty((n, d), dtype=np.float32)
    Rd = np.empty((n, d_o))
    c = np.empty(d_o)
    buf = np.empty(d + 3)
    u = np.empty(d)
    sq = sigma * np.sqrt(h)
    for i in range(n):
        for m in range(d):
            X32[i, m] = x[i, m]
    for j in range(n_steps):
        s = j / n_steps
        for o in range(d_o):
            c[o] = c0[o] + s * (c1[o] - c0[o])
        np.dot(X32, ET32, Q)
        for i in range(n):
            J = 0.0
            for o in range(d_o):
                r = c[o] - dval[o] * x[i, col[o]] - np.float64(Q[i, o])
                wr = w[o] * r
                J += r * wr
                Rd[i, o] = wr
            z = coef * _expit(k * (0.5 * J - p))
            for o in range(d_o):
                v = z * Rd[i, o]
                Rd[i, o] = v
                R32[i, o] = v
        np.dot(R32, E32, U)
        for i in range(n):
            buf[2 : d + 2] = x[i]
            _fill_halo(buf, d)
            for m in range(d):  # vectorised: drift plus E^T R, then the D^T R scatter
                u[m] = buf[m + 1] * (buf[m + 3] - buf[m]) - buf[m + 2] + F + np.float64(U[i, m])
            for o in range(d_o):
                u[col[o]] += dval[o] * Rd[i, o]
            if noise:
                for m in range(d):
                    u[m] = buf[m + 2] + h * u[m] + sq * rng.standard_normal()
            else:
                for m in range(d):
                    u[m] = buf[m + 2] + h * u[m]
            for m in range(d):
                x[i, m] = u[m]
                X32[i, m] = u[m]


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
def l96_barrier_window_csr(
    x, n_steps, h, F, sigma, indptr, indices, data, w, c0, c1, coef, k, p, rng, noise
):
    """:func:`l96_barrier_window` for a sparse H in CSR form (indptr, indices, data), d_o rows.

    O(nnz(H)) per particle-step instead of two dense products; particle-major like
    :func:`l96_em_window`, the draws in the order particle, step, component.
    """
    n, d = x.shape
    d_o = indptr.size - 1
    buf = np.empty(d + 3)
    u = np.empty(d)
    r = np.empty(d_o)
    sq = sigma * np.sqrt(h)
    for i in range(n):
        buf[2 : d + 2] = x[i]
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
                    buf[m + 2] += h * u[m] + sq * rng.standard_normal()
            else:
                for m in range(d):
                    buf[m + 2] += h * u[m]
        x[i] = buf[2 : d + 2]
