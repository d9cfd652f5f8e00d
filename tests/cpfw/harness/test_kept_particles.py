"""``keep = "particles"`` with filters that have no particles (issue 23, round 6).

A spec comparing a particle filter with the Kalman filter and keeping the particles failed every
Kalman cell (``dims ('kept_time', 'particle', 'state') do not match the shape ()``): a filter
without particles now keeps its mean and var and no particle variables, the particle and
ensemble filters keep theirs, and a spec whose filters all lack particles is refused before any
work (``output.keep``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import cpfw
from cpfw.harness import SpecError, compare
from cpfw.harness.cells import keeps_particles
from cpfw.harness.store import kept_particles, open_cell
from cpfw.simulate import simulate_arrays

SUPPORT = Path(__file__).resolve().parents[2] / "support"
N_PF, N_ENKF, KEPT, D_X = 50, 20, [2, 4], 2  # linear_gaussian: d_x = 2


def _spec(keep: str, filters: dict | None = None) -> dict:
    output = {"keep": keep, "particle_times": KEPT} if keep == "particles" else {"keep": keep}
    return {
        "seed": 3,
        "n_runs": 2,
        "model": {"name": "linear_gaussian", "n_obs": 5},
        "filters": filters
        or {
            "PF": {"filter": "bootstrap", "N": N_PF},
            "KF": {"filter": "kalman"},
            "EnKF": {"filter": "enkf", "N": N_ENKF},
        },
        "output": output,
    }


def test_kalman_cells_survive_kept_particles(tmp_path):
    out = tmp_path / "exp"
    kept = compare(_spec("particles"), out, executor="serial", quiet=True)
    plain = compare(_spec("estimates"), executor="serial", quiet=True)
    assert (kept["error"].values == "").all(), kept["error"].values
    assert (kept["failed"].values == 0).all()
    # keeping particles changes no number, of the Kalman filter or any other
    for name in ("nmse", "rmse", "crps", "log_likelihood"):
        np.testing.assert_array_equal(kept[name].values, plain[name].values, err_msg=name)
    assert np.isfinite(kept["nmse"].sel(filter="KF").values).all()
    times = None
    for run in range(2):
        with open_cell(out, "KF", run=run) as c:
            assert not {"particles", "log_weights", "truth_kept"} & set(c.data_vars)
            assert "kept_time" not in c.coords
            assert c["mean"].shape == c["var"].shape == (5, D_X)  # the Kalman's own estimates
            assert np.isfinite(c["var"].values).all()
        with open_cell(out, "PF", run=run) as c:
            assert c["particles"].shape == (len(KEPT), N_PF, D_X)
            assert c["log_weights"].shape == (len(KEPT), N_PF)
            times = c["kept_time"].values
        with open_cell(out, "EnKF", run=run) as c:  # its members, with equal weights
            assert c["particles"].shape == (len(KEPT), N_ENKF, D_X)
            np.testing.assert_allclose(c["log_weights"].values, -np.log(N_ENKF))
    model = cpfw.make_model("linear_gaussian", n_obs=5)
    np.testing.assert_allclose(times, model.times[KEPT])
    both = kept_particles(out, run=1)  # the Kalman filter is left out, not an error
    assert list(both["filter"].values) == ["PF", "EnKF"]


def test_only_filters_without_particles_is_refused_before_work(tmp_path):
    out = tmp_path / "exp"
    spec = _spec("particles", {"KF": {"filter": "kalman"}, "EKF": {"filter": "ekf"}})
    with pytest.raises(SpecError) as info:
        compare(spec, out, executor="serial", quiet=True)
    assert info.value.parameter == "output.keep"
    message = str(info.value)
    for part in ("KF (kalman)", "EKF (ekf)", "metrics", "estimates", "particles"):
        assert part in message
    assert not out.exists()  # refused before the directory was made


@pytest.mark.parametrize(
    ("name", "params", "has"),
    [
        ("bootstrap", {"N": 8}, True),
        ("auxiliary", {"N": 8}, True),
        ("enkf", {"N": 8}, True),
        ("etkf", {"N": 8}, True),
        ("letkf", {"N": 8, "loc_radius": 2.0}, True),
        ("kalman", {}, False),
        ("ekf", {}, False),
        ("ukf", {}, False),
    ],
)
def test_which_filters_keep_particles(name, params, has):
    # the LETKF localises on a ring: Lorenz-96; the others on the linear-Gaussian model
    model_name, model_params = (
        ("lorenz96", {"d_x": 8}) if name == "letkf" else ("linear_gaussian", {})
    )
    model = cpfw.make_model(model_name, n_obs=3, rng=np.random.default_rng(0), **model_params)
    filt = cpfw.make_filter(name, model, rng=np.random.default_rng(1), **params)
    assert keeps_particles(filt) is has
    # what it says agrees with what batch_filter keeps
    _, y = simulate_arrays(model, np.random.default_rng(2))
    ds = filt.batch_filter(y[1:], keep_particles=[2])
    assert ("particles" in ds) is has


def test_plugin_filter_without_keep_particles(tmp_path, monkeypatch):
    # a third-party batch_filter(zs) takes no keep_particles: not asked for particles, no error
    monkeypatch.syspath_prepend(str(SUPPORT))
    spec = _spec(
        "particles",
        {"PF": {"filter": "bootstrap", "N": N_PF}, "k": {"filter": "known_optimum", "a": 2.0}},
    )
    spec["plugins"] = ["tuning_test_plugin"]
    ds = compare(spec, executor="serial", quiet=True)
    assert (ds["error"].values == "").all(), ds["error"].values
    assert np.isfinite(ds["nmse"].values).all()


def test_observed_data_cells_keep_particles(tmp_path):
    # on observations from a file, keep = "particles" kept none before: now as on simulated data
    model = cpfw.make_model("linear_gaussian", n_obs=5, rng=np.random.default_rng(0))
    _, y = simulate_arrays(model, np.random.default_rng(4))
    rows = ["time,y1"] + [
        f"{float(t)!r},{float(v)!r}" for t, v in zip(model.times[1:], y[1:, 0], strict=True)
    ]
    (tmp_path / "obs.csv").write_text("\n".join(rows) + "\n")
    spec = _spec("particles")
    spec["data"] = {"file": str(tmp_path / "obs.csv")}
    out = tmp_path / "exp"
    ds = compare(spec, out, executor="serial", quiet=True)
    assert (ds["error"].values == "").all(), ds["error"].values
    with open_cell(out, "KF", run=0) as c:
        assert "particles" not in c and c["mean"].shape == (5, D_X)
    with open_cell(out, "PF", run=0) as c:
        assert c["particles"].shape == (len(KEPT), N_PF, D_X)
        assert np.isfinite(c["particles"].values).all()
        np.testing.assert_allclose(c["kept_time"].values, model.times[KEPT])
    kept = kept_particles(out, run=0)
    assert list(kept["filter"].values) == ["PF", "EnKF"] and "truth" not in kept
