"""Filtering observations read from a file: the [data] table, ``cpfw filter``, the predictive
scores and ``cpfw plot`` without a truth (issue 21, item 1)."""

import json

import numpy as np
import pytest
from kalman_reference import kalman_reference

import cpfw
from cpfw.cli import main

A, B, H, R = [[-0.5, 0.3], [0.0, -0.4]], [[0.6, 0.0], [0.0, 0.4]], [[1.0, 0.0], [0.5, 1.0]], 0.09
TIMES = [0.3, 0.5, 0.6, 1.0, 1.4, 1.5, 2.1, 2.4, 2.5, 3.0, 3.2, 3.9]  # irregular

SPEC = """
title = "two sensors"
seed = 3
n_runs = 1
[data]
file = "obs.csv"
[model]
name = "linear_gaussian"
A = {{value = {A}}}
B = {{value = {B}}}
H = {{value = {H}}}
R = {{value = [[{R}, 0.0], [0.0, {R}]]}}
m0 = {{value = [1.0, -1.0]}}
P0 = {{value = [[0.5, 0.0], [0.0, 0.5]]}}
times = {{value = [0.0, 4.0]}}
h = 0.05
[filters.KF]
filter = "kalman"
[filters.PF]
filter = "bootstrap"
N = 300
[filters.EnKF]
filter = "enkf"
N = 30
"""


def model_on_file_times():
    return cpfw.make_model(
        "linear_gaussian",
        A=A,
        B=B,
        H=H,
        R=R * np.eye(2),
        m0=[1.0, -1.0],
        P0=0.5 * np.eye(2),
        times=[0.0, *TIMES],
        h=0.05,
        rng=0,
    )


@pytest.fixture
def folder(tmp_path):
    model = model_on_file_times()
    sim = cpfw.simulate(model, rng=7)
    y = sim["y"].values[1:].copy()
    y[4, 1] = np.nan  # a missing component
    rows = ["time,s1,s2"] + [
        f"{t},{'' if np.isnan(a) else a},{'' if np.isnan(b) else b}"
        for t, (a, b) in zip(TIMES, y, strict=True)
    ]
    (tmp_path / "obs.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "spec.toml").write_text(SPEC.format(A=A, B=B, H=H, R=R))
    return tmp_path, model, y


def run(args, capsys):
    status = main(args)
    out = capsys.readouterr()
    return status, out.out, out.err


def test_cpfw_filter_then_plot_end_to_end(folder, capsys):
    tmp, model, y = folder
    out = tmp / "out"
    status, stdout, err = run(
        [
            "filter",
            str(tmp / "spec.toml"),
            "--data",
            str(tmp / "obs.csv"),
            "--out",
            str(out),
            "--executor",
            "serial",
            "--quiet",
        ],
        capsys,
    )
    assert status == 0, err
    assert "log p(y)" in stdout and "KF" in stdout
    res = cpfw.load(out)
    assert int(res["failed"].sum()) == 0
    np.testing.assert_allclose(res["time"].values, TIMES)
    # the Kalman filter's predictive log density is the exact log p(y) (filterpy's reference)
    exact = kalman_reference(model, y).loglik.sum()
    np.testing.assert_allclose(
        float(res["pred_log_density"].sel(filter="KF", run=0)), exact, rtol=1e-10
    )
    # the PF estimates it too; the EnKF's log-likelihood is not an estimate of log p(y): NaN
    assert np.isfinite(float(res["pred_log_density"].sel(filter="PF", run=0)))
    assert np.isnan(float(res["pred_log_density"].sel(filter="EnKF", run=0)))
    # 23 observed components (one missing), each with a normalised innovation and a CRPS
    assert (res["n_innovations"].values == 23).all()
    assert np.isfinite(res["crps_obs"].values).all() and (res["crps_obs"].values > 0).all()
    assert np.isnan(res["nmse"].values).all()  # no truth: no NMSE
    assert json.loads(res.attrs["spec"])["data"]["sha256"] == res.attrs["data_sha256"]
    cell = cpfw.harness.open_cell(out, "KF", 0)
    lo, hi = cell["pred_lo"].values, cell["pred_hi"].values
    assert (lo < hi).all() and np.isnan(cell["innovation"].values[4, 1])
    cell.close()
    status, stdout, err = run(["plot", str(out)], capsys)
    assert status == 0, err
    for name in ("predictive.png", "innovations.png"):
        assert (out / name).stat().st_size > 20_000


def test_kalman_innovations_are_the_exact_ones(folder, capsys):
    """The collector's innovations of the Kalman filter: (y - H m^-) / sqrt(S_oo) by hand."""
    tmp, model, y = folder
    res = cpfw.compare(tmp / "spec.toml", out=tmp / "o", executor="serial", quiet=True)
    got = cpfw.harness.open_cell(tmp / "o", "KF", 0)["innovation"].values
    m, P = model.m0.copy(), model.P0.copy()
    Hm, Rm = np.asarray(H), R * np.eye(2)
    want = np.full_like(y, np.nan)
    for n, yn in enumerate(y):
        F, Q = model.transition(model.times[n], model.times[n + 1])
        m, P = F @ m, F @ P @ F.T + Q
        S = Hm @ P @ Hm.T + Rm
        obs = np.isfinite(yn)
        want[n, obs] = ((yn - Hm @ m) / np.sqrt(np.diag(S)))[obs]
        Ho, So = Hm[obs], S[np.ix_(obs, obs)]
        K = P @ Ho.T @ np.linalg.inv(So)
        m, P = m + K @ (yn[obs] - Ho @ m), P - K @ Ho @ P
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    assert int(res["failed"].sum()) == 0


def test_bad_files_are_refused_with_a_line_naming_the_problem(folder, capsys):
    tmp, _, _ = folder
    lines = (tmp / "obs.csv").read_text().splitlines()
    bad = tmp / "bad.csv"
    bad.write_text("\n".join(lines[:3] + [lines[3].replace(",", ",oops", 1)] + lines[4:]) + "\n")
    args = ["filter", str(tmp / "spec.toml"), "--out", str(tmp / "x"), "--executor", "serial"]
    status, _, err = run([*args, "--data", str(bad)], capsys)
    assert status == 2 and len(err.strip().splitlines()) == 1
    assert "bad.csv" in err and "column 's1', row 3 (line 4)" in err and "'oops" in err
    late = tmp / "late.csv"
    late.write_text("\n".join(lines + ["4.5,1.0,2.0"]) + "\n")
    status, _, err = run([*args, "--data", str(late)], capsys)
    assert status == 2 and "row 13: time 4.5 is outside the model's window" in err
    status, _, err = run([*args, "--data", str(tmp / "obs.csv"), "--columns", "s1"], capsys)
    assert status == 2 and "1 observation columns (s1) but the model has d_y = 2" in err
    assert not (tmp / "x" / "results.nc").exists()
