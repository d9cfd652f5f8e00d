"""The mixed-precision fused Lorenz-96 barrier kernel (Barrier ``precision``) against the double one.

H = D + E (D the dominant entry of each row, exact in double; E the rest, products in float32).
The drift test checks the first-order float32 error bound of the Barrier docstring, computed
from the data: |delta r_o| <= (d_x + 2) eps (|E| |x|)_o and the same for E^T R with d_y.
"""

from __future__ import annotations

import numpy as np
import pytest
from cpfw_plugins.constraints.barrier import Barrier
from cpfw_plugins.models._lorenz96_numba import (
    R_FLUSH,
    l96_barrier_drift_mixed,
    l96_barrier_window_mixed,
)
from cpfw_plugins.models.lorenz96 import (
    MIXED_MIN_SIZE,
    PACKED_SGEMM,
    l96_drift,
    packed_operands,
    resolve_precision,
    split_dominant,
)
from scipy.special import expit

import cpfw
from cpfw.protocols import Window
from cpfw.streams import fill_normals, particle_streams

EPS32 = 2.0**-24  # unit roundoff of float32


@pytest.fixture(scope="module")
def setup():
    model = cpfw.make_model("lorenz96", d_x=40, n_obs=3, rng=4)
    data = cpfw.simulate(model, rng=5)
    y = data["y"].values
    fused = cpfw.make_kernel("euler_maruyama", model)
    generic = cpfw.make_kernel("euler_maruyama", model, fused=False)
    rng = np.random.default_rng(6)
    x = data["truth"].values[1] + rng.normal(0.0, 1.5, size=(64, model.d_x))
    window = Window(2, 0.1, 0.2, y[1], y[2])
    return model, fused, generic, x, window


def test_split_and_auto_choice(setup):
    model = setup[0]
    col, dval, E, dominant = split_dominant(model.H)
    assert dominant and np.array_equal(col, model.observed)  # H = rows of I + V: D = selection
    np.testing.assert_array_equal(E + np.eye(model.d_x)[model.observed] * dval[:, None], model.H)
    # "auto": mixed only where it is the faster, for a dominant H of >= MIXED_MIN_SIZE entries
    assert resolve_precision("auto", model.H) == "double"  # 24 x 40: too small
    big = cpfw.make_model("lorenz96", d_x=400, n_obs=1, spinup=0, x0=np.zeros(400), rng=0).H
    assert big.size >= MIXED_MIN_SIZE and resolve_precision("auto", big) == "mixed"
    # the measured crossover (docs/performance.md#speed): a tie at d_x = 80, mixed from d_x = 100
    at = {
        d: cpfw.make_model("lorenz96", d_x=d, n_obs=1, spinup=0, x0=np.zeros(d), rng=0).H
        for d in (80, 100)
    }
    assert (
        resolve_precision("auto", at[80]) == "double"
        and resolve_precision("auto", at[100]) == "mixed"
    )
    assert resolve_precision("double", model.H) == "double"
    dense = np.random.default_rng(0).normal(size=model.H.shape)  # no dominant entry per row
    assert not split_dominant(dense)[3] and resolve_precision("auto", dense) == "double"
    assert resolve_precision("mixed", dense) == "mixed"  # forced
    assert Barrier().params["precision"] == "auto"


@pytest.mark.parametrize("bad", ["float32", "single", 1, None])
def test_bad_precision_raises(setup, bad):
    model, fused, _, x, window = setup
    with pytest.raises(cpfw.ParameterError) as e:
        Barrier(precision=bad)
    assert e.value.parameter == "precision"
    with pytest.raises(cpfw.ParameterError) as e:
        fused.propagate_barrier(
            x[:2], 0.1, 0.2, np.random.default_rng(0), H=model.H, w=np.ones(model.d_y),
            c_start=window.y_prev, c_end=window.y_next, mu=50.0, k=100.0, p=4.0, precision=bad,
        )  # fmt: skip
    assert e.value.parameter == "precision"


@pytest.mark.parametrize("k", [5.0, 100.0])
def test_mixed_drift_within_float32_bound(setup, k):
    """Mixed drift vs the numpy reference: within the derived float32 bound, and < 1e-6 relative."""
    model, _, generic, x, window = setup
    bar = Barrier(p=4.0, k=k)
    ck = bar.constrain(generic, model)
    lset = ck.window_set(window)
    c_start = ck.start_centre(lset, x, window.y_prev)
    u = ck.drift(lset, c_start, window.t0, window.t1)
    col, dval, E, _ = split_dominant(lset.H_o)
    w, coef = lset.w_diag, bar.mu * model.sigma_x**2
    E32, ET32 = E.astype(np.float32), np.ascontiguousarray(E.T, dtype=np.float32)
    d_x, d_o = E.shape[1], E.shape[0]
    for t in (0.1, 0.163):
        c = c_start + (t - 0.1) / 0.1 * (lset.centre - c_start)
        ref = l96_drift(x, model.F) + u(x, t)
        got = l96_barrier_drift_mixed(x, model.F, col, dval, E32, ET32, w, c, coef, k, bar.p)
        # first-order bound: error in r, through zeta and W, then D^T and E^T (+ their rounding)
        r = c - x @ lset.H_o.T
        zeta = expit(k * (0.5 * np.sum(w * r * r, axis=1) - bar.p))
        R = coef * zeta[:, None] * w * r
        dr = (d_x + 3) * EPS32 * (np.abs(x) @ np.abs(E).T)
        dzeta = zeta * (1 - zeta) * k * np.sum(w * np.abs(r) * dr, axis=1)
        dR = coef * w * (zeta[:, None] * dr + dzeta[:, None] * np.abs(r))
        du = dR @ np.abs(lset.H_o) + (d_o + 3) * EPS32 * (np.abs(R) @ np.abs(E))
        err = np.abs(got - ref)
        assert np.all(err <= du + 1e-12 * (1 + np.abs(ref))), (err - du).max()
        assert err.max() < 1e-6 * np.abs(ref).max() and err.max() > 0  # float32 was used


def test_noise_off_mixed_path_close_to_double(setup):
    """Noise off, k = 5 (non-stiff, see test_barrier_numba): mixed, double and generic agree.

    A drift error delta per step moves the path by at most T delta e^{L T} (T = 0.1, L ~ 10),
    so the float32 bound delta ~ 1e-5 gives ~ 3e-6; the tolerance is 1e-5.
    """
    model, fused, generic, x, window = setup
    bar = Barrier(p=4.0, k=5.0)
    lset = bar.constrain(generic, model).window_set(window)
    kw = dict(
        H=lset.H_o,
        w=lset.w_diag,
        c_start=window.y_prev,
        c_end=lset.centre,
        mu=bar.mu,
        k=bar.k,
        p=bar.p,
        noise=False,
    )
    mixed = fused.propagate_barrier(x, 0.1, 0.2, np.random.default_rng(0), precision="mixed", **kw)
    double = fused.propagate_barrier(x, 0.1, 0.2, np.random.default_rng(0), **kw)
    u = bar.constrain(generic, model).drift(lset, window.y_prev, 0.1, 0.2)
    ref = generic.propagate(x, 0.1, 0.2, np.random.default_rng(0), extra_drift=u, noise=False)
    np.testing.assert_allclose(double, ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(mixed, ref, rtol=0, atol=1e-5)
    assert not np.array_equal(mixed, double)  # the mixed kernel did run
    assert np.abs(mixed - x).max() > 0.1


def test_noise_on_mixed_same_law_as_double(setup):
    """Same start, many paths, different seeds: end-point mean and variance within MC error."""
    model, fused, _, x, window = setup
    N = 4000
    x0 = np.repeat(x[:1], N, axis=0)
    a = (
        Barrier(p=4.0, precision="mixed")
        .constrain(fused, model)
        .propagate_window(x0, window, np.random.default_rng(1))
    )
    b = (
        Barrier(p=4.0, precision="double")
        .constrain(fused, model)
        .propagate_window(x0, window, np.random.default_rng(2))
    )
    va, vb = a.x.var(axis=0), b.x.var(axis=0)
    assert np.all(np.abs(a.x.mean(0) - b.x.mean(0)) < 4.5 * np.sqrt((va + vb) / N))
    assert np.all(np.abs(va - vb) < 4.5 * np.sqrt(2 * (va**2 + vb**2) / (N - 1)))
    # same seed: the default (auto -> double for this small H) is the double kernel, bit for bit
    c = (
        Barrier(p=4.0)
        .constrain(fused, model)
        .propagate_window(x0, window, np.random.default_rng(2))
    )
    np.testing.assert_array_equal(b.x, c.x)


@pytest.mark.parametrize("packed", [True, False])
@pytest.mark.parametrize("guided", [False, True])
def test_mixed_window_step_matches_row_major_reference(setup, guided, packed):
    """One step of the particle-minor mixed kernel against the row-wise numpy step with double
    products, within the float32 bound of the drift (times h), for particles on both sides of
    the switch: particle 0 sits deep inside it (zeta ~ 1e-40, its R below R_FLUSH, so its
    float32 copy is dropped: that share of E^T R, at most R_FLUSH d_o max|E|, joins the bound).
    The draws are those of the particle's stream, in order m; guided adds the Girsanov term.
    ``packed``: the products by the packed micro-kernel (E packed once), else by BLAS."""
    if packed and not PACKED_SGEMM:
        pytest.skip("the packed micro-kernel needs AVX-512 (BLAS runs instead)")
    model, _, _, x, window = setup
    n, d = x.shape
    H = model.H
    col, dval, E, _ = split_dominant(H)
    E32, ET32 = E.astype(np.float32), np.ascontiguousarray(E.T, dtype=np.float32)
    d_o = col.size
    w = np.full(d_o, 2.0)
    c = window.y_prev
    k, coef, h, sigma = 100.0, 25.0, model.h, model.sigma_x
    r = c - x @ H.T
    J = np.sum(w * r * r, axis=1)
    p = 0.5 * J[0] + 0.92  # expit(k (J_0 / 2 - p)) = expit(-92) ~ 1e-40 for particle 0
    states = particle_streams(np.random.default_rng(3), n)
    Z = np.empty((n, d))
    fill_normals(states.copy(), Z)
    got = x.copy()
    logw = np.zeros(n if guided else 0)
    Ep, ETp = packed_operands({}, E32, ET32, packed=packed)
    assert Ep.shape[0] == (3 if packed else 0)  # 24 rows of E in blocks of 8, or BLAS
    l96_barrier_window_mixed(
        got, 1, h, model.F, sigma, col, dval, E32, ET32, Ep, ETp, w, c, c, coef, k, p, states,
        True, 1, logw,
    )  # fmt: skip
    zeta = expit(k * (0.5 * J - p))
    assert zeta[0] < 1e-39 and zeta.max() > 0.5  # both sides of the switch
    R = coef * zeta[:, None] * w * r
    assert np.abs(R[0]).max() < R_FLUSH
    u = R @ H  # the barrier drift in double
    ref = x + h * (l96_drift(x, model.F) + u) + np.sqrt(h) * sigma * Z
    dr = (d + 3) * EPS32 * (np.abs(x) @ np.abs(E).T)
    dzeta = zeta * (1 - zeta) * k * np.sum(w * np.abs(r) * dr, axis=1)
    dR = coef * w * (zeta[:, None] * dr + dzeta[:, None] * np.abs(r))
    du = dR @ np.abs(H) + (d_o + 3) * EPS32 * (np.abs(R) @ np.abs(E))
    du += R_FLUSH * d_o * np.abs(E).max()
    err = np.abs(got - ref)
    assert np.all(err <= h * du + 1e-12 * (1 + np.abs(ref))), (err - h * du).max()
    if guided:  # -sqrt(h) <v, Z> - h |v|^2 / 2, v = u / sigma
        v = u / sigma
        want = -np.sqrt(h) * np.sum(v * Z, axis=1) - 0.5 * h * np.sum(v * v, axis=1)
        dv = du / sigma
        bound = np.sqrt(h) * np.sum(dv * np.abs(Z), axis=1) + h * np.sum(np.abs(v) * dv, axis=1)
        assert np.all(np.abs(logw - want) <= bound + 1e-12 * (1 + np.abs(want)))
