import numpy as np

import cpfw


def test_nmse_aligns_on_time_and_drops_t0():
    m = cpfw.make_model("lorenz96", d_x=8, n_obs=6, rng=0)
    data = cpfw.simulate(m, rng=1)
    truth = data["truth"]
    est = truth.isel(time=slice(1, None)) + 0.5
    want = (0.25 * 8 * 6) / float((truth[1:] ** 2).sum())
    assert np.isclose(cpfw.nmse(est, truth), want)
    assert np.isclose(cpfw.nmse(est.values, truth.values), want)
    np.testing.assert_allclose(cpfw.rmse(est, truth), 0.5)
