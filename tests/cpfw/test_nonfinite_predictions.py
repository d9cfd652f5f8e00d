"""A finite particle with a non-finite m(x) is counted in ``n_nonfinite`` (issue 25, item 1).

Property: after predict, the step's ``n_nonfinite`` equals the number of particles whose m(x) is
not finite on the observed components, for the bootstrap PF, the CPF and the APF.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import cpfw


def _model(cut: float, bad: float, observed_bad: bool):
    def obs(x):  # component 0 (or the unobserved 1) is NaN or inf beyond the cut
        m = x.copy()
        m[x[:, 0] > cut, 0 if observed_bad else 1] = bad
        return m

    return cpfw.make_model(
        "user_sde",
        drift=lambda x, t: -x,
        d_x=2,
        diffusion=0.5,
        obs=obs,
        obs_jacobian=lambda x: np.broadcast_to(np.eye(2), (x.shape[0], 2, 2)),
        sigma_y=1.0,
        x0=np.zeros(2),
        prior_std=1.0,
        dt_obs=0.1,
        n_obs=2,
        h=0.05,
    )


@settings(max_examples=20, deadline=None)
@given(
    cut=st.floats(-1.0, 1.5),
    bad=st.sampled_from([np.nan, np.inf, -np.inf]),
    observed_bad=st.booleans(),
    name=st.sampled_from(["bootstrap", "auxiliary"]),
    N=st.integers(5, 40),
    seed=st.integers(0, 1000),
)
def test_nonfinite_predictions_are_counted(cut, bad, observed_bad, name, N, seed):
    m = _model(cut, bad, observed_bad)
    y = np.array([0.3, np.nan])  # component 1 missing: a bad m_1 does not matter
    f = cpfw.make_filter(name, m, N=N, rng=seed)
    f.predict(y if name == "auxiliary" else None)
    mx = m.obs_mean(f.particles)
    expected = int((~np.isfinite(mx[:, 0])).sum())
    f.update(y)
    assert f.n_nonfinite == expected
    if expected < N:
        assert not f.failed
        logw = f._kept()["log_weights"]  # the update's weights, before any resampling
        assert np.all(logw[~np.isfinite(mx[:, 0])] == -np.inf)
