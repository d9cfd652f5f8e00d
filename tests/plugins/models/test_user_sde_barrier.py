"""A user's @njit drift fused into the barrier kernel (issue 23, item 4): the generic barrier
path's numbers to rounding, the built-in's products (double and mixed), any thread count."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from cpfw_plugins.constraints.barrier import Barrier
from cpfw_plugins.models.user_sde import UserEulerMaruyama
from user_drifts import l96_ring

import cpfw
from cpfw.protocols import Window
from cpfw.threads import thread_limit

D = 40


l96 = numba.njit(l96_ring)


@pytest.fixture(scope="module")
def setup():
    ref = cpfw.make_model("lorenz96", d_x=D, n_obs=3, rng=4)  # its dense H = rows of (I + V)
    user = cpfw.make_model(
        "user_sde", drift=l96, d_x=D, diffusion=ref.sigma_x, H=ref.H, sigma_y=ref.sigma_y,
        x0=ref.x0, prior_std=ref.sigma_x, n_obs=3, rng=0,
    )  # fmt: skip
    data = cpfw.simulate(ref, rng=5)
    y = data["y"].values
    x = data["truth"].values[1] + np.random.default_rng(6).normal(0.0, 1.5, size=(150, D))
    window = Window(2, user.times[1], user.times[2], y[1], y[2])
    fused = cpfw.make_kernel("euler_maruyama", user)
    generic = cpfw.make_kernel("euler_maruyama", user, fused=False)
    assert isinstance(fused, UserEulerMaruyama) and hasattr(fused, "propagate_barrier")
    # k = 5: the default k = 100 makes the switch stiff, which amplifies rounding differences
    # between any two implementations (tests/plugins/constraints/test_barrier_numba.py)
    bar = Barrier(p=4.0, k=5.0)
    ck = bar.constrain(generic, user)
    lset = ck.window_set(window)
    c_start = ck.start_centre(lset, x, window.y_prev)
    kw = dict(
        H=lset.H_o, w=lset.w_diag, c_start=c_start, c_end=lset.centre, mu=bar.mu, k=bar.k, p=bar.p
    )
    u = ck.drift(lset, c_start, window.t0, window.t1)
    return ref, user, fused, generic, x, window, kw, u


@pytest.mark.parametrize("noise", [False, True])
def test_the_fused_user_barrier_follows_the_generic_path(setup, noise):
    ref, user, fused, generic, x, w, kw, u = setup
    rng = np.random.default_rng
    a = fused.propagate_barrier(x, w.t0, w.t1, rng(0), noise=noise, precision="double", **kw)
    b = generic.propagate(x, w.t0, w.t1, rng(0), extra_drift=u, noise=noise)
    free = generic.propagate(x, w.t0, w.t1, rng(0), noise=noise)
    assert np.abs(b - free).max() > 1.0  # the barrier moves these particles
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)  # the same draws, to rounding
    # the float32 products of the mixed kernel: within the bound of the built-in's tests
    m = fused.propagate_barrier(x, w.t0, w.t1, rng(0), noise=noise, precision="mixed", **kw)
    np.testing.assert_allclose(m, b, rtol=0, atol=1e-5)
    assert np.abs(m - a).max() > 0  # it did run the mixed products


def test_the_fused_user_barrier_is_the_builtins_for_the_same_sde(setup):
    """The same SDE written by the user and built in: the same paths and Girsanov weights."""
    ref, user, fused, generic, x, w, kw, u = setup
    builtin = cpfw.make_kernel("euler_maruyama", ref)
    for precision in ("double", "mixed"):
        a, la = fused.propagate_barrier(
            x, w.t0, w.t1, np.random.default_rng(3), precision=precision, guided=True, **kw
        )
        b, lb = builtin.propagate_barrier(
            x, w.t0, w.t1, np.random.default_rng(3), precision=precision, guided=True, **kw
        )
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-8)
        np.testing.assert_allclose(la, lb, rtol=1e-9, atol=1e-9)
        assert np.abs(la).max() > 1.0


def test_the_fused_user_barrier_same_bits_for_one_and_two_threads(setup):
    ref, user, fused, generic, x, w, kw, u = setup
    xs = np.repeat(x, 2, axis=0)  # 300 particles: several tiles
    one = fused.propagate_barrier(xs, w.t0, w.t1, np.random.default_rng(1), **kw)
    with thread_limit(2):
        two = fused.propagate_barrier(xs, w.t0, w.t1, np.random.default_rng(1), **kw)
    np.testing.assert_array_equal(one, two)


def test_a_user_cpf_takes_the_fused_barrier(setup):
    ref, user, fused, generic, x, w, kw, u = setup
    f = cpfw.make_filter("bootstrap", user, N=30, rng=2, constraint=Barrier(p=4.0, k=5.0))
    assert f.ckernel._fused is not None  # the barrier kernel found propagate_barrier
    y = cpfw.simulate(ref, rng=5)["y"].values[1:]
    g = cpfw.make_filter(
        "bootstrap", user, N=30, rng=2, constraint=Barrier(p=4.0, k=5.0, fused=False)
    )
    a, b = f.batch_filter(y), g.batch_filter(y)
    np.testing.assert_allclose(a["mean"].values, b["mean"].values, rtol=0, atol=1e-8)


def test_the_mixed_kernel_with_two_dominant_entries_in_one_column(setup):
    """An H observing some components twice (D with repeated columns, summed column by column
    in the mixed kernel): the double kernel's paths and Girsanov weights to the float32 bound."""
    ref, user, fused, generic, x, w, kw, u = setup
    H = np.vstack([kw["H"], 0.9 * kw["H"][:6]])
    assert np.unique(np.argmax(np.abs(H), axis=1)).size < H.shape[0]
    more = dict(kw, H=H, w=np.concatenate([kw["w"], kw["w"][:6]]))
    more["c_start"] = np.concatenate([kw["c_start"], 0.9 * kw["c_start"][:6]])
    more["c_end"] = np.concatenate([kw["c_end"], 0.9 * kw["c_end"][:6]])
    got = {
        precision: fused.propagate_barrier(
            x, w.t0, w.t1, np.random.default_rng(4), precision=precision, guided=True, **more
        )
        for precision in ("double", "mixed")
    }
    (a, la), (m, lm) = got["double"], got["mixed"]
    np.testing.assert_allclose(m, a, rtol=0, atol=1e-5)
    np.testing.assert_allclose(lm, la, rtol=1e-6, atol=1e-6)
    assert np.abs(m - a).max() > 0 and np.abs(la).max() > 1.0


def test_the_mixed_kernel_with_blas_products_where_the_packed_ones_are_missing(setup, monkeypatch):
    """Without the packed micro-kernel (a CPU without AVX-512: E and E^T packed as empty arrays)
    the user mixed kernel multiplies by BLAS: the generic path to the float32 bound still."""
    from cpfw_plugins.models import lorenz96

    ref, user, fused, generic, x, w, kw, u = setup
    rng = np.random.default_rng
    b = generic.propagate(x, w.t0, w.t1, rng(0), extra_drift=u)
    packed = fused.propagate_barrier(x, w.t0, w.t1, rng(0), precision="mixed", **kw)
    real = lorenz96.packed_operands
    monkeypatch.setattr(
        lorenz96, "packed_operands", lambda cache, E32, ET32: real(cache, E32, ET32, packed=False)
    )
    blas = fused.propagate_barrier(x, w.t0, w.t1, rng(0), precision="mixed", **kw)
    np.testing.assert_allclose(blas, b, rtol=0, atol=1e-5)
    np.testing.assert_allclose(packed, b, rtol=0, atol=1e-5)


def test_the_serial_twins_give_the_parallel_kernels_bits(setup):
    """On one thread the fused user kernels run their serial twins (no threading layer): the
    same bits as the parallel kernels on two threads, Girsanov weights included."""
    ref, user, fused, generic, x, w, kw, u = setup
    xs = np.repeat(x, 2, axis=0)  # 300 particles: several tiles
    for precision in ("double", "mixed"):
        runs = []
        for threads in (1, 2):
            with thread_limit(threads):
                runs.append(
                    fused.propagate_barrier(
                        xs,
                        w.t0,
                        w.t1,
                        np.random.default_rng(7),
                        precision=precision,
                        guided=True,
                        **kw,
                    )  # fmt: skip
                )
        np.testing.assert_array_equal(runs[0][0], runs[1][0])
        np.testing.assert_array_equal(runs[0][1], runs[1][1])
    with thread_limit(1):
        one = fused.propagate(xs, w.t0, w.t1, np.random.default_rng(8))
    with thread_limit(2):
        two = fused.propagate(xs, w.t0, w.t1, np.random.default_rng(8))
    np.testing.assert_array_equal(one, two)
