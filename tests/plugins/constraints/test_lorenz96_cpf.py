"""The seed paper's claim at d_x = 50: the bootstrap PF loses track, the barrier CPF does not.

Lorenz-96 with the paper's settings (docs/method.md#lorenz96), N = 100, d_x = 50 (d_y = 30), M = 100;
3 independent runs, each with a new model (H, observed indices, spun-up truth) and new data, both
filters on the same data. The barrier uses the defaults mu = 50, k = 100 and p = 8 (the seed
text; the authors' code uses p = 4, which gives similar errors, see the example). Note that with
d_y = 30 the true state is rarely in C_n: P(chi^2_30 < 2p) = 0.017 for p = 8.
"""

from __future__ import annotations

import numpy as np
import pytest

import cpfw


@pytest.mark.parametrize("run", [0, 1, 2])
def test_barrier_cpf_tracks_where_the_bootstrap_pf_fails(run):
    model = cpfw.make_model("lorenz96", d_x=50, n_obs=100, rng=100 + run)
    data = cpfw.simulate(model, rng=200 + run)
    boot = cpfw.make_filter("bootstrap", model, N=100, rng=300 + run)
    cpf = cpfw.make_filter("bootstrap", model, N=100, rng=300 + run, constraint="barrier")
    e_boot = cpfw.nmse(boot.batch_filter(data["y"])["mean"], data["truth"])
    out = cpf.batch_filter(data["y"])
    e_cpf = cpfw.nmse(out["mean"], data["truth"])
    assert np.isfinite(e_cpf) and e_cpf < 0.15, (e_cpf, e_boot)
    assert e_cpf < e_boot / 3, (e_cpf, e_boot)
    assert out.attrs["config"].count('"barrier"') >= 1 and "inside" in out
