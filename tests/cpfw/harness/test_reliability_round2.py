"""Issue 25, round 2: spec nesting, full disks, truncated cells, size guards (docs/cli.md#exit-statuses)."""

from __future__ import annotations

import errno
import os
import shutil
import sys
import time

import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import cpfw
from cpfw import harness
from cpfw._fileio import os_error_reason, write_atomic
from cpfw.cli import main
from cpfw.errors import StorageError, StorageWarning
from cpfw.harness import FULL_CHECK, cell_keys, size_estimate
from cpfw.harness.spec import MAX_NESTING, Spec, SpecError

_HEAD = '[model]\nname = "lorenz63"\n[filters.PF]\nplugin = "bootstrap"\n'


# -- item 4d: deep TOML arrays are a spec error ---------------------------------------------------


@settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck))
@given(depth=st.integers(MAX_NESTING + 1, 6000), table=st.booleans())
def test_deeply_nested_spec_is_a_spec_error(tmp_path_factory, depth, table):
    """Arrays (or inline tables) nested past MAX_NESTING: a SpecError, never a RecursionError."""
    inner = "{a = " * depth + "1" + "}" * depth if table else "[" * depth + "1" + "]" * depth
    path = tmp_path_factory.mktemp("deep") / "spec.toml"
    path.write_text(_HEAD + f"N = {inner}\n")
    with pytest.raises(SpecError, match="nested more than"):
        Spec.from_toml(path)


def test_deeply_nested_dict_spec_is_a_spec_error():
    nested: list = [1]
    for _ in range(5000):
        nested = [nested]
    spec = {"model": {"name": "lorenz63"}, "filters": {"PF": {"plugin": "bootstrap", "N": nested}}}
    with pytest.raises(SpecError, match="nested more than"):
        Spec.from_dict(spec)


def test_cli_deep_spec_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "deep.toml"
    path.write_text(_HEAD + "N = " + "[" * 5000 + "1" + "]" * 5000 + "\n")
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nested more than" in err[0] and "deep.toml" in err[0]
    assert not (tmp_path / "out").exists()


# -- item 4e: a full disk while a cell is created reads "no space left on device" -----------------

SPEC = {
    "seed": 3,
    "n_runs": 2,
    "model": {"name": "linear_gaussian", "n_obs": 3},
    "filters": {"kf": {"filter": "kalman"}},
}


def _refuse_create(monkeypatch, err):
    def to_netcdf(self, path=None, *args, **kwargs):  # netCDF's nc_create on a full disk
        raise OSError(err, os.strerror(err), str(path))

    monkeypatch.setattr(xr.Dataset, "to_netcdf", to_netcdf)


@settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    err=st.sampled_from([errno.EACCES, errno.EPERM]),
    free=st.sampled_from([0, 1, 4096, 2**20 - 1, 2**20, 2**30]),
)
def test_create_refused_on_a_full_disk_says_no_space(tmp_path_factory, monkeypatch, err, free):
    """EACCES/EPERM from netCDF is "no space left on device" exactly when the disk is full."""
    folder = tmp_path_factory.mktemp("cells")
    usage = shutil.disk_usage(folder)
    with monkeypatch.context() as mp:
        _refuse_create(mp, err)
        mp.setattr(shutil, "disk_usage", lambda p: usage._replace(free=free))
        with pytest.raises(StorageError) as info:
            write_atomic(folder / "cell.nc", xr.Dataset({"a": ("t", np.zeros(3))}))
    msg = str(info.value)
    full = free < 2**20
    assert msg.startswith(
        "no space left on device: " if full else os_error_reason(OSError(err, ""))[0]
    )
    assert str(folder / "cell.nc") in msg and "\n" not in msg
    assert not list(folder.iterdir())


def test_full_disk_at_cell_creation_keeps_finished_cells(tmp_path, monkeypatch):
    from cpfw.harness import record

    out = tmp_path / "out"
    # cells written as netCDF4 through xarray (the classic writer's bytes meet the OS's ENOSPC
    # directly): HDF5 reports the file it could not create as EACCES
    monkeypatch.setattr(record, "record_bytes", lambda rec: None)
    monkeypatch.setattr(record, "sealed_bytes", lambda rec: None)
    real = xr.Dataset.to_netcdf
    usage = shutil.disk_usage(tmp_path)
    calls = {"n": 0}

    def to_netcdf(self, path=None, *args, **kwargs):  # the second cell meets a full disk
        calls["n"] += 1
        if calls["n"] > 1:
            monkeypatch.setattr(shutil, "disk_usage", lambda p: usage._replace(free=0))
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real(self, path, *args, **kwargs)

    monkeypatch.setattr(xr.Dataset, "to_netcdf", to_netcdf)
    with pytest.raises(StorageError) as info:
        cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
    msg = str(info.value)
    assert msg.startswith("no space left on device: ") and str(out / "cells") in msg, msg
    assert "finished cells are kept" in msg and "\n" not in msg
    assert len(list((out / "cells").glob("*.nc"))) == 1


# -- item 4f: readers on a truncated cell, export on a results.nc replaced by a cell file --------


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("finished") / "exp"
    cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
    return out


@settings(max_examples=10, deadline=None, suppress_health_check=list(HealthCheck))
@given(keep=st.floats(0.0, 0.995))
def test_load_estimates_skips_a_truncated_cell_naming_it(finished, tmp_path_factory, keep):
    out = tmp_path_factory.mktemp("trunc") / "exp"
    shutil.copytree(finished, out)
    cells = sorted((out / "cells").glob("*.nc"))
    data = cells[0].read_bytes()
    cells[0].write_bytes(data[: int(keep * len(data))])
    with pytest.warns(StorageWarning, match=str(cells[0]).replace(".", r"\.")):
        est = cpfw.load_estimates(out)
    assert np.isnan(est["mean"].isel(run=0).values).all()
    assert np.isfinite(est["mean"].isel(run=1).values).all()


def test_export_refuses_a_cell_file_in_place_of_results(finished, tmp_path, capsys):
    out = tmp_path / "exp"
    shutil.copytree(finished, out)
    shutil.copy(sorted((out / "cells").glob("*.nc"))[0], out / "results.nc")
    with pytest.raises(StorageError, match="not a results file"):
        cpfw.load(out)
    assert main(["export", str(out), "--csv", str(tmp_path / "x.csv")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "results.nc" in err[0] and "not a results file" in err[0], err
    assert "unexpected" not in err[0] and not (tmp_path / "x.csv").exists()


# -- item 5: size guards -------------------------------------------------------------------------


@settings(max_examples=10, deadline=None, suppress_health_check=list(HealthCheck))
@given(n_runs=st.integers(10**9, 10**15))
def test_huge_n_runs_is_refused_at_once(tmp_path_factory, n_runs):
    """n_runs whose results cannot fit: a SpecError naming n_runs and the estimate, before any
    directory is made or any cell key is listed."""
    out = tmp_path_factory.mktemp("big") / "out"
    spec = {**SPEC, "n_runs": n_runs}
    cells, need = size_estimate(Spec.from_dict(spec))
    assert cells == n_runs
    t0 = time.process_time()
    with pytest.raises(SpecError, match=rf"^n_runs: n_runs = {n_runs} makes {cells:,} cells"):
        cpfw.compare(spec, out=out, executor="serial", quiet=True)
    assert time.process_time() - t0 < 5.0
    assert not out.exists()


@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    n_runs=st.integers(1, 3),
    model_sizes=st.lists(st.integers(1, 3), max_size=2),
    filter_sizes=st.lists(st.lists(st.integers(1, 3), max_size=2), min_size=1, max_size=3),
)
def test_size_estimate_counts_the_cells(n_runs, model_sizes, filter_sizes):
    """The estimate's cell count (from the sweep sizes alone) is the number of cell keys."""
    model = {"name": "linear_gaussian", "n_obs": 3}
    for i, n in enumerate(model_sizes):
        model[f"m{i}"] = list(range(n))
    filters = {}
    for j, sizes in enumerate(filter_sizes):
        filters[f"f{j}"] = {
            "filter": "bootstrap",
            **{f"p{j}_{k}": list(range(n)) for k, n in enumerate(sizes)},
        }
    spec = Spec.from_dict({"n_runs": n_runs, "model": model, "filters": filters})
    assert size_estimate(spec)[0] == len(cell_keys(spec))


@settings(max_examples=8, deadline=None, suppress_health_check=list(HealthCheck))
@given(bad=st.integers(0, 59), axis=st.integers(0, 1))
def test_large_sweeps_are_validated_value_by_value(monkeypatch, bad, axis):
    """A 60 x 60 filter sweep (more than FULL_CHECK points) is built 119 times, not 3600, and a
    bad value anywhere in either dim is still found, naming its key."""
    assert 60 * 60 > FULL_CHECK
    n_values = list(range(10, 70))
    ess = [0.1 + 0.01 * i for i in range(60)]
    if axis == 0:
        n_values[bad] = 0
    else:
        ess[bad] = 2.0
    spec = Spec.from_dict(
        {
            "model": {"name": "linear_gaussian", "n_obs": 3},
            "filters": {"pf": {"filter": "bootstrap", "N": n_values, "ess_threshold": ess}},
        }
    )
    calls = {"n": 0}
    real = harness.make_filter_for

    def counting(*args, **kwargs):
        calls["n"] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(harness, "make_filter_for", counting)
    key = "N" if axis == 0 else "ess_threshold"
    with pytest.raises(SpecError, match=rf"^filters\.pf\.{key}:"):
        harness.validate(spec)
    assert calls["n"] <= 119


def test_validating_a_large_sweep_says_so(capsys):
    spec = Spec.from_dict(
        {
            "model": {"name": "linear_gaussian", "n_obs": 3},
            "filters": {"pf": {"filter": "bootstrap", "N": list(range(10, 40))}},
        }
    )
    harness.validate(spec, sys.stderr)
    assert "checking" not in capsys.readouterr().err  # a small sweep: every point, silently
    spec = Spec.from_dict(
        {
            "model": {"name": "linear_gaussian", "n_obs": 3},
            "filters": {
                "pf": {
                    "filter": "bootstrap",
                    "N": list(range(10, 70)),
                    "ess_threshold": [0.1 + 0.01 * i for i in range(60)],
                },
            },
        }
    )
    harness.validate(spec, sys.stderr)
    assert "checking 119 of 3,600 filter sweep points of 'pf'" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("key", "value", "path"),
    [("N", 10**10, "filters.pf.N"), ("n_obs", 10**10, "model.n_obs")],
)
def test_sizes_that_cannot_fit_name_the_spec_key(tmp_path, key, value, path):
    spec = {
        "model": {"name": "linear_gaussian", "n_obs": 3},
        "filters": {"pf": {"filter": "bootstrap", "N": 10}},
    }
    (spec["filters"]["pf"] if key == "N" else spec["model"])[key] = value
    with pytest.raises(SpecError, match=rf"^{path}: .*needs about .* of memory"):
        cpfw.compare(spec, out=tmp_path / "out", executor="serial", quiet=True)
    assert not (tmp_path / "out").exists()


# -- item 5: tuning ranges -----------------------------------------------------------------------


def _tune(params):
    from cpfw.tuning.spec import TuneSpec

    spec = {
        "model": {"name": "linear_gaussian", "n_obs": 3},
        "filters": {"pf": {"filter": "bootstrap", "N": 10}},
        "tune": {"params": params, "trials": 3},
    }
    return TuneSpec.from_spec(spec)


@settings(max_examples=30, deadline=None)
@given(low=st.integers(1, 50), span=st.integers(1, 40), step=st.floats(0.1, 20.0))
def test_integer_ranges_take_integer_steps_that_divide(low, span, step):
    """N (declared int) with a step: refused unless the step is an integer dividing high - low;
    an accepted range proposes only integers."""
    high = low + span
    ok = float(step).is_integer() and span % int(step) == 0
    if ok:
        (p,) = _tune({"N": {"low": low, "high": high, "step": int(step)}}).params
        assert p.kind == "int" and (p.high - p.low) % p.step == 0
    else:
        with pytest.raises(SpecError, match=r"^tune\.params\.N\.step: "):
            _tune({"N": {"low": low, "high": high, "step": step}})


def test_float_step_for_an_integer_parameter_is_refused():
    with pytest.raises(SpecError, match="N is an integer parameter: step must be an integer"):
        _tune({"N": {"low": 10, "high": 20, "step": 2.5}})
    with pytest.raises(SpecError, match="accepted values would be 10, 13, 16, 19; set high = 19"):
        _tune({"N": {"low": 10, "high": 20, "step": 3}})


@given(value=st.integers(1, 100), as_float=st.booleans())
@settings(max_examples=15, deadline=None)
def test_categorical_numbers_equal_in_value_are_one_choice(value, as_float):
    """[2, 2.0] is one choice twice (as sweeps count them): refused; [2, 3] is fine."""
    other = float(value) if as_float else value
    with pytest.raises(SpecError, match="repeated choices"):
        _tune({"N": {"choices": [value, float(value)]}})
    (p,) = _tune({"N": {"choices": [value, other + 1]}}).params
    assert len(p.choices) == 2
