"""milstein, sra1, heun: declared noise types, refusals naming both, the propagate contract."""

from __future__ import annotations

import numpy as np
import pytest
from cpfw_plugins.schemes.milstein import MilsteinFiniteDifferenceWarning

import cpfw
from cpfw.errors import ParameterError


def _user(diffusion, **kw):
    return cpfw.make_model(
        "user_sde",
        drift=lambda x, t: -x,
        diffusion=diffusion,
        d_x=3,
        H=np.eye(3),
        sigma_y=0.5,
        x0=np.ones(3),
        **kw,
    )


@pytest.mark.parametrize("scheme", ["heun", "sra1"])
def test_additive_only_schemes_refuse_multiplicative_noise_naming_both(scheme):
    with pytest.raises(ParameterError, match=rf"scheme {scheme!r}.*model 'gbm'.*multiplicative"):
        cpfw.make_kernel(scheme, cpfw.make_model("gbm"))


def test_milstein_refuses_general_multiplicative_noise():
    model = _user(lambda x, t: np.ones((x.shape[0], 3, 2)) * x[:, :, None])
    with pytest.raises(ParameterError, match=r"'milstein'.*'user_sde'.*general multiplicative"):
        cpfw.make_kernel("milstein", model)


def test_milstein_finite_difference_is_announced_and_matches_the_analytic_derivative():
    sig = 0.4
    with pytest.warns(MilsteinFiniteDifferenceWarning, match="finite difference"):
        k_fd = cpfw.make_kernel("milstein", _user(lambda x, t: sig * x))
    k_an = cpfw.make_kernel(
        "milstein",
        _user(lambda x, t: sig * x, diffusion_dx=lambda x, t: np.full(x.shape, sig)),
    )
    assert k_fd.finite_difference and not k_an.finite_difference
    x = np.random.default_rng(0).normal(1, 0.3, (50, 3))
    a = k_fd.propagate(x, 0.0, 0.1, np.random.default_rng(1))
    b = k_an.propagate(x, 0.0, 0.1, np.random.default_rng(1))
    np.testing.assert_allclose(a, b, rtol=1e-8)


def test_gbm_uses_its_own_diffusion_dx():
    k = cpfw.make_kernel("milstein", cpfw.make_model("gbm"))
    assert not k.finite_difference


@pytest.mark.parametrize("scheme", ["milstein", "sra1", "heun"])
def test_propagate_contract_and_extra_drift(scheme):
    model = _user(0.3)
    k = cpfw.make_kernel(scheme, model)
    x = np.ones((20, 3))
    x_before = x.copy()
    out = k.propagate(x, 0.0, 0.1, np.random.default_rng(2))
    assert out.shape == (20, 3) and np.all(np.isfinite(out))
    np.testing.assert_array_equal(x, x_before)
    # noise off: the deterministic path of dx = -x, close to e^{-0.1} for h = 1e-3
    det = k.propagate(x, 0.0, 0.1, None, noise=False)
    np.testing.assert_allclose(det, np.exp(-0.1), rtol=1e-3)
    # a constant extra drift u = 1 shifts the path: x' = 1 - x + ... -> e^{-t} + (1 - e^{-t})
    push = k.propagate(x, 0.0, 0.1, None, noise=False, extra_drift=lambda x, t: np.ones_like(x))
    np.testing.assert_allclose(push, 1.0, rtol=1e-3)


@pytest.mark.parametrize("scheme", ["sra1", "heun", "milstein"])
def test_barrier_runs_with_the_new_schemes(scheme):
    model = cpfw.make_model("lorenz63", n_obs=5)
    data = cpfw.simulate(model, rng=1, kernel=scheme)
    pf = cpfw.make_filter("bootstrap", model, N=100, rng=2, kernel=scheme, constraint="barrier")
    out = pf.batch_filter(data["y"])
    assert np.all(np.isfinite(out["mean"].values))
    assert float(np.nanmean(out["inside"].values)) > 0.8
