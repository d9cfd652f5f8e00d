"""Every filter says whether its log_likelihood estimates log p(y_1:n) of the stated model
(docs/method.md#what-the-log-likelihood-estimates), on the filter and in its results."""

from __future__ import annotations

import pytest

import cpfw
from cpfw.filtering import FilterBase
from cpfw.registry import get_registry


@pytest.fixture(scope="module")
def lg():
    model = cpfw.make_model(
        "linear_gaussian",
        A=[[-1.0]],
        B=[[1.0]],
        H=[[1.0]],
        R=[[0.5]],
        m0=[0.0],
        P0=[[1.0]],
        dt_obs=0.1,
        n_obs=3,
        h=0.05,
        scheme="euler_maruyama",
    )
    return model, cpfw.simulate(model, rng=1)["y"]


@pytest.mark.parametrize(
    "name, constraint, claims",
    [
        ("bootstrap", None, True),
        ("auxiliary", None, True),
        ("bootstrap", ("barrier", {}), False),
        ("auxiliary", ("barrier", {}), False),
        ("bootstrap", ("barrier", {"as_proposal": True}), True),
        ("bootstrap", ("rejection", {}), False),
        ("bootstrap", ("truncate_likelihood", {}), False),
        ("constrained", None, False),
        ("enkf", None, False),
        ("etkf", None, False),
        ("filterpy_enkf", None, False),
    ],
)
def test_each_filter_says_what_its_log_likelihood_is(lg, name, constraint, claims):
    model, y = lg
    kw = (
        {}
        if constraint is None
        else {"constraint": cpfw.make_constraint(*constraint[:1], **constraint[1])}
    )
    filt = cpfw.make_filter(name, model, N=20, rng=0, **kw)
    assert filt.estimates_log_likelihood is claims
    out = filt.batch_filter(y)
    assert out.attrs["estimates_log_likelihood"] == int(claims)
    assert out.attrs["log_likelihood_target"] == filt.log_likelihood_target
    assert filt.log_likelihood_target.startswith("log p(y_1:n) of the model") is claims
    # no output named log_likelihood unless it is about log p(y) of the model: the CPF's number,
    # the evidence of its constrained model, has its own name (an ensemble filter's Gaussian
    # approximation of log p(y) keeps the name, with estimates_log_likelihood = 0)
    constrained = constraint is not None or name == "constrained"
    want = "log_evidence_constrained" if constrained and not claims else "log_likelihood"
    assert filt.log_likelihood_name == out.attrs["log_likelihood_name"] == want
    other = ({"log_likelihood", "log_evidence_constrained"} - {want}).pop()
    assert want in out and other not in out
    assert f"{want}_total" in out.attrs and f"{other}_total" not in out.attrs
    assert out[want].attrs["estimates"] == filt.log_likelihood_target
    assert out[want].attrs["estimates_log_likelihood"] == int(claims)
    assert out.attrs[f"{want}_total"] == pytest.approx(float(out[want].sum()))


def test_a_filter_that_does_not_say_claims_nothing():
    assert FilterBase.estimates_log_likelihood is False
    # the LETKF (which needs a model with a geometry) is an ensemble filter as the ETKF
    letkf = get_registry().get("filters", "letkf").factory
    assert letkf.estimates_log_likelihood is False
    assert "Gaussian approximation" in letkf.log_likelihood_target


@pytest.mark.parametrize("name, claims", [("kalman", True), ("ekf", False), ("ukf", False)])
def test_the_gaussian_filters_say_what_their_log_likelihood_is(lg, name, claims):
    model, y = lg
    filt = cpfw.make_filter(name, model)
    assert filt.estimates_log_likelihood is claims
    out = filt.batch_filter(y)
    assert out.attrs["estimates_log_likelihood"] == int(claims)
    assert out.attrs["log_likelihood_target"] == filt.log_likelihood_target
    assert filt.log_likelihood_target.startswith("log p(y_1:n) of the model") is claims
