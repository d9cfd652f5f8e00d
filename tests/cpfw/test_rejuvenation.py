"""Rejuvenation after resampling (cpfw.rejuvenation): the kernel jitter and the IMH resample-move.

The move must leave the filter's target invariant. Checked twice on the linear-Gaussian model of
the particle-filter tests (exact_linear kernel, so the target is the Kalman filter's): (1) directly,
pairs (x_0, x_1) drawn exactly from p(x_0, x_1 | y_1) keep the exact moments of x_1 after a move
with a high acceptance rate, while the proposal alone (every move accepted) moves them by many
standard errors; (2) in the filter, the moved PF's errors against the Kalman filter have the same
mean and spread as the plain PF's over replicates, while the regularised PF's variance is
visibly inflated (its documented O(h^2) bias).
"""

from __future__ import annotations

import numpy as np
import pytest
from linear_models import lg_case, lg_model

import cpfw
from cpfw.errors import ParameterError
from cpfw.rejuvenation import (
    Rejuvenation,
    imh_move,
    kernel_jitter,
    mol_bandwidth,
    reliability_covariance,
)


@pytest.fixture(scope="module")
def lg():
    return lg_case()


# -- the bandwidth and the jitter -----------------------------------------------------------------
def test_mol_bandwidth_formula():
    # A(d) = (4 / (d + 2))^(1/(d+4)); d = 2: A = 1 and h = N^-1/6
    assert mol_bandwidth(64, 2) == pytest.approx(64 ** (-1 / 6))
    assert mol_bandwidth(100, 3) == pytest.approx((4 / 5) ** (1 / 7) * 100 ** (-1 / 7))


def test_reliability_covariance_is_the_unbiased_weighted_covariance():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((7, 3))
    w = rng.random(7)
    w /= w.sum()
    a, s = reliability_covariance(x, w)
    C = (a * s[:, None]).T @ (a * s[:, None])
    d = x - w @ x
    expect = (d * w[:, None]).T @ d / (1 - w @ w)
    np.testing.assert_allclose(C, expect, rtol=1e-12)
    # equal weights: the usual ddof = 1 sample covariance
    a, s = reliability_covariance(x, np.full(7, 1 / 7))
    np.testing.assert_allclose((a * s[:, None]).T @ (a * s[:, None]), np.cov(x.T), rtol=1e-12)


@pytest.mark.parametrize("N", [3, 4000])  # the anomaly path (N <= d is not it: N = 3 = d) and eigh
def test_jitter_has_covariance_h2_C(N):
    rng = np.random.default_rng(1)
    d = 3
    L = np.array([[1.0, 0, 0], [0.5, 2.0, 0], [-1.0, 0.3, 0.5]])
    x = rng.standard_normal((N, d)) @ L.T
    w = np.full(N, 1 / N)
    a, s = reliability_covariance(x, w)
    C = (a * s[:, None]).T @ (a * s[:, None])
    n = 200_000
    eps = kernel_jitter(n, x, w, 0.3, rng)
    S = eps.T @ eps / n
    # Var of an entry of a sample covariance: (C_ii C_jj + C_ij^2) / n
    se = np.sqrt((np.outer(np.diag(C), np.diag(C)) + C**2) / n) * 0.09
    assert np.all(np.abs(S - 0.09 * C) <= 4.5 * se), np.max(np.abs(S - 0.09 * C) / se)
    assert np.all(np.abs(eps.mean(axis=0)) <= 4.5 * 0.3 * np.sqrt(np.diag(C) / n))


def test_duplicates_only_leaves_unique_draws_alone():
    rng = np.random.default_rng(3)
    x_before = rng.standard_normal((7, 2))
    w = np.full(7, 1 / 7)
    idx = np.array([0, 0, 1, 2, 2, 2, 3])
    x = Rejuvenation(regularise=1.0, regularise_which="duplicates").jitter(
        x_before[idx], idx, x_before, w, rng
    )
    moved = np.any(x != x_before[idx], axis=1)
    np.testing.assert_array_equal(moved, [True, True, False, True, True, True, False])
    x = Rejuvenation(regularise=1.0).jitter(x_before[idx], idx, x_before, w, rng)
    assert np.all(np.any(x != x_before[idx], axis=1))


def test_regularise_off_is_bit_identical(lg):
    model, ys, _ = lg
    a = cpfw.make_filter("bootstrap", model, N=100, rng=2).batch_filter(ys)
    b = cpfw.make_filter("bootstrap", model, N=100, rng=2, regularise=0.0).batch_filter(ys)
    np.testing.assert_array_equal(a["mean"].values, b["mean"].values)
    assert "move_acceptance" not in a and "regularise" not in a.attrs["config"]


# -- validation ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kw, name",
    [
        ({"regularise": -1.0}, "regularise"),
        ({"regularise": "big"}, "regularise"),
        ({"regularise_which": "some"}, "regularise_which"),
        ({"move": "mala"}, "move"),
        ({"move": "imh", "move_steps": 0}, "move_steps"),
        ({"move": "imh", "regularise": 1.0}, "move"),
    ],
)
@pytest.mark.parametrize("filt", ["bootstrap", "auxiliary", "constrained"])
def test_bad_options_name_the_parameter(kw, name, filt):
    model = cpfw.make_model("lorenz63", n_obs=2)
    with pytest.raises(ParameterError) as e:
        cpfw.make_filter(filt, model, N=10, **kw)
    assert e.value.parameter == name


# -- the move's invariance ------------------------------------------------------------------------
def _joint_posterior(model, y):
    """Mean (2d,) and covariance (2d, 2d) of (x_0, x_1) given y_1 (exact linear-Gaussian)."""
    F, Q = model.transition(model.times[0], model.times[1])
    d = model.d_x
    m = np.concatenate([model.m0, F @ model.m0])
    P0 = model.P0
    S = np.block([[P0, P0 @ F.T], [F @ P0, F @ P0 @ F.T + Q]])
    G = np.hstack([np.zeros((model.d_y, d)), model.H])  # y = G (x_0, x_1) + v
    K = S @ G.T @ np.linalg.inv(G @ S @ G.T + model.R)
    return m + K @ (y - G @ m), S - K @ G @ S


def _move_exact_pairs(accept_all: bool):
    """x_1 after one IMH move of N exact posterior pairs; (x_1 moved, exact mean, exact cov, rate)."""
    model = lg_model(n_obs=1)
    y = np.array([1.5, -1.0])  # an observation away from the prior mean, so the move has work
    mean, cov = _joint_posterior(model, y)
    N, d = 20_000, model.d_x
    rng = np.random.default_rng(11)
    pairs = mean + rng.standard_normal((N, 2 * d)) @ np.linalg.cholesky(cov).T
    pf = cpfw.make_filter("bootstrap", model, N=N, rng=12, move="imh")
    pf.predict(y)  # sets the window; the parents and end points are then replaced by exact draws
    pf._window_start, pf._proposal_logw, pf._nonfinite = pairs[:, :d], None, None
    pf._z_prev = None if accept_all else y  # z None: every proposal is accepted
    x = pairs[:, d:].copy()
    rate = imh_move(pf, x, np.arange(N), steps=1)
    return x, mean[d:], cov[d:, d:], rate


def test_imh_move_keeps_the_exact_posterior():
    x, m, P, rate = _move_exact_pairs(accept_all=False)
    N = x.shape[0]
    assert 0.3 < rate < 1.0  # the move changes most particles, and rejects some
    se = np.sqrt(np.diag(P) / N)
    assert np.all(np.abs(x.mean(axis=0) - m) <= 4.5 * se), (x.mean(axis=0) - m) / se
    S = np.cov(x.T)
    se_S = np.sqrt((np.outer(np.diag(P), np.diag(P)) + P**2) / N)
    assert np.all(np.abs(S - P) <= 4.5 * se_S), np.max(np.abs(S - P) / se_S)


def test_the_invariance_check_has_power():
    # accepting every proposal draws x_1 from K(x_0, .): no longer the posterior of x_1
    x, m, P, rate = _move_exact_pairs(accept_all=True)
    assert rate == 1.0
    se = np.sqrt(np.diag(P) / x.shape[0])
    assert np.max(np.abs(x.mean(axis=0) - m) / se) > 10


def _replicates(filt, model, ys, km, kv, reps, **kw):
    e, v, acc = [], [], []
    for r in range(reps):
        out = cpfw.make_filter(
            filt, model, N=500, rng=300 + r, ess_threshold=1.0, **kw
        ).batch_filter(ys)
        e.append(out["mean"].values - km)
        v.append(out["var"].values / kv - 1.0)
        if "move_acceptance" in out:
            acc.append(out["move_acceptance"].values)
    # per replicate: the time- and component-averaged normalised error and relative variance error
    e = np.array(e) / np.sqrt(kv)
    return e.mean(axis=(1, 2)), np.array(v).mean(axis=(1, 2)), np.array(acc)


@pytest.mark.parametrize("filt", ["bootstrap", "auxiliary"])
def test_moved_filter_targets_what_the_plain_filter_targets(lg, filt):
    """Over 20 replicates, the moved PF's mean error and relative variance error against the
    Kalman filter agree with the plain PF's (same N, the same finite-N bias) within 4 combined
    standard errors; the regularised PF's variance error does not (its O(h^2) inflation)."""
    model, ys, (km, kv, _) = lg
    reps = 20
    plain = _replicates(filt, model, ys, km, kv, reps)
    moved = _replicates(filt, model, ys, km, kv, reps, move="imh")
    jittered = _replicates(filt, model, ys, km, kv, reps, regularise=1.0)

    def z(a, b):
        return (a.mean() - b.mean()) / np.sqrt((a.var(ddof=1) + b.var(ddof=1)) / reps)

    assert abs(z(moved[0], plain[0])) < 4 and abs(z(moved[1], plain[1])) < 4
    assert z(jittered[1], plain[1]) > 8
    assert np.all(np.isfinite(moved[2])) and 0.3 < moved[2].mean() < 1.0


# -- every particle filter takes the options ------------------------------------------------------
@pytest.mark.parametrize("filt", ["auxiliary", "constrained"])
@pytest.mark.parametrize("kw", [{"regularise": 0.5}, {"move": "imh", "move_steps": 2}])
def test_apf_and_cpf_run_with_rejuvenation(filt, kw):
    model = cpfw.make_model("lorenz63", n_obs=8, dt_obs=0.1, h=0.01, sigma_x=1.0)
    data = cpfw.simulate(model, rng=3)
    out = cpfw.make_filter(filt, model, N=200, rng=4, **kw).batch_filter(data["y"])
    truth = data["truth"].sel(time=model.times[1:]).values
    rmse = np.sqrt(((out["mean"].values - truth) ** 2).mean())
    assert out.attrs["n_failed"] == 0 and rmse < 1.5  # sigma_y = 1: a working filter
    cfg = out.attrs["config"]
    if "move" in kw:
        acc = out["move_acceptance"].values
        assert np.all((acc[np.isfinite(acc)] >= 0) & (acc[np.isfinite(acc)] <= 1))
        assert np.isfinite(acc).any() and '"move": "imh"' in cfg
    else:
        assert '"regularise": 0.5' in cfg


@pytest.mark.parametrize("filt", ["bootstrap", "auxiliary"])
def test_what_the_log_likelihood_estimates(lg, filt):
    # the move keeps the target (and the unbiased likelihood estimate); the jitter does not
    model = lg[0]
    moved = cpfw.make_filter(filt, model, N=10, move="imh")
    jittered = cpfw.make_filter(filt, model, N=10, regularise=1.0)
    assert moved.estimates_log_likelihood is True
    assert jittered.estimates_log_likelihood is False
    assert "regularised" in jittered.log_likelihood_target
