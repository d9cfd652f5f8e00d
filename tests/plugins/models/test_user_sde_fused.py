"""A user's @njit drift fused into Euler-Maruyama: the generic kernel's numbers, any thread count."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from cpfw_plugins.models.user_sde import UserEulerMaruyama
from cpfw_plugins.schemes.euler_maruyama import EulerMaruyama

import cpfw
from cpfw.threads import thread_limit

D = 12


@numba.njit
def l96(x, t):
    n, d = x.shape
    out = np.empty_like(x)
    for i in range(n):
        for k in range(d):
            out[i, k] = (x[i, (k + 1) % d] - x[i, k - 2]) * x[i, k - 1] - x[i, k] + 8.0 + 0.1 * t
    return out


def l96_numpy(x, t):
    return (np.roll(x, -1, 1) - np.roll(x, 2, 1)) * np.roll(x, 1, 1) - x + 8.0 + 0.1 * t


def model(drift=l96, diffusion=0.7):
    return cpfw.make_model(
        "user_sde", drift=drift, d_x=D, diffusion=diffusion, H=np.eye(D)[::2], sigma_y=0.5,
        x0=np.linspace(-1, 1, D), prior_std=0.5, n_obs=3, rng=0,
    )  # fmt: skip


@pytest.mark.parametrize("diffusion", [0.7, np.linspace(0.1, 1.0, D), 0.0])
def test_fused_user_drift_gives_the_generic_kernels_numbers(diffusion):
    m = model(diffusion=diffusion)
    k = cpfw.make_kernel("euler_maruyama", m)
    assert isinstance(k, UserEulerMaruyama) and k.fused
    x = m.prior_mean + np.random.default_rng(0).standard_normal((300, D))
    for noise in (True, False):
        a = k.propagate(x, 0.1, 0.35, np.random.default_rng(5), noise=noise)
        b = EulerMaruyama(m).propagate(x, 0.1, 0.35, np.random.default_rng(5), noise=noise)
        np.testing.assert_array_equal(a, b)
    with thread_limit(2):  # 300 x 12 x 250 units: on two threads
        c = k.propagate(x, 0.1, 0.35, np.random.default_rng(5))
    np.testing.assert_array_equal(c, k.propagate(x, 0.1, 0.35, np.random.default_rng(5)))
    extra = k.propagate(x, 0.1, 0.2, np.random.default_rng(1), extra_drift=lambda x, t: -x)
    ref = EulerMaruyama(m).propagate(
        x, 0.1, 0.2, np.random.default_rng(1), extra_drift=lambda x, t: -x
    )
    np.testing.assert_array_equal(extra, ref)


def test_python_drifts_and_multiplicative_noise_keep_the_generic_kernel():
    assert type(cpfw.make_kernel("euler_maruyama", model(drift=l96_numpy))) is EulerMaruyama
    m = model(diffusion=lambda x, t: 0.1 + 0.0 * x)
    assert type(cpfw.make_kernel("euler_maruyama", m)) is EulerMaruyama
    assert type(cpfw.make_kernel("euler_maruyama", model(), fused=False)) is EulerMaruyama


def test_a_filter_on_a_fused_user_model_same_numbers_for_one_and_two_threads():
    m = model()
    data = cpfw.simulate(m, rng=1)
    runs = [
        cpfw.make_filter("bootstrap", m, N=300, rng=2, threads=t).batch_filter(data["y"])
        for t in (1, 2)
    ]
    np.testing.assert_array_equal(runs[0]["mean"].values, runs[1]["mean"].values)
    generic = cpfw.make_filter("bootstrap", m, N=300, rng=2, kernel=EulerMaruyama(m)).batch_filter(
        data["y"]
    )
    np.testing.assert_array_equal(runs[0]["mean"].values, generic["mean"].values)
