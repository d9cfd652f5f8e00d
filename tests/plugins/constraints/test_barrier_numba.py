"""The fused Lorenz-96 barrier kernel against the generic numpy path (as the foundation tests do)."""

from __future__ import annotations

import numpy as np
import pytest
from cpfw_plugins.constraints.barrier import Barrier
from cpfw_plugins.models._lorenz96_numba import l96_barrier_drift
from cpfw_plugins.models.lorenz96 import l96_drift

import cpfw
from cpfw.protocols import Window


@pytest.fixture(scope="module")
def setup():
    model = cpfw.make_model("lorenz96", d_x=40, n_obs=3, rng=4)
    data = cpfw.simulate(model, rng=5)
    y = data["y"].values
    fused = cpfw.make_kernel("euler_maruyama", model)
    generic = cpfw.make_kernel("euler_maruyama", model, fused=False)
    assert hasattr(fused, "propagate_barrier") and not hasattr(generic, "propagate_barrier")
    rng = np.random.default_rng(6)
    x = data["truth"].values[1] + rng.normal(0.0, 1.5, size=(64, model.d_x))
    window = Window(2, 0.1, 0.2, y[1], y[2])
    return model, fused, generic, x, window


def test_drift_matches_numpy_reference(setup):
    model, fused, generic, x, window = setup
    bar = Barrier(p=4.0)
    ck = bar.constrain(generic, model)
    lset = ck.window_set(window)
    c_start = ck.start_centre(lset, x, window.y_prev)
    u = ck.drift(lset, c_start, window.t0, window.t1)
    for t in (0.1, 0.137, 0.199):
        s = (t - 0.1) / 0.1
        c = c_start + s * (lset.centre - c_start)
        ref = l96_drift(x, model.F) + u(x, t)
        got = l96_barrier_drift(
            x, model.F, lset.H_o, lset.w_diag, c, bar.mu * model.sigma_x**2, bar.k, bar.p
        )
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
        assert np.abs(u(x, t)).max() > 1.0  # the barrier is active on these particles


def test_noise_off_paths_identical(setup):
    """Noise off, the two kernels trace the same path (to rounding).

    k = 5 here: with the default k = 100, mu = 50, h = 1e-3 the switch is stiff (the EM step's
    factor across the boundary is h mu sigma_x^2 (k / 4) ||grad J||^2 ~ 10 > 2), so the path
    jumps across the switch and amplifies rounding differences between any two implementations.
    """
    model, fused, generic, x, window = setup
    bar = Barrier(p=4.0, k=5.0)
    lset = bar.constrain(generic, model).window_set(window)
    c_start = window.y_prev
    kw = dict(
        H=lset.H_o, w=lset.w_diag, c_start=c_start, c_end=lset.centre, mu=bar.mu, k=bar.k, p=bar.p
    )
    a = fused.propagate_barrier(x, 0.1, 0.2, np.random.default_rng(0), noise=False, **kw)
    u = bar.constrain(generic, model).drift(lset, c_start, 0.1, 0.2)
    b = generic.propagate(x, 0.1, 0.2, np.random.default_rng(0), extra_drift=u, noise=False)
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)
    assert np.abs(a - x).max() > 0.1


def test_noise_on_same_increment_law(setup):
    """Same start, many paths: the end points' mean and variance agree within MC error."""
    model, fused, generic, x, window = setup
    N = 4000
    x0 = np.repeat(x[:1], N, axis=0)
    out_f = (
        Barrier(p=4.0)
        .constrain(fused, model)
        .propagate_window(x0, window, np.random.default_rng(1))
    )
    out_g = (
        Barrier(p=4.0)
        .constrain(generic, model)
        .propagate_window(x0, window, np.random.default_rng(2))
    )
    # c_0 = H mean(x) would coincide too; here y_prev is given, so both use it
    a, b = out_f.x, out_g.x
    va, vb = a.var(axis=0), b.var(axis=0)
    se_mean = np.sqrt((va + vb) / N)
    assert np.all(np.abs(a.mean(0) - b.mean(0)) < 4.5 * se_mean)
    # var of a sample variance ~ 2 v^2 / (N - 1) for near-Gaussian increments
    se_var = np.sqrt(2 * (va**2 + vb**2) / (N - 1))
    assert np.all(np.abs(va - vb) < 4.5 * se_var)
    assert (
        abs(out_f.diagnostics["inside"] - out_g.diagnostics["inside"]) < 4 * np.sqrt(0.25 / N) * 1.5
    )


def test_filter_uses_the_fused_path(setup):
    model = setup[0]
    data = cpfw.simulate(model, rng=9)
    a = cpfw.make_filter("bootstrap", model, N=30, rng=1, constraint="barrier").batch_filter(
        data["y"]
    )
    b = cpfw.make_filter(
        "bootstrap", model, N=30, rng=1, constraint=Barrier(fused=False)
    ).batch_filter(data["y"])
    assert np.isfinite(a["mean"]).all() and np.isfinite(b["mean"]).all()
    # different RNG orders, same model: both track (errors of the same size)
    ea, eb = cpfw.nmse(a["mean"], data["truth"]), cpfw.nmse(b["mean"], data["truth"])
    assert ea < 0.2 and eb < 0.2


def test_sparse_barrier_h_csr_kernel_matches_generic(setup):
    """h_drop = 0.01 leaves the selection rows of H: the fused CSR kernel equals the generic path."""
    model, fused, generic, x, window = setup
    bar = Barrier(p=4.0, k=5.0, h_drop=0.01)
    ck_f, ck_g = bar.constrain(fused, model), bar.constrain(generic, model)
    lset = ck_g.window_set(window)
    dset = ck_g.drift_set(lset)
    assert np.count_nonzero(dset.H_o) == model.d_y  # the selection
    assert np.count_nonzero(lset.H_o) == model.d_y * model.d_x  # the exact set is untouched
    a = ck_f.move(x, window, np.random.default_rng(0), lset)
    u = ck_g.drift(dset, window.y_prev, window.t0, window.t1)
    b = generic.propagate(x, window.t0, window.t1, np.random.default_rng(0), extra_drift=u)
    # with noise the two kernels draw in different orders; compare noise-free paths instead
    a0 = fused.propagate_barrier(
        x,
        window.t0,
        window.t1,
        np.random.default_rng(0),
        noise=False,
        H=dset.H_o,
        w=dset.w_diag,
        c_start=window.y_prev,
        c_end=dset.centre,
        mu=bar.mu,
        k=bar.k,
        p=bar.p,
    )
    b0 = generic.propagate(
        x, window.t0, window.t1, np.random.default_rng(0), extra_drift=u, noise=False
    )
    np.testing.assert_allclose(a0, b0, rtol=1e-10, atol=1e-10)
    assert a.shape == b.shape and np.isfinite(a).all()
    # the approximation is small: the end points differ from the exact-H barrier's by little
    exact = Barrier(p=4.0, k=5.0).constrain(generic, model)
    e0 = generic.propagate(
        x,
        window.t0,
        window.t1,
        np.random.default_rng(0),
        noise=False,
        extra_drift=exact.drift(lset, window.y_prev, window.t0, window.t1),
    )
    assert np.abs(e0 - b0).max() < 0.05 * np.abs(e0 - x).max()


@pytest.mark.parametrize("precision", ["double", "mixed"])
def test_guided_barrier_fused_equals_generic(setup, precision):
    """The bare guided barrier (as_proposal, defensive = 0) by the numba kernel and by the numpy
    loop: the same draws (one stream per particle), so the same end points and Girsanov
    log-weights to rounding (k = 5: no stiff switch; the mixed kernel's float32 products bound
    the agreement)."""
    model, fused, generic, x, window = setup
    tol = 1e-9 if precision == "double" else 1e-3
    outs = []
    for kernel in (fused, generic):
        bar = Barrier(p=4.0, k=5.0, as_proposal=True, defensive=0.0, precision=precision)
        ck = bar.constrain(kernel, model)
        outs.append(ck.propagate_window(x, window, np.random.default_rng(3)))
    a, b = outs
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=tol)
    np.testing.assert_allclose(a.log_weight, b.log_weight, rtol=tol, atol=tol)
    assert np.abs(a.log_weight).max() > 1.0  # the barrier acted: the weights are not trivial
    assert np.abs(a.x - x).max() > 0.1


def test_guided_barrier_filter_takes_the_fused_path(setup, monkeypatch):
    model = setup[0]
    data = cpfw.simulate(model, rng=9)
    calls = []
    from cpfw_plugins.models import lorenz96

    def spy(orig):
        def call(*args):
            calls.append(args[-1].size)  # logw: N entries on the guided path
            return orig(*args)

        return call

    for name in ("l96_barrier_window", "l96_barrier_window_serial"):  # one tile: the serial twin
        monkeypatch.setattr(lorenz96, name, spy(getattr(lorenz96, name)))
    bar = Barrier(as_proposal=True, defensive=0.0)  # the bare proposal: the fused kernel
    out = cpfw.make_filter("bootstrap", model, N=30, rng=1, constraint=bar).batch_filter(data["y"])
    assert calls and set(calls) == {30}
    calls.clear()  # the defensive mixture (the default) takes the numpy loop
    mixed = Barrier(as_proposal=True)
    cpfw.make_filter("bootstrap", model, N=30, rng=1, constraint=mixed).batch_filter(data["y"])
    assert calls == []
    assert np.isfinite(out["mean"]).all()
    assert cpfw.nmse(out["mean"], data["truth"]) < 0.5
