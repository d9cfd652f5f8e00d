"""One bad particle must not sink the barrier (issue 25, item 3).

Properties: the starting centre is the weighted mean over the finite particles of positive
weight; and a CPF step from particles with some non-finite ones of weight 0 and a component
missing in y_{n-1} loses those particles only (the bootstrap PF's behaviour).
"""

from __future__ import annotations

import numpy as np
from cpfw_plugins.constraints.barrier import BarrierKernel
from cpfw_plugins.constraints.sets import finite_weighted_mean
from hypothesis import given, settings
from hypothesis import strategies as st

import cpfw
from cpfw.particle import log_normalise

D = 3


def _model(nonlinear: bool):
    kw = (
        dict(
            obs=lambda x: np.tanh(x),
            obs_jacobian=lambda x: np.einsum("ij,ni->nij", np.eye(D), 1.0 / np.cosh(x) ** 2),
        )
        if nonlinear
        else dict(H=np.eye(D))
    )
    return cpfw.make_model(
        "user_sde",
        drift=lambda x, t: -x,
        d_x=D,
        diffusion=0.3,
        sigma_y=0.5,
        x0=np.zeros(D),
        prior_std=0.5,
        dt_obs=0.1,
        n_obs=3,
        h=0.02,
        **kw,
    )


@settings(max_examples=25, deadline=None)
@given(
    N=st.integers(4, 30),
    n_bad=st.integers(1, 3),
    bad=st.sampled_from([np.nan, np.inf, -np.inf]),
    seed=st.integers(0, 10_000),
    weighted=st.booleans(),
)
def test_start_centre_is_the_weighted_mean_of_the_finite_particles(N, n_bad, bad, seed, weighted):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(N, D))
    w = rng.uniform(0.1, 1.0, N) if weighted else np.ones(N)
    x[:n_bad, rng.integers(D)] = bad
    w[:n_bad] = 0.0
    w /= w.sum()
    good = slice(n_bad, None)
    ref = (w[good] @ x[good]) / w[good].sum()
    np.testing.assert_allclose(finite_weighted_mean(x, w), ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(finite_weighted_mean(x), x[good].mean(0), rtol=1e-12, atol=1e-14)
    fam = cpfw.make_constraint("barrier").family(_model(False))
    lset = fam.at(np.array([0.1, 0.2, 0.3]))
    y_prev = np.array([np.nan, 0.5, np.nan])  # components 0, 2 missing: they take H mean(x)
    c = BarrierKernel.start_centre(lset, x, y_prev, w)
    assert np.all(np.isfinite(c))
    np.testing.assert_allclose(c[[0, 2]], ref[[0, 2]], rtol=1e-12, atol=1e-14)
    assert c[1] == 0.5


@settings(max_examples=8, deadline=None)
@given(
    N=st.integers(10, 60),
    n_bad=st.integers(1, 3),
    seed=st.integers(0, 10_000),
    nonlinear=st.booleans(),
    as_proposal=st.booleans(),
)
def test_a_nonfinite_particle_of_weight_zero_is_the_only_one_lost(
    N, n_bad, seed, nonlinear, as_proposal
):
    m = _model(nonlinear)
    f = cpfw.make_filter(
        "bootstrap",
        m,
        N=N,
        rng=seed,
        constraint=cpfw.make_constraint("barrier", as_proposal=as_proposal),
    )
    f.particles = f.particles.copy()
    f.particles[:n_bad] = np.nan
    logw = np.zeros(N)
    logw[:n_bad] = -np.inf
    f._set_log_weights(log_normalise(logw)[0])
    f._z_prev = np.array([np.nan, 0.2, 0.1])  # y_{n-1} with a missing component
    f.predict(np.array([0.1, 0.2, 0.3]))
    assert f.n_nonfinite == n_bad
    assert np.all(np.isfinite(f.particles[n_bad:]))
