"""Likelihood truncation: weights g_n 1_{C_n}, kernel unchanged; a filter distinct from the CPF."""

from __future__ import annotations

import numpy as np
from cpfw_plugins.constraints.truncate_likelihood import TruncateLikelihood

import cpfw
from cpfw.protocols import Window


def test_mask_and_unchanged_kernel(lg1d):
    model = lg1d[0]
    c = TruncateLikelihood(p=0.5)  # C_n = |y - x| < 0.707
    x = np.array([[0.0], [0.6], [0.8], [-0.5]])
    np.testing.assert_array_equal(c.log_weight_mask(np.array([0.0]), x, model), [0, 0, -np.inf, 0])
    assert c.sample_prior(model, 5, np.random.default_rng(0)) is None  # pi_0 kept
    k = cpfw.make_kernel("euler_maruyama", model)
    ck = c.constrain(k, model)
    x = np.zeros((50, 1))
    w = Window(1, 0.0, 0.1, None, np.array([3.0]))
    a = ck.propagate_window(x, w, np.random.default_rng(1)).x
    b = k.propagate(x, 0.0, 0.1, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)


def test_filter_zero_weights_outside(lg1d):
    model, data = lg1d[0], lg1d[1]
    pf = cpfw.make_filter(
        "bootstrap",
        model,
        N=500,
        rng=2,
        kernel="euler_maruyama",
        constraint="truncate_likelihood",
        ess_threshold=1.0,
    )
    pf.predict(data["y"].values[1])
    pf.update(data["y"].values[1])
    lset = TruncateLikelihood().family(model).at(data["y"].values[1])
    outside = ~lset.contains(pf.particles) if not pf.resampled else None
    if outside is not None:
        assert np.all(pf.weights[outside] == 0)
    out = cpfw.make_filter(
        "bootstrap",
        model,
        N=500,
        rng=2,
        kernel="euler_maruyama",
        constraint=TruncateLikelihood(p=0.5),
    ).batch_filter(data["y"])
    assert "truncate_likelihood" in out.attrs["config"]
    assert np.isfinite(out["mean"]).all()
