"""Analysing results on a real small sweep: the DataTree, load_estimates, filter coordinates,
scores in every cell, provenance, figures and the tidy export."""

import subprocess
import sys

import dask.array
import numpy as np
import pandas as pd
import pytest
import xarray as xr

import cpfw
from cpfw import ParameterError, scores
from cpfw.harness import make_data, open_cell, read_dir_spec
from cpfw.harness.cells import CellKey, make_filter_for
from cpfw.harness.export import export, metrics_frame
from cpfw.harness.reproduce import plot_any

PNG = b"\x89PNG\r\n\x1a\n"

SWEEP = {
    "title": "analysis test: lorenz96, d_x = 8 and 16",
    "seed": 11,
    "n_runs": 2,
    "model": {"name": "lorenz96", "d_x": [8, 16], "n_obs": 10},
    "filters": {
        "PF": {"filter": "bootstrap", "N": 30},
        "CPF": {"filter": "bootstrap", "N": 30, "constraint": "barrier"},
        "EnKF": {"filter": "etkf", "N": 12},
    },
    "output": {"keep": "particles", "particle_times": [5]},
    "plot": {
        "nmse_vs": "d_x",
        "kde": {"run": 1, "n": 5, "components": [1, 2], "point": {"d_x": 16}},
    },
}
NSWEEP = {
    "title": "analysis test: an N sweep",
    "seed": 12,
    "n_runs": 2,
    "model": {"name": "lorenz96", "d_x": 8, "n_obs": 10},
    "filters": {
        "PF": {"filter": "bootstrap", "N": [20, 40]},
        "CPF": {"filter": "bootstrap", "N": 20, "constraint": "barrier"},
        "GPF": {
            "filter": "bootstrap",
            "N": 20,
            "constraint": "barrier",
            "constraint_params": {"as_proposal": True},
        },
    },
    "output": {"keep": "estimates"},
}


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """A directory of two experiments, as ``cpfw reproduce`` writes (fig1/, fig2/)."""
    root = tmp_path_factory.mktemp("analysis")
    cpfw.compare(SWEEP, out=root / "fig1", executor="serial", quiet=True)
    cpfw.compare(NSWEEP, out=root / "fig2", executor="serial", quiet=True)
    return root


def test_load_gives_a_dataset_or_a_datatree(root):
    ds = cpfw.load(root / "fig1")
    assert isinstance(ds, xr.Dataset) and ds["nmse"].dims == ("filter", "run", "d_x")
    tree = cpfw.load(root)
    assert isinstance(tree, xr.DataTree) and set(tree.children) == {"fig1", "fig2"}
    assert tree["fig1"].to_dataset().identical(ds)
    assert tree["fig2"].to_dataset()["nmse"].dims == ("filter", "run", "N")
    assert tree["fig2"].attrs["title"] == "analysis test: an N sweep"


def test_load_errors_name_the_argument_as_typed(root, tmp_path):
    with pytest.raises(ParameterError) as info:
        cpfw.load("no/such/dir")
    assert info.value.parameter == "path" and "'no/such/dir'" in str(info.value)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ParameterError) as info:
        cpfw.load(tmp_path / "empty")
    assert "neither an experiment directory" in str(info.value)
    with pytest.raises(ParameterError) as info:
        cpfw.load_estimates(root)
    assert "fig1, fig2" in str(info.value)  # it points at the experiments inside
    res = subprocess.run(
        [sys.executable, "-m", "cpfw.cli", "plot", "no/such/dir"], capture_output=True, text=True
    )
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "cpfw: error: DIR: 'no/such/dir' does not exist: give an experiment directory or a "
        "directory of them"
    ]


def test_filter_coordinates_select_and_group(root):
    ds = cpfw.load(root / "fig1")
    assert ds["plugin"].values.tolist() == ["bootstrap", "bootstrap", "etkf"]
    assert ds["constraint"].values.tolist() == ["none", "barrier", "none"]
    assert ds["N"].values.tolist() == [30, 30, 12]
    assert ds["kernel"].values.tolist() == ["euler_maruyama"] * 3  # the model's default scheme
    barrier = ds.where(ds.constraint == "barrier", drop=True)
    assert barrier["filter"].values.tolist() == ["CPF"]
    np.testing.assert_array_equal(barrier["nmse"].values[0], ds["nmse"].sel(filter="CPF").values)
    by_plugin = ds["nmse"].groupby("plugin").mean()
    assert sorted(by_plugin["plugin"].values.tolist()) == ["bootstrap", "etkf"]
    np.testing.assert_allclose(
        by_plugin.sel(plugin="bootstrap"), ds["nmse"].sel(filter=["PF", "CPF"]).mean("filter")
    )
    n_sweep = cpfw.load(root / "fig2")
    assert "N" in n_sweep.dims and n_sweep["N"].dims == ("N",)  # the sweep dim says N
    # the guided barrier is a different filter: selecting "barrier" gives the CPF only
    assert n_sweep["constraint"].values.tolist() == ["none", "barrier", "barrier_proposal"]
    assert n_sweep.where(n_sweep.constraint == "barrier", drop=True)["filter"].values == ["CPF"]


def test_load_estimates_is_lazy_and_equals_the_cell_files(root):
    est = cpfw.load_estimates(root / "fig1")
    for v in ("mean", "var", "truth"):
        assert est[v].dims == ("filter", "run", "d_x", "time", "state")
        assert isinstance(est[v].data, dask.array.Array)  # nothing read yet
    assert est["particles"].dims == ("filter", "run", "d_x", "kept_time", "particle", "state")
    assert est.sizes["state"] == 16 and est.sizes["particle"] == 30
    spec = read_dir_spec(root / "fig1")
    for label in spec.filters:
        n = spec.filters[label]["N"]
        for run in range(2):
            for d_x in (8, 16):
                cell = est.sel(filter=label, run=run, d_x=d_x)
                with open_cell(root / "fig1", label, run=run, d_x=d_x) as c:
                    for v in ("mean", "var", "truth"):
                        got = cell[v].values
                        np.testing.assert_array_equal(got[:, :d_x], c[v].values)
                        assert np.isnan(got[:, d_x:]).all()  # components this d_x lacks
                    got = cell["particles"].values
                    np.testing.assert_array_equal(got[:, :n, :d_x], c["particles"].values)
                    assert np.isnan(got[:, n:]).all()  # particles this N lacks
                    np.testing.assert_array_equal(
                        cell["log_weights"].values[:, :n], c["log_weights"].values
                    )
    barrier = est.where(est.constraint == "barrier", drop=True)
    assert barrier["filter"].values.tolist() == ["CPF"]
    assert est["mean"].groupby("plugin").mean().sizes["plugin"] == 2
    nsw = cpfw.load_estimates(root / "fig2")
    assert nsw["mean"].dims == ("filter", "run", "N", "time", "state")
    # CPF does not sweep N: its cell is broadcast along N (as in results.nc)
    np.testing.assert_array_equal(
        nsw["mean"].sel(filter="CPF", N=20).values, nsw["mean"].sel(filter="CPF", N=40).values
    )


def test_every_cell_carries_its_scores(root):
    ds = cpfw.load(root / "fig1")
    assert ds["crps"].dims == ("filter", "run", "d_x") and np.all(ds["crps"] > 0)
    assert ds["coverage"].dims == ("filter", "run", "d_x", "level")
    assert ds["level"].values.tolist() == [0.5, 0.9]
    cov = ds["coverage"].values
    assert np.all((0 <= cov) & (cov <= 1)) and np.all(cov[..., 1] >= cov[..., 0])
    assert ds["rank_hist"].dims == ("filter", "run", "d_x", "pit_bin")
    # every (component, time) of every cell is one PIT value
    np.testing.assert_array_equal(
        ds["rank_hist"].sum("pit_bin").values,
        np.broadcast_to(10 * ds["d_x"].values, (3, 2, 2)),
    )
    # log_likelihood only where the number is about log p(y): the CPF's is its own variable
    assert np.all(np.isfinite(ds["log_likelihood"].sel(filter=["PF", "EnKF"])))
    assert np.all(np.isnan(ds["log_likelihood"].sel(filter="CPF")))
    assert np.all(np.isfinite(ds["log_evidence_constrained"].sel(filter="CPF")))
    assert np.all(np.isnan(ds["log_evidence_constrained"].sel(filter=["PF", "EnKF"])))
    # which of those numbers estimate log p(y) of the model (docs/method.md#what-the-log-likelihood-estimates)
    claims = ds["estimates_log_likelihood"]
    assert claims.dims == ds["log_likelihood"].dims and claims.attrs["long_name"]
    assert [set(claims.sel(filter=f).values.ravel()) for f in ("PF", "CPF", "EnKF")] == [
        {1},
        {0},
        {0},
    ]
    gpf = cpfw.load(root / "fig2")["estimates_log_likelihood"].sel(filter="GPF")
    assert set(gpf.values.ravel()) == {1}
    # the JIT warm-up runs once per process and (filter, sweep point): in the first run's cells
    # (cells run run-major), and is left out of runtime
    ct = ds["compile_time"]
    assert np.all(ct.sel(run=0) > 0) and np.all(ct.sel(run=1) == 0)
    for name in ("crps", "coverage", "rank_hist", "log_likelihood"):
        assert ds[name].attrs["long_name"]
    # one cell rebuilt: same NMSE and log-likelihood; its CRPS at the kept time equals the score
    # of the kept particles recomputed from the cell file
    spec = read_dir_spec(root / "fig1")
    key = CellKey("CPF", (1,), (), 1)
    model, data = make_data(spec, key.model_point, key.run)
    out = make_filter_for(spec, key, model).batch_filter(data["y"])
    cell = ds.sel(filter="CPF", run=1, d_x=16)
    assert float(cell["log_evidence_constrained"]) == pytest.approx(
        out.attrs["log_evidence_constrained_total"]
    )
    assert float(cell["nmse"]) == pytest.approx(cpfw.nmse(out["mean"], data["truth"]))
    with open_cell(root / "fig1", "CPF", run=1, d_x=16) as c:
        s = scores.WeightedSample(c["particles"].values[0], np.exp(c["log_weights"].values[0]))
        want = np.mean(scores.crps(s, c["truth_kept"].values[0]))
    assert float(cell["crps_time"].sel(time=0.5)) == pytest.approx(want, rel=1e-12)


def test_provenance_attrs(root):
    import numba
    import numpy

    ds = cpfw.load(root / "fig1")
    assert ds.attrs["cpfw_version"] == cpfw.__version__
    assert ds.attrs["numpy_version"] == numpy.__version__
    assert ds.attrs["numba_version"] == numba.__version__
    assert ds.attrs["xarray_version"] == xr.__version__
    assert ds.attrs["python_version"] == ".".join(map(str, sys.version_info[:3]))
    assert ds.attrs["platform"] and int(ds.attrs["cpu_count"]) >= 1
    assert ds.attrs["executor"] == "serial" and int(ds.attrs["workers"]) == 1
    if "git_commit" in ds.attrs:  # only when cpfw is imported from a git checkout
        assert len(ds.attrs["git_commit"].split("-")[0]) == 40
    assert "JIT" in ds["runtime"].attrs["long_name"]


def test_figures_of_a_directory_of_experiments(root):
    paths = plot_any(root)
    names = sorted(p.name for p in paths)
    for want in (
        "fig1_nmse.png",
        "fig1_rmse.png",
        "fig1_calibration.png",
        "fig1_posteriors.png",
        "fig2_calibration.png",
    ):
        assert want in names
        data = (root / want).read_bytes()
        assert data[:8] == PNG and len(data) > 10_000, want


def test_nmse_figure_says_what_the_band_is(root):
    ds = cpfw.load(root / "fig1")
    fig = cpfw.plot.nmse_vs(ds, "d_x")
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "NMSE = 1: no skill" in labels
    assert "line: mean, band: ±1 standard error of the mean over 2 runs" in labels
    fig = cpfw.plot.nmse_vs(ds, "d_x", band="quantile")
    assert "line: median, band: 10–90 % quantiles over 2 runs" in [
        t.get_text() for t in fig.legends[0].get_texts()
    ]
    with pytest.raises(ParameterError) as info:
        cpfw.plot.nmse_vs(ds, "d_x", band="std")
    assert info.value.parameter == "band"


def test_export_round_trips(root, tmp_path):
    ds = cpfw.load(root / "fig1")
    csv = tmp_path / "fig1.csv"
    res = subprocess.run(
        [sys.executable, "-m", "cpfw.cli", "export", str(root / "fig1"), "--csv", str(csv)],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    back = pd.read_csv(csv)
    assert len(back) == 3 * 2 * 2
    for _, row in back.iterrows():
        cell = ds.sel(filter=row["filter"], run=row["run"], d_x=row["d_x"])
        for v in ("nmse", "crps", "log_likelihood", "log_evidence_constrained", "runtime"):
            assert row[v] == pytest.approx(float(cell[v]), rel=1e-14, nan_ok=True), v
        assert row["failed"] == int(cell["failed"])
        assert row["coverage_90"] == pytest.approx(float(cell["coverage"].sel(level=0.9)))
        assert row["constraint"] == str(cell["constraint"].values)
        assert row["N"] == int(cell["N"])
    both = export(root, csv=tmp_path / "all.csv")
    assert sorted(set(both["experiment"])) == ["fig1", "fig2"]
    # one row per cell: fig2's filters that do not sweep N give one row per run, not per N
    from cpfw.harness import cell_keys, load_spec

    assert len(pd.read_csv(tmp_path / "all.csv")) == 3 * 2 * 2 + len(cell_keys(load_spec(NSWEEP)))
    one = both[both["experiment"] == "fig1"].drop(columns="experiment").reset_index(drop=True)
    pd.testing.assert_frame_equal(
        one.drop(columns=["N", "d_x"]), metrics_frame(ds).drop(columns=["N", "d_x"])
    )  # N and d_x turn float in the union (fig2 has no d_x column)


def test_parquet_export(root, tmp_path, monkeypatch):
    with monkeypatch.context() as m:  # without pyarrow, --parquet is refused before any work
        m.setitem(sys.modules, "pyarrow", None)
        with pytest.raises(ParameterError) as info:
            export(root / "fig1", parquet=tmp_path / "m.parquet")
        assert info.value.parameter == "--parquet" and "pyarrow" in str(info.value)
        assert not (tmp_path / "m.parquet").exists()
    pytest.importorskip("pyarrow", reason="the optional extra cpfw[parquet] is not installed")
    df = export(root / "fig1", parquet=tmp_path / "m.parquet")
    back = pd.read_parquet(tmp_path / "m.parquet")
    pd.testing.assert_frame_equal(back, df)
