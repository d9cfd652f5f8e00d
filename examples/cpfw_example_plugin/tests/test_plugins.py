"""Tests of the three plugins, run with ``pytest`` after ``pip install -e .``."""

from importlib import resources

import numpy as np
import pytest

import cpfw
from cpfw.errors import ParameterError
from cpfw.protocols import Window


def test_the_entry_points_register_all_three():
    names = {kind: {p.name: p for p in ps} for kind, ps in cpfw.plugins().items()}
    assert "example_ou" in names["models"]
    assert "example_heun" in names["schemes"]
    assert "example_box" in names["constraints"]
    assert "cpfw-example-plugin" in names["models"]["example_ou"].provider


def test_heun_matches_the_exact_ou_transition():
    # OU: X(t + dt) | x0 ~ N(m + (x0 - m) e^{-theta dt}, sigma^2 (1 - e^{-2 theta dt}) / (2 theta))
    theta, sigma, dt, n = 1.0, 0.5, 0.5, 20_000
    model = cpfw.make_model("example_ou", d_x=2, theta=theta, sigma=sigma, h=0.01, rng=0)
    kernel = cpfw.make_kernel("example_heun", model)
    x0 = np.full((n, 2), 1.0)
    x = kernel.propagate(x0, 0.0, dt, np.random.default_rng(1))
    mean = np.exp(-theta * dt)
    var = sigma**2 * (1 - np.exp(-2 * theta * dt)) / (2 * theta)
    # 5 Monte Carlo standard errors; the O(h^2) bias of the scheme is far smaller
    assert np.all(np.abs(x.mean(axis=0) - mean) < 5 * np.sqrt(var / n))
    assert np.all(np.abs(x.var(axis=0) - var) < 5 * var * np.sqrt(2 / n))
    # noise=False is the deterministic path x0 e^{-theta dt} (Heun: O(h^2) error)
    x_det = kernel.propagate(x0[:3], 0.0, dt, np.random.default_rng(1), noise=False)
    np.testing.assert_allclose(x_det, mean, rtol=1e-4)


def test_box_constraint_keeps_particles_inside():
    model = cpfw.make_model("example_ou", d_x=3, sigma=1.0, rng=0)
    box = cpfw.make_constraint("example_box", lower=-0.5, upper=0.5, max_tries=1000)
    rng = np.random.default_rng(2)
    x = box.sample_prior(model, 500, rng)
    assert x.shape == (500, 3) and box.contains(x).all()
    ck = box.constrain(cpfw.make_kernel("example_heun", model), model)
    out = ck.propagate_window(x, Window(1, 0.0, 0.1, None, None), rng)
    assert out.x.shape == (500, 3) and box.contains(out.x).all()
    assert out.diagnostics["capped"] == 0 and out.diagnostics["tries"] > 1


def test_bad_parameters_name_the_parameter():
    with pytest.raises(ParameterError, match="theta"):
        cpfw.make_model("example_ou", theta=-1.0, rng=0)
    with pytest.raises(ParameterError, match="upper"):
        cpfw.make_constraint("example_box", lower=1.0, upper=0.0)


def test_the_spec_runs_in_the_harness():
    spec = resources.files("cpfw_example_plugin") / "spec.toml"
    res = cpfw.compare(str(spec), executor="serial", quiet=True)
    assert int(res["failed"].sum()) == 0
    # every filter beats the raw observations, whose RMSE is sigma_y = 0.3 (the Kalman filter's
    # steady-state posterior standard deviation on this model is about 0.18)
    rmse = res["rmse"].mean(("run", "time"))
    assert float(rmse.max()) < 0.3
