"""user_sde: the Lorenz-96 drift in numpy is the built-in lorenz96; shapes are checked at creation."""

from __future__ import annotations

import json

import numpy as np
import pytest
from cpfw_plugins.constraints.barrier import Barrier
from cpfw_plugins.models.lorenz96 import l96_drift

import cpfw
from cpfw.errors import ParameterError
from cpfw.protocols import Window

F = 8.0


def drift_l96(x, t):
    return l96_drift(x, F)


def make_pair(d_x=40, n_obs=4, sigma_x=0.5**0.5, seed=3):
    l96 = cpfw.make_model("lorenz96", d_x=d_x, n_obs=n_obs, sigma_x=sigma_x, rng=seed)
    user = cpfw.make_model(
        "user_sde",
        drift=drift_l96,
        diffusion=sigma_x,
        d_x=d_x,
        H=l96.H,
        sigma_y=l96.sigma_y,
        x0=l96.x0,
        prior_std=l96.prior_std,
        times=l96.times,
        h=l96.h,
    )
    return l96, user


@pytest.fixture(scope="module")
def pair():
    l96, user = make_pair()
    data = cpfw.simulate(l96, rng=4)
    return l96, user, data


def test_noise_off_paths_equal(pair):
    l96, user, data = pair
    x = data["truth"].values[0] + np.random.default_rng(0).normal(0, 1.0, (30, l96.d_x))
    k1, k2 = cpfw.make_kernel("euler_maruyama", l96), cpfw.make_kernel("euler_maruyama", user)
    assert k1.fused and not k2.fused
    a, b = x, x
    for n in range(1, l96.times.size):
        a = k1.propagate(a, l96.times[n - 1], l96.times[n], np.random.default_rng(0), noise=False)
        b = k2.propagate(b, l96.times[n - 1], l96.times[n], np.random.default_rng(0), noise=False)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)


def test_noise_off_barrier_paths_equal(pair):
    """The fused Lorenz-96 barrier and user_sde's generic numpy barrier drift, noise off.

    k = 5: with the default k = 100 the switch is stiff and amplifies rounding differences between
    any two implementations (see tests/plugins/constraints/test_barrier_numba.py).
    """
    l96, user, data = pair
    y = data["y"].values
    x = data["truth"].values[1] + np.random.default_rng(1).normal(0, 1.5, (40, l96.d_x))
    window = Window(2, l96.times[1], l96.times[2], y[1], y[2])
    bar = Barrier(p=4.0, k=5.0)
    k1 = bar.constrain(cpfw.make_kernel("euler_maruyama", l96), l96)
    k2 = bar.constrain(cpfw.make_kernel("euler_maruyama", user), user)
    assert k1._fused is not None and k2._fused is None
    lset = k2.window_set(window)
    c_start = k2.start_centre(lset, x, window.y_prev)
    a = k1.kernel.propagate_barrier(
        x, window.t0, window.t1, np.random.default_rng(0), H=lset.H_o, w=lset.w_diag, c_start=c_start,
        c_end=lset.centre, mu=bar.mu, k=bar.k, p=bar.p, noise=False, precision="double",
    )  # fmt: skip
    u = k2.drift(lset, c_start, window.t0, window.t1)
    b = k2.kernel.propagate(
        x, window.t0, window.t1, np.random.default_rng(0), extra_drift=u, noise=False
    )
    assert (
        np.abs(
            b - k2.kernel.propagate(x, window.t0, window.t1, np.random.default_rng(0), noise=False)
        ).max()
        > 0.1
    )
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)


def test_noise_on_same_draws_same_paths():
    """One path (N = 1): the fused kernel and numpy EM take the same draws in the same order."""
    l96, user = make_pair(d_x=12, n_obs=2)
    x = l96.x0[None, :]
    a = cpfw.make_kernel("euler_maruyama", l96).propagate(x, 0.0, 0.2, np.random.default_rng(7))
    b = cpfw.make_kernel("euler_maruyama", user).propagate(x, 0.0, 0.2, np.random.default_rng(7))
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)


def test_noise_on_equal_laws():
    """N = 4000 end points of one window from the same state: equal means and variances.

    The fused kernel draws particle by particle and numpy step by step, so the samples are
    independent; each component's mean difference has standard error sqrt(2 v / N), the variance
    difference about v sqrt(2 / N) sqrt(2) (Gaussian end points over a short window).
    """
    l96, user = make_pair(d_x=12, n_obs=2)
    N = 4000
    x = np.repeat(l96.x0[None, :], N, axis=0)
    a = cpfw.make_kernel("euler_maruyama", l96).propagate(x, 0.0, 0.1, np.random.default_rng(8))
    b = cpfw.make_kernel("euler_maruyama", user).propagate(x, 0.0, 0.1, np.random.default_rng(9))
    v = 0.5 * (a.var(axis=0) + b.var(axis=0))
    z_mean = (a.mean(axis=0) - b.mean(axis=0)) / np.sqrt(2 * v / N)
    z_var = (a.var(axis=0) - b.var(axis=0)) / (v * np.sqrt(2 / N) * np.sqrt(2))
    assert np.abs(z_mean).max() < 4.0 and np.abs(z_var).max() < 4.0
    assert not np.allclose(a, b)


def test_barrier_filter_same_draws_first_step(pair):
    """The bootstrap PF with the default barrier, same seed: the fused barrier draws step,
    particle, component as numpy EM does, so the first filter mean agrees to rounding amplified by
    the stiff switch (k = 100; later steps drift apart by resampling on those differences)."""
    l96, user, data = pair
    outs = []
    for model in (l96, user):
        pf = cpfw.make_filter("bootstrap", model, N=50, rng=11, constraint="barrier")
        outs.append(pf.batch_filter(data["y"])["mean"].values)
    np.testing.assert_allclose(outs[0][0], outs[1][0], rtol=0, atol=1e-4)


def test_barrier_noise_on_equal_laws(pair):
    """The default barrier over one window from the same N = 3000 states, independent seeds:
    per component the end-point means differ by < 4 standard errors sqrt((v1 + v2) / N)."""
    l96, user, data = pair
    y = data["y"].values
    N = 3000
    x = data["truth"].values[1] + np.random.default_rng(2).normal(0, 1.0, (N, l96.d_x))
    window = Window(2, l96.times[1], l96.times[2], y[1], y[2])
    outs = []
    for model, seed in ((l96, 12), (user, 13)):
        ck = cpfw.make_constraint("barrier").constrain(
            cpfw.make_kernel("euler_maruyama", model), model
        )
        outs.append(ck.propagate_window(x, window, np.random.default_rng(seed)).x)
    a, b = outs
    va, vb = a.var(axis=0), b.var(axis=0)
    z = (a.mean(axis=0) - b.mean(axis=0)) / np.sqrt((va + vb) / N)
    assert np.abs(z).max() < 4.0
    # and the barrier acts: the unconstrained kernel from the same states lands elsewhere
    free = cpfw.make_kernel("euler_maruyama", user).propagate(
        x, window.t0, window.t1, np.random.default_rng(14)
    )
    zf = (free.mean(axis=0) - b.mean(axis=0)) / np.sqrt((free.var(axis=0) + vb) / N)
    assert np.abs(zf).max() > 10.0


def test_params_are_json_with_qualified_names(pair):
    _, user, _ = pair
    text = json.dumps(user.params)
    assert "test_user_sde.drift_l96" in text
    assert user.noise_type == "scalar" and user.additive


def _base(**over):
    d_x = 6
    kw = dict(
        drift=lambda x, t: -x,
        diffusion=0.3,
        d_x=d_x,
        obs=lambda x: np.tanh(x[:, :3]),
        sigma_y=0.5,
        x0=np.zeros(d_x),
        n_obs=3,
    )
    kw.update(over)
    return kw


@pytest.mark.parametrize(
    ("param", "bad", "expected", "received"),
    [
        ("drift", lambda x, t: x[:, :-1], "(3, 6)", "(3, 5)"),
        ("obs_jacobian", lambda x: np.zeros((x.shape[0], 3, 5)), "(3, 3, 6)", "(3, 3, 5)"),
        ("diffusion", lambda x, t: np.ones((x.shape[0], 4)), "(3, 6) or (3, 6, d_w)", "(3, 4)"),
        ("diffusion", np.ones(5), "(6,)", "(5,)"),
        ("R", np.eye(2), "(3, 3)", "(2, 2)"),
    ],
)
def test_wrong_shapes_are_refused_with_expected_and_received(param, bad, expected, received):
    kw = _base(**{param: bad})
    if param == "R":
        kw.pop("sigma_y")
    with pytest.raises(ParameterError) as info:
        cpfw.make_model("user_sde", **kw)
    msg = str(info.value)
    assert info.value.parameter == param
    assert f"expected shape {expected}" in msg and f"shape {received}" in msg


def test_obs_returning_1d_is_refused():
    with pytest.raises(ParameterError, match=r"obs.*shape \(3,\).*expected shape \(3, d_y\)"):
        cpfw.make_model("user_sde", **_base(obs=lambda x: x[:, 0]))


def test_callable_diffusion_is_multiplicative():
    m = cpfw.make_model("user_sde", **_base(diffusion=lambda x, t: 0.2 * x))
    assert m.noise_type == "diagonal" and not m.additive
    m = cpfw.make_model(
        "user_sde", **_base(diffusion=lambda x, t: np.ones((x.shape[0], 6, 2)) * x[:, :, None])
    )
    assert m.noise_type == "general" and m.d_w == 2 and not m.additive


def test_nonlinear_obs_barrier_pf_runs_and_constrains():
    m = cpfw.make_model(
        "user_sde", **_base(obs_jacobian=lambda x: _tanh_jac(x), prior_std=0.5, n_obs=5, h=0.01)
    )
    data = cpfw.simulate(m, rng=1)
    pf = cpfw.make_filter("bootstrap", m, N=200, rng=2, constraint="barrier")
    out = pf.batch_filter(data["y"])
    assert np.all(np.isfinite(out["mean"].values))
    assert float(out["inside"].values[1:].mean()) > 0.9


def _tanh_jac(x):
    J = np.zeros((x.shape[0], 3, x.shape[1]))
    J[:, np.arange(3), np.arange(3)] = 1.0 / np.cosh(x[:, :3]) ** 2
    return J


def test_obs_vjp_gives_the_jacobian_path_and_a_wrong_one_is_refused():
    obs_idx = np.array([0, 2, 4])

    def m(x):
        return 4.0 * np.tanh(x[:, obs_idx] / 4.0)

    def jac(x):
        J = np.zeros((x.shape[0], 3, 6))
        J[:, np.arange(3), obs_idx] = 1.0 - np.tanh(x[:, obs_idx] / 4.0) ** 2
        return J

    def vjp(x, v):
        out = np.zeros_like(x)
        out[:, obs_idx] = v * (1.0 - np.tanh(x[:, obs_idx] / 4.0) ** 2)
        return out

    kw = _base(obs=m, prior_std=0.5, n_obs=3, h=0.01)
    with_jac = cpfw.make_model("user_sde", obs_jacobian=jac, **kw)
    with_vjp = cpfw.make_model("user_sde", obs_vjp=vjp, **kw)  # checked against a finite difference
    data = cpfw.simulate(with_jac, rng=1)
    means = [
        cpfw.make_filter("bootstrap", mod, N=30, rng=2, constraint="barrier")
        .batch_filter(data["y"])["mean"]
        .values
        for mod in (with_jac, with_vjp)
    ]
    np.testing.assert_allclose(means[0], means[1], rtol=0, atol=1e-8)
    with pytest.raises(ParameterError, match="obs_vjp.*disagrees"):
        cpfw.make_model("user_sde", obs_jacobian=jac, obs_vjp=lambda x, v: 2 * vjp(x, v), **kw)


@pytest.mark.parametrize("name", ["enkf", "etkf", "letkf"])
def test_ensemble_filters_use_the_predicted_observations(pair, name):
    """An ensemble filter analyses m(x^i): a callable m(x) = H x gives the H model's filter."""
    l96, user, data = pair
    H = l96.H
    as_fn = cpfw.make_model(
        "user_sde",
        drift=drift_l96,
        diffusion=l96.sigma_x,
        d_x=l96.d_x,
        obs=lambda x: x @ H.T,
        sigma_y=l96.sigma_y,
        x0=l96.x0,
        prior_std=l96.prior_std,
        times=l96.times,
        h=l96.h,
        geometry="ring",
        obs_positions=l96.observed.astype(float),
    )
    user_ring = cpfw.make_model(
        "user_sde", drift=drift_l96, diffusion=l96.sigma_x, d_x=l96.d_x, H=H,
        sigma_y=l96.sigma_y, x0=l96.x0, prior_std=l96.prior_std, times=l96.times, h=l96.h,
        geometry="ring", obs_positions=l96.observed.astype(float),
    )  # fmt: skip
    outs = [
        cpfw.make_filter(name, m, N=20, rng=5).batch_filter(data["y"])["mean"].values
        for m in (user_ring, as_fn)
    ]
    np.testing.assert_allclose(outs[0], outs[1], rtol=0, atol=1e-10)
