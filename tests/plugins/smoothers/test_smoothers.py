"""The smoothers against exact answers on linear-Gaussian models (docs/method.md#smoothers).

The reference is the joint Gaussian of all states and observations conditioned directly
(tests/support/gaussian_reference.py): the smoothed means and covariances, the joint covariance
of consecutive states, and the fixed-lag moments E[X_n | y_1..y_{n+L}].

Statistical tests: R independent replicates (filter and backward seeds), each giving an estimate
per (time, component); the mean over replicates must lie within C standard errors of the exact
value, the standard error being the replicates' spread / sqrt(R). C = 4.5 is Bonferroni over the
2 M = 40 points of a test at family-wise 0.03 % (Phi^-1(1 - 0.0003 / 80) = 4.5). The particle
smoothers' O(1/N) bias is below 0.1 standard error at these N (Var/N against SE ~ 0.02).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gaussian_reference import JointGaussian

import cpfw

warnings.simplefilter("ignore", cpfw.PluginLoadWarning)

A = np.array([[-0.4, 1.0], [-1.0, -0.3]])
B = np.array([[0.5, 0.0], [0.2, 0.4]])
H = np.array([[1.0, 0.0]])
R = np.array([[0.1]])
M = 20
C = 4.5
REPS = 30


def model_and_data(**kw):
    times = np.r_[0.0, np.cumsum(np.random.default_rng(3).uniform(0.05, 0.4, M))]
    kw = {"A": A, "B": B, "H": H, "R": R, **kw}
    model = cpfw.make_model("linear_gaussian", times=times, **kw)
    ys = cpfw.simulate(model, rng=4)["y"].values[1:].copy()
    ys[5] = np.nan  # a time without observation
    return model, ys


@pytest.fixture(scope="module")
def case():
    model, ys = model_and_data()
    return model, ys, JointGaussian(model, ys)


def within(estimates: np.ndarray, exact: np.ndarray, c: float = C) -> None:
    """Mean over replicates (axis 0) within c standard errors of ``exact``, at every point."""
    avg = estimates.mean(axis=0)
    se = estimates.std(axis=0, ddof=1) / np.sqrt(estimates.shape[0])
    z = np.abs(avg - exact) / se
    assert z.max() < c, (z.max(), np.unravel_index(z.argmax(), z.shape))


@pytest.mark.parametrize("name", ["kalman", "ekf", "ukf"])
def test_rts_equals_the_exact_smoother(case, name):
    model, ys, ref = case
    mean, cov, _ = ref.smoother()
    ds = cpfw.make_smoother("rts", cpfw.make_filter(name, model), n_draws=2).smooth(ys)
    tol = 1e-10 if name == "kalman" else 1e-8  # RK4's O(h^4) for the moment ODEs
    np.testing.assert_allclose(ds["mean"].values, mean, rtol=0, atol=tol)
    np.testing.assert_allclose(ds["var"].values, np.diagonal(cov, 0, 1, 2), rtol=0, atol=tol)
    # the filter's own results ride along; the last smoothed time is the filter's
    np.testing.assert_allclose(ds["filter_mean"].values, ref.filter()[0], rtol=0, atol=tol)
    np.testing.assert_allclose(ds["mean"].values[-1], ds["filter_mean"].values[-1])
    assert ds["draws"].dims == ("draw", "time", "state") and ds.attrs["draws_are_paths"] == 1
    assert abs(ds.attrs["log_likelihood_total"] - ref.log_likelihood()) < tol


def test_rts_draws_are_exact_joint_paths(case):
    model, ys, ref = case
    mean, cov, joint = ref.smoother()
    K = 4000
    draws = cpfw.make_smoother("rts", cpfw.make_filter("kalman", model), n_draws=K, rng=7)
    d = draws.smooth(ys)["draws"].values.reshape(K, -1)  # (K, M d_x), time-major
    # means: SE sqrt(var / K); covariances of pairs (i, j): SE sqrt((S_ii S_jj + S_ij^2) / K)
    se_m = np.sqrt(np.diag(joint) / K)
    assert np.max(np.abs(d.mean(0) - mean.reshape(-1)) / se_m) < C
    S = np.cov(d, rowvar=False)
    # the variances and the cross-covariances of consecutive times (t_n, t_{n+1})
    i = np.arange(2 * (M - 1))
    pairs = [(i, i), (i, i + 2), (i, i + 3 - 2 * (i % 2))]
    for a, b in pairs:
        se = np.sqrt((joint[a, a] * joint[b, b] + joint[a, b] ** 2) / K)
        assert np.max(np.abs(S[a, b] - joint[a, b]) / se) < C


@pytest.mark.parametrize("method", ["rejection", "direct"])
def test_ffbs_means_within_monte_carlo_error_of_the_exact_smoother(case, method):
    model, ys, ref = case
    mean, cov, joint = ref.smoother()
    means, variances, lag1 = [], [], []
    for r in range(REPS):
        pf = cpfw.make_filter("bootstrap", model, N=200, rng=100 + r)
        ds = cpfw.make_smoother("ffbs", pf, n_draws=50, rng=200 + r, method=method).smooth(ys)
        means.append(ds["mean"].values)
        variances.append(ds["var"].values)
        d = ds["draws"].values[:, :, 0]  # component 0 at every time
        lag1.append([np.cov(d[:, n], d[:, n + 1])[0, 1] for n in range(M - 1)])
    within(np.array(means), mean)
    within(np.array(variances), np.diagonal(cov, 0, 1, 2))
    # joint paths: Cov(X_n[0], X_{n+1}[0]) from the draws
    exact_lag1 = np.array([joint[2 * n, 2 * (n + 1)] for n in range(M - 1)])
    within(np.array(lag1), exact_lag1)
    if method == "rejection":
        assert ds.attrs["mean_proposals"] >= 1.0 and ds.attrs["n_direct_fallback"] >= 0


def test_ffbs_on_a_one_step_euler_chain_smooths_that_chain():
    # h >= every window: the PF runs one Euler step per window, whose Gaussian density FFBS
    # uses; the target is the smoother of the Euler chain x' = (I + dt A) x + N(0, dt B B^T)
    model, ys = model_and_data(scheme="euler_maruyama", h=0.5)
    euler = JointGaussian(model, ys, transition=lambda dt: (np.eye(2) + dt * A, dt * B @ B.T))
    means = [
        cpfw.make_smoother(
            "ffbs", cpfw.make_filter("bootstrap", model, N=200, rng=300 + r), n_draws=50, rng=r
        )
        .smooth(ys)["mean"]
        .values
        for r in range(REPS)
    ]
    within(np.array(means), euler.smoother()[0])


def test_fixed_lag_within_monte_carlo_error_of_the_exact_fixed_lag_smoother(case):
    model, ys, ref = case
    lag = 3
    exact, _ = ref.fixed_lag(lag)
    means = []
    for r in range(REPS):
        pf = cpfw.make_filter("bootstrap", model, N=300, rng=400 + r, ess_threshold=0.5)
        means.append(cpfw.make_smoother("fixed_lag", pf, lag=lag, rng=r).smooth(ys)["mean"].values)
    within(np.array(means), exact)


def test_fixed_lag_zero_is_the_filter_and_the_genealogy_is_exact():
    # lag 0: the filter's weighted particles, exactly
    model, ys = model_and_data()
    ds = cpfw.make_smoother("fixed_lag", cpfw.make_filter("bootstrap", model, N=50), lag=0)
    out = ds.smooth(ys)
    np.testing.assert_allclose(out["mean"].values, out["filter_mean"].values, rtol=1e-12)
    assert out.attrs["draws_are_paths"] == 0
    # no process noise: every particle of step n + 1 is F x of its recorded parent at step n
    quiet, ys = model_and_data(B=np.zeros((2, 2)))
    pf = cpfw.make_filter("auxiliary", quiet, N=30, rng=1)
    pf.keep_history()
    pf.batch_filter(ys)
    hist = pf.history()
    X, anc = hist["particles"], hist["ancestors"]
    assert X.shape == (M, 30, 2) and anc.shape == (M, 30)
    for n in range(M - 1):
        F, _ = quiet.transition(quiet.times[n + 1], quiet.times[n + 2])
        np.testing.assert_allclose(X[n + 1], X[n][anc[n + 1]] @ F.T, rtol=1e-10, atol=1e-12)


def test_smoothers_refuse_what_they_cannot_smooth():
    model, ys = model_and_data()
    pf = cpfw.make_filter("bootstrap", model, N=10)
    with pytest.raises(cpfw.ParameterError, match="filter"):
        cpfw.make_smoother("rts", pf)
    with pytest.raises(cpfw.ParameterError, match="filter"):
        cpfw.make_smoother("ffbs", cpfw.make_filter("kalman", model))
    with pytest.raises(cpfw.ParameterError, match="filter"):  # a constrained kernel
        cpf = cpfw.make_filter(
            "bootstrap", model, N=10, kernel="euler_maruyama", constraint="barrier"
        )
        cpfw.make_smoother("ffbs", cpf)
    euler = cpfw.make_model("linear_gaussian", scheme="euler_maruyama", h=0.01, n_obs=5)
    with pytest.raises(cpfw.ParameterError, match="steps of h"):  # 10 Euler steps per window
        cpfw.make_smoother("ffbs", cpfw.make_filter("bootstrap", euler, N=10))
    cpfw.make_smoother("fixed_lag", cpfw.make_filter("bootstrap", euler, N=10))  # needs no density
    l96 = cpfw.make_model("lorenz96", d_x=8, n_obs=3, rng=0)
    for name in ("ffbs", "fixed_lag"):  # local resampling: no global genealogy
        with pytest.raises(cpfw.ParameterError, match="genealogy"):
            cpfw.make_smoother(name, cpfw.make_filter("lpf", l96, N=10))
    with pytest.raises(cpfw.ParameterError, match="n_draws"):
        cpfw.make_smoother("ffbs", pf, n_draws=1)
    with pytest.raises(cpfw.ParameterError, match="method"):
        cpfw.make_smoother("ffbs", pf, method="two_filter")
    with pytest.raises(cpfw.ParameterError, match="lag"):
        cpfw.make_smoother("fixed_lag", pf, lag=-1)
    used = cpfw.make_filter("kalman", model)
    used.predict()
    with pytest.raises(cpfw.ParameterError, match="fresh"):
        cpfw.make_smoother("rts", used)
    sm = cpfw.make_smoother("rts", cpfw.make_filter("kalman", model))
    sm.smooth(ys)
    with pytest.raises(RuntimeError, match="once|run its filter"):
        sm.smooth(ys)


def test_smoothers_are_registered_as_their_own_kind():
    names = {p.name for p in cpfw.plugins()["smoothers"]}
    assert {"rts", "ffbs", "fixed_lag"} <= names
