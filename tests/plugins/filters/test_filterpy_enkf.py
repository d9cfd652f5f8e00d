"""``filterpy_enkf`` (filterpy's EnsembleKalmanFilter behind the cpfw API) against ``enkf`` and the
Kalman filter on the linear model."""

from __future__ import annotations

import numpy as np
from kalman_reference import kalman_reference, replicate_standard_errors

import cpfw

N_MC = 1000


def linear_model(n_obs=20):
    return cpfw.make_model(
        "linear_gaussian",
        n_obs=n_obs,
        H=[[1.0, 0.0], [0.3, 1.0]],
        R=[[0.1, 0.02], [0.02, 0.2]],
        P0=np.eye(2),
        rng=0,
    )


def kalman(model, z):
    """The Kalman reference: means (M, d_x) and covariances (M, d_x, d_x)."""
    k = kalman_reference(model, z)
    return k.mean, k.cov


def run(f, z):
    """Means and member sample covariances after each update (filterpy's own P is a formula)."""
    xs, Ps = [], []
    for zn in z:
        f.predict(zn)
        f.update(zn)
        xs.append(f.ensemble.mean(axis=0))
        Ps.append(np.cov(f.ensemble, rowvar=False))
    return np.array(xs), np.array(Ps)


def test_filterpy_enkf_and_enkf_agree_in_distribution():
    """Both within Monte Carlo error of the Kalman filter, and their difference within that of two
    independent runs (sqrt(2) x). The standard errors are enkf's, estimated from 100 runs at
    N = 200 and scaled by sqrt(200 / N) (tests/support): the hypothesis under test is that the
    adapter draws from the same distribution as enkf."""
    m = linear_model()
    z = cpfw.simulate(m, rng=1)["y"].values[1:].copy()
    z[::4, 1] = np.nan  # missing components go through both
    xk, Pk = kalman(m, z)
    se_x, se_P = replicate_standard_errors(
        lambda seed: run(cpfw.make_filter("enkf", m, N=200, rng=seed), z), xk, Pk, 200, N_MC
    )
    xa, Pa = run(cpfw.make_filter("filterpy_enkf", m, N=N_MC, rng=2), z)
    xb, Pb = run(cpfw.make_filter("enkf", m, N=N_MC, rng=3), z)
    for x, P in ((xa, Pa), (xb, Pb)):
        e, v = (x - xk) / se_x, (P - Pk) / se_P
        assert np.sqrt(np.mean(e**2)) < 1.5 and np.abs(e).max() < 4.5
        assert np.sqrt(np.mean(v**2)) < 1.5 and np.abs(v).max() < 4.5
    e = (xa - xb) / (np.sqrt(2) * se_x)
    v = (Pa - Pb) / (np.sqrt(2) * se_P)
    assert np.sqrt(np.mean(e**2)) < 1.5 and np.abs(e).max() < 4.5
    assert np.sqrt(np.mean(v**2)) < 1.5 and np.abs(v).max() < 4.5


def test_adapter_is_reproducible_and_leaves_the_global_rng_alone():
    m = linear_model(n_obs=5)
    data = cpfw.simulate(m, rng=1)
    state = np.random.get_state()[1].copy()  # noqa: NPY002 - the legacy global state filterpy uses
    a = cpfw.make_filter("filterpy_enkf", m, N=30, rng=4).batch_filter(data["y"])
    assert np.array_equal(np.random.get_state()[1], state)  # noqa: NPY002
    b = cpfw.make_filter("filterpy_enkf", m, N=30, rng=4).batch_filter(data["y"])
    np.testing.assert_array_equal(a["mean"].values, b["mean"].values)
    c = cpfw.make_filter("filterpy_enkf", m, N=30, rng=5).batch_filter(data["y"])
    assert not np.array_equal(a["mean"].values, c["mean"].values)
    assert np.all(np.isfinite(a["log_likelihood"].values))
    assert a.attrs["title"] == "filterpy_enkf on linear_gaussian"


def test_adapter_exposes_filterpy_attributes():
    m = linear_model(n_obs=3)
    z = cpfw.simulate(m, rng=1)["y"].values[1:]
    f = cpfw.make_filter("filterpy_enkf", m, N=50, rng=6)
    assert f.ensemble.shape == (50, 2)
    f.predict(z[0])
    np.testing.assert_allclose(f.x_prior, f.ensemble.mean(axis=0))
    np.testing.assert_allclose(f.P_prior, np.cov(f.ensemble, rowvar=False))
    innov = z[0] - f.ensemble.mean(axis=0) @ m.H.T
    f.update(z[0])
    np.testing.assert_allclose(f.x_post, f.ensemble.mean(axis=0))
    K, S = f.kf.K, f.kf.S
    np.testing.assert_allclose(f.P_post, f.P_prior - K @ S @ K.T)  # filterpy's formula
    np.testing.assert_allclose(S, m.H @ f.P_prior @ m.H.T + m.R)
    ll = -0.5 * (innov @ np.linalg.solve(S, innov) + np.log(np.linalg.det(2 * np.pi * S)))
    assert abs(f.log_likelihood - ll) < 1e-10


def test_analysis_covariance_stays_symmetric_psd_and_the_jitter_is_recorded():
    # N = 10 < d_x = 40: filterpy's P = P_prior - K S K^T has rank <= 9 and rounding makes some
    # of its zero eigenvalues negative; the adapter symmetrises and jitters it (recorded)
    model = cpfw.make_model("lorenz96", d_x=40, n_obs=8, rng=0)
    data = cpfw.simulate(model, rng=1)
    f = cpfw.make_filter("filterpy_enkf", model, N=10, rng=2)
    z = data["y"].values[1:]
    jitters = []
    for zn in z:
        f.predict(zn)
        f.update(zn)
        P = f.P_post
        assert np.array_equal(P, P.T) and np.linalg.eigvalsh(P).min() >= 0.0
        jitters.append(f.jitter)
    assert np.all(np.array(jitters) >= 0) and max(jitters) < 1e-10
    out = cpfw.make_filter("filterpy_enkf", model, N=10, rng=2).batch_filter(data["y"])
    np.testing.assert_array_equal(out["jitter"].values, jitters)
    assert out.attrs["n_jittered"] == np.count_nonzero(jitters)
