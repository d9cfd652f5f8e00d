"""The LETKF (``letkf``): Gaspari-Cohn values, periodic distances, equality with the ETKF at an
infinite radius, locality of the analysis on a ring, and its bad input."""

from __future__ import annotations

import numpy as np
import pytest
from cpfw_plugins.filters._localisation import gaspari_cohn, grid_distances, local_observations

import cpfw
from cpfw.errors import ParameterError


def test_gaspari_cohn_values():
    c = 2.0
    d = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 100.0])
    # by hand, r = d / c: r = 1/2 -> 1 - 5/12 + 5/64 + 1/32 - 1/128 = 263/384;
    # r = 1 -> 1 - 5/3 + 5/8 + 1/2 - 1/4 = 5/24;
    # r = 3/2 -> 4 - 15/2 + 15/4 + 135/64 - 81/32 + 243/384 - 4/9 = 19/1152; r >= 2 -> 0
    want = [1.0, 263 / 384, 5 / 24, 19 / 1152, 0.0, 0.0, 0.0]
    np.testing.assert_allclose(gaspari_cohn(d, c), want, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(gaspari_cohn(-d, c), want, rtol=1e-13, atol=1e-15)
    # continuous at r = 1 and r = 2, decreasing, and 1 everywhere for c = inf
    eps = 1e-9
    assert gaspari_cohn(np.array([c - eps]), c) == pytest.approx(
        gaspari_cohn(np.array([c + eps]), c), abs=1e-8
    )
    assert gaspari_cohn(np.array([2 * c - eps]), c)[0] == pytest.approx(0.0, abs=1e-8)
    assert np.all(np.diff(gaspari_cohn(np.linspace(0, 2 * c, 200), c)) <= 0)
    np.testing.assert_array_equal(gaspari_cohn(d, np.inf), np.ones(d.size))


def test_periodic_distances_on_a_ring():
    a, b = np.array([0.0, 2.0, 0.5]), np.array([9.0, 8.0, 5.0, 9.5])
    ring = grid_distances(a, b, ("ring", 10))
    want = [[1.0, 2.0, 5.0, 0.5], [3.0, 4.0, 3.0, 2.5], [1.5, 2.5, 4.5, 1.0]]
    np.testing.assert_allclose(ring, want, atol=1e-15)
    np.testing.assert_allclose(grid_distances(b, a, ("ring", 10)), ring.T, atol=1e-15)
    line = grid_distances(a, b, ("line", 10))
    np.testing.assert_allclose(line, np.abs(a[:, None] - b[None, :]), atol=1e-15)


def test_local_observation_sets():
    """Observations at 0 and 5 on a ring of 10, radius 2 (taper half-width 1)."""
    idx, sr = local_observations(("ring", 10), np.array([0.0, 5.0]), loc_radius=2.0)
    assert idx.shape == (10, 1)  # no component is within 2 of both observations
    rho = sr[:, 0] ** 2
    # components 9 and 1 are at distance 1 of observation 0 (9 across the wrap), 4 and 6 of obs 1
    np.testing.assert_allclose(rho[[0, 1, 9, 5, 4, 6]], [1, 5 / 24, 5 / 24, 1, 5 / 24, 5 / 24])
    np.testing.assert_array_equal(idx[[0, 1, 9, 4, 5, 6], 0], [0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(rho[[2, 3, 7, 8]], 0.0)  # at distance 2: outside


def l96(**kw):
    params = dict(d_x=12, d_y=7, n_obs=4, spinup=1.0, rng=0)
    params.update(kw)
    return cpfw.make_model("lorenz96", **params)


@pytest.mark.parametrize(
    "N, kw",
    [(5, {}), (20, {}), (20, {"infl": 1.1, "rot": True})],  # N <= d_y (eigen) and N > d_y (SVD)
)
def test_infinite_radius_equals_etkf(N, kw):
    m = l96()
    z = cpfw.simulate(m, rng=1)["y"].values[1:].copy()
    z[2, 3] = np.nan
    a = cpfw.make_filter("letkf", m, N=N, rng=2, loc_radius=np.inf, **kw).batch_filter(z)
    b = cpfw.make_filter("etkf", m, N=N, rng=2, **kw).batch_filter(z)
    np.testing.assert_allclose(a["mean"].values, b["mean"].values, atol=1e-10, rtol=0)
    np.testing.assert_allclose(a["var"].values, b["var"].values, atol=1e-10, rtol=0)
    np.testing.assert_allclose(
        a["log_likelihood"].values, b["log_likelihood"].values, atol=1e-10, rtol=0
    )


def test_analysis_is_local_with_periodic_distance():
    """One observation at component 0 of a ring of 20, radius 4: the components within ring
    distance < 4 (0..3 and 17..19, across the wrap) are updated, the others keep the forecast."""
    m = cpfw.make_model("lorenz96", d_x=20, observed=[0], n_obs=2, spinup=1.0, rng=0)
    z = cpfw.simulate(m, rng=1)["y"].values[1:]
    f = cpfw.make_filter("letkf", m, N=15, rng=2, loc_radius=4.0)
    f.predict(z[0])
    E = f.ensemble.copy()
    f.update(z[0])
    moved = np.abs(f.ensemble - E).max(axis=0) > 1e-12
    want = np.zeros(20, bool)
    want[[0, 1, 2, 3, 17, 18, 19]] = True
    np.testing.assert_array_equal(moved, want)
    # the update of component 0 is the ETKF update of that component alone
    g = cpfw.make_filter("etkf", m, N=15, rng=2)
    g.predict(z[0])
    g.update(z[0])
    np.testing.assert_allclose(f.ensemble[:, 0], g.ensemble[:, 0], atol=1e-10)


def test_letkf_tracks_lorenz96_with_a_small_ensemble():
    """d_x = 40 with N = 10 < d_x: localisation lets the filter track (NMSE well below the
    climatological ~1), where the global ETKF with the same ensemble does worse."""
    m = cpfw.make_model("lorenz96", d_x=40, n_obs=40, rng=3)
    data = cpfw.simulate(m, rng=4)
    loc = cpfw.make_filter("letkf", m, N=10, rng=5, loc_radius=6.0, infl=1.05)
    glob = cpfw.make_filter("etkf", m, N=10, rng=5, infl=1.05)
    e_loc = float(cpfw.nmse(loc.batch_filter(data["y"])["mean"], data["truth"]))
    e_glob = float(cpfw.nmse(glob.batch_filter(data["y"])["mean"], data["truth"]))
    assert e_loc < 0.05
    assert e_loc < 0.7 * e_glob


@pytest.mark.parametrize("radius", [0, -1.0, float("nan"), "far"])
def test_bad_radius(radius):
    with pytest.raises(ParameterError) as err:
        cpfw.make_filter("letkf", l96(), N=10, loc_radius=radius)
    assert err.value.parameter == "loc_radius"


def test_model_without_geometry_is_refused():
    m = cpfw.make_model("linear_gaussian", rng=0)
    assert m.geometry is None
    with pytest.raises(ParameterError) as err:
        cpfw.make_filter("letkf", m, N=10, loc_radius=2.0)
    assert err.value.parameter == "model"
    assert "geometry" in str(err.value)
