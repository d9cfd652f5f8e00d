"""A user's numba-compiled drift fused into the Euler-Maruyama window (docs/performance.md#user-drift).

When the drift given to ``user_sde`` is an ``@numba.njit`` function and the noise is additive and
scalar or diagonal, one numba call advances every particle over a whole observation window, the
particles spread over numba's threads (docs/performance.md#threads), instead of a Python loop that
calls the drift once per step. The particles are cut into row blocks, one per thread; a block
advances a few particles at a time over the whole window (their states stay in cache), calling
the drift once per step on those rows. The barrier kernels call it once per step on the block's
rows, after the products with H over the block: the double one on the block itself (row-major),
the mixed one, which holds the block particle-minor as the built-in does, on a row-major copy
(docs/performance.md#user-drift-barrier). Particle i draws its Gaussians from its stream
``states[i]`` in the order step, component, as the generic ``euler_maruyama`` kernel draws them:
both give the same numbers, for any thread count.

The kernels take the drift inlined (:func:`inlined_drift`: its Python function compiled again
with numba's ``inline="always"``, so that it becomes part of the kernel's own code) and the state
dimension d_x as a compile-time constant: the drift's ``x.shape[1]`` is then a constant, so a
``%`` by it is a multiplication and the drift's loops have a known length, and a drift written
with ``%`` and negative indices runs as fast as one through a halo buffer
(docs/performance.md#user-drift-round-5). The arithmetic is the same (no fast-math), so are the
numbers. A drift with options that inlining would drop (``fastmath``, ``parallel``,
``error_model``, ...) is called as it is, and so is one whose inlined form does not compile
(:class:`InlineOrCall`).

The kernels close over the user's function, so they are compiled once per drift, d_x and process
(numba cannot cache a closure on disk, nor a kernel that takes the drift as an argument: its
cache key holds the drift's address); :func:`user_em_kernel` keeps one per drift and d_x. That
compile is what a user waits for, so the closures avoid what makes numba slow to compile: no slice
is assigned from an array (numba compiles a shape-mismatch message for each, seconds apiece;
:func:`_put_rows` is a cached loop instead), and the block functions are inlined into the
parallel loop (``inline="always"``) so that their code is not optimised and linked once more on
its own. The Lorenz-96 barrier kernels' first call (d_x = 40, one process) went from 33 to 11 s
(double) and from 28 to 19 s (mixed), the Euler-Maruyama window from 7 to 4.4 s.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable

import numpy as np
from numba import njit, prange

from cpfw._jitcache import njit_cached
from cpfw.streams import std_normal

_KERNELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

#: Particles advanced together by the fused Euler-Maruyama kernel, the drift called on their rows
#: once per step: a compile-time constant (as a runtime value the kernel ran about 10 % slower).
ROWS_PER_CALL = 8


#: Particles a transposition between the particle-minor (d, n) and row-major (n, d) layouts
#: moves together: 8 doubles, one cache line of each particle-minor row.
_LINE = 8


@njit_cached
def _rows_from_minor(XT, X):
    """X[i, m] = XT[m, i]: the particle-minor states (d, n) as the rows (n, d) a drift takes.

    Eight particles at a time, a fixed-length inner loop over them that reads one cache line of
    each row of XT while their eight rows of X stay in the core's cache (four times faster than
    square tiles of runtime size, measured).
    """
    d, n = XT.shape
    n8 = n - n % _LINE
    for i0 in range(0, n8, _LINE):
        for m in range(d):
            xm = XT[m]
            for q in range(_LINE):
                X[i0 + q, m] = xm[i0 + q]
    for i in range(n8, n):
        for m in range(d):
            X[i, m] = XT[m, i]


@njit_cached
def _minor_from_rows(A, AT):
    """AT[m, i] = A[i, m]: a drift's rows (n, d) particle-minor (d, n), the inverse of
    :func:`_rows_from_minor`, eight particles at a time."""
    n, d = A.shape
    n8 = n - n % _LINE
    for i0 in range(0, n8, _LINE):
        for m in range(d):
            am = AT[m]
            for q in range(_LINE):
                am[i0 + q] = A[i0 + q, m]
    for i in range(n8, n):
        for m in range(d):
            AT[m, i] = A[i, m]


@njit_cached
def _put_rows(dst, lo, src):
    """``dst[lo:lo + len(src)] = src`` for 2-D arrays, as a loop. A slice assigned from an array
    in a kernel makes numba compile its shape-mismatch error message (seconds each, in every
    closure built for a user's drift); this cached helper compiles once, on disk."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[lo + i, j] = src[i, j]


@njit_cached
def _put_1d(dst, lo, src):
    """``dst[lo:lo + len(src)] = src`` for 1-D arrays, as a loop (:func:`_put_rows`)."""
    for i in range(src.shape[0]):
        dst[lo + i] = src[i]


@njit_cached
def _column_entries(col, d):
    """The rows o of D's entries by column, in order o: ``ord[ptr[m]:ptr[m + 1]]`` are the o
    with ``col[o] == m`` (a CSR index of D^T), so that D^T R can be summed column by column in
    the order of the scatter over o."""
    ptr = np.zeros(d + 1, dtype=np.int64)
    for o in range(col.size):
        ptr[col[o] + 1] += 1
    for m in range(d):
        ptr[m + 1] += ptr[m]
    fill = ptr[:-1].copy()
    order = np.empty(col.size, dtype=np.int64)
    for o in range(col.size):
        order[fill[col[o]]] = o
        fill[col[o]] += 1
    return ptr, order


def is_numba_function(fn: object) -> bool:
    """Whether ``fn`` is a numba-compiled (``@njit``) function."""
    try:
        from numba.extending import is_jitted
    except ImportError:  # pragma: no cover - numba is a core dependency
        return False
    return bool(is_jitted(fn))


#: Options of a jitted drift that inlining keeps, with the values it may have: the kernel is
#: compiled with the same (none of them changes a number). Any other option or value
#: (fastmath, error_model, parallel, locals, boundscheck=True, ...) would be lost in the kernel's
#: own flags, so such a drift is called, not inlined.
_INLINE_SAFE_OPTIONS = {
    "nopython": (True,),
    "nogil": (True,),
    "cache": (None, False, True),
    "boundscheck": (None, False),
}


def inlined_drift(drift: Callable) -> Callable | None:
    """The jitted ``drift`` compiled again from its Python function with ``inline="always"`` (numba
    inlines it into the kernel that calls it), or None when its options forbid it
    (:data:`_INLINE_SAFE_OPTIONS`)."""
    import numba

    py_func = getattr(drift, "py_func", None)
    options = getattr(drift, "targetoptions", None)
    if py_func is None or options is None:
        return None
    if any(value not in _INLINE_SAFE_OPTIONS.get(key, ()) for key, value in options.items()):
        return None
    return numba.njit(inline="always")(py_func)


class InlineOrCall:
    """Kernels built with the inlined drift, falling back once to those that call the drift when
    the inlined form does not compile (a numba compile error, raised before a kernel runs, so
    nothing has been written). ``build(f)`` returns the kernels (a tuple) calling the jitted
    ``f``, built once for all of them so that they share their compiled parts (a parallel kernel
    and its serial twin run the same tile function); :meth:`kernel` gives one of them."""

    def __init__(self, drift: Callable, build: Callable[[Callable], tuple]):
        inline = inlined_drift(drift)
        self._drift, self._build = drift, build
        self._kernels = build(drift if inline is None else inline)
        self._inlined = inline is not None
        self._compiled: set[int] = set()  # the kernels that compiled with the inlined drift

    def kernel(self, i: int) -> Callable:
        """The i-th kernel of ``build``'s tuple, called through the fallback."""
        return lambda *args: self._call(i, args)

    def _call(self, i: int, args: tuple):
        if not self._inlined or i in self._compiled:
            return self._kernels[i](*args)
        from numba.core.errors import NumbaError

        try:
            out = self._kernels[i](*args)
        except NumbaError:  # the inlined form does not compile: the drift called, as it compiles
            self._kernels = self._build(self._drift)
            self._inlined = False
            return self._kernels[i](*args)
        self._compiled.add(i)
        return out


def user_em_kernel(drift: Callable, d_x: int, serial: bool = False) -> Callable:
    """The fused window ``em(x, n_steps, t0, h, s, states, noise, n_tiles)`` for the jitted ``drift``
    and states of ``d_x`` components.

    ``x`` (N, d_x) advanced in place over ``n_steps`` steps of ``h`` from ``t0``; ``s`` (d_x,) the
    additive diagonal diffusion; ``states`` (N, 4) the particles' streams (updated). The particles
    are cut into ``n_tiles`` row blocks that run in parallel, one parallel region per window. A
    block advances :data:`ROWS_PER_CALL` particles at a time over the whole window, calling the
    drift once per step on those rows, so that their states and drift stay in the core's cache
    as the built-in kernels' do. The drift acts row by row
    (the ``user_sde`` contract: vectorised over states), so the grouping changes no number.
    ``serial=True`` gives its serial twin (the same blocks in a plain loop, the same bits), for
    windows on one thread: it never starts numba's threading layer
    (``cpfw.threads.serial_region``). The drift is inlined and d_x a compile-time constant
    (module docstring); a step draws a row's d_x Gaussians into a buffer, then updates the row in
    a loop of its own (the same numbers as drawing in the update, measured faster).
    """
    per_d = _KERNELS.setdefault(drift, {})
    got = per_d.get(d_x)
    if got is None:
        both = InlineOrCall(drift, lambda f: _em_kernels(f, d_x))
        got = per_d[d_x] = (both.kernel(0), both.kernel(1))
    return got[int(serial)]


def _em_kernels(drift: Callable, D: int) -> tuple[Callable, Callable]:
    """The parallel and serial Euler-Maruyama windows of :func:`user_em_kernel` calling the jitted
    ``drift`` on states of ``D`` components."""

    @njit
    def em_tile(x, n_steps, t0, h, s, states, noise):
        """One row block's window; the drift is called on ``ROWS_PER_CALL`` rows at a time, a
        few particles whose states stay in cache over the whole window. ``blk`` is made here
        with D columns, so that an inlined drift sees the constant D as ``x.shape[1]``."""
        n = x.shape[0]
        sq = np.sqrt(h)
        blk = np.empty((ROWS_PER_CALL, D))
        z = np.empty(D)
        for r0 in range(0, n, ROWS_PER_CALL):
            m = min(ROWS_PER_CALL, n - r0)
            rows = blk[:m]
            for i in range(m):
                for k in range(D):
                    rows[i, k] = x[r0 + i, k]
            for j in range(n_steps):
                a = drift(rows, t0 + j * h)
                if noise:
                    for i in range(m):
                        r = r0 + i
                        s0, s1, s2, s3 = states[r, 0], states[r, 1], states[r, 2], states[r, 3]
                        for k in range(D):
                            z[k], s0, s1, s2, s3 = std_normal(s0, s1, s2, s3)
                        states[r, 0], states[r, 1], states[r, 2], states[r, 3] = s0, s1, s2, s3
                        for k in range(D):
                            rows[i, k] += a[i, k] * h + sq * (s[k] * z[k])
                else:
                    for i in range(m):
                        for k in range(D):
                            rows[i, k] += a[i, k] * h
            _put_rows(x, r0, rows[:m])

    @njit(inline="always")
    def em_block(b, x, n_steps, t0, h, s, states, noise, n_tiles):
        n = x.shape[0]
        lo = b * n // n_tiles
        hi = (b + 1) * n // n_tiles
        xt = np.ascontiguousarray(x[lo:hi])
        st = np.ascontiguousarray(states[lo:hi])
        em_tile(xt, n_steps, t0, h, s, st, noise)
        _put_rows(x, lo, xt)
        _put_rows(states, lo, st)

    @njit(parallel=True)
    def em(x, n_steps, t0, h, s, states, noise, n_tiles):
        for b in prange(n_tiles):
            em_block(b, x, n_steps, t0, h, s, states, noise, n_tiles)

    @njit
    def em_serial(x, n_steps, t0, h, s, states, noise, n_tiles):
        for b in range(n_tiles):
            em_block(b, x, n_steps, t0, h, s, states, noise, n_tiles)

    return em, em_serial


_BARRIER_KERNELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def user_barrier_kernels(
    drift: Callable, d_x: int, serial: bool = False
) -> tuple[Callable, Callable]:
    """The fused barrier windows ``(double, mixed)`` for the jitted ``drift`` and states of ``d_x``
    components (docs/performance.md#user-drift), or with ``serial=True`` their serial twins (the
    same tiles in a plain loop, the same bits). The drift is inlined, d_x a compile-time constant
    (module docstring).

    Euler-Maruyama with the moving-centre barrier drift u = coef zeta(x) H^T W (c(t) - H x), the
    products with H over each row block as in Lorenz-96's kernels (``double``: two float64
    products; ``mixed``: H = D + E with the E products in float32, as
    :func:`cpfw_plugins.models._lorenz96_numba.l96_barrier_window_mixed`), for an additive
    diagonal diffusion ``s`` (d_x,) and ``coef = mu s^2`` (d_x,)::

        double(x, n_steps, t0, h, s, H, w, c0, c1, coef, vcoef, k, p, states, noise, n_tiles, logw)
        mixed(x, n_steps, t0, h, s, col, dval, E32, ET32, Ep, ETp, w, c0, c1, coef, vcoef, k, p,
              states, noise, n_tiles, logw)

    ``Ep``, ``ETp``: E and E^T packed for the built-in's micro-kernel products
    (``lorenz96.packed_operands``), or both empty ((0, 0, MR)) for BLAS products, as in the
    built-in's mixed kernel. Step j (left end t0 + j h) uses c = c0 + (j / n_steps) (c1 - c0);
    particle i draws from ``states[i]`` in the order step, component (the generic kernel's
    order); with ``logw`` of N entries the Girsanov log-weight of v = u / s (``vcoef = mu s``)
    is subtracted from it.
    """
    per_d = _BARRIER_KERNELS.setdefault(drift, {})
    got = per_d.get(d_x)
    if got is None:
        four = InlineOrCall(drift, lambda f: _barrier_kernels(f, d_x))
        got = per_d[d_x] = ((four.kernel(0), four.kernel(1)), (four.kernel(2), four.kernel(3)))
    return got[int(serial)]


def _barrier_kernels(drift: Callable, D: int) -> tuple[Callable, ...]:
    """``(double, mixed, double_serial, mixed_serial)`` of :func:`user_barrier_kernels`,
    calling the jitted ``drift`` on states of ``D`` components."""
    from ._lorenz96_numba import R_FLUSH, _barrier_force, _centre, _draws_minor, _expit
    from ._sgemm_packed import MR, gemm_packed

    @njit
    def step_row(i, x, a, u, states, h, s, coef, vcoef, noise, logw):
        """Row i: x_i += h (a_i + coef u) + sqrt(h) s Z, ``a`` (d,) the drift at the row's state
        at the step's start, u (d,) the row's barrier term zeta H^T W r; the Girsanov term of
        v = vcoef u into ``logw``."""
        d = x.shape[1]
        sq = np.sqrt(h)
        if noise:
            s0, s1, s2, s3 = states[i, 0], states[i, 1], states[i, 2], states[i, 3]
            if logw.size > 0:
                lw = 0.0
                for m in range(d):
                    z, s0, s1, s2, s3 = std_normal(s0, s1, s2, s3)
                    v = vcoef[m] * u[m]
                    lw += sq * v * z + 0.5 * h * v * v
                    x[i, m] += (a[m] + coef[m] * u[m]) * h + sq * (s[m] * z)
                logw[i] -= lw
            else:
                for m in range(d):
                    z, s0, s1, s2, s3 = std_normal(s0, s1, s2, s3)
                    x[i, m] += (a[m] + coef[m] * u[m]) * h + sq * (s[m] * z)
            states[i, 0], states[i, 1], states[i, 2], states[i, 3] = s0, s1, s2, s3
        else:
            for m in range(d):
                x[i, m] += (a[m] + coef[m] * u[m]) * h

    @njit
    def double_tile(x, states, n_steps, t0, h, s, H, HT, w, c0, c1, coef, vcoef, k, p, noise, lw):
        """One row block's window, row-major: the two products with H over the block, the
        drift called once per step on the block's rows (their states at the step's start),
        then each row's draws and update. The rows are copied into an array of D columns made
        here, so that an inlined drift sees the constant D."""
        xd = np.empty((x.shape[0], D))
        _put_rows(xd, 0, x)
        n, d = xd.shape
        d_o = H.shape[0]
        Q = np.empty((n, d_o))
        R = np.empty((n, d_o))
        U = np.empty((n, d))
        c = np.empty(d_o)
        for j in range(n_steps):
            _centre(c, c0, c1, j / n_steps)
            _barrier_force(xd, HT, H, w, c, 1.0, k, p, Q, R, U)  # zeta H^T W (c - H x)
            a = drift(xd, t0 + j * h)
            for i in range(n):
                step_row(i, xd, a[i], U[i], states, h, s, coef, vcoef, noise, lw)
        _put_rows(x, 0, xd)

    @njit(inline="always")
    def double_block(
        b, x, n_steps, t0, h, s, H, HT, w, c0, c1, coef, vcoef, k, p, states, noise, n_tiles, logw
    ):
        n = x.shape[0]
        lo = b * n // n_tiles
        hi = (b + 1) * n // n_tiles
        xt = np.ascontiguousarray(x[lo:hi])
        st = np.ascontiguousarray(states[lo:hi])
        lw = np.ascontiguousarray(logw[lo:hi]) if logw.size else logw
        double_tile(xt, st, n_steps, t0, h, s, H, HT, w, c0, c1, coef, vcoef, k, p, noise, lw)
        _put_rows(x, lo, xt)
        _put_rows(states, lo, st)
        if logw.size:
            _put_1d(logw, lo, lw)

    @njit(parallel=True)
    def double(x, n_steps, t0, h, s, H, w, c0, c1, coef, vcoef, k, p, states, noise, n_tiles, logw):
        HT = np.ascontiguousarray(H.T)
        for b in prange(n_tiles):
            double_block(
                b, x, n_steps, t0, h, s, H, HT, w, c0, c1, coef, vcoef, k, p, states, noise,
                n_tiles, logw,
            )  # fmt: skip

    @njit
    def double_serial(
        x, n_steps, t0, h, s, H, w, c0, c1, coef, vcoef, k, p, states, noise, n_tiles, logw
    ):
        HT = np.ascontiguousarray(H.T)
        for b in range(n_tiles):
            double_block(
                b, x, n_steps, t0, h, s, H, HT, w, c0, c1, coef, vcoef, k, p, states, noise,
                n_tiles, logw,
            )  # fmt: skip

    @njit
    def mixed_tile(
        x, states, n_steps, t0, h, s, col, dval, E32, ET32, Ep, ETp, w, c0, c1, coef, vcoef, k,
        p, noise, logw,
    ):  # fmt: skip
        """One row block's window, the states held particle-minor (d, n) as in the built-in's
        mixed kernel (its docstring): the products E X^T and E^T R^T, the draws
        (``_draws_minor``) and every pass a loop over the particles on contiguous rows. The
        drift is called once per step on a row-major copy of the block and its output turned
        particle-minor (:func:`_rows_from_minor`, :func:`_minor_from_rows`); one last pass per
        component forms u = E^T R (float32) + D^T R (double, :func:`_column_entries`), its
        Girsanov term and the update. Each particle's arithmetic is the row-wise form's, term
        for term and in the same order (the numbers of the kernel before issue 23's fourth
        round, which converted E^T R in a pass of its own and read the drift row-major)."""
        n, d = x.shape
        d_o = col.size
        packed = Ep.shape[0] > 0  # the built-in's packed products, QT and UT in whole blocks
        XT = np.empty((d, n))
        X32 = np.empty((d, n), dtype=np.float32)
        for i in range(n):
            for m in range(d):
                XT[m, i] = x[i, m]
                X32[m, i] = x[i, m]
        QT = np.empty((-(-d_o // MR) * MR if packed else d_o, n), dtype=np.float32)
        RT = np.empty((d_o, n))
        R32 = np.empty((d_o, n), dtype=np.float32)
        UT = np.empty((-(-d // MR) * MR if packed else d, n), dtype=np.float32)
        AT = np.empty((d, n))
        ZT = np.empty((d, n))
        xr = np.empty((n, D))  # the states row-major, as the drift takes them (D: a constant)
        um = np.empty(n)
        J = np.empty(n)
        zeta = np.empty(n)
        lw = np.empty(n)
        c = np.empty(d_o)
        dptr, dord = _column_entries(col, d)  # D's rows o of each column m, in order o
        sq = np.sqrt(h)
        girsanov = logw.size > 0
        for j in range(n_steps):
            _centre(c, c0, c1, j / n_steps)
            if packed:
                gemm_packed(Ep, X32, QT)
            else:
                np.dot(E32, X32, QT)
            J[:] = 0.0
            for o in range(d_o):  # r = c - D x - E x, J = sum_o w_o r_o^2 in order o
                co, dv, wo = c[o], dval[o], w[o]
                xo, qo, ro = XT[col[o]], QT[o], RT[o]
                for i in range(n):
                    r = co - dv * xo[i] - np.float64(qo[i])
                    wr = wo * r
                    J[i] += r * wr
                    ro[i] = wr
            for i in range(n):
                zeta[i] = 1.0 * _expit(k * (0.5 * J[i] - p))
            for o in range(d_o):  # R = zeta W r; its float32 copy without the subnormals
                ro, r32 = RT[o], R32[o]
                for i in range(n):
                    v = zeta[i] * ro[i]
                    ro[i] = v
                    r32[i] = v if abs(v) >= R_FLUSH else 0.0
            if packed:
                gemm_packed(ETp, R32, UT)
            else:
                np.dot(ET32, R32, UT)
            _rows_from_minor(XT, xr)  # the drift on the block's rows, its output particle-minor
            _minor_from_rows(drift(xr, t0 + j * h), AT)
            if noise:
                _draws_minor(states, ZT)
            if girsanov:
                lw[:] = 0.0
            for m in range(d):  # u = E^T R (float32) + D^T R (double, in order o); the update
                ut = UT[m]
                for i in range(n):
                    um[i] = np.float64(ut[i])
                for e in range(dptr[m], dptr[m + 1]):
                    ro, dv = RT[dord[e]], dval[dord[e]]
                    for i in range(n):
                        um[i] += dv * ro[i]
                xm, x32, am, cm = XT[m], X32[m], AT[m], coef[m]
                if noise:
                    zt, sm, vm = ZT[m], s[m], vcoef[m]
                    if girsanov:
                        for i in range(n):
                            v = vm * um[i]
                            lw[i] += sq * v * zt[i] + 0.5 * h * v * v
                    for i in range(n):
                        v = xm[i] + ((am[i] + cm * um[i]) * h + sq * (sm * zt[i]))
                        xm[i] = v
                        x32[i] = v
                else:
                    for i in range(n):
                        v = xm[i] + (am[i] + cm * um[i]) * h
                        xm[i] = v
                        x32[i] = v
            if girsanov:
                for i in range(n):
                    logw[i] -= lw[i]
        for i in range(n):
            for m in range(d):
                x[i, m] = XT[m, i]

    @njit(inline="always")
    def mixed_block(
        b, x, n_steps, t0, h, s, col, dval, E32, ET32, Ep, ETp, w, c0, c1, coef, vcoef, k, p,
        states, noise, n_tiles, logw,
    ):  # fmt: skip
        n = x.shape[0]
        lo = b * n // n_tiles
        hi = (b + 1) * n // n_tiles
        xt = np.ascontiguousarray(x[lo:hi])
        st = np.ascontiguousarray(states[lo:hi])
        lw = np.ascontiguousarray(logw[lo:hi]) if logw.size else logw
        mixed_tile(
            xt, st, n_steps, t0, h, s, col, dval, E32, ET32, Ep, ETp, w, c0, c1, coef, vcoef, k,
            p, noise, lw,
        )  # fmt: skip
        _put_rows(x, lo, xt)
        _put_rows(states, lo, st)
        if logw.size:
            _put_1d(logw, lo, lw)

    @njit(parallel=True)
    def mixed(
        x, n_steps, t0, h, s, col, dval, E32, ET32, Ep, ETp, w, c0, c1, coef, vcoef, k, p, states,
        noise, n_tiles, logw,
    ):  # fmt: skip
        for b in prange(n_tiles):
            mixed_block(
                b, x, n_steps, t0, h, s, col, dval, E32, ET32, Ep, ETp, w, c0, c1, coef, vcoef,
                k, p, states, noise, n_tiles, logw,
            )  # fmt: skip

    @njit
    def mixed_serial(
        x, n_steps, t0, h, s, col, dval, E32, ET32, Ep, ETp, w, c0, c1, coef, vcoef, k, p, states,
        noise, n_tiles, logw,
    ):  # fmt: skip
        for b in range(n_tiles):
            mixed_block(
                b, x, n_steps, t0, h, s, col, dval, E32, ET32, Ep, ETp, w, c0, c1, coef, vcoef,
                k, p, states, noise, n_tiles, logw,
            )  # fmt: skip

    return double, mixed, double_serial, mixed_serial
