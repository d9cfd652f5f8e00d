"""cpfw.tuning.noise: the best trial's lead over another, paired over runs, and its verdict."""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr

from cpfw.tuning.noise import Z_DISTINGUISHABLE, paired_difference
from cpfw.tuning.study import noise_lines


def test_paired_difference_is_the_mean_and_se_of_the_run_differences():
    a = np.array([0.10, 0.30, 0.22, np.nan, 0.41])
    b = np.array([0.12, 0.33, 0.21, 0.50, 0.47])
    pd = paired_difference(a, b)
    d = np.array([-0.02, -0.03, 0.01, -0.06])  # run 3 is not paired
    assert pd.n == 4
    assert pd.mean == pytest.approx(d.mean(), abs=1e-15)
    assert pd.se == pytest.approx(d.std(ddof=1) / 2.0, abs=1e-15)
    assert pd.z == pytest.approx(d.mean() / (d.std(ddof=1) / 2.0))
    assert pd.distinguishable == (abs(pd.z) >= Z_DISTINGUISHABLE)


def test_common_random_numbers_make_a_small_lead_visible():
    # two trials whose runs move together: each trial's own SE is large, the paired one small
    rng = np.random.default_rng(0)
    hard = rng.uniform(0.1, 1.0, size=10)  # data sets of very different difficulty
    a, b = hard, hard + 0.02 + rng.normal(0, 0.002, size=10)
    own_se = a.std(ddof=1) / math.sqrt(10)
    pd = paired_difference(a, b)
    assert abs(pd.mean) < 2 * own_se  # unpaired, the lead would be within the noise
    assert pd.distinguishable and pd.z < -Z_DISTINGUISHABLE
    assert "distinguishable" in pd.words("nmse") and "NOT" not in pd.words("nmse")


def test_a_lead_of_one_se_is_not_distinguishable():
    d = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0])  # sd 1.07, SE 0.378
    lead = 1.2 * d.std(ddof=1) / math.sqrt(d.size)  # the 1.2 standard errors
    pd = paired_difference(np.zeros(8) - lead + d, np.zeros(8))
    assert pd.z == pytest.approx(-1.2)
    assert not pd.distinguishable
    assert "NOT distinguishable (under 2 SE): within the noise" in pd.words("nmse")
    assert paired_difference(np.full(3, np.nan), np.ones(3)).words("nmse") == (
        "no run finished in both trials"
    )


def test_noise_lines_name_the_baseline_and_the_runner_up():
    runs = np.array(
        [
            [0.50, 0.60, 0.70, 0.80],  # trial 0, the baseline
            [0.10, 0.20, 0.30, 0.40],  # trial 1, the best
            [0.11, 0.19, 0.31, 0.41],  # trial 2, the runner-up
        ]
    )
    ds = xr.Dataset(
        {
            "run_objective": (("trial", "run"), runs),
            "objective": ("trial", runs.mean(axis=1)),
            "state": ("trial", np.array(["COMPLETE"] * 3, dtype=object)),
        },
        coords={"trial": [0, 1, 2]},
        attrs={"baseline_trial": 0, "direction": "minimize"},
    )
    base, runner = noise_lines(ds, 1, "nmse")
    assert base.startswith("against the baseline (trial 0, the spec's values): nmse -0.4 ")
    assert base.endswith(": distinguishable")  # a constant lead: SE 0
    assert runner.startswith("against the runner-up (trial 2): nmse -0.005")
    assert "NOT distinguishable" in runner
