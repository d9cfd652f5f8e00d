"""user_sde refuses wrong derivatives, mutating functions and non-real returns (issue 25, item 1).

Properties over random smooth functions: the exact derivative is accepted, every corrupted one
(zero, sign-flipped, scaled, transposed) is refused naming the parameter with the measured error;
a function that writes into its input, or returns a complex, object or bool array, is refused.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import cpfw
from cpfw.errors import ParameterError

D = 3
CORRUPT = {
    "zero": lambda J: np.zeros_like(J),
    "sign": lambda J: -J,
    "scale10": lambda J: 10.0 * J,
    "transpose": lambda J: np.swapaxes(J, 1, 2),
}


def _sde(**kw):
    base = dict(
        drift=lambda x, t: -x,
        d_x=D,
        diffusion=0.5,
        sigma_y=1.0,
        x0=np.zeros(D),
        prior_std=1.0,
        dt_obs=0.1,
        n_obs=2,
        h=0.05,
    )
    base.update(kw)
    return cpfw.make_model("user_sde", **base)


coef = st.floats(0.2, 3.0) | st.floats(-3.0, -0.2)


@settings(max_examples=12, deadline=None)
@given(a=st.lists(coef, min_size=D, max_size=D), b=coef, bad=st.sampled_from(sorted(CORRUPT)))
def test_obs_jacobian_is_checked_against_a_finite_difference(a, b, bad):
    a = np.asarray(a)

    # a coupled nonlinear m: m_i(x) = a_i sin(x_i) + b x_{i+1}, so the Jacobian is not symmetric
    def obs(x):
        return a * np.sin(x) + b * np.roll(x, -1, axis=1)

    def jac(x):
        J = np.zeros((x.shape[0], D, D))
        i = np.arange(D)
        J[:, i, i] = a * np.cos(x)
        J[:, i, (i + 1) % D] += b
        return J

    _sde(obs=obs, obs_jacobian=jac)  # the exact Jacobian is accepted
    with pytest.raises(ParameterError, match="obs_jacobian.*finite difference.*max difference"):
        _sde(obs=obs, obs_jacobian=lambda x: CORRUPT[bad](jac(x)))


@settings(max_examples=12, deadline=None)
@given(c=coef, bad=st.sampled_from(["zero", "sign", "scale10"]))
def test_diffusion_dx_is_checked_against_a_finite_difference(c, bad):
    def s(x, t):
        return 0.3 + np.sin(c * x) ** 2

    def ds(x, t):
        return 2.0 * c * np.sin(c * x) * np.cos(c * x)

    _sde(H=np.eye(D), diffusion=s, diffusion_dx=ds, scheme="milstein")
    with pytest.raises(ParameterError, match="diffusion_dx.*finite difference"):
        _sde(
            H=np.eye(D),
            diffusion=s,
            diffusion_dx=lambda x, t: CORRUPT[bad](ds(x, t)[:, None])[:, 0],
        )


def _mutating(kind):
    def f(x, *rest):
        x += 1.0
        return x[:, :D] if kind == "obs" else x

    return f


@pytest.mark.parametrize(
    "param, kw",
    [
        ("drift", {"drift": _mutating("drift"), "H": np.eye(D)}),
        ("diffusion", {"diffusion": lambda x, t: np.abs(_mutating("drift")(x)), "H": np.eye(D)}),
        ("obs", {"obs": _mutating("obs")}),
        (
            "obs_jacobian",
            {
                "obs": lambda x: x,
                "obs_jacobian": lambda x: (
                    np.broadcast_to(np.eye(D), (3, D, D)) + 0 * x.__iadd__(0.5)[:, :, None]
                ),
            },
        ),
    ],
)
def test_a_function_that_writes_into_its_input_is_refused(param, kw):
    with pytest.raises(ParameterError, match=f"{param}.*writes into its input"):
        _sde(**kw)


@pytest.mark.parametrize("dtype", [complex, object, bool])
@pytest.mark.parametrize("param", ["drift", "obs", "diffusion"])
def test_non_real_returns_are_refused_naming_the_dtype(param, dtype):
    def f(x, *rest):
        return np.asarray(x, dtype=dtype) if dtype is not bool else x > 0

    kw = {param: f}
    if param != "obs":
        kw["H"] = np.eye(D)
    with pytest.raises(ParameterError, match=f"{param}.*dtype"):
        _sde(**kw)


def test_integer_and_read_only_returns_are_accepted_and_give_the_float_numbers():
    ro = lambda x, t: np.broadcast_to(np.ones(D), x.shape)  # noqa: E731
    ref = lambda x, t: np.ones(x.shape)  # noqa: E731
    integer = lambda x, t: np.ones(x.shape, dtype=np.int64)  # noqa: E731
    outs = []
    for drift in (ro, integer, ref):
        m = _sde(drift=drift, H=np.eye(D))
        y = cpfw.simulate(m, rng=3)["y"].values[1:]
        outs.append(cpfw.make_filter("bootstrap", m, N=20, rng=1).batch_filter(y)["mean"].values)
    np.testing.assert_array_equal(outs[0], outs[2])
    np.testing.assert_array_equal(outs[1], outs[2])


@pytest.mark.parametrize(
    "name, kw",
    [
        ("bootstrap", {}),
        ("bootstrap", {"constraint": "barrier"}),
        ("bootstrap", {"constraint": "rejection"}),
        ("auxiliary", {}),
        ("enkf", {}),
        ("etkf", {}),
    ],
)
def test_a_drift_returning_its_input_gives_the_numbers_of_a_copy(name, kw):
    """The issue's case: f(x, t) = x returned as is must give the numbers of x.copy()."""
    outs = []
    for drift in (lambda x, t: x, lambda x, t: x.copy()):
        m = _sde(drift=drift, H=np.eye(D), diffusion=0.2, x0=np.ones(D), prior_std=0.1)
        sim = cpfw.simulate(m, rng=5)
        y = sim["y"].values[1:]
        res = cpfw.make_filter(name, m, N=30, rng=2, **kw).batch_filter(y)
        outs.append((sim["truth"].values, res["mean"].values))
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    np.testing.assert_array_equal(outs[0][1], outs[1][1])
