"""Numerical faults for every registered filter: the fault is flagged at its step, never a success.

Scenarios (docs/architecture.md#failures): extreme observations (one component at +-1e20, every
component at -1e20, one at 1e200 whose squared residual overflows), diverging dynamics (Lorenz-96
with F = 1e6, with and without an observation at the first steps), huge inflation (infl = 1e300)
and the barrier at mu = 1e6. Every run must satisfy :func:`assert_honest`: a step whose estimate
is not finite is failed, a failed step has log_likelihood -inf and the total is -inf after it,
``n_nonfinite`` counts exactly the non-finite rows of the kept particles, and nothing raises.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import cpfw
from cpfw.numerics import nonfinite_rows

warnings.simplefilter("ignore", cpfw.PluginLoadWarning)

N, M, D_X = 20, 10, 8
K = 3  # the step (0-based) of the injected outlier

#: label -> (filter plugin, parameters); every registered filter appears at least once
FILTERS = {
    "bootstrap": ("bootstrap", {}),
    "auxiliary": ("auxiliary", {}),
    "constrained": ("constrained", {}),
    "rejection": ("bootstrap", {"constraint": "rejection"}),
    "enkf": ("enkf", {}),
    "etkf": ("etkf", {}),
    "letkf": ("letkf", {}),
    "filterpy_enkf": ("filterpy_enkf", {}),
    "ekf": ("ekf", {"h": 0.01}),
    "ukf": ("ukf", {"h": 0.01}),
}
#: Gaussian filters: no particles, no N; ``kalman`` needs a linear model (its faults are tested in
#: tests/plugins/filters/test_gaussian.py)
GAUSSIAN = ("ekf", "ukf")
LINEAR_ONLY = ("kalman",)
#: the local PFs (issue 20) were registered without a row here and record a NaN log_likelihood
#: by design; not yet covered by these scenarios (a gap noted on landing the Gaussian filters)
NOT_COVERED = ("lpf", "local_constrained")
ENSEMBLE = ("enkf", "etkf", "letkf")
PARTICLE = ("bootstrap", "auxiliary", "constrained", "rejection")
TAKES_CONSTRAINT = ("bootstrap", "auxiliary", "enkf", "etkf", "letkf")


def test_every_registered_filter_is_covered():
    # the filters of the cpfw distribution (other tests register test doubles of their own)
    registered = {e.name for e in cpfw.plugins()["filters"] if e.provider.startswith("cpfw ")}
    assert {"bootstrap", "enkf"} <= registered
    covered = {name for name, _ in FILTERS.values()} | set(LINEAR_ONLY) | set(NOT_COVERED)
    assert registered <= covered, registered


@pytest.fixture(scope="module")
def case():
    model = cpfw.make_model("lorenz96", d_x=D_X, n_obs=M, rng=0)
    data = cpfw.simulate(model, rng=1)
    return model, data["y"].values[1:].copy()


def run(label, model, zs, **extra):
    name, params = FILTERS[label]
    params = {**params, **extra}
    if label in GAUSSIAN:
        out = cpfw.make_filter(name, model, rng=5, **params).batch_filter(zs)
        out.attrs["label"] = label
        return out
    f = cpfw.make_filter(name, model, N=N, rng=5, **params)
    out = f.batch_filter(zs, keep_particles=range(1, M + 1))
    out.attrs["label"] = label
    return out


def assert_honest(out) -> np.ndarray:
    """The invariants of failure reporting; returns the per-step failed flags."""
    failed = out["failed"].values
    assert set(np.unique(failed)) <= {0, 1}
    finite = np.isfinite(out["mean"].values).all(axis=1) & np.isfinite(out["var"].values).all(
        axis=1
    )
    assert np.all(failed[~finite] == 1), "a non-finite estimate reported as a success"
    name = out.attrs["log_likelihood_name"]  # log_evidence_constrained for the CPF
    ll = out[name].values
    assert np.all(np.isneginf(ll[failed == 1]))
    assert np.all(np.isfinite(ll[failed == 0]))
    total = out.attrs[f"{name}_total"]
    assert np.isneginf(total) if failed.any() else np.isfinite(total)
    assert out.attrs["n_failed"] == failed.sum()
    if out.attrs["label"] in GAUSSIAN:
        return failed
    # the per-step count of non-finite particles/members is exactly what the kept arrays show
    kept_bad = np.array([nonfinite_rows(p).sum() for p in out["particles"].values])
    np.testing.assert_array_equal(out["n_nonfinite"].values, kept_bad)
    for p, lw in zip(out["particles"].values, out["log_weights"].values, strict=True):
        bad = nonfinite_rows(p)
        if out.attrs["label"] in PARTICLE and not bad.all():
            assert np.all(np.isneginf(lw[bad]))  # a particle filter gives them weight 0
        w = np.exp(lw)
        assert np.all(np.isfinite(w)) and abs(w.sum() - 1.0) < 1e-12
    return failed


OUTLIERS = {
    "one component 1e20": (slice(0, 1), 1e20),
    "one component -1e20": (slice(0, 1), -1e20),
    "every component -1e20": (slice(None), -1e20),
    "one component 1e200 (overflow)": (slice(0, 1), 1e200),
}


@pytest.mark.parametrize("outlier", OUTLIERS)
@pytest.mark.parametrize("label", FILTERS)
def test_extreme_observation_fails_its_step_and_the_filter_recovers(case, label, outlier):
    model, ys = case
    comps, value = OUTLIERS[outlier]
    zs = ys.copy()
    zs[K, comps] = value
    out = run(label, model, zs)
    failed = assert_honest(out)
    assert failed[K] == 1 and failed[:K].sum() == 0
    assert np.all(np.isfinite(out["mean"].values[:K]))
    if label != "constrained":
        # the observation is skipped: the next steps assimilate normally again
        assert failed[K + 1 :].sum() == 0
        assert np.all(np.isfinite(out["mean"].values))
        # no member was moved towards the outlier: the estimates stay on the scale of the
        # Lorenz-96 attractor (|x_i| < 15 for F = 8), not of the observation
        assert np.abs(out["mean"].values).max() < 50.0
    # (the barrier CPF drives its particles to the outlier, where they diverge: every later
    # step fails, with NaN estimates, which assert_honest checked)


@pytest.mark.parametrize("missing_first", [False, True], ids=["observed", "unobserved"])
@pytest.mark.parametrize("label", FILTERS)
def test_diverging_dynamics_fail_the_step_that_diverged(case, label, missing_first):
    model, ys = case
    wild = cpfw.make_model(
        "lorenz96", d_x=D_X, n_obs=M, F=1e6, spinup=0, x0=model.x0.tolist(), rng=0
    )
    zs = ys.copy()
    if missing_first:
        zs[:2] = np.nan  # the first steps have no observation: still failed where it diverges
    out = run(label, wild, zs)
    failed = assert_honest(out)
    assert failed[0] == 1 and (label in GAUSSIAN or out["n_nonfinite"].values[0] > 0)
    assert np.all(failed == 1) and not np.isfinite(out["mean"].values).any()


@pytest.mark.parametrize("label", ENSEMBLE)
def test_huge_inflation_fails_every_analysis_and_keeps_the_forecast(case, label):
    model, ys = case
    out = run(label, model, ys, infl=1e300)
    failed = assert_honest(out)
    assert np.all(failed == 1)
    # a failed analysis keeps the forecast members: the estimates stay finite
    assert np.all(np.isfinite(out["mean"].values))


def _barrier_params(label):
    # the explicit step (tame = False): the default tames mu = 1e6 into a stable step
    # (docs/method.md#barrier-step), and this scenario is the step that overshoots. A tight set
    # (p = 2) makes the barrier act: at the default p = 8 whether any particle leaves C_n (and so
    # meets the barrier at all) depends on the draws; the APF's particles, chosen by their
    # first-stage weights, stayed inside with the stream-drawn prior and nothing overshot.
    if label == "constrained":
        return {"mu": 1e6, "tame": False, "p": 2.0}
    if label == "rejection":
        return {
            "constraint": cpfw.make_constraint(
                "rejection", on_cap="barrier", mu=1e6, max_tries=5, tame=False, p=2.0
            )
        }
    return {"constraint": cpfw.make_constraint("barrier", mu=1e6, tame=False, p=2.0)}


@pytest.mark.parametrize("label", [*TAKES_CONSTRAINT, "constrained", "rejection"])
def test_barrier_mu_1e6_is_flagged(case, label):
    model, ys = case
    out = run(label, model, ys, **_barrier_params(label))
    failed = assert_honest(out)
    # mu h sigma_x^2 / sigma_y^2 = 1000: the barrier step overshoots and paths blow up; the
    # steps where they did are flagged (n_nonfinite, checked against the kept particles)
    nonfinite = out["n_nonfinite"].values
    assert nonfinite.any() and failed.any()
    first = int(np.flatnonzero(nonfinite)[0])
    if label in ENSEMBLE:  # one diverged member is a diverged ensemble, from that step on
        assert failed[:first].sum() == 0 and np.all(failed[first:] == 1)
    assert np.all(failed[nonfinite == N] == 1)  # no finite particle left: failed


@pytest.mark.parametrize("label", [*ENSEMBLE, "filterpy_enkf"])
def test_a_failed_analysis_keeps_the_forecast_members(case, label):
    model, ys = case
    name, params = FILTERS[label]
    f = cpfw.make_filter(name, model, N=N, rng=5, **params)
    f.predict(ys[0])
    f.update(ys[0])
    z = ys[1].copy()
    z[0] = 1e20
    f.predict(z)
    forecast, x_prior = f.ensemble.copy(), np.array(f.x_prior, copy=True)
    f.update(z)
    assert f.failed and np.isneginf(f.log_likelihood) and np.isneginf(f.log_likelihood_total)
    np.testing.assert_array_equal(f.ensemble, forecast)
    np.testing.assert_array_equal(f.x_post, x_prior)
    f.predict(ys[2])
    f.update(ys[2])  # the next observation is assimilated normally
    assert not f.failed and np.isfinite(f.log_likelihood) and np.all(np.isfinite(f.x_post))
