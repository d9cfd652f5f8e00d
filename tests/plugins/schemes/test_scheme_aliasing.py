"""A scheme never writes into an array it did not allocate (issue 25, item 1).

Property: for every registered scheme that integrates the model's noise, a drift that returns its
own input, a read-only array or an integer array gives the same numbers, bit for
bit, as the same drift returning a fresh float64 array; and no array the drift returned is changed.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import cpfw
from cpfw.errors import ParameterError
from cpfw.registry import get_registry

SCHEMES = sorted(get_registry().catalogue()["schemes"])
FORMS = ("input", "read_only", "integer")


def _drift(form: str, returned: list):
    """f(x) = x (form "input"), or floor(x) in the other forms; every returned array is logged."""

    def f(x, t):
        if form == "input":
            out = x
        elif form == "read_only":
            out = np.floor(x)
            out.flags.writeable = False
        else:
            out = np.floor(x).astype(np.int64)
        returned.append((out, np.array(out, copy=True)))
        return out

    return f


def _reference(form: str):
    return (lambda x, t: x.copy()) if form == "input" else (lambda x, t: np.floor(x))


def _model(drift):
    return cpfw.make_model(
        "user_sde",
        drift=drift,
        d_x=2,
        diffusion=0.3,
        H=np.eye(2),
        sigma_y=1.0,
        x0=np.array([1.5, -0.5]),
        dt_obs=0.1,
        n_obs=3,
        h=0.02,
    )


def _kernel(name, model):
    try:
        return cpfw.make_kernel(name, model)
    except ParameterError:  # the scheme does not integrate this model (e.g. exact_linear)
        return None


@settings(max_examples=30, deadline=None)
@given(
    scheme=st.sampled_from(SCHEMES),
    form=st.sampled_from(FORMS),
    noise=st.booleans(),
    seed=st.integers(0, 2**32 - 1),
)
def test_scheme_never_writes_into_the_drift_return(scheme, form, noise, seed):
    returned: list = []
    k = _kernel(scheme, _model(_drift(form, returned)))
    if k is None:
        return
    k_ref = _kernel(scheme, _model(_reference(form)))
    x = np.random.default_rng(seed).normal(0.0, 2.0, (5, 2))
    x_in = x.copy()
    got = k.propagate(x, 0.0, 0.1, np.random.default_rng(seed), noise=noise)
    ref = k_ref.propagate(x, 0.0, 0.1, np.random.default_rng(seed), noise=noise)
    np.testing.assert_array_equal(x, x_in)  # the caller's states are untouched
    if form != "input":  # "input" hands the scheme's own state back: it may advance it
        for arr, copy in returned:
            np.testing.assert_array_equal(arr, copy)
    np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_identity_drift_grows_like_exp(scheme):
    """dX = X dt from X(0) = 1, no noise: X(1) = e to the scheme's accuracy (was 0 for EM)."""
    m = cpfw.make_model(
        "user_sde",
        drift=lambda x, t: x,
        d_x=1,
        diffusion=0.0,
        H=np.eye(1),
        sigma_y=1.0,
        x0=np.array([1.0]),
        dt_obs=1.0,
        n_obs=1,
        h=1e-3,
    )
    k = _kernel(scheme, m)
    if k is None:  # exact_linear: user_sde has no transition(); refused, as it must be
        with pytest.raises(ParameterError, match="transition"):
            cpfw.make_kernel(scheme, m)
        return
    out = k.propagate(np.ones((1, 1)), 0.0, 1.0, np.random.default_rng(0), noise=False)
    assert abs(out[0, 0] - np.e) < 2e-3
