"""Divergence that stays finite is a failed cell (issue 21, item 4)."""

import numpy as np
import pytest

import cpfw
from cpfw.harness.spec import SpecError
from cpfw.plot import _succeeded


def spec(**output):
    return {
        "seed": 0,
        "n_runs": 2,
        # stiff: A = -30; the truth by the exact transition, the filters by Euler-Maruyama at
        # h = 0.1, whose factor 1 + h A = -2 per step doubles |x| each step: 1e60 and beyond
        "model": {
            "name": "linear_gaussian",
            "A": {"value": [[-30.0]]},
            "B": {"value": [[1.0]]},
            "H": {"value": [[1.0]]},
            "R": {"value": [[0.1]]},
            "dt_obs": 1.0,
            "n_obs": 20,
            "h": 0.1,
        },
        "filters": {
            "exact": {"filter": "bootstrap", "N": 50},
            "EM": {"filter": "bootstrap", "N": 50, "kernel": "euler_maruyama"},
        },
        "output": {"keep": "metrics", **output},
    }


def test_a_finite_divergence_is_a_failed_cell_kept_out_of_the_plots():
    res = cpfw.compare(spec(), executor="serial", quiet=True)
    em, exact = res.sel(filter="EM"), res.sel(filter="exact")
    assert (exact["failed"].values == 0).all()
    assert (em["failed"].values == 1).all()
    assert np.isfinite(em["nmse"].values).all() and (em["nmse"].values > 1e20).all()
    for text in em["error"].values:
        assert "diverged: the filter mean leaves |x| <= " in str(text)
        assert "first at t = " in str(text)
    shown = _succeeded(res, "nmse")
    assert np.isnan(shown.sel(filter="EM")).all() and np.isfinite(shown.sel(filter="exact")).all()


def test_a_user_divergence_bound():
    res = cpfw.compare(spec(divergence_bound=1e-3), executor="serial", quiet=True)
    assert (res["failed"].values == 1).all()
    assert "[output] divergence_bound" in str(res["error"].values[0, 0])
    for bad in (0.0, -1.0, "big", True):
        with pytest.raises(SpecError, match="divergence_bound"):
            cpfw.harness.Spec.from_dict(spec(divergence_bound=bad))
