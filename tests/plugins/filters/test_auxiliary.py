"""The auxiliary PF (docs/method.md#auxiliary-pf) against the Kalman filter and its own definition.

Same reference and Monte Carlo bounds as tests/cpfw/test_particle.py: filterpy's KalmanFilter on
linear_gaussian (d_x = 4, d_y = 2, exact_linear kernel), per-point standard errors
kappa_{n,j} sqrt(P_jj / ESS_n) with kappa estimated from 200 independent replicates, C = 4.5
(Bonferroni, family-wise 0.1 %). The model keeps H Q H^T well below R, where the second-stage
weights g(x) / g(mu) have finite variance (it is infinite once H Q H^T >= R).
"""

from __future__ import annotations

import numpy as np
import pytest
from cpfw_plugins.filters.auxiliary import AuxiliaryPF
from linear_models import DT, C, H, R, kalman, lg_case, lg_model, run_filter

import cpfw
from cpfw.errors import ParameterError
from cpfw.protocols import Propagation


@pytest.fixture(scope="module")
def lg():
    return lg_case()


def run(model, ys, N, seed, **kw):
    return run_filter("auxiliary", model, ys, N, seed, **kw)


def test_second_stage_variance_is_finite(lg):
    model = lg[0]
    _, Q = model.transition(0.0, DT)
    assert np.linalg.eigvalsh(R - 3 * H @ Q @ H.T).min() > 0


def test_apf_matches_kalman_mean_and_variance(lg):
    model, ys, (km, kv, _) = lg
    reps = [run(model, ys, 1000, 100 + r) for r in range(200)]
    e = np.array([r[0] for r in reps]) - km
    v = np.array([r[1] for r in reps]) - kv
    ess = np.array([r[2] for r in reps])
    kappa2_mean = (e**2 * ess / kv).mean(axis=0)
    kappa2_var = (v**2 * ess / (2 * kv**2)).mean(axis=0)
    assert np.median(kappa2_mean) > 0.8 and np.median(kappa2_var) > 0.8
    mean, var, ess1, out = run(model, ys, 10_000, 7)
    se_mean = np.sqrt(kappa2_mean * kv / ess1)
    se_var = np.sqrt(kappa2_var * 2 / ess1) * kv
    assert np.all(np.abs(mean - km) <= C * se_mean), np.max(np.abs(mean - km) / se_mean)
    assert np.all(np.abs(var - kv) <= C * se_var), np.max(np.abs(var - kv) / se_var)
    assert out["resampled"].values.all()  # ancestors are resampled at every step
    # the look-ahead pays: the second-stage ESS beats the bootstrap PF's on the same data
    boot = cpfw.make_filter("bootstrap", model, N=10_000, rng=7).batch_filter(ys)
    assert out["ess"].values.mean() > 1.1 * boot["ess"].values.mean()


def test_apf_error_rate_is_n_to_minus_half(lg):
    model, ys, (km, kv, _) = lg
    Ns = np.array([100, 316, 1000, 3162, 10_000])
    err = [
        np.mean(
            [np.sqrt(((run(model, ys, N, 500 + s)[0] - km) ** 2 / kv).mean()) for s in range(4)]
        )
        for N in Ns
    ]
    slope = np.polyfit(np.log(Ns), np.log(err), 1)[0]
    assert -0.65 <= slope <= -0.35, (slope, err)


def test_apf_likelihood_is_unbiased():
    model = lg_model(n_obs=5)
    ys = cpfw.simulate(model, rng=2)["y"].values[1:]
    kll = kalman(model, ys)[2].sum()
    runs = 1000
    ratio = np.empty(runs)
    for r in range(runs):
        pf = AuxiliaryPF(model, N=50, rng=10_000 + r)
        for y in ys:
            pf.predict(y)
            pf.update(y)
        ratio[r] = np.exp(pf.log_likelihood_total - kll)
    se = ratio.std(ddof=1) / np.sqrt(runs)
    assert abs(ratio.mean() - 1.0) <= 3 * se, (ratio.mean(), se)
    assert se < 0.05


def test_one_cycle_follows_the_definition(lg):
    """Steps 1-5 of docs/method.md#auxiliary-pf, replayed with the same random stream."""
    model, ys, _ = lg
    pf = AuxiliaryPF(model, N=200, rng=3)
    pf.predict(ys[0])
    pf.update(ys[0])  # now weighted (second stage), not uniform
    x0, logw0 = pf.particles.copy(), pf.log_weights.copy()
    state = pf.rng.bit_generator.state
    pf.predict(ys[1])
    x_prior = pf.x_prior.copy()
    pf.update(ys[1])

    rng = np.random.default_rng()
    rng.bit_generator.state = state
    mu = pf.kernel.propagate(x0, DT, 2 * DT, rng, noise=False)
    np.testing.assert_allclose(mu, x0 @ model.transition(0, DT)[0].T)
    log_g_mu = model.loglik(ys[1], mu)
    first = logw0 + log_g_mu
    lam = np.exp(first - first.max())
    lam /= lam.sum()
    a = pf.resampler(lam, rng)
    x1 = pf.kernel.propagate(x0[a], DT, 2 * DT, rng)
    np.testing.assert_allclose(pf._post_src[0], x1)
    second = model.loglik(ys[1], x1) - log_g_mu[a]
    w = np.exp(second - second.max())
    w /= w.sum()
    np.testing.assert_allclose(pf.x_post, w @ x1, rtol=1e-10)
    ll = np.log(np.sum(np.exp(logw0) * np.exp(log_g_mu))) + np.log(np.mean(np.exp(second)))
    assert pf.log_likelihood == pytest.approx(ll, rel=1e-10)
    wp = np.exp(-log_g_mu[a] + log_g_mu[a].min())
    np.testing.assert_allclose(x_prior, (wp / wp.sum()) @ x1, rtol=1e-10)
    assert pf.resampled and 0 < pf.first_stage_ess <= pf.N


def test_without_look_ahead_it_is_a_bootstrap_step(lg):
    model, ys, _ = lg
    apf = AuxiliaryPF(model, N=300, rng=4)
    boot = cpfw.make_filter("bootstrap", model, N=300, rng=4, ess_threshold=1.0)
    for f in (apf, boot):
        for y in ys[:5]:
            f.predict()
            f.update(y)
    np.testing.assert_array_equal(apf.particles, boot.particles)
    assert apf.log_likelihood_total == boot.log_likelihood_total
    assert apf.first_stage_log_likelihood is None


def test_no_observation_after_look_ahead(lg):
    model, ys, _ = lg
    pf = AuxiliaryPF(model, N=300, rng=4)
    pf.predict(ys[0])
    pf.update(None)  # the look-ahead is undone: weights 1 / g(mu^a), no likelihood
    assert pf.log_likelihood == 0.0
    np.testing.assert_allclose(pf.x_post, pf.x_prior)


class Shift:
    """A constraint test double: the move through K then a fixed shift; records its windows."""

    name = "shift"

    def __init__(self):
        self.windows = []

    def constrain(self, kernel, model):
        outer = self

        class K:
            def propagate_window(self, x, window, rng):
                outer.windows.append(window)
                return Propagation(
                    kernel.propagate(x, window.t0, window.t1, rng) + 0.1, None, {"k": 1.0}
                )

        return K()

    def sample_prior(self, model, n, rng):
        return None

    def log_weight_mask(self, y, x, model):
        return None


def test_constraint_moves_go_through_the_constrained_kernel(lg):
    model, ys, _ = lg
    con = Shift()
    out = cpfw.make_filter("auxiliary", model, N=200, rng=0, constraint=con).batch_filter(ys)
    assert len(con.windows) == ys.shape[0]
    np.testing.assert_array_equal(con.windows[2].y_next, ys[2])
    np.testing.assert_array_equal(con.windows[2].y_prev, ys[1])
    assert np.all(out["k"].values == 1.0) and np.all(np.isfinite(out["mean"].values))
    assert out.attrs["config"].count('"constraint": "shift"') == 1


@pytest.mark.parametrize("kw, param", [({"N": 0}, "N"), ({"ess_threshold": 0}, "ess_threshold")])
def test_bad_parameters(lg, kw, param):
    with pytest.raises(ParameterError) as err:
        AuxiliaryPF(lg[0], rng=0, **kw)
    assert err.value.parameter == param


def test_bad_observation_raises_before_any_work(lg):
    model, ys, _ = lg
    pf = AuxiliaryPF(model, N=50, rng=0)
    x0 = pf.particles.copy()
    with pytest.raises(ParameterError, match="z_next"):
        pf.predict(np.zeros(5))
    assert pf.n == 0
    np.testing.assert_array_equal(pf.particles, x0)
    pf.predict(ys[0])
    with pytest.raises(ParameterError, match="^z:"):
        pf.update(np.zeros(1))


def test_registered():
    names = [p.name for p in cpfw.plugins()["filters"]]
    assert "auxiliary" in names
    assert isinstance(cpfw.make_filter("auxiliary", lg_model(3), N=10, rng=0), AuxiliaryPF)
