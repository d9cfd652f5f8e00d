"""The barrier plugin: drift formula, mass moved into C_n, bad input (docs/method.md#barrier)."""

from __future__ import annotations

import numpy as np
import pytest
from cpfw_plugins.constraints.barrier import Barrier
from cpfw_plugins.constraints.sets import Box, Ellipsoid
from scipy.special import expit

import cpfw
from cpfw.protocols import Window


def test_fraction_inside_rises_with_mu(lg1d):
    """One window from a fixed x' far from y: the share of end points in C_n grows with mu."""
    model = lg1d[0]
    k = cpfw.make_kernel("euler_maruyama", model)
    x = np.full((4000, 1), -0.5)
    w = Window(2, 0.0, 0.1, np.array([-0.5]), np.array([1.0]))  # c moves from -0.5 to y = 1
    fractions = []
    for mu in (0.0, 10.0, 20.0, 50.0):
        ck = Barrier(mu=mu, p=0.5).constrain(k, model)
        out = ck.propagate_window(x, w, np.random.default_rng(7))
        assert out.log_weight is None  # the barrier defines the model: weights stay g_n
        fractions.append(out.diagnostics["inside"])
    f = np.array(fractions)
    se = np.sqrt(f * (1 - f) / x.shape[0]) + 1e-3
    assert np.all(np.diff(f) > 4 * se[1:]), f  # strictly rising beyond 4 standard errors
    assert f[0] < 0.1 and f[-1] > 0.6


def test_general_diffusion_drift_is_minus_mu_s_st_grad_b():
    """For a general constant s (d_x x d_w) the extra drift is -mu s s^T zeta grad J."""
    B = np.array([[1.0, 0.3, 0.0], [0.0, 0.5, 0.2]])
    H = np.array([[1.0, 0.5]])
    model = cpfw.make_model(
        "linear_gaussian", A=-np.eye(2), B=B, H=H, R=[[0.2]], m0=[0, 0], P0=np.eye(2), h=0.01
    )
    bar = Barrier(mu=3.0, k=5.0, p=0.7)
    ck = bar.constrain(cpfw.make_kernel("euler_maruyama", model), model)
    y_prev, y = np.array([0.2]), np.array([1.5])
    lset = ck.window_set(Window(2, 0.0, 0.1, y_prev, y))
    u = ck.drift(lset, y_prev, 0.0, 0.1)
    x = np.random.default_rng(0).normal(size=(7, 2))
    t = 0.04
    c = 0.2 + (t / 0.1) * (1.5 - 0.2)
    r = c - x @ H.T  # (N, 1)
    J = 0.5 * r[:, 0] ** 2 / 0.2
    gradJ = -(r / 0.2) @ H
    want = -3.0 * (expit(5.0 * (J - 0.7))[:, None] * gradJ) @ (B @ B.T)
    np.testing.assert_allclose(u(x, t), want, rtol=1e-13, atol=1e-14)


def test_centre_starts_at_h_mean_of_particles(lg1d):
    model = lg1d[0]
    ck = Barrier().constrain(cpfw.make_kernel("euler_maruyama", model), model)
    lset = ck.window_set(Window(1, 0.0, 0.1, None, np.array([1.0])))
    x = np.random.default_rng(0).normal(2.0, 1.0, size=(50, 1))
    np.testing.assert_allclose(ck.start_centre(lset, x, None), [x.mean()])
    np.testing.assert_allclose(ck.start_centre(lset, x, np.array([0.3])), [0.3])
    np.testing.assert_allclose(ck.start_centre(lset, x, np.array([np.nan])), [x.mean()])


def test_fixed_smooth_region():
    """A fixed ellipsoid as C_n: the barrier keeps the mass inside it."""
    model = cpfw.make_model(
        "linear_gaussian",
        A=np.zeros((2, 2)),
        B=np.eye(2),
        H=np.eye(2),
        R=np.eye(2),
        m0=[0, 0],
        P0=np.eye(2),
        h=0.01,
    )
    k = cpfw.make_kernel("euler_maruyama", model)
    region = Ellipsoid([0.0, 0.0], np.eye(2), bound=0.5)  # the unit disc
    x = np.zeros((3000, 2))
    w = Window(1, 0.0, 1.0, None, np.array([0.0, 0.0]))
    free = k.propagate(x, 0.0, 1.0, np.random.default_rng(2))
    out = (
        Barrier(mu=20.0, region=region)
        .constrain(k, model)
        .propagate_window(x, w, np.random.default_rng(2))
    )
    inside_free = region.contains(free).mean()  # P(chi2_2 < 1) = 0.39
    assert abs(inside_free - 0.393) < 0.04
    assert out.diagnostics["inside"] > inside_free + 0.3


@pytest.mark.parametrize(
    "kwargs, param",
    [
        ({"mu": -0.1}, "mu"),
        ({"k": 0.0}, "k"),
        ({"k": -2.0}, "k"),
        ({"p": 0.0}, "p"),
        ({"p": -4.0}, "p"),
        ({"as_proposal": 1}, "as_proposal"),
        ({"prior_side": -3.0}, "prior_side"),
        ({"prior_box": 5}, "prior_box"),
        ({"region": "ball"}, "region"),
    ],
)
def test_bad_parameters(kwargs, param):
    with pytest.raises(cpfw.ParameterError) as e:
        cpfw.make_constraint("barrier", **kwargs)
    assert e.value.parameter == param


@pytest.mark.parametrize("name", ["barrier", "rejection", "truncate_likelihood"])
def test_sets_must_fit_the_model(lg1d, name):
    model = lg1d[0]  # d_x = 1
    k = cpfw.make_kernel("euler_maruyama", model)
    bad_region = Ellipsoid([0.0, 0.0], np.eye(2))
    with pytest.raises(cpfw.ParameterError) as e:
        cpfw.make_constraint(name, region=bad_region).constrain(k, model)
    assert e.value.parameter == "region"
    with pytest.raises(cpfw.ParameterError) as e:
        cpfw.make_constraint(name, prior_box=([0, 0], [1, 1])).constrain(k, model)
    assert e.value.parameter == "prior_box"
    with pytest.raises(cpfw.ParameterError) as e:  # through the filter, before any work
        cpfw.make_filter(
            "bootstrap",
            model,
            N=10,
            kernel="euler_maruyama",
            constraint=cpfw.make_constraint(name, region=bad_region),
        )
    assert e.value.parameter == "region"


def test_barrier_needs_a_kernel_with_extra_drift(lg1d):
    model = lg1d[0]
    with pytest.raises(cpfw.ParameterError) as e:
        cpfw.make_filter("bootstrap", model, N=10, kernel="exact_linear", constraint="barrier")
    assert e.value.parameter == "kernel"
    with pytest.raises(cpfw.ParameterError) as e:  # a box is not smooth
        Barrier(region=Box([-1.0], [1.0])).constrain(
            cpfw.make_kernel("euler_maruyama", model), model
        )
    assert e.value.parameter == "region"


def test_names_distinguish_model_and_proposal():
    assert Barrier().name == "barrier"
    g = Barrier(as_proposal=True)
    assert g.name == "barrier_proposal" and g.params["as_proposal"] is True
    assert g.prior_side is None  # a proposal for pi_n starts from pi_0


def test_constrained_preset_is_bootstrap_with_barrier():
    model = cpfw.make_model("lorenz96", d_x=20, n_obs=5, rng=0)
    data = cpfw.simulate(model, rng=1)
    a = cpfw.make_filter("constrained", model, N=50, rng=3, p=4.0).batch_filter(data["y"])
    c = cpfw.make_constraint("barrier", p=4.0)
    b = cpfw.make_filter("bootstrap", model, N=50, rng=3, constraint=c).batch_filter(data["y"])
    np.testing.assert_array_equal(a["mean"].values, b["mean"].values)
    with pytest.raises(cpfw.ParameterError) as e:
        cpfw.make_filter("constrained", model, constraint="rejection")
    assert e.value.parameter == "constraint"
    with pytest.raises(cpfw.ParameterError) as e:
        cpfw.make_filter("constrained", model, mu=-1.0)
    assert e.value.parameter == "mu"
