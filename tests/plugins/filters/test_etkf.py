"""The ETKF (``etkf``): the exact Kalman update, both factorisation paths, the Kalman filter within
Monte Carlo error, inflation and rotation."""

from __future__ import annotations

import numpy as np
import pytest
from cpfw_plugins.filters._enkf_analysis import ObsNoise, etkf_analysis
from cpfw_plugins.filters._ensemble_base import random_rotation
from filterpy.kalman import KalmanFilter
from kalman_reference import kalman_reference, replicate_standard_errors

import cpfw

N_MC = 2000


def exact_ensemble(mean, P, N, rng):
    """N members whose sample mean is ``mean`` and sample covariance (ddof = 1) is ``P`` exactly."""
    Z = rng.standard_normal((N, mean.size))
    Z -= Z.mean(axis=0)
    C = np.linalg.cholesky(Z.T @ Z / (N - 1))
    Z = np.linalg.solve(C, Z.T).T
    return mean + Z @ np.linalg.cholesky(P).T


H2 = [[1.0, 0.0, 0.5], [0.0, 1.0, -1.0]]
R2 = [[0.2, 0.05], [0.05, 0.1]]
H5 = [[1.0, 0.0, 0.5], [0.0, 1.0, -1.0], [0.2, 0.1, 1.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
R5 = np.diag([0.2, 0.1, 0.3, 0.5, 0.4]) + 0.02


def three_state_model(H=H2, R=R2):
    return cpfw.make_model(
        "linear_gaussian", A=-np.eye(3), B=np.eye(3), H=H, R=R, P0=np.eye(3), rng=0
    )


P_PRIOR = np.array([[1.0, 0.3, 0.1], [0.3, 2.0, -0.4], [0.1, -0.4, 0.5]])
X_PRIOR = np.array([0.5, -1.0, 2.0])


@pytest.mark.parametrize(
    "N, H, R, z",
    [
        (4, H2, R2, [0.7, -2.2]),  # N > m: the thin-SVD path
        (40, H2, R2, [0.7, -2.2]),
        (4, H2, R2, [np.nan, -2.2]),
        (4, H5, R5, [0.7, -2.2, 1.0, 0.3, -0.5]),  # N <= m: the N x N eigen path
        (4, H5, R5, [0.7, np.nan, 1.0, np.nan, -0.5]),  # 3 observed: N > m again
    ],
)
def test_etkf_analysis_is_the_kalman_update(N, H, R, z):
    """Prior = the ensemble's sample moments: the analysis mean, sample covariance and innovation
    log-likelihood equal the Kalman update's to 1e-10 (NaN components dropped from H and R)."""
    m = three_state_model(H, R)
    z = np.array(z)
    d_y = z.size
    f = cpfw.make_filter("etkf", m, N=N, rng=5)
    f.ensemble = exact_ensemble(X_PRIOR, P_PRIOR, N, np.random.default_rng(6))
    f.update(z)
    kf = KalmanFilter(dim_x=3, dim_z=d_y)
    kf.x, kf.P = X_PRIOR.copy(), P_PRIOR.copy()
    o = ~np.isnan(z)
    kf.update(z[o], R=m.R[np.ix_(o, o)], H=m.H[o])
    np.testing.assert_allclose(f.x, kf.x, atol=1e-10)
    np.testing.assert_allclose(f.P, kf.P, atol=1e-10)
    assert f.log_likelihood == pytest.approx(kf.log_likelihood, abs=1e-10)
    np.testing.assert_allclose(f.x_post, kf.x, atol=1e-10)
    np.testing.assert_allclose(f.P_post, kf.P, atol=1e-10)


def test_eigen_and_svd_paths_agree():
    """N <= m uses the N x N eigen-decomposition, N > m the thin SVD; the same ensemble analysed
    through both (by duplicating observations with doubled variance, which leaves the Kalman update
    unchanged) gives the same result, and both equal the Kalman update."""
    rng = np.random.default_rng(7)
    d, N, m = 6, 5, 3
    E = rng.standard_normal((N, d)) @ rng.standard_normal((d, d))  # sample cov of rank N - 1
    H = rng.standard_normal((m, d))
    R = np.diag([0.3, 0.5, 0.2])
    z = rng.standard_normal(m)
    svd_out, ll_svd = etkf_analysis(E, E @ H.T, z, ObsNoise(R, np.arange(m)))  # N = 5 > m = 3
    H2, R2 = np.vstack([H, H]), np.diag(np.tile(2 * np.diag(R), 2))
    z2 = np.tile(z, 2)
    eig_out, _ = etkf_analysis(E, E @ H2.T, z2, ObsNoise(R2, np.arange(2 * m)))  # N = 5 <= 6
    np.testing.assert_allclose(svd_out, eig_out, atol=1e-10)
    Pf = np.cov(E, rowvar=False)
    K = Pf @ H.T @ np.linalg.inv(H @ Pf @ H.T + R)
    np.testing.assert_allclose(
        svd_out.mean(axis=0), E.mean(0) + K @ (z - H @ E.mean(0)), atol=1e-10
    )
    np.testing.assert_allclose(np.cov(svd_out, rowvar=False), Pf - K @ H @ Pf, atol=1e-10)
    S = H @ Pf @ H.T + R
    dd = z - H @ E.mean(0)
    ll = -0.5 * (dd @ np.linalg.solve(S, dd) + np.log(np.linalg.det(2 * np.pi * S)))
    assert ll_svd == pytest.approx(ll, abs=1e-10)


def test_etkf_matches_kalman_filter_within_monte_carlo_error():
    m = cpfw.make_model("linear_gaussian", n_obs=30, H=[[1.0, 0.5]], R=[[0.1]], P0=np.eye(2), rng=0)
    z = cpfw.simulate(m, rng=1)["y"].values[1:]
    k = kalman_reference(m, z)

    def run(N, seed):
        f = cpfw.make_filter("etkf", m, N=N, rng=seed)
        xs, Ps = [], []
        for zn in z:
            f.predict(zn)
            f.update(zn)
            xs.append(np.array(f.x))
            Ps.append(np.array(f.P))
        return np.array(xs), np.array(Ps)

    # standard errors from 100 runs at N = 200, scaled by sqrt(200 / N) (tests/support)
    sx, sP = replicate_standard_errors(lambda s: run(200, s), k.mean, k.cov, 200, N_MC)
    xs, Ps = run(N_MC, 2)
    e, v = (xs - k.mean) / sx, (Ps - k.cov) / sP
    # Bonferroni over ~180 entries at family-wise 0.1 %; RMS of standardised errors near 1
    assert np.abs(e).max() < 4.5 and np.sqrt(np.mean(e**2)) < 1.5
    assert np.abs(v).max() < 4.5 and np.sqrt(np.mean(v**2)) < 1.5


def test_inflation_scales_the_analysis_anomalies():
    m = three_state_model()
    E = exact_ensemble(X_PRIOR, P_PRIOR, 12, np.random.default_rng(6))
    z = np.array([0.7, -2.2])
    plain = cpfw.make_filter("etkf", m, N=12, rng=5)
    infl = cpfw.make_filter("etkf", m, N=12, rng=5, infl=1.3)
    plain.ensemble, infl.ensemble = E.copy(), E.copy()
    plain.update(z)
    infl.update(z)
    np.testing.assert_allclose(infl.x, plain.x, atol=1e-12)
    np.testing.assert_allclose(infl.ensemble - infl.x, 1.3 * (plain.ensemble - plain.x), atol=1e-12)
    np.testing.assert_allclose(infl.P, 1.69 * plain.P, atol=1e-12)


def test_rotation_preserves_mean_and_covariance_but_moves_members():
    m = three_state_model()
    E = exact_ensemble(X_PRIOR, P_PRIOR, 12, np.random.default_rng(6))
    z = np.array([0.7, -2.2])
    plain = cpfw.make_filter("etkf", m, N=12, rng=5)
    rot = cpfw.make_filter("etkf", m, N=12, rng=5, rot=True)
    plain.ensemble, rot.ensemble = E.copy(), E.copy()
    plain.update(z)
    rot.update(z)
    np.testing.assert_allclose(rot.x, plain.x, atol=1e-12)
    np.testing.assert_allclose(rot.P, plain.P, atol=1e-12)
    assert np.abs(rot.ensemble - plain.ensemble).max() > 0.1


def test_random_rotation_is_orthogonal_and_mean_preserving():
    rng = np.random.default_rng(3)
    Om = random_rotation(9, rng)
    np.testing.assert_allclose(Om @ Om.T, np.eye(9), atol=1e-12)
    np.testing.assert_allclose(Om @ np.ones(9), np.ones(9), atol=1e-12)
    # Haar: the mean of Omega over draws is the projection on the ones vector
    mean = np.mean([random_rotation(9, rng) for _ in range(4000)], axis=0)
    assert np.abs(mean - np.full((9, 9), 1 / 9)).max() < 4 * np.sqrt(1 / 8 / 4000)


def test_classic_deterministic_lorenz96_benchmark():
    """Lorenz-96, d_x = 40, sigma_x = 0, every component observed with R = I every 0.05, rk4 at
    h = 0.05 (the published step), ETKF N = 20, infl = 1.02: the literature's analysis RMSE is
    about 0.18-0.19 (Sakov & Oke 2008; DAPPER's reference runs); climatology is about 3.6."""
    spun = cpfw.make_model(
        "lorenz96", d_x=40, d_y=40, sigma_x=0.0, sigma_v=0.0, h=0.01, spinup=10.0, rng=0
    )
    m = cpfw.make_model(
        "lorenz96", d_x=40, d_y=40, sigma_x=0.0, sigma_v=0.0, sigma_y=1.0, h=0.05, dt_obs=0.05,
        n_obs=1200, spinup=0, x0=spun.x0, prior_std=1.0, scheme="rk4", rng=0,
    )  # fmt: skip
    data = cpfw.simulate(m, rng=1)
    out = cpfw.make_filter("etkf", m, N=20, rng=2, infl=1.02).batch_filter(data["y"])
    err = out["mean"].values[200:] - data["truth"].values[201:]
    rmse = np.sqrt((err**2).mean(axis=1)).mean()
    spread = np.sqrt(out["var"].values[200:].mean(axis=1)).mean()
    assert 0.15 < rmse < 0.23, rmse
    assert 0.8 < spread / rmse < 1.3, spread / rmse
