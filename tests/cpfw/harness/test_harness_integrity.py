"""Readers verify what resume verifies, and every cell's data is checksummed (issue 25, item 1).

Properties: of single-bit flips anywhere in a cell file, none is accepted with changed numbers
(by resume, load_estimates or open_cell); a cell copied from another cell or another experiment
is left out by load_estimates with a warning; a hand-edited spec.json and a results.nc of another
experiment are refused by load, and so by export.
"""

from __future__ import annotations

import json
import shutil
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import cpfw
from cpfw.errors import StorageError, StorageWarning
from cpfw.harness import CellKey, cell_keys, load_spec
from cpfw.harness.export import export
from cpfw.harness.store import cell_path, read_cell

SPEC = {
    "seed": 3,
    "n_runs": 2,
    "model": {"name": "ornstein_uhlenbeck", "n_obs": 4},
    "filters": {"pf": {"filter": "bootstrap", "N": 20}, "kf": {"filter": "enkf", "N": 20}},
    "output": {"keep": "estimates"},
}


@pytest.fixture(scope="module")
def experiments(tmp_path_factory):
    root = tmp_path_factory.mktemp("exp")
    a, b = root / "a", root / "b"
    cpfw.compare(SPEC, out=a, executor="serial", quiet=True)
    cpfw.compare({**SPEC, "seed": 4}, out=b, executor="serial", quiet=True)
    return a, b


def _copy(src, tmp_path):
    dst = tmp_path / "exp"
    shutil.copytree(src, dst)
    return dst


def test_a_fresh_experiment_reads_back_without_a_warning(experiments):
    a, _ = experiments
    with warnings.catch_warnings():
        warnings.simplefilter("error", StorageWarning)
        est = cpfw.load_estimates(a)
        assert np.isfinite(est["mean"].values).all()
        cpfw.load(a)


@settings(max_examples=40, deadline=None)
@given(frac=st.floats(0.0, 1.0, exclude_max=True), bit=st.integers(0, 7))
def test_no_bit_flip_is_accepted_with_changed_numbers(experiments, tmp_path_factory, frac, bit):
    a, _ = experiments
    spec = load_spec(SPEC)
    key = cell_keys(spec)[0]
    src = cell_path(a, spec, key)
    good, _ = read_cell(src, spec, key)
    with cpfw.harness.open_cell(a, key.label, key.run) as c:
        good_mean = c["mean"].values.copy()
    d = tmp_path_factory.mktemp("flip")
    f = d / src.name
    data = bytearray(src.read_bytes())
    data[int(frac * len(data))] ^= 1 << bit
    f.write_bytes(bytes(data))
    m, reason = read_cell(f, spec, key)
    if m is None:
        assert reason
        return
    # accepted: then every number is the original's
    for v in good.data_vars:
        np.testing.assert_array_equal(m[v].values, good[v].values)
    import xarray as xr

    with xr.open_dataset(f, engine="netcdf4") as c:
        np.testing.assert_array_equal(c["mean"].values, good_mean)


@pytest.mark.parametrize("source", ["other_cell", "other_experiment", "symlink_out"])
def test_load_estimates_leaves_out_a_foreign_cell_with_a_warning(experiments, tmp_path, source):
    a, b = experiments
    exp = _copy(a, tmp_path)
    spec = load_spec(SPEC)
    key = CellKey("pf", (), (), 0)
    target = cell_path(exp, spec, key)
    if source == "other_cell":
        shutil.copy(cell_path(exp, spec, CellKey("kf", (), (), 1)), target)
    elif source == "other_experiment":
        shutil.copy(cell_path(b, load_spec({**SPEC, "seed": 4}), key), target)
    else:
        target.unlink()
        target.symlink_to(cell_path(b, load_spec({**SPEC, "seed": 4}), key))
    with pytest.warns(StorageWarning, match=f"{target.name}.*not trusted"):
        est = cpfw.load_estimates(exp)
    assert np.isnan(est["mean"].sel(filter="pf", run=0).values).all()
    assert np.isfinite(est["mean"].sel(filter="kf", run=1).values).all()


def test_a_hand_edited_spec_json_is_refused(experiments, tmp_path):
    exp = _copy(experiments[0], tmp_path)
    doc = json.loads((exp / "spec.json").read_text())
    doc["spec"]["filters"]["pf"]["N"] = 500  # relabel N, keep the stored hash
    (exp / "spec.json").write_text(json.dumps(doc))
    with pytest.raises(StorageError, match="spec.json was changed"):
        cpfw.load_estimates(exp)
    with pytest.raises(StorageError, match="spec.json was changed"):
        cpfw.load(exp)


def test_a_results_nc_of_another_experiment_is_refused_by_load_and_export(experiments, tmp_path):
    a, b = experiments
    exp = _copy(a, tmp_path)
    shutil.copy(b / "results.nc", exp / "results.nc")
    with pytest.raises(StorageError, match="results.nc is not trusted.*spec hash"):
        cpfw.load(exp)
    with pytest.raises(StorageError, match="not trusted"):
        export(exp, csv=tmp_path / "m.csv")
    assert not (tmp_path / "m.csv").exists()


def test_a_changed_results_nc_is_refused(experiments, tmp_path):
    exp = _copy(experiments[0], tmp_path)
    import xarray as xr

    ds = cpfw.load(exp)
    ds["nmse"].values[0, 0] = 123.0
    ds.to_netcdf(tmp_path / "r.nc", engine="netcdf4")
    shutil.move(tmp_path / "r.nc", exp / "results.nc")
    with pytest.raises(StorageError, match="does not match its checksum"):
        cpfw.load(exp)
    del xr


def test_a_scalar_digest_is_that_of_the_canonical_float_bytes():
    """values_digest's scalar path (issue 23, round 5) hashes what the array path hashes: the
    float64 bytes with every NaN (any sign or payload) made numpy's NaN."""
    import hashlib

    from cpfw.harness.integrity import values_digest

    odd = np.frombuffer(np.array(np.nan).tobytes()[:7] + b"\xff", dtype=float)[0]
    for v in (1.5, -0.0, np.inf, np.nan, -np.nan, odd, np.float32(np.nan), np.float32(0.1)):
        a = np.asarray(v, dtype=np.float64)
        data = np.ascontiguousarray(np.where(np.isnan(a), np.nan, a)).tobytes()
        expected = hashlib.sha256(b"f|()|" + data).hexdigest()
        assert values_digest(np.asarray(v)) == values_digest(v) == expected
    assert values_digest(np.nan) == values_digest(odd) != values_digest(1.5)
