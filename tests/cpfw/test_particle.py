"""The particle-filter base (the bootstrap PF) against the Kalman filter, and its bookkeeping.

The reference is filterpy's KalmanFilter on linear_gaussian (d_x = 4, d_y = 2) with F, Q from
``model.transition`` and the exact_linear kernel in the PF, so the PF targets exactly the KF's
posterior. Monte Carlo bounds: a PF estimate's error at (n, j) is ~ N(0, kappa_{n,j}^2 P_jj / ESS_n)
(the i.i.d. importance-sampling error inflated by kappa^2 >= ~1 from the resampling history,
Chopin 2004); kappa is estimated per point from 200 independent replicate runs, and a run at
N = 10,000 must lie within C = 4.5 such standard errors at all 200 points (Bonferroni: a Gaussian
family-wise false-alarm rate of 0.1 %).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from linear_models import DT, C, H, R, kalman, lg_case, lg_model, run_filter

import cpfw
import cpfw.numerics
from cpfw.errors import ParameterError
from cpfw.particle import ParticleFilter, weighted_cov, weighted_mean_var
from cpfw.protocols import Propagation


@pytest.fixture(scope="module")
def lg():
    return lg_case()


def run(model, ys, N, seed, name="bootstrap", **kw):
    return run_filter(name, model, ys, N, seed, **kw)


def check_against_kalman(lg, name):
    """PF mean and variance within C Monte Carlo standard errors of the KF at every step."""
    model, ys, (km, kv, _) = lg
    reps = [run(model, ys, 1000, 100 + r, name) for r in range(200)]
    e = np.array([r[0] for r in reps]) - km
    v = np.array([r[1] for r in reps]) - kv
    ess = np.array([r[2] for r in reps])
    kappa2_mean = (e**2 * ess / kv).mean(axis=0)  # (M, d_x)
    kappa2_var = (v**2 * ess / (2 * kv**2)).mean(axis=0)  # Var(s^2) ~ 2 P^2 / ESS for Gaussians
    # kappa >~ 1: the resampling history only adds error to the i.i.d. importance-sampling one
    assert np.median(kappa2_mean) > 0.8 and np.median(kappa2_var) > 0.8
    mean, var, ess1, _ = run(model, ys, 10_000, 7, name)
    se_mean = np.sqrt(kappa2_mean * kv / ess1)
    se_var = np.sqrt(kappa2_var * 2 / ess1) * kv
    assert np.all(np.abs(mean - km) <= C * se_mean), np.max(np.abs(mean - km) / se_mean)
    assert np.all(np.abs(var - kv) <= C * se_var), np.max(np.abs(var - kv) / se_var)
    return kappa2_mean


def check_rate(lg, name):
    """Time-averaged error of the mean falls like N^-1/2 from N = 100 to 10,000."""
    model, ys, (km, kv, _) = lg
    Ns = np.array([100, 316, 1000, 3162, 10_000])
    err = [
        np.mean(
            [
                np.sqrt(((run(model, ys, N, 500 + s, name)[0] - km) ** 2 / kv).mean())
                for s in range(4)
            ]
        )
        for N in Ns
    ]
    slope = np.polyfit(np.log(Ns), np.log(err), 1)[0]
    assert -0.65 <= slope <= -0.35, (slope, err)


def check_likelihood_unbiased(name, N=50, runs=1000):
    """E[exp(log Z_PF - log Z_KF)] = 1 on a short series (M = 5): finite, small variance."""
    model = lg_model(n_obs=5)
    ys = cpfw.simulate(model, rng=2)["y"].values[1:]
    kll = kalman(model, ys)[2].sum()
    ratio = np.empty(runs)
    for r in range(runs):
        pf = cpfw.make_filter(name, model, N=N, rng=10_000 + r)
        for y in ys:
            pf.predict(y)
            pf.update(y)
        ratio[r] = np.exp(pf.log_likelihood_total - kll)
    se = ratio.std(ddof=1) / np.sqrt(runs)
    assert abs(ratio.mean() - 1.0) <= 3 * se, (ratio.mean(), se)
    assert se < 0.05  # the check has power: it would see a bias of 15 %


# -- against the Kalman filter ------------------------------------------------------------------
def test_bootstrap_matches_kalman_mean_and_variance(lg):
    check_against_kalman(lg, "bootstrap")


def test_bootstrap_error_rate_is_n_to_minus_half(lg):
    check_rate(lg, "bootstrap")


def test_bootstrap_likelihood_is_unbiased():
    check_likelihood_unbiased("bootstrap")


def test_likelihood_increments_sum_to_total(lg):
    model, ys, (_, _, kll) = lg
    _, _, _, out = run(model, ys, 2000, 3)
    total = out.attrs["log_likelihood_total"]
    assert total == pytest.approx(out["log_likelihood"].values.sum(), rel=1e-12)
    # each increment is within a few tenths of the KF's at N = 2000
    assert np.max(np.abs(out["log_likelihood"].values - kll)) < 0.3
    assert out.attrs["n_failed"] == 0 and out["failed"].values.sum() == 0


# -- missing components and missing observations -----------------------------------------------
@pytest.mark.parametrize("name", ["bootstrap", "auxiliary"])
def test_nan_components_equal_removing_rows(lg, name):
    model, ys, _ = lg
    zs = ys.copy()
    zs[:, 1] = np.nan
    reduced = lg_model(H=H[:1], R=R[:1, :1])
    a = cpfw.make_filter(name, model, N=300, rng=5).batch_filter(zs)
    b = cpfw.make_filter(name, reduced, N=300, rng=5).batch_filter(ys[:, :1])
    for key in ("mean", "var", "ess", "log_likelihood"):
        np.testing.assert_allclose(a[key].values, b[key].values, rtol=1e-9, atol=1e-12)


def test_nan_components_match_kalman_with_rows_removed(lg):
    model, ys, _ = lg
    zs = ys.copy()
    zs[::3, 0] = np.nan
    zs[1::3, 1] = np.nan
    zs[10] = np.nan  # no observation at t_11
    km, kv, kll = kalman(model, zs)
    out = cpfw.make_filter("bootstrap", model, N=20_000, rng=8).batch_filter(zs)
    assert out["log_likelihood"].values[10] == 0.0
    # 20,000 particles: errors are a few hundredths of a posterior sd (kappa <~ 6 above)
    z = np.abs(out["mean"].values - km) / np.sqrt(kv)
    assert z.max() < 6 * 4.5 / np.sqrt(out["ess"].values.min()), z.max()
    assert abs(out.attrs["log_likelihood_total"] - kll.sum()) < 0.5


def test_no_observation_keeps_weights_and_predicts(lg):
    model, ys, _ = lg
    pf = ParticleFilter(model, N=500, rng=3, ess_threshold=0.5)
    pf.predict(ys[0])
    pf.update(ys[0])
    pf.predict(None)
    logw, x = pf.log_weights.copy(), pf.particles.copy()
    pf.update(None)
    np.testing.assert_array_equal(pf.log_weights, logw)
    np.testing.assert_array_equal(pf.particles, x)
    assert pf.log_likelihood == 0.0 and not pf.resampled
    np.testing.assert_allclose(pf.x_post, pf.x_prior)
    # an all-NaN z is no observation as well
    pf.predict()
    pf.update(np.full(2, np.nan))
    assert pf.log_likelihood == 0.0


# -- ESS threshold, resampling and estimates -------------------------------------------------------
def test_ess_threshold_one_resamples_every_observed_step(lg):
    model, ys, _ = lg
    out = cpfw.make_filter("bootstrap", model, N=200, rng=1, ess_threshold=1.0).batch_filter(ys)
    assert out["resampled"].values.all()


def test_ess_threshold_semantics(lg):
    model, ys, _ = lg
    pf = ParticleFilter(model, N=400, rng=4, ess_threshold=0.6)
    for y in ys[:20]:
        pf.predict(y)
        pf.update(y)
        assert pf.resampled == (pf.ess < 0.6 * pf.N)
        assert pf.ess == pytest.approx(1.0 / np.sum(pf._post_src[1] ** 2))
        if pf.resampled:
            np.testing.assert_allclose(pf.weights, 1.0 / pf.N)
    # a tiny threshold never resamples; the weights keep accumulating
    out = cpfw.make_filter("bootstrap", model, N=200, rng=1, ess_threshold=1e-9).batch_filter(
        ys[:, :]
    )
    assert out["resampled"].values.sum() == 0


def test_estimate_is_weighted_mean_before_resampling(lg):
    model, ys, _ = lg
    pf = ParticleFilter(model, N=300, rng=2, ess_threshold=1.0)
    pf.predict(ys[0])
    x_pred, w_prev = pf.particles.copy(), pf.weights.copy()
    np.testing.assert_allclose(pf.x_prior, w_prev @ x_pred)
    pf.update(ys[0])
    g = np.exp(model.loglik(ys[0], x_pred))
    w = w_prev * g / np.sum(w_prev * g)
    np.testing.assert_allclose(pf.x_post, w @ x_pred, rtol=1e-12)
    np.testing.assert_allclose(pf.var, weighted_mean_var(x_pred, w)[1], rtol=1e-10)
    np.testing.assert_allclose(pf.P_post, np.cov(x_pred.T, aweights=w, bias=True), rtol=1e-10)
    assert pf.log_likelihood == pytest.approx(np.log(np.sum(w_prev * g)), rel=1e-12)
    assert pf.resampled and np.isclose(pf.weights.sum(), 1.0)


def test_weighted_helpers():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((50, 3))
    w = rng.random(50)
    w /= w.sum()
    m, v = weighted_mean_var(x, w)
    np.testing.assert_allclose(m, np.average(x, axis=0, weights=w))
    np.testing.assert_allclose(v, np.diag(weighted_cov(x, w)))


# -- weight collapse ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["bootstrap", "auxiliary"])
def test_weight_collapse_is_recorded_and_the_filter_goes_on(lg, name):
    model, ys, _ = lg
    zs = ys.copy()
    zs[2] = 1e300  # every log g is -inf (the squared residual overflows)
    out = cpfw.make_filter(name, model, N=5000, rng=6).batch_filter(zs)
    failed = out["failed"].values
    assert failed[2] == 1 and failed.sum() == 1 and out.attrs["n_failed"] == 1
    assert np.isneginf(out["log_likelihood"].values[2])
    assert np.isneginf(out.attrs["log_likelihood_total"])
    assert np.all(np.isfinite(out["mean"].values)) and np.all(np.isfinite(out["var"].values))
    # the collapsed step carries no information: the filter then follows the KF that skips it
    zs[2] = np.nan
    km, kv, _ = kalman(model, zs)
    late = slice(5, None)
    assert np.all(np.abs(out["mean"].values[late] - km[late]) < 0.5 * np.sqrt(kv[late]))
    assert np.all(out["ess"].values[late] > 0)


class NaNMaskAt:
    """A constraint test double: identity dynamics, a NaN truncation mask at one step."""

    name = "nan_mask"

    def __init__(self, step):
        self.step, self.calls = step, 0

    def constrain(self, kernel, model):
        outer = self

        class K:
            def propagate_window(self, x, window, rng):
                outer.calls += 1
                return Propagation(kernel.propagate(x, window.t0, window.t1, rng))

        return K()

    def sample_prior(self, model, n, rng):
        return None

    def log_weight_mask(self, y, x, model):
        return np.full(x.shape[0], np.nan if self.calls == self.step else 0.0)


def test_nan_weights_collapse_is_recorded(lg):
    model, ys, _ = lg
    out = ParticleFilter(model, N=200, rng=1, constraint=NaNMaskAt(4)).batch_filter(ys)
    assert out["failed"].values.tolist().index(1) == 3 and out.attrs["n_failed"] == 1
    assert out["ess"].values[3] == 0.0
    assert np.all(np.isfinite(out["mean"].values))


# -- the constraint plumbing ---------------------------------------------------------------------
class Recorder:
    """A constraint test double that records its Windows and adds a known proposal log-weight."""

    name = "recorder"
    params = {"p": 1}

    def __init__(self):
        self.windows = []

    def constrain(self, kernel, model):
        outer = self

        class K:
            def propagate_window(self, x, window, rng):
                outer.windows.append(window)
                x1 = kernel.propagate(x, window.t0, window.t1, rng)
                lw = -0.5 * x1[:, 0] ** 2  # a proposal term: exp(lw) multiplies the weights
                diag = {"tries": 2.0} if window.y_next is not None else {}
                return Propagation(x1, lw, diag)

        return K()

    def sample_prior(self, model, n, rng):
        return np.full((n, model.d_x), 0.25)

    def log_weight_mask(self, y, x, model):
        return np.where(x[:, 1] > 10.0, -np.inf, 0.0)


def test_constraint_plumbing(lg):
    model, ys, _ = lg
    zs = ys[:6].copy()
    zs[3] = np.nan
    model6 = lg_model(n_obs=6)
    con = Recorder()
    pf = cpfw.make_filter("bootstrap", model6, N=100, rng=0, constraint=con, ess_threshold=1.0)
    np.testing.assert_array_equal(pf.particles, 0.25)  # the constrained prior replaced pi_0
    x_before = pf.particles.copy()
    pf.predict(zs[0])
    w = con.windows[0]
    assert (w.n, w.t0, w.t1, w.y_prev) == (1, 0.0, DT, None)
    np.testing.assert_array_equal(w.y_next, zs[0])
    lw_expected = model6.loglik(zs[0], pf.particles) - 0.5 * pf.particles[:, 0] ** 2
    x_pred = pf.particles.copy()
    pf.update(zs[0])
    w_expected = np.exp(lw_expected - lw_expected.max())
    w_expected /= w_expected.sum()
    np.testing.assert_allclose(pf.x_post, w_expected @ x_pred, rtol=1e-10)
    assert not np.array_equal(x_before, x_pred)
    pf2 = cpfw.make_filter("bootstrap", model6, N=100, rng=0, constraint=Recorder())
    out = pf2.batch_filter(zs)
    ws = pf2.constraint.windows
    assert [w.n for w in ws] == [1, 2, 3, 4, 5, 6]
    np.testing.assert_array_equal(ws[1].y_prev, zs[0])
    assert ws[3].y_next is None and ws[4].y_prev is None  # no observation at t_4
    # a diagnostic reported at some steps only is NaN at the others
    tries = out["tries"].values
    assert np.isnan(tries[3]) and np.all(tries[[0, 1, 2, 4, 5]] == 2.0)
    assert out.attrs["config"].count('"constraint": "recorder"') == 1


# -- bad input -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kw, param",
    [
        ({"N": 0}, "N"),
        ({"N": 2.5}, "N"),
        ({"ess_threshold": 0.0}, "ess_threshold"),
        ({"ess_threshold": 1.5}, "ess_threshold"),
        ({"ess_threshold": -0.1}, "ess_threshold"),
        ({"resampler": 3}, "resampler"),
        ({"constraint": 3}, "constraint"),
        ({"kernel": 3}, "kernel"),
    ],
)
def test_bad_parameters_raise_naming_them(lg, kw, param):
    model = lg[0]
    with pytest.raises(ParameterError) as err:
        ParticleFilter(model, rng=0, **kw)
    assert err.value.parameter == param and param in str(err.value)


def test_bad_observations_raise_before_any_work(lg):
    model, ys, _ = lg
    pf = ParticleFilter(model, N=50, rng=0)
    x0 = pf.particles.copy()
    with pytest.raises(ParameterError, match="z_next"):
        pf.predict(np.zeros(3))
    np.testing.assert_array_equal(pf.particles, x0)
    assert pf.n == 0
    pf.predict(ys[0])
    x1, lw = pf.particles.copy(), pf.log_weights.copy()
    for bad in (np.zeros(3), np.zeros((2, 1)), np.array([np.inf, 0.0]), "ab"):
        with pytest.raises(ParameterError) as err:
            pf.update(bad)
        assert err.value.parameter == "z"
    np.testing.assert_array_equal(pf.particles, x1)
    np.testing.assert_array_equal(pf.log_weights, lw)
    with pytest.raises(ParameterError, match="zs"):
        ParticleFilter(model, N=50, rng=0).batch_filter(np.zeros((50, 3)))


def test_unknown_resampler_lists_the_registered_ones(lg):
    with pytest.raises(cpfw.UnknownPluginError, match="systematic"):
        ParticleFilter(lg[0], rng=0, resampler="nope")


class PoisonOne:
    """A kernel wrapper that makes particle 0 NaN (an integration that blew up)."""

    name = "poison"

    def __init__(self, kernel):
        self.kernel, self.model = kernel, kernel.model

    def propagate(self, x, t0, t1, rng, **kw):
        out = self.kernel.propagate(x, t0, t1, rng, **kw)
        out[0] = np.nan
        return out


def test_a_non_finite_particle_gets_weight_zero(lg):
    model, ys, _ = lg
    pf = ParticleFilter(model, N=100, rng=0, ess_threshold=1e-9)
    pf.kernel = PoisonOne(pf.kernel)
    out = pf.batch_filter(ys, keep_particles=[3])
    assert np.all(np.isfinite(out["mean"].values)) and np.all(np.isfinite(out["var"].values))
    assert out["failed"].values.sum() == 0 and np.isfinite(out.attrs["log_likelihood_total"])
    assert out["particles"].shape == (1, 100, 4)
    assert np.isneginf(out["log_weights"].values[0, 0])
    np.testing.assert_allclose(np.exp(out["log_weights"].values[0]).sum(), 1.0)
    assert out["n_nonfinite"].values.tolist() == [1] * len(ys)


# -- numerical faults (docs/architecture.md#failures) ------------------------------------------
class RecordingResampler:
    """A resampler that skips every check (inverse CDF on the weights as given), recording the
    weights it is handed."""

    __name__ = "recording"

    def __init__(self):
        self.sums: list[float] = []

    def __call__(self, w, rng):
        self.sums.append(float(np.sum(w)))
        return np.minimum(np.searchsorted(np.cumsum(w), rng.random(w.size)), w.size - 1)


@pytest.mark.parametrize("name", ["bootstrap", "auxiliary"])
@pytest.mark.parametrize("value", [1e20, -1e20, 1e12, 1e5])
def test_extreme_observation_gives_normalised_weights_and_a_flagged_step(lg, name, value):
    model, ys, _ = lg
    zs = ys.copy()
    zs[4, 0] = value  # log g ~ -value^2 / (2 R_00) for every particle: huge and nearly tied
    res = RecordingResampler()
    pf = cpfw.make_filter(name, model, N=300, rng=3, resampler=res, ess_threshold=1.0)
    out = pf.batch_filter(zs)
    # the resampler only ever sees normalised weights, even the one that checks nothing
    assert res.sums and np.all(np.abs(np.array(res.sums) - 1.0) <= 1e-12)
    failed = out["failed"].values
    mean = out["mean"].values
    assert np.all(np.isfinite(mean)) and np.abs(mean).max() < 100  # never N times too large
    if abs(value) ** 2 / (2 * R[0, 0]) > cpfw.numerics.LOGLIK_LIMIT:
        # float64 cannot tell the particles' likelihoods apart: the step fails, not the filter
        assert failed.tolist().index(1) == 4 and failed.sum() == 1
        assert np.isneginf(out["log_likelihood"].values[4])
        assert np.isneginf(out.attrs["log_likelihood_total"])
    else:  # resolved: the weights are exact and the step is a (degenerate) success
        assert failed.sum() == 0 and np.isfinite(out.attrs["log_likelihood_total"])


def _bad_resamplers():
    def floats(w, rng):
        return np.zeros(w.size)

    def short(w, rng):
        return np.zeros(w.size - 1, dtype=int)

    def beyond(w, rng):
        return np.full(w.size, w.size)

    def negative(w, rng):
        return np.full(w.size, -1)

    return [
        (floats, "float64 values"),
        (short, r"shape \(49,\)"),
        (beyond, "must lie in"),
        (negative, "must lie in"),
    ]


@pytest.mark.parametrize("name", ["bootstrap", "auxiliary"])
@pytest.mark.parametrize("bad", _bad_resamplers(), ids=lambda b: b[0].__name__)
def test_a_user_resamplers_output_is_checked(lg, name, bad):
    model, ys, _ = lg
    fn, needle = bad
    pf = cpfw.make_filter(name, model, N=50, rng=0, resampler=fn, ess_threshold=1.0)
    with pytest.raises(ParameterError, match=needle) as err:
        pf.batch_filter(ys)
    assert err.value.parameter == "resampler" and repr(fn.__name__) in str(err.value)


class PoisonAll:
    """A kernel wrapper that makes every particle NaN in the window ending at t_k."""

    name = "poison_all"

    def __init__(self, kernel, k):
        self.kernel, self.model, self.k = kernel, kernel.model, k

    def propagate(self, x, t0, t1, rng, **kw):
        out = self.kernel.propagate(x, t0, t1, rng, **kw)
        if np.isclose(t1, self.model.times[self.k]):
            out[:] = np.nan
        return out


@pytest.mark.parametrize("name", ["bootstrap", "auxiliary"])
def test_all_particles_nan_at_an_unobserved_step_fail_that_step(lg, name):
    model, ys, _ = lg
    zs = ys.copy()
    zs[2:5] = np.nan  # t_3..t_5 have no observation; the particles die in the window to t_3
    pf = cpfw.make_filter(name, model, N=100, rng=0)
    pf.kernel = PoisonAll(pf.kernel, 3)
    out = pf.batch_filter(zs)
    failed = out["failed"].values
    assert failed[:2].sum() == 0 and np.all(failed[2:] == 1)  # index 2 is t_3
    assert np.all(np.isfinite(out["mean"].values[:2]))
    assert np.all(np.isnan(out["mean"].values[2:]))  # no finite particle: no estimate
    assert np.isneginf(out.attrs["log_likelihood_total"]) and out.attrs["n_failed"] == len(ys) - 2
    assert out["n_nonfinite"].values[2] == 100


def test_particles_dying_at_an_unobserved_step_get_weight_zero_there(lg):
    model, ys, _ = lg
    zs = ys.copy()
    zs[1] = np.nan

    class PoisonHalf(PoisonOne):
        def propagate(self, x, t0, t1, rng, **kw):
            out = self.kernel.propagate(x, t0, t1, rng, **kw)
            if np.isclose(t1, self.model.times[2]):
                out[: out.shape[0] // 2] = np.inf
            return out

    pf = ParticleFilter(model, N=100, rng=0, ess_threshold=1e-9)
    pf.kernel = PoisonHalf(pf.kernel)
    pf.predict(zs[0])
    pf.update(zs[0])
    w_before = pf.weights.copy()
    pf.predict(zs[1])
    assert pf.n_nonfinite == 50 and np.all(np.isfinite(pf.x_prior))
    pf.update(zs[1])  # no observation, yet the step sees the non-finite particles
    assert not pf.failed and np.all(pf.weights[:50] == 0.0)
    np.testing.assert_allclose(pf.weights[50:], w_before[50:] / w_before[50:].sum())
    # the lost mass lowers the likelihood estimate, as a likelihood of 0 would
    assert pf.log_likelihood == pytest.approx(np.log(w_before[50:].sum()), rel=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    exponent=st.floats(-2.0, 200.0),
    sign=st.sampled_from([-1.0, 1.0]),
    comp=st.integers(0, 1),
    name=st.sampled_from(["bootstrap", "auxiliary"]),
)
def test_any_observation_gives_normalised_weights_or_a_flagged_step(lg, exponent, sign, comp, name):
    model, ys, _ = lg
    z = ys[0].copy()
    z[comp] += sign * 10.0**exponent
    pf = cpfw.make_filter(name, model, N=200, rng=4, ess_threshold=1e-9)
    pf.predict(z)
    with np.errstate(over="ignore", invalid="ignore"):
        logg = model.loglik(z, pf.particles)
    pf.update(z)
    w = pf.weights
    assert np.all(np.isfinite(w)) and abs(w.sum() - 1.0) <= 1e-12
    assert np.all(np.isfinite(pf.x_post)) and np.all(np.isfinite(pf.var))
    if name == "bootstrap":  # the APF's look-ahead weights differ; its own check is the same one
        expect_failed = not np.isfinite(logg).any() or cpfw.numerics.unresolved(logg)
        assert pf.failed == expect_failed
    assert pf.failed == np.isneginf(pf.log_likelihood)
    if pf.failed:  # the observation is skipped: the estimate is the prediction
        np.testing.assert_array_equal(pf.x_post, pf.x_prior)
