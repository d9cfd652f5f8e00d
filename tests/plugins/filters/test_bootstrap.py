"""The bootstrap PF plugin: registration, the public API path and Lorenz-96 end to end.

Its statistics against the Kalman filter are in tests/cpfw/test_particle.py (the class is
cpfw.particle.ParticleFilter).
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from cpfw_plugins.filters.bootstrap import BootstrapPF

import cpfw
from cpfw.particle import ParticleFilter

warnings.simplefilter("ignore", cpfw.PluginLoadWarning)


def test_registered_and_made_by_name():
    spec = {p.name: p for p in cpfw.plugins()["filters"]}["bootstrap"]
    assert "constraint" in spec.description
    model = cpfw.make_model("linear_gaussian", n_obs=3)
    pf = cpfw.make_filter("bootstrap", model, N=10, rng=0)
    assert isinstance(pf, BootstrapPF) and isinstance(pf, ParticleFilter)
    with pytest.raises(cpfw.ParameterError, match="not a parameter"):
        cpfw.make_filter("bootstrap", model, M=10)


def test_lorenz96_end_to_end():
    model = cpfw.make_model("lorenz96", d_x=10, n_obs=20, rng=0)
    data = cpfw.simulate(model, rng=1)
    pf = cpfw.make_filter("bootstrap", model, N=200, rng=2, resampler="systematic")
    out = pf.batch_filter(data["y"], keep_particles={5, 20})
    assert out["mean"].dims == ("time", "state") and out.sizes["time"] == 20
    np.testing.assert_allclose(out["time"].values, model.times[1:])
    assert out["particles"].shape == (2, 200, 10) and out["log_weights"].shape == (2, 200)
    np.testing.assert_allclose(np.exp(out["log_weights"]).sum("particle"), 1.0)
    cfg = json.loads(out.attrs["config"])
    assert cfg["filter"]["resampler"] == "systematic" and cfg["filter"]["N"] == 200
    assert out.attrs["n_failed"] == 0 and np.isfinite(out.attrs["log_likelihood_total"])
    # d_x = 10 with 6 observed components: N = 200 tracks (NMSE well below the climatology of 1)
    assert float(cpfw.nmse(out["mean"], data["truth"])) < 0.5
    assert np.all((out["ess"] > 0) & (out["ess"] <= 200))


def test_same_seed_same_result():
    model = cpfw.make_model("lorenz96", d_x=8, n_obs=5, rng=0)
    y = cpfw.simulate(model, rng=1)["y"]
    a = cpfw.make_filter("bootstrap", model, N=50, rng=3).batch_filter(y)
    b = cpfw.make_filter("bootstrap", model, N=50, rng=3).batch_filter(y)
    np.testing.assert_array_equal(a["mean"].values, b["mean"].values)
    c = cpfw.make_filter("bootstrap", model, N=50, rng=4).batch_filter(y)
    assert not np.array_equal(a["mean"].values, c["mean"].values)
