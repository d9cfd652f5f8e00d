"""The sakov2012 benchmark's fast mode: regularisation is what lets a PF track a deterministic
Lorenz-63, to DAPPER's published error, and the centred EnKF works."""

import importlib.util
from pathlib import Path

import numpy as np

BENCH = Path(__file__).parents[2] / "benchmarks" / "bench_sakov2012.py"


def load():
    spec = importlib.util.spec_from_file_location("bench_sakov2012", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_truth_is_the_deterministic_rk4_flow():
    mod = load()
    model = mod.sakov2012(4)
    truth, ys = mod.simulate(model, 0)
    assert truth.shape == ys.shape == (4, 3)
    # no model noise: the same start gives the same truth; R = 2 I: the residuals are of size sqrt 2
    again, _ = mod.simulate(model, 0)
    np.testing.assert_array_equal(truth, again)
    assert model.params["sigma_x"] == 0.0 and model.params["scheme"] == "rk4"
    assert np.allclose(model.R, 2.0 * np.eye(3)) and np.isclose(model.times[1], 0.25)


def test_fast_mode(capsys):
    res = load().main(["--fast"])
    reg = res["PartFilt N=100 reg=2.4 NER=0.3 (DAPPER's kernel)"]["rmse_a"]
    plain = res["PartFilt N=100 no regularisation"]["rmse_a"]
    enkf = res["EnKF PertObs N=10 infl=1.04, centred"]["rmse_a"]
    # 136 analyses after the burn-in: DAPPER's 0.38 +- about 0.02 (its 0.007 at 936 analyses,
    # scaled by sqrt(936 / 136)); 0.1 is 5 such errors
    assert abs(reg - 0.38) < 0.1, reg
    assert plain > 2.0, plain  # without jitter the particles collapse onto a few trajectories
    assert enkf < 1.0, enkf  # DAPPER 0.65; climatology is 7.6
    assert "CPU:" in capsys.readouterr().out
