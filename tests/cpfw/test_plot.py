"""cpfw.plot: the band is mean +- 1 s.e.m. (or a quantile band) over runs and the legend says so;
the KDE uses the weights, the truth is marked, x-ranges follow the focus marginal."""

import numpy as np
import pytest
import xarray as xr
from matplotlib.collections import PolyCollection

from cpfw import ParameterError, plot


def results(rng):
    nmse = rng.uniform(0.1, 1.0, size=(2, 5, 3))
    nmse[1, 2, 1] = np.nan  # a failed cell
    rmse = rng.uniform(0.5, 2.0, size=(2, 5, 3, 4))
    return xr.Dataset(
        {
            "nmse": (("filter", "run", "d_x"), nmse),
            "rmse": (("filter", "run", "d_x", "time"), rmse),
        },
        coords={
            "filter": ["A", "B"],
            "run": np.arange(5),
            "d_x": [10, 20, 30],
            "time": [0.1, 0.2, 0.3, 0.4],
        },
    )


def test_nmse_band_is_mean_and_sem_over_runs(tmp_path):
    ds = results(np.random.default_rng(0))
    fig = plot.nmse_vs(ds, "d_x", path=tmp_path / "nmse.png")
    ax = fig.axes[0]
    lines = ax.get_lines()
    assert [ln.get_label() for ln in lines] == [
        "A",
        "B (1 of 15 cells failed)",
        "NMSE = 1: no skill",
    ]
    assert lines[2].get_ydata()[0] == 1.0
    nmse = ds["nmse"].values
    for i, line in enumerate(lines[:2]):
        np.testing.assert_allclose(line.get_xdata(), [10, 20, 30])
        np.testing.assert_allclose(line.get_ydata(), np.nanmean(nmse[i], axis=0))
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    verts = bands[1].get_paths()[0].vertices
    n = np.isfinite(nmse[1]).sum(axis=0)  # 5, 4, 5 runs
    sem = np.nanstd(nmse[1], axis=0, ddof=1) / np.sqrt(n)
    mean = np.nanmean(nmse[1], axis=0)
    np.testing.assert_allclose(verts[1:4, 1], mean - sem)  # lower edge of the band
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend[-1] == "line: mean, band: ±1 standard error of the mean over 5 runs"
    assert not ax.get_legend()  # the legend is outside the axes
    assert (tmp_path / "nmse.png").read_bytes()[:4] == b"\x89PNG"


def test_quantile_band():
    ds = results(np.random.default_rng(0))
    fig = plot.nmse_vs(ds, "d_x", band="quantile")
    ax = fig.axes[0]
    a = ds["nmse"].values[0]
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), np.median(a, axis=0))
    verts = [c for c in ax.collections if isinstance(c, PolyCollection)][0].get_paths()[0].vertices
    np.testing.assert_allclose(verts[1:4, 1], np.quantile(a, 0.1, axis=0))
    assert np.all(verts[:, 1] > 0)  # never below zero for a positive metric
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend[-1] == "line: median, band: 10–90 % quantiles over 5 runs"


def test_rmse_vs_time_needs_a_point():
    ds = results(np.random.default_rng(1))
    with pytest.raises(ParameterError) as info:
        plot.rmse_vs_time(ds)
    assert info.value.parameter == "d_x"
    fig = plot.rmse_vs_time(ds, d_x=20)
    line = fig.axes[0].get_lines()[0]
    np.testing.assert_allclose(line.get_ydata(), ds["rmse"].sel(filter="A", d_x=20).mean("run"))


def kept(rng, log_w_b):
    x = rng.normal(size=(2, 1, 400, 3))
    x[1] += 3.0
    lw = np.stack([np.full(400, -np.log(400)), log_w_b])[:, None, :]
    return xr.Dataset(
        {
            "particles": (("filter", "kept_time", "particle", "state"), x),
            "log_weights": (("filter", "kept_time", "particle"), lw),
            "truth": (("kept_time", "state"), [[0.5, -1.0, 2.0]]),
        },
        coords={"filter": ["A", "B"], "kept_time": [7.5]},
    )


def test_posterior_kde_uses_weights_and_marks_truth(tmp_path):
    rng = np.random.default_rng(2)
    # filter B: weights favour particles above its mean, so its weighted KDE peak moves right
    ds = kept(rng, np.zeros(400))
    x_b = ds["particles"].values[1, 0, :, 0]
    logw = np.where(x_b > 3.0, 0.0, -8.0)
    logw -= np.log(np.exp(logw).sum())
    ds["log_weights"].values[1, 0] = logw
    # B sets the x-range here (the focus), so its whole KDE is on the grid
    fig = plot.posterior_kde(ds, [0, 2], path=tmp_path / "kde.png", focus="B")
    ax = fig.axes[0]
    assert ax.get_title() == "X_1  (d_x = 3, one run)"
    curves = {ln.get_label(): ln for ln in ax.get_lines()}
    truth = curves["true value"]
    assert truth.get_xdata()[0] == 0.5
    grid, dens = curves["B"].get_xdata(), curves["B"].get_ydata()
    assert np.trapezoid(dens, grid) == pytest.approx(1.0, abs=0.02)
    w = np.exp(logw)
    # the weighted KDE, written out: sum_i w_i N(g; x_i, bw^2), Scott's bandwidth with n_eff
    n_eff = 1.0 / np.sum(w**2)
    bw2 = np.cov(x_b, aweights=w) * n_eff ** (-2 / 5)
    want = w @ np.exp(-0.5 * (grid[None, :] - x_b[:, None]) ** 2 / bw2) / np.sqrt(2 * np.pi * bw2)
    np.testing.assert_allclose(dens, want, rtol=1e-9, atol=1e-12)
    # a KDE keeps the weighted mean (about 3.8 here, against 3.0 without the weights)
    assert np.trapezoid(grid * dens, grid) == pytest.approx(w @ x_b, abs=0.02)
    assert abs(w @ x_b - x_b.mean()) > 0.5
    fig_a = plot.posterior_kde(ds, [0], focus="A")
    a = {ln.get_label(): ln for ln in fig_a.axes[0].get_lines()}["A"]
    assert abs(a.get_xdata()[np.argmax(a.get_ydata())]) < 0.4
    assert fig.axes[1].get_title() == "X_3  (d_x = 3, one run)"
    assert (tmp_path / "kde.png").read_bytes()[:4] == b"\x89PNG"


def test_posterior_kde_point_mass_and_bad_components():
    rng = np.random.default_rng(3)
    lw = np.full(400, -np.inf)
    lw[7] = 0.0  # all the weight on one particle (ESS = 1)
    ds = kept(rng, lw)
    fig = plot.posterior_kde(ds, [1], label_base=0)
    labels = [ln.get_label() for ln in fig.axes[0].get_lines()]
    assert "B (point mass, ESS < 2)" in labels
    assert fig.axes[0].get_title() == "X_1  (d_x = 3, one run)"
    marker = [ln for ln in fig.axes[0].get_lines() if ln.get_label().startswith("B")][0]
    assert marker.get_xdata()[0] == ds["particles"].values[1, 0, 7, 1]
    with pytest.raises(ParameterError) as info:
        plot.posterior_kde(ds, [3])
    assert info.value.parameter == "components"


def test_x_range_follows_the_focus_and_marks_far_point_masses():
    rng = np.random.default_rng(4)
    lw = np.full(400, -np.inf)
    lw[7] = 0.0
    ds = kept(rng, lw)
    ds["particles"].values[1, 0, 7, 0] = 40.0  # B's point mass, far from A's marginal
    ds = ds.assign_coords(constraint=("filter", ["barrier", "none"]))  # A is the focus
    fig = plot.posterior_kde(ds, [0], run=3)
    ax = fig.axes[0]
    lo, hi = ax.get_xlim()
    xa = ds["particles"].values[0, 0, :, 0]
    assert lo < min(xa.min(), 0.5) + 1.0 and hi < 10.0  # A and the truth, not B's 40
    assert lo <= 0.5 <= hi
    texts = [t.get_text() for t in ax.texts]
    assert any("B: point mass at 40" in t for t in texts)
    assert ax.get_title() == "X_1  (d_x = 3, one run: run 3)"
    with pytest.raises(ParameterError) as info:
        plot.posterior_kde(ds, [0], focus="C")
    assert info.value.parameter == "focus"


def test_calibration_figure_shows_coverage_and_rank_histograms():
    rng = np.random.default_rng(5)
    cov = rng.uniform(0.2, 0.9, size=(2, 4, 2))
    hist = rng.integers(0, 50, size=(2, 4, 10))
    ds = xr.Dataset(
        {
            "coverage": (("filter", "run", "level"), cov),
            "rank_hist": (("filter", "run", "pit_bin"), hist),
        },
        coords={
            "filter": ["A", "B"],
            "run": np.arange(4),
            "level": [0.5, 0.9],
            "pit_bin": (np.arange(10) + 0.5) / 10,
        },
    )
    fig = plot.calibration(ds)
    ax = fig.axes[0]
    diag = ax.get_lines()[0]
    assert diag.get_label().startswith("calibrated")
    bars_b = [c for c in ax.containers if c.get_label() == "B"][0]  # points with error bars
    np.testing.assert_allclose(bars_b.lines[0].get_ydata(), cov[1].mean(axis=0))
    np.testing.assert_allclose(bars_b.lines[0].get_xdata(), [0.5, 0.9])
    bars = [p.get_height() for p in fig.axes[2].patches]  # B's rank histogram, as a density
    counts = hist[1].sum(axis=0)
    np.testing.assert_allclose(bars, counts / counts.sum() * 10)
    with pytest.raises(ParameterError) as info:
        plot.calibration(ds.drop_vars("coverage"))
    assert info.value.parameter == "ds"


def test_failed_counts_are_cells_against_a_sweep_and_runs_against_time():
    # 5 runs x 4 sweep values: two runs fail at two values each -> 4 failed cells, 2 failed runs
    vals = np.ones((5, 4))
    vals[1, [0, 3]] = np.nan
    vals[3, [1, 2]] = np.nan
    assert plot.failed_label(vals, "cells") == " (4 of 20 cells failed)"
    assert plot.failed_label(vals, "runs") == " (2 of 5 runs failed)"
    assert plot.failed_label(np.ones((3, 2)), "cells") == ""
    ds = results(np.random.default_rng(1))
    ds["nmse"][0, 1:3, :2] = np.nan  # filter A: runs 1, 2 at d_x = 10, 20: 4 cells
    labels = [ln.get_label() for ln in plot.nmse_vs(ds, "d_x").axes[0].get_lines()]
    assert labels[0] == "A (4 of 15 cells failed)"
    ds["rmse"][0, 1, 0, 2:] = np.nan  # run 1 fails at its third step
    fig = plot.rmse_vs_time(ds, d_x=10)
    assert fig.axes[0].get_lines()[0].get_label() == "A (1 of 5 runs failed)"


def test_one_run_is_named_in_the_singular_and_has_no_band():
    ds = results(np.random.default_rng(2)).isel(run=[0])
    fig = plot.rmse_vs_time(ds, d_x=20)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend[-1] == "line: the one run (no band: a band needs 2 runs or more)"
    assert "1 runs" not in " ".join(legend) and "1 runs" not in fig.axes[0].get_title()
    assert "d_x=20" in fig.axes[0].get_title() and "1 run)" in fig.axes[0].get_title()


def test_nmse_by_filter_shows_every_run_and_the_mean(tmp_path):
    ds = results(np.random.default_rng(3)).isel(d_x=0, drop=True)
    fig = plot.nmse_by_filter(ds, path=tmp_path / "nmse.png", title="no sweep")
    ax = fig.axes[0]
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    assert ticks == ["A", "B"]
    dots = [ln for ln in ax.get_lines() if ln.get_marker() == "o"]
    np.testing.assert_allclose(np.sort(dots[0].get_ydata()), np.sort(ds["nmse"].values[0]))
    assert (tmp_path / "nmse.png").read_bytes()[:4] == b"\x89PNG"


def test_every_density_is_drawn_whole_not_only_the_focus():
    # B (an ensemble, equal weights) sits 3 units right of the focus A: its density is not cut
    rng = np.random.default_rng(6)
    ds = kept(rng, np.full(400, -np.log(400)))
    ds = ds.assign_coords(constraint=("filter", ["barrier", "none"]))  # A is the focus
    fig = plot.posterior_kde(ds, [0])
    curves = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    for f in ("A", "B"):
        grid, dens = curves[f].get_xdata(), curves[f].get_ydata()
        assert np.trapezoid(dens, grid) == pytest.approx(1.0, abs=0.01), f
        assert dens[0] < 0.01 * dens.max() and dens[-1] < 0.01 * dens.max(), f
