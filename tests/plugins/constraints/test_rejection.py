"""The rejection plugin: the exact K^_n (docs/method.md#rejection)."""

from __future__ import annotations

import numpy as np
import pytest
from cpfw_plugins.constraints.rejection import Rejection
from scipy import stats

import cpfw
from cpfw.protocols import Window


@pytest.mark.parametrize("kernel", ["euler_maruyama", "exact_linear"])
def test_end_point_law_is_the_truncated_gaussian(lg1d, em_step, kernel):
    """From a fixed x', the accepted end points follow N(F x', Q) truncated to C_n (KS test)."""
    model = lg1d[0]
    t0, t1 = 0.0, 0.1
    x_prev, y, p = 0.3, 0.9, 0.5  # C_n = |y - x| < sqrt(2 R p) = 0.707: an asymmetric cut
    if kernel == "euler_maruyama":
        F, Q = em_step(model, t0, t1)
    else:
        F, Q = model.transition(t0, t1)
    loc, scale = F[0, 0] * x_prev, np.sqrt(Q[0, 0])
    r = np.sqrt(2 * model.R[0, 0] * p)
    law = stats.truncnorm((y - r - loc) / scale, (y + r - loc) / scale, loc=loc, scale=scale)
    k = cpfw.make_kernel(kernel, model)
    ck = Rejection(p=p, max_tries=200).constrain(k, model)
    x = np.full((4000, 1), x_prev)
    out = ck.propagate_window(x, Window(1, t0, t1, None, np.array([y])), np.random.default_rng(5))
    assert out.diagnostics["capped"] == 0
    assert out.log_weight is None  # the weights stay g_n
    assert stats.kstest(out.x[:, 0], law.cdf).pvalue > 0.01
    # and it is not the untruncated law: the KS test can tell the two apart at this N
    plain = k.propagate(x, t0, t1, np.random.default_rng(5))[:, 0]
    assert stats.kstest(plain, law.cdf).pvalue < 1e-6
    # the mean number of tries is 1 / P(C_n): a geometric count (3-sigma band)
    acc = stats.norm.cdf((y + r - loc) / scale) - stats.norm.cdf((y - r - loc) / scale)
    tries = out.diagnostics["tries"]
    sd = np.sqrt((1 - acc) / acc**2 / x.shape[0])
    assert abs(tries - 1 / acc) < 4 * sd


def test_cap_keep_and_barrier_fallback(lg1d):
    model = lg1d[0]
    k = cpfw.make_kernel("euler_maruyama", model)
    x = np.full((500, 1), -1.0)
    w = Window(1, 0.0, 0.1, None, np.array([2.0]))  # far away: acceptance ~ 1e-9
    keep = Rejection(p=0.5, max_tries=3, on_cap="keep").constrain(k, model)
    out = keep.propagate_window(x, w, np.random.default_rng(0))
    assert out.diagnostics["capped"] == 500 and out.diagnostics["tries"] == 3.0
    lset = keep.window_set(w)
    assert not lset.contains(out.x).any()  # kept last draws lie outside
    fall = Rejection(p=0.5, max_tries=3, on_cap="barrier").constrain(k, model)
    kept = out.x
    out = fall.propagate_window(x, w, np.random.default_rng(0))
    assert out.diagnostics["capped"] == 500
    # the barrier path (an approximation) brings most capped particles into C_n, all nearer y
    assert lset.contains(out.x).mean() > 0.5
    assert np.abs(out.x - 2.0).max() < np.abs(kept - 2.0).min()


def test_diagnostics_in_filter_output(lg1d):
    model, data = lg1d[0], lg1d[1]
    pf = cpfw.make_filter(
        "bootstrap",
        model,
        N=200,
        rng=3,
        kernel="euler_maruyama",
        constraint=Rejection(p=1.0, max_tries=50),
    )
    out = pf.batch_filter(data["y"])
    for name in ("tries", "tries_max", "capped"):
        assert out[name].dims == ("time",) and out[name].size == model.n_obs
    assert (out["tries"] >= 1).all() and (out["tries"] > 1).any()
    assert (out["capped"] >= 0).all() and (out["tries_max"] <= 50).all()
    cfg = out.attrs["config"]
    assert "rejection" in cfg and "max_tries" in cfg


def test_missing_components_are_left_out():
    """A NaN component of y_n does not constrain; with every component missing nothing is redrawn."""
    model = cpfw.make_model(
        "linear_gaussian",
        A=-np.eye(2),
        B=np.eye(2),
        H=np.eye(2),
        R=0.5 * np.eye(2),
        m0=[0, 0],
        P0=np.eye(2),
        scheme="euler_maruyama",
        h=0.01,
    )
    k = cpfw.make_kernel("euler_maruyama", model)
    ck = Rejection(p=0.5).constrain(k, model)
    x = np.zeros((2000, 2))
    out = ck.propagate_window(
        x, Window(1, 0.0, 0.1, None, np.array([1.0, np.nan])), np.random.default_rng(1)
    )
    assert np.all(np.abs(out.x[:, 0] - 1.0) < 1.0)  # |y - x| < sqrt(2 * 0.5 * 0.5)... on comp. 0
    assert np.abs(out.x[:, 0] - 1.0).max() < np.sqrt(0.5)
    assert np.abs(out.x[:, 1]).max() > 1.0 * np.sqrt(0.1) * 2  # component 1 unconstrained
    out = ck.propagate_window(x, Window(1, 0.0, 0.1, None, None), np.random.default_rng(1))
    assert out.diagnostics["tries"] == 1.0


@pytest.mark.parametrize(
    "kwargs, param",
    [
        ({"max_tries": 0}, "max_tries"),
        ({"max_tries": 2.5}, "max_tries"),
        ({"on_cap": "drop"}, "on_cap"),
        ({"p": 0.0}, "p"),
        ({"p": -1.0}, "p"),
        ({"mu": -1.0}, "mu"),
        ({"k": 0.0}, "k"),
        ({"prior_side": 0.0}, "prior_side"),
    ],
)
def test_bad_parameters(kwargs, param):
    with pytest.raises(cpfw.ParameterError) as e:
        cpfw.make_constraint("rejection", **kwargs)
    assert e.value.parameter == param
