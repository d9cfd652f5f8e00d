"""Per-cell overhead: cell files written where the cell ran, no scheduler lock around a netCDF
write; the numbers stay the same."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

import cpfw
from cpfw._fileio import _local_write_lock, write_atomic
from cpfw.harness import cell_keys, executors, load_spec
from cpfw.harness.cells import run_cell_stored, written
from cpfw.harness.executors import run_cells
from cpfw.harness.store import METRICS, cell_path, prepare_dir, read_cell

SPEC = {
    "seed": 3,
    "n_runs": 2,
    "model": {"name": "linear_gaussian", "n_obs": 4},
    "filters": {
        "PF": {"filter": "bootstrap", "N": [20, 40]},
        "APF": {"filter": "auxiliary", "N": 20},
    },
}


def test_a_cell_stored_where_it_ran_returns_its_metrics_and_a_good_file(tmp_path):
    spec = load_spec(SPEC)
    out = prepare_dir(tmp_path / "o", spec)
    key = cell_keys(spec)[0]
    whole = run_cell_stored(spec.to_json(), key, 1, None)
    stored = run_cell_stored(spec.to_json(), key, 1, str(out))
    assert not written(whole) and written(stored) and not written(stored)  # the mark is taken
    assert set(stored.data_vars) == {v for v in METRICS if v in whole}
    metrics, reason = read_cell(cell_path(out, spec, key), spec, key)
    assert reason == ""
    for v in ("nmse", "rmse", "crps", "failed"):
        np.testing.assert_array_equal(metrics[v].values, whole[v].values)
        np.testing.assert_array_equal(stored[v].values, whole[v].values)


def test_serial_compare_with_files_gives_the_numbers_of_one_in_memory(tmp_path):
    a = cpfw.compare(SPEC, executor="serial", quiet=True)
    b = cpfw.compare(SPEC, out=tmp_path / "o", executor="serial", quiet=True)
    for v in ("nmse", "rmse", "ess", "crps", "coverage", "log_likelihood"):
        np.testing.assert_array_equal(a[v].values, b[v].values)
    assert len(list((tmp_path / "o" / "cells").glob("*.nc"))) == len(cell_keys(load_spec(SPEC)))
    c = cpfw.compare(SPEC, out=tmp_path / "o", executor="serial", quiet=True)  # all reused
    np.testing.assert_array_equal(a["nmse"].values, c["nmse"].values)


def test_a_netcdf_write_takes_no_scheduler_lock_with_a_client_active(tmp_path):
    distributed = pytest.importorskip("distributed")
    from xarray.backends.locks import get_dask_scheduler

    with distributed.Client(
        processes=False, n_workers=1, threads_per_worker=1, dashboard_address=None
    ) as client:
        assert get_dask_scheduler() == "distributed"
        with _local_write_lock():
            assert get_dask_scheduler() == "threaded"
        assert get_dask_scheduler() == "distributed"  # dask's setting comes back
        ds = xr.Dataset({"a": ("t", np.arange(4.0))})
        write_atomic(tmp_path / "x.nc", ds)
        with xr.open_dataset(tmp_path / "x.nc", engine="netcdf4") as back:
            np.testing.assert_array_equal(back["a"].values, ds["a"].values)
        # a cluster given by its Client whose workers see the output folder (they run here):
        # they write the cell files; workers that do not see it send the cells back whole
        spec = load_spec(SPEC)
        keys = cell_keys(spec)[:2]
        out = prepare_dir(tmp_path / "o", spec)
        assert executors.workers_see(client, str(out))
        got = dict(run_cells(spec.to_json(), keys, client, out=out))
        assert len(got) == 2 and all(written(ds) for ds in got.values())
        assert len(list((out / "cells").glob("*.nc"))) == 2
        assert not [p for p in out.iterdir() if p.name.startswith(".cpfw-probe")]
        out2 = prepare_dir(tmp_path / "o2", spec)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(executors, "_read_probe", lambda path: None)  # as on another machine
            assert not executors.workers_see(client, str(out2))
            got = dict(run_cells(spec.to_json(), keys, client, out=out2))
        assert len(got) == 2 and not any(written(ds) for ds in got.values())
        assert set(got) == set(keys) and all(np.isfinite(float(d["nmse"])) for d in got.values())
        assert not list((out2 / "cells").glob("*.nc"))


def test_two_runs_of_one_spec_on_one_client_submit_tasks_of_their_own(tmp_path):
    """A dask task's key names the spec and the cells, and also the call: a second run of the
    same spec on the same client (to another folder, say) is not handed the first run's
    results, which the scheduler can still hold under the key when the second run submits."""
    distributed = pytest.importorskip("distributed")
    spec = load_spec(SPEC)
    keys = cell_keys(spec)[:2]
    with distributed.Client(
        processes=False, n_workers=1, threads_per_worker=1, dashboard_address=None
    ) as client:
        submitted: list[str] = []
        submit = client.submit

        def recording(*args, **kwargs):
            submitted.append(kwargs["key"])
            return submit(*args, **kwargs)

        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(client, "submit", recording)
            first = dict(
                run_cells(spec.to_json(), keys, client, out=prepare_dir(tmp_path / "a", spec))
            )
            n_first = len(submitted)
            second = dict(run_cells(spec.to_json(), keys, client))
    assert n_first >= 1 and len(submitted) == 2 * n_first
    assert not set(submitted[:n_first]) & set(submitted[n_first:])
    assert all(written(ds) for ds in first.values()) and not any(
        written(ds) for ds in second.values()
    )
    for k in keys:
        np.testing.assert_array_equal(first[k]["nmse"].values, second[k]["nmse"].values)


def test_the_local_cluster_starts_its_workers_without_the_profiler(monkeypatch):
    """cpfw's LocalCluster is made with dask's worker profiler off (its 10 ms stack sampling cost
    a small cell about 7 ms of worker CPU, issue 23) and the health tick and system monitor at
    1 s and 5 s (round 9); the settings are dask's again afterwards."""
    distributed = pytest.importorskip("distributed")
    import dask

    seen = {}

    names = ("distributed.worker.profile.enabled", "distributed.admin.tick.interval",
             "distributed.admin.system-monitor.interval")  # fmt: skip

    def fake(**kwargs):
        seen["config"] = [dask.config.get(k) for k in names]
        seen["kwargs"] = kwargs
        return "cluster"

    monkeypatch.setattr(distributed, "LocalCluster", fake)
    before = [dask.config.get(k) for k in names]
    assert executors.local_cluster(2) == "cluster"
    assert seen["config"] == [False, "1s", "5s"] and seen["kwargs"]["n_workers"] == 2
    assert [dask.config.get(k) for k in names] == before


def test_the_local_clusters_workers_run_with_its_settings():
    """The settings reach the worker processes themselves (a nanny passes the config it was
    started with to the worker it spawns), not only the calling process."""
    pytest.importorskip("distributed")
    import dask
    from distributed import Client

    names = list(executors.LOCAL_CLUSTER_CONFIG)
    with executors.local_cluster(1) as cluster, Client(cluster) as client:
        (got,) = client.run(lambda: [dask.config.get(k) for k in names]).values()
    assert got == [executors.LOCAL_CLUSTER_CONFIG[k] for k in names]


def test_the_simulation_stream_made_directly_is_the_spawned_child():
    """data_stream (issue 23, round 6) is data_streams' child, made without its parent: the
    same entropy, spawn key and state words for model and simulation streams."""
    from cpfw.harness.cells import data_stream, data_streams

    for seed, point, run in [(0, (), 0), (7, (1,), 2), (2**40 + 3, (0, 4), 399)]:
        for which, child in enumerate(data_streams(seed, point, run)):
            direct = data_stream(seed, point, run, which)
            assert (direct.entropy, direct.spawn_key) == (child.entropy, child.spawn_key)
            np.testing.assert_array_equal(direct.generate_state(8), child.generate_state(8))
    a, b = data_stream(0, (), 0, 0).generate_state(4), data_stream(0, (), 0, 1).generate_state(4)
    assert not np.array_equal(a, b)


def test_the_assembly_index_memo_gives_cell_index():
    """CellIndex (the assembly's memo, round 6) gives cell_index for every cell of a spec with
    a model sweep, one filter's own sweep and a filter broadcast along it, and the positions of
    searchsorted on the rounded times; and levels outside (0, 1) are refused every time."""
    from cpfw.harness.scoring import CellIndex, cell_index
    from cpfw.scores import ScoreCollector

    spec = load_spec({**SPEC, "model": {"name": "linear_gaussian", "n_obs": [3, 4]}})
    time = np.array([0.1, 0.2, 0.3, 0.4])
    index = CellIndex(spec, time)
    keys = cell_keys(spec)
    assert len({repr(cell_index(spec, k)) for k in keys}) == len(keys)  # slices: no hash
    for key in keys + keys:
        assert index(key) == cell_index(spec, key)
    for t in (time[:3], time, time[1:] + 1e-13):
        np.testing.assert_array_equal(index.positions(t), np.searchsorted(time, np.round(t, 12)))
        np.testing.assert_array_equal(index.positions(t), np.searchsorted(time, np.round(t, 12)))
    for _ in range(2):
        with pytest.raises(cpfw.ParameterError, match="levels"):
            ScoreCollector(np.zeros((3, 2)), np.random.default_rng(0), levels=(0.5, 1.2))
