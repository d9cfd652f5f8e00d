"""Lorenz-96's serial kernels (issue 23, item 3): each parallel window kernel has a serial twin
that a small window (one particle, simulate, the spin-up, a harness cell on one thread) runs
without starting numba's threading layer. The twin must give the parallel kernel's numbers bit
for bit, on one thread and on two, so that which one runs never changes a result.
"""

from __future__ import annotations

import numba
import numpy as np
import pytest
from cpfw_plugins.models import _lorenz96_numba as K
from cpfw_plugins.models.lorenz96 import barrier_operator, packed_operands, split_dominant

import cpfw
from cpfw.streams import particle_streams
from cpfw.threads import MIN_PARALLEL_WORK, serial_region, thread_limit

TWO = 2  # the CI machine has two cores
STEPS, H_STEP, F, SIGMA = 23, 1e-3, 8.0, 0.7


def _both(run, n, d, seed):
    """``run(kernel, x, states)`` with the parallel kernel on 1 and 2 threads and with the serial
    twin; returns the three (x, states) results."""
    x0 = np.random.default_rng(seed).normal(size=(n, d))
    got = []
    for threads in (1, TWO, None):
        x = x0.copy()
        states = particle_streams(np.random.default_rng(seed + 1), n)
        if threads is None:
            extra = run("serial", x, states)
        else:
            with thread_limit(threads):
                extra = run("parallel", x, states)
        got.append((x, states, extra))
    return got


def _assert_same(got):
    (x1, s1, e1), (x2, s2, e2), (xs, ss, es) = got
    for a, b in ((x1, xs), (x2, xs), (s1, ss), (s2, ss), (e1, es), (e2, es)):
        np.testing.assert_array_equal(a, b)
    assert np.all(np.isfinite(xs))


@pytest.mark.parametrize("n", [1, 5, 130])
@pytest.mark.parametrize("noise", [True, False])
@pytest.mark.parametrize("name", ["l96_em_window", "l96_rk4_window"])
def test_serial_window_is_the_parallel_one_bit_for_bit(name, noise, n):
    kernels = {"parallel": getattr(K, name), "serial": getattr(K, name + "_serial")}

    def run(which, x, states):
        kernels[which](x, STEPS, H_STEP, F, SIGMA, states, noise)
        return np.zeros(0)

    got = _both(run, n, 12, seed=n)
    _assert_same(got)
    assert not np.array_equal(got[0][0][0], got[0][0][-1]) or n == 1  # particles differ


@pytest.mark.parametrize("n", [1, 5, 130])  # 130: two tiles
@pytest.mark.parametrize(  # the CSR kernel has no Girsanov weight (guided runs the dense one)
    ("kind", "guided"),
    [("double", False), ("double", True), ("mixed", False), ("mixed", True), ("csr", False)],
)
def test_serial_barrier_windows_are_the_parallel_ones_bit_for_bit(kind, guided, n):
    d = 40
    rng = np.random.default_rng(3)
    d_o = d // 2
    if kind == "csr":  # selection rows: 2.5 % nonzeros
        H = np.eye(d)[np.arange(0, d, 2)]
    else:
        H = np.eye(d)[np.sort(rng.choice(d, d_o, replace=False))] + rng.normal(0, 5e-4, (d_o, d))
    w = np.full(d_o, 2.0)
    c0, c1 = rng.normal(size=d_o), rng.normal(size=d_o)
    tiles = K.barrier_tiles(n)
    if kind == "csr":
        got_kind, ops = barrier_operator({}, H, "double")
        assert got_kind == "csr"
    elif kind == "mixed":
        col, dval, E, _ = split_dominant(H)
        E32, ET32 = E.astype(np.float32), np.ascontiguousarray(E.T, dtype=np.float32)
        ops = (col, dval, E32, ET32, *packed_operands({}, E32, ET32))
    else:
        ops = (np.ascontiguousarray(H),)
    name = {"double": "l96_barrier_window", "mixed": "l96_barrier_window_mixed"}.get(
        kind, "l96_barrier_window_csr"
    )
    kernels = {"parallel": getattr(K, name), "serial": getattr(K, name + "_serial")}

    def run(which, x, states):
        args = (x, STEPS, H_STEP, F, SIGMA, *ops, w, c0, c1, 50 * SIGMA**2, 100.0, 4.0)
        if kind == "csr":
            kernels[which](*args, states, True)
            return np.zeros(0)
        logw = np.zeros(n if guided else 0)
        kernels[which](*args, states, True, tiles, logw)
        return logw

    got = _both(run, n, d, seed=10 + n)
    _assert_same(got)
    if guided:
        assert np.all(got[2][2] != 0)  # the Girsanov weights were computed


def test_serial_region_rule():
    """Below MIN_PARALLEL_WORK, or on one thread: the serial twin; else the parallel kernel."""
    assert serial_region(0) and serial_region(MIN_PARALLEL_WORK - 1)
    with thread_limit(TWO):
        assert not serial_region(MIN_PARALLEL_WORK)
    with thread_limit(1):
        assert serial_region(MIN_PARALLEL_WORK)
    assert numba.config.NUMBA_NUM_THREADS >= TWO


def test_the_fused_kernels_give_the_same_numbers_on_both_paths():
    """A window big enough for threads (the parallel kernel) and the same window on one thread
    (the serial twin), through the model's fused kernels."""
    model = cpfw.make_model("lorenz96", d_x=50, n_obs=2, rng=2)
    x = np.random.default_rng(0).normal(size=(60, 50))  # 60 x 50 x 100 >= MIN_PARALLEL_WORK
    for scheme in ("euler_maruyama", "rk4"):
        kernel = cpfw.make_kernel(scheme, model)
        got = []
        for threads in (TWO, 1):
            with thread_limit(threads):
                got.append(kernel.propagate(x, 0.0, 0.1, np.random.default_rng(4)))
        np.testing.assert_array_equal(got[0], got[1])


def test_local_pf_serial_kernels_are_the_parallel_ones_bit_for_bit():
    """The local PF's four analysis kernels and their serial twins (a filter on one thread, the
    harness's warm-up), on 1 and 2 threads: the same outputs, bit for bit."""
    from cpfw_plugins.filters import _lpf_numba as L

    rng = np.random.default_rng(8)
    N, d_x, d_y, m = 37, 24, 14, 5
    x = rng.normal(size=(N, d_x))
    ll = -0.5 * rng.normal(size=(N, d_y)) ** 2 * 30.0
    dead = rng.random(N) < 0.1
    idx = rng.integers(0, d_y, size=(d_x, m))
    rho = rng.random((d_x, m)) * (rng.random((d_x, m)) < 0.7)
    rho[3] = 0.0  # a component with no observation near it (flat weights)
    u = rng.random(N)
    sd = rng.random(d_x)
    got = []
    for which, threads in (("parallel", 1), ("parallel", TWO), ("serial", None)):
        sfx = "_serial" if which == "serial" else ""
        anc = np.empty((d_x, N), dtype=np.int64)
        stats = [np.empty(d_x) for _ in range(5)]
        out = np.empty_like(x)
        smoothed = np.empty_like(x)
        states = particle_streams(np.random.default_rng(5), N)
        with thread_limit(threads or 1):
            getattr(L, "local_weights_resample" + sfx)(x, ll, dead, idx, rho, u, 1e12, anc, *stats)
            raw = anc.copy()
            getattr(L, "minimise_adjustment" + sfx)(anc)
            getattr(L, "local_assemble" + sfx)(x, anc, 0, True, out)
            getattr(L, "local_assemble" + sfx)(x, anc, 2, False, smoothed)
            plain = out.copy()
            getattr(L, "local_jitter" + sfx)(out, sd, states)
        got.append((raw, anc, *stats, plain, smoothed, out, states))
    for a, b in zip(got[0], got[2], strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(got[1], got[2], strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(got[2][0], got[2][1])  # the adjustment moved ancestors
    assert not np.array_equal(got[2][-4], got[2][-3])  # smoothing changed particles
    assert np.isfinite(got[2][2]).all() and np.isnan(got[2][2]).sum() == 0
