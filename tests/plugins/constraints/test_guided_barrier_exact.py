"""The guided barrier (defensive mixture, docs/method.md#defensive-mixture) against the exact
filter of the Euler chain, on the 2-D OU of issue 19: one observation, and four at irregular times.

For each case and N in {200, 2000} (a factor 10), R independent runs give the filter means and
log-likelihoods. Consistency with error O(N^-1/2) means: the mean over runs of m_n - m_n^exact is
zero up to its standard error sd / sqrt(R) (a z-score, t with R - 1 degrees of freedom: |z| < 4
has probability 1 - 1e-3), at both N; and exp(ll - ll_exact) is unbiased for 1 at any N (the
particle filter's likelihood estimate is unbiased), so its mean over runs lies within 3 standard
errors of 1. The bare proposal (defensive = 0, the behaviour before issue 19) fails both: its
weights are unbounded, and the paths that leave the barrier's tube are never drawn (z = 10 to 17
at N = 2000 with these runs, E[exp] = 0.85 +- 0.01).
"""

from __future__ import annotations

import numpy as np
import pytest
from cpfw_plugins.constraints.barrier import Barrier
from kalman_reference import euler_chain_reference

import cpfw
from cpfw.protocols import Window

R = 20  # independent runs per (case, N)
NS = (200, 2000)
CASES = {
    "one-observation": ([0.0, 0.425294], [[0.69468333]]),
    "irregular-times": ([0.0, 0.137, 0.25, 0.425294, 0.61], None),  # y simulated
}


def _model(times):
    return cpfw.make_model(
        "ornstein_uhlenbeck",
        theta=[[0.5, -1.0], [1.0, 0.5]],
        mu=[1.0, -0.5],
        sigma=0.5,
        H=[[1.0, 0.0]],
        R=[[0.1]],
        h=1e-3,
        times=times,
        scheme="euler_maruyama",
    )


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    times, ys = CASES[request.param]
    model = _model(times)
    ys = cpfw.simulate(model, rng=5)["y"].values[1:] if ys is None else np.asarray(ys)
    return model, ys, euler_chain_reference(model, ys)


def _replicates(model, ys, N, defensive=0.2, reps=R):
    means, lls = [], []
    for r in range(reps):
        bar = Barrier(as_proposal=True, defensive=defensive)
        out = cpfw.make_filter("bootstrap", model, N=N, rng=1000 + r, constraint=bar)
        out = out.batch_filter(ys)
        means.append(out["mean"].values)
        lls.append(out.attrs["log_likelihood_total"])
    return np.array(means), np.array(lls)


def _z(means, exact):
    return (means.mean(0) - exact) / (means.std(0, ddof=1) / np.sqrt(means.shape[0]))


def _likelihood_ratio(lls, ll_exact):
    e = np.exp(lls - ll_exact)
    return e.mean(), e.std(ddof=1) / np.sqrt(e.size)


@pytest.mark.parametrize("N", NS)
def test_guided_barrier_is_consistent_against_the_exact_euler_filter(case, N):
    model, ys, exact = case
    means, lls = _replicates(model, ys, N)
    z = _z(means, exact.mean)
    assert np.all(np.abs(z) < 4), z
    ratio, se = _likelihood_ratio(lls, exact.loglik.sum())
    assert abs(ratio - 1.0) < 3 * se, (ratio, se)


def test_the_mixture_weight_is_bounded_and_draws_what_the_bare_proposal_misses():
    """log w = -log(alpha + (1 - alpha) dQ/dP) <= -log alpha for every path; some paths of the
    plain dynamics have dQ/dP < e^-20 (their weight is -log alpha to 1e-8): the bare proposal
    (alpha = 0) practically never draws them, though they carry posterior mass."""
    model = _model([0.0, 0.425294])
    kernel = cpfw.make_kernel("euler_maruyama", model)
    x = model.sample_prior(4000, np.random.default_rng(0))
    window = Window(1, 0.0, 0.425294, None, np.array([0.69468333]))
    for alpha in (0.05, 0.2, 0.5):
        ck = Barrier(as_proposal=True, defensive=alpha).constrain(kernel, model)
        out = ck.propagate_window(x, window, np.random.default_rng(1))
        assert np.isfinite(out.log_weight).all()
        assert out.log_weight.max() <= -np.log(alpha) + 1e-12
        missed = np.mean(out.log_weight > -np.log(alpha) - 1e-8)
        assert 0.01 < missed < alpha, missed


def test_defensive_must_lie_in_the_unit_interval():
    for bad in (-0.1, 1.0, 2.0):
        with pytest.raises(cpfw.ParameterError) as info:
            Barrier(as_proposal=True, defensive=bad)
        assert info.value.parameter == "defensive"
