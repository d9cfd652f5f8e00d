"""A cell whose estimates are not finite is failed with its reason; a sweep never reports NaN
NMSE as a success (docs/architecture.md#failures)."""

from __future__ import annotations

import numpy as np

import cpfw
from cpfw.cli import main

SPEC = {
    "seed": 3,
    "n_runs": 1,
    "model": {"name": "lorenz96", "d_x": 8, "n_obs": 6},
    "filters": {
        "pf": {"filter": "bootstrap", "N": 20},
        # mu h sigma_x^2 / sigma_y^2 = 1000 with the explicit step (tame = False; the default
        # tames it, docs/method.md#barrier-step): the barrier step overshoots and the members
        # diverge
        "wild": {
            "filter": "enkf",
            "N": 20,
            "constraint": "barrier",
            "constraint_params": {"mu": 1e6, "tame": False},
        },
        # every analysis fails, the forecast is kept: finite estimates, a completed cell
        "inflated": {"filter": "etkf", "N": 20, "infl": 1e300},
    },
}


def test_a_cell_with_non_finite_estimates_is_failed_with_its_reason(tmp_path):
    res = cpfw.compare(SPEC, out=tmp_path / "out", executor="serial")
    wild, pf, inflated = (res.sel(filter=f, run=0) for f in ("wild", "pf", "inflated"))
    assert int(wild["failed"]) == 1 and np.isnan(float(wild["nmse"]))
    err = str(wild["error"].values)
    assert err.startswith("non-finite estimates: the filter mean is not finite at")
    # the reason names the first non-finite time, as the cell's per-time RMSE shows it
    nan_times = np.flatnonzero(np.isnan(wild["rmse"].values))
    first = int(nan_times[0])
    t = float(res["time"].values[first])
    assert f"not finite at {nan_times.size} of 6 observation times" in err
    assert f"first at t = {t:g} (observation {first + 1})" in err
    assert f"{int(wild['n_collapsed'])} steps marked failed" in err
    assert int(wild["n_collapsed"]) >= nan_times.size
    assert (
        int(pf["failed"]) == 0 and np.isfinite(float(pf["nmse"])) and str(pf["error"].values) == ""
    )
    # failed analyses with finite estimates: the cell completes, its failed steps are counted
    assert int(inflated["failed"]) == 0 and int(inflated["n_collapsed"]) == 6
    assert np.isfinite(float(inflated["nmse"]))
    # no cell anywhere is a success with a NaN NMSE
    assert not np.any((res["failed"].values == 0) & np.isnan(res["nmse"].values))


def test_a_diverging_model_fails_its_cells_with_the_numerical_error(tmp_path):
    spec = {
        "seed": 3,
        "n_runs": 1,
        "model": {
            "name": "lorenz96",
            "d_x": 8,
            "n_obs": 6,
            "F": [8.0, 1e6],
            "spinup": 0,
            "x0": {"value": [1.0] * 8},
        },
        "filters": {"pf": {"filter": "bootstrap", "N": 20}},
    }
    res = cpfw.compare(spec, out=tmp_path / "out", executor="serial")
    assert res["failed"].values.ravel().tolist() == [0, 1]
    err = str(res["error"].sel(F=1e6).values.ravel()[0])
    assert "NumericalError" in err and "F=1000000.0" in err and "t = 0.1" in err


def test_the_cli_sweep_counts_non_finite_cells_as_failed(tmp_path, capsys):
    spec = tmp_path / "spec.toml"
    spec.write_text(
        'seed = 3\nn_runs = 1\n[model]\nname = "lorenz96"\nd_x = 8\nn_obs = 6\n'
        '[filters.wild]\nfilter = "enkf"\nN = 20\nconstraint = "barrier"\n'
        "constraint_params = {mu = 1e6, tame = false}\n"
    )
    code = main(["run", str(spec), "--out", str(tmp_path / "out"), "--executor", "serial"])
    captured = capsys.readouterr()
    assert code != 0
    assert "0 failed" not in captured.out and "1 failed" in captured.out
