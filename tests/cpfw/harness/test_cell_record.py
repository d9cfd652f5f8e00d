"""Cells as plain arrays until assembly (issue 23): the record, its classic netCDF file, the
Dataset-free filter run and the warm-up before workers start; the numbers stay the same."""

from __future__ import annotations

import netCDF4
import numpy as np
import xarray as xr

import cpfw
from cpfw.harness import cell_keys, load_spec, warmup
from cpfw.harness.cells import _FilterOutput, run_cell, run_cell_stored
from cpfw.harness.integrity import verify
from cpfw.harness.record import CellRecord, record_bytes, seal_record, write_record
from cpfw.harness.store import cell_path, open_cell, prepare_dir, read_cell
from cpfw.simulate import simulate_arrays


def _record(big: int = 3) -> CellRecord:
    return CellRecord(
        {
            "nmse": 0.25,
            "runtime": np.nan,
            "failed": np.int8(0),
            "n_collapsed": big,
            "error": "",
            "note": "two lines\nand ünïcode",
            "rmse": ("time", np.array([1.0, np.nan, 3.0])),
            "rank_hist": ("pit_bin", np.arange(4)),
            "mean": (("time", "state"), np.arange(6.0).reshape(3, 2)),
        },
        {"time": np.array([0.1, 0.2, 0.3]), "pit_bin": np.arange(4) / 4, "state": np.arange(2)},
        {"cell": "PF__run0002", "label": "PF", "run": 2, "model_point": "[]", "spec_hash": "ab"},
    )


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    if a.dtype.kind in "iu" or b.dtype.kind in "iu":
        return a.shape == b.shape and np.array_equal(a.astype(np.int64), b.astype(np.int64))
    if a.dtype.kind == "f":
        return a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
    return a.shape == b.shape and [str(v) for v in a.ravel()] == [str(v) for v in b.ravel()]


def test_a_record_file_reads_back_as_its_dataset_and_its_checksums_hold(tmp_path):
    rec = seal_record(_record())
    assert record_bytes(rec) is not None  # the classic format holds it
    write_record(tmp_path / "c.nc", rec)
    with netCDF4.Dataset(tmp_path / "c.nc") as nc:
        assert nc.data_model == "NETCDF3_64BIT_OFFSET"
    want = rec.to_dataset()
    with xr.open_dataset(tmp_path / "c.nc", engine="netcdf4") as back:
        back.load()
        assert verify(back) == ""
        assert set(back.variables) == set(want.variables)
        for name in want.variables:
            assert back[name].dims == want[name].dims, name
            assert _same(want[name].values, back[name].values), name
        assert {k: str(v) for k, v in back.attrs.items()} == {
            k: str(v) for k, v in want.attrs.items()
        }
    # a changed value under the same checksums is refused, as for a netCDF4 cell
    bad = CellRecord(rec.data_vars, rec.coords, rec.attrs)
    bad.data_vars["nmse"].values = np.asarray(0.5)
    write_record(tmp_path / "d.nc", bad)
    with xr.open_dataset(tmp_path / "d.nc", engine="netcdf4") as back:
        assert "nmse" in verify(back)


def test_a_record_the_classic_format_cannot_hold_goes_to_netcdf4(tmp_path):
    rec = seal_record(_record(big=2**40))  # no 64-bit integers in the classic format
    assert record_bytes(rec) is None
    write_record(tmp_path / "c.nc", rec)
    with netCDF4.Dataset(tmp_path / "c.nc") as nc:
        assert nc.data_model == "NETCDF4"
    with xr.open_dataset(tmp_path / "c.nc", engine="netcdf4") as back:
        assert int(back["n_collapsed"]) == 2**40 and verify(back) == ""


SPEC = {
    "seed": 4,
    "n_runs": 1,
    "model": {"name": "lorenz96", "d_x": 6, "n_obs": 4, "dt_obs": 0.05},
    "filters": {
        "PF": {"filter": "bootstrap", "N": 16},
        "EnKF": {"filter": "enkf", "N": 12},
    },
    "output": {"keep": "particles", "particle_times": [1, 3]},
}


def test_a_stored_cell_holds_the_numbers_of_run_cell(tmp_path):
    spec = load_spec(SPEC)
    out = prepare_dir(tmp_path / "o", spec)
    for key in cell_keys(spec):
        whole = run_cell(spec.to_json(), key)  # the Dataset of the same record
        run_cell_stored(spec.to_json(), key, 1, str(out))
        path = cell_path(out, spec, key)
        assert read_cell(path, spec, key)[1] == ""
        with open_cell(out, key.label, run=0) as back:
            for name in whole.variables:
                if name not in ("runtime", "compile_time"):
                    assert _same(whole[name].values, back[name].values), (key.label, name)


def test_the_dataset_free_run_gives_batch_filter_numbers():
    model = cpfw.make_model("lorenz96", d_x=6, n_obs=4, dt_obs=0.05, rng=0)
    y = cpfw.simulate(model, rng=1)["y"].values[1:]
    for name in ("bootstrap", "enkf"):
        got = _FilterOutput.run(cpfw.make_filter(name, model, N=16, rng=2), y, {})
        ds = cpfw.make_filter(name, model, N=16, rng=2).batch_filter(y, keep_particles=[2])
        assert got.get("mean") is not None and got.get("particles") is None
        for v in ("mean", "var", "ess", "failed"):
            if v in ds:
                np.testing.assert_array_equal(got.get(v), ds[v].values)
        assert got.attrs["log_likelihood_total"] == ds.attrs["log_likelihood_total"]
        kept = _FilterOutput.run(
            cpfw.make_filter(name, model, N=16, rng=2), y, {"keep_particles": [2]}
        )
        np.testing.assert_array_equal(kept.get("particles"), ds["particles"].values)
        np.testing.assert_array_equal(kept.get("kept_time"), ds["kept_time"].values)


def test_simulate_arrays_until_gives_the_first_rows_of_simulate():
    model = cpfw.make_model("lorenz96", d_x=6, n_obs=5, dt_obs=0.05, rng=0)
    ds = cpfw.simulate(model, rng=7)
    truth, y = simulate_arrays(model, np.random.default_rng(7))
    np.testing.assert_array_equal(truth, ds["truth"].values)
    np.testing.assert_array_equal(y, ds["y"].values)
    _, y2 = simulate_arrays(model, np.random.default_rng(7), until=2)
    np.testing.assert_array_equal(y2[:3], ds["y"].values[:3])
    assert np.isnan(y2[3:]).all()


def test_the_warm_up_before_workers_runs_each_filter_here_once(monkeypatch):
    spec = load_spec(SPEC)
    monkeypatch.setattr(warmup, "_WARM", set())
    keys = cell_keys(spec)
    warmup.warm_before_workers(spec, keys)
    assert {t[1] for t in warmup._WARM if t[0] == spec.hash} == {"PF", "EnKF"}
    # the cells of this process then skip their warm-up; their numbers do not move
    warm = run_cell(spec.to_json(), keys[0])
    monkeypatch.setattr(warmup, "_WARM", set())
    cold = run_cell(spec.to_json(), keys[0])
    assert float(warm["compile_time"]) == 0.0
    for v in ("nmse", "rmse", "crps", "mean", "particles"):
        np.testing.assert_array_equal(warm[v].values, cold[v].values)


def _scipy_file(sizes, planned, attrs) -> bytes:
    """What scipy's netCDF writer makes of the same plan (the writer cpfw used before)."""
    import io

    from scipy.io import netcdf_file

    class Keep(io.BytesIO):
        data = b""

        def close(self):
            if not self.closed:
                self.data = self.getvalue()
            super().close()

    buf = Keep()
    f = netcdf_file(buf, "w", version=2)
    for d, n in sizes.items():
        f.createDimension(d, n)
    for name, dims, values, vattrs in planned:
        var = f.createVariable(name, values.dtype.char if values.dtype.kind != "S" else "c", dims)
        var[()] = values
        for k, a in vattrs.items():
            setattr(var, k, a)
    for k, a in attrs.items():
        setattr(f, k, a)
    f.close()
    return buf.data


def test_the_classic_encoder_writes_scipys_bytes(monkeypatch, tmp_path):
    """record_bytes' own encoder gives byte for byte scipy.io.netcdf_file's file, for a sealed
    record with every kind of variable (strings of two lengths, int8 and int32 that need fill
    padding, 0-d to 2-d floats) and for real cells (a success, and a failure whose traceback is
    a long string); and the file reads back."""
    from cpfw.harness import record

    plans = []
    real = record.classic_bytes

    def both(sizes, planned, attrs):
        ours = real(sizes, planned, attrs)
        plans.append((ours, _scipy_file(dict(sizes), planned, attrs)))
        return ours

    monkeypatch.setattr(record, "classic_bytes", both)
    rec = _record()
    rec["flag"] = ("state", np.array([1, 0], dtype=np.int8))
    rec["labels"] = ("state", np.array(["a", "bcdef"], dtype=object))
    assert record_bytes(seal_record(rec)) is not None
    small = {
        "seed": 2,
        "n_runs": 1,
        "model": {"name": "linear_gaussian", "n_obs": 4},
        "filters": {"PF": {"filter": "bootstrap", "N": 16}},
    }
    spec = load_spec({**small, "output": {"keep": "estimates"}})
    keys = cell_keys(spec)
    assert record_bytes(seal_record(run_cell_stored(spec.to_json(), keys[0]))) is not None
    broken = load_spec({**small, "filters": {"PF": {"filter": "bootstrap", "N": 0}}})
    failed = run_cell_stored(broken.to_json(), cell_keys(broken)[0])
    assert int(failed["failed"]) == 1 and len(str(failed["error"].values)) > 100
    assert record_bytes(seal_record(failed)) is not None
    assert len(plans) == 3
    for ours, theirs in plans:
        assert ours == theirs
    (tmp_path / "c.nc").write_bytes(plans[1][0])
    with xr.open_dataset(tmp_path / "c.nc", engine="netcdf4") as back:
        assert verify(back) == "" and back["mean"].dims == ("time", "state")


def test_one_pass_sealing_writes_the_bytes_of_seal_then_encode():
    """sealed_bytes (the cell file's one pass, issue 23 round 6) gives the bytes of
    record_bytes(seal_record(rec)), or None exactly when they are None: for every kind of
    variable, NaNs with a payload and -0.0, the same layout with other values (its header
    pieces reused), strings of other lengths, real cells (estimates, particles, a failure) and
    the records it leaves to the two steps (attributes of a variable, an old seal)."""
    from cpfw.harness.record import sealed_bytes

    payload_nan = np.frombuffer(np.uint64(0x7FF8_0000_0000_0ABC).tobytes(), dtype=np.float64)[0]
    rec = _record()
    rec["flag"] = ("state", np.array([1, 0], dtype=np.int8))
    rec["labels"] = ("state", np.array(["a", "bcdef"], dtype=object))
    rec["odd"] = (("state", "time"), np.array([[payload_nan, -0.0, 1e300], [np.nan, 0.0, -1.0]]))
    other = _record()
    other["flag"] = ("state", np.array([0, 1], dtype=np.int8))
    other["labels"] = ("state", np.array(["xy", "z"], dtype=object))
    other["odd"] = (("state", "time"), np.arange(6.0).reshape(2, 3))
    other.attrs["cell"] = "PF__run0003__with_a_longer_name"
    other["u16"] = ("state", np.array([1, 65535], dtype=np.uint16))
    other["neg"] = np.int64(-(2**31))
    other["i16"] = (("state", "time"), np.arange(-3, 3, dtype=np.int16).reshape(2, 3))
    small = {
        "seed": 2,
        "n_runs": 2,
        "model": {"name": "linear_gaussian", "n_obs": 4},
        "filters": {"PF": {"filter": "bootstrap", "N": 16}},
    }
    spec = load_spec(small)
    cells_ = [run_cell_stored(spec.to_json(), k) for k in cell_keys(spec)]
    lorenz = load_spec(SPEC)
    cells_ += [run_cell_stored(lorenz.to_json(), k) for k in cell_keys(lorenz)]
    broken = load_spec({**small, "filters": {"PF": {"filter": "bootstrap", "N": 0}}})
    cells_.append(run_cell_stored(broken.to_json(), cell_keys(broken)[0]))
    with_attrs = _record()
    with_attrs.data_vars["rmse"].attrs["units"] = "m"
    resealed = seal_record(_record())
    narrow = _record()
    narrow["f32"] = ("time", np.arange(3, dtype=np.float32))
    too_small = _record()
    too_small["neg"] = np.int64(-(2**31) - 1)  # below int32: netCDF4 (None) as the two steps
    flags = _record()
    flags["ok"] = ("state", np.array([True, False]))  # bool: no classic type either
    cases = [rec, other, rec, *cells_, with_attrs, resealed, _record(big=2**40), narrow]
    cases += [too_small, flags]
    assert "particles" in cells_[2] and int(cells_[-1]["failed"]) == 1
    for case in cases:
        want = record_bytes(seal_record(case))
        assert sealed_bytes(case) == want
    assert record_bytes(seal_record(_record(big=2**40))) is None
    assert record_bytes(seal_record(narrow)) is None
    assert record_bytes(seal_record(too_small)) is None and record_bytes(seal_record(flags)) is None
    assert record_bytes(seal_record(other)) is not None
    assert sealed_bytes(rec) != sealed_bytes(other)


def test_sealed_bytes_plans_give_the_two_steps_bytes():
    """sealed_bytes' per-signature plans (issue 23, round 7): the integers of every width in
    one array, the file digest's text filled into a template, a cell's one text inline; the
    bytes of record_bytes(seal_record(rec)) (None exactly when they are None) for names that
    JSON quotes or that hold "%", integers at the int32 edges and past them in a wide dtype,
    empty arrays, texts with quotes, backslashes, non-ASCII or nothing, the same signature with
    texts of other lengths, and dtypes left to the two steps (big-endian, uint64)."""
    from cpfw.harness.record import sealed_bytes

    def case(**extra) -> CellRecord:
        rec = _record()
        rec.attrs["filter_point"] = '["a%s", 1]'
        for name, value in extra.items():
            rec[name.replace("_pct_", "%").replace("_q_", '"')] = value
        return rec

    i32 = np.iinfo(np.int32)
    cases = [
        case(u32=("state", np.array([0, i32.max], dtype=np.uint32)), i16=np.int16(-7)),
        case(u32=("state", np.array([0, i32.max + 1], dtype=np.uint32))),  # past int32: None
        case(wide=("state", np.array([i32.min, i32.max], dtype=np.int64))),
        case(wide=("state", np.array([i32.min - 1, 0], dtype=np.int64))),  # None
        case(u8=("state", np.array([0, 255], dtype=np.uint8)), a_pct_b=1.5, q_q_=np.int8(3)),
        case(empty=("nothing", np.zeros(0)), ints0=("none", np.zeros(0, dtype=np.int64))),
        case(text='a "quoted" \\ back\nslash é'),
        case(text=""),
        case(text="x" * 37),
        case(texts=("state", np.array(["ab", "ü"]))),
        case(be=("state", np.array([1.0, 2.0], dtype=">f8"))),
        case(big=("state", np.array([1, 2], dtype=np.uint64))),
    ]
    got = [sealed_bytes(c) for c in cases]
    for c, mine in zip(cases, got, strict=True):
        assert mine == record_bytes(seal_record(c))
    assert got[1] is None and got[3] is None and got[0] is not None and got[6] is not None
    assert len({got[6], got[7], got[8]}) == 3  # one plan, three layouts of the text


def test_from_arrays_makes_the_record_the_constructor_makes():
    """CellRecord.from_arrays (a cell's fast constructor, round 6) gives CellRecord's record:
    the same dims, values (the same array objects), attributes and coordinates, for tuples of
    dims, scalars, (dims, values, attrs), a CellVar and tuple coordinates; and refuses dims
    that do not match the shape, as the constructor does."""
    import pytest

    from cpfw.harness.record import CellVar

    mean = np.arange(6.0).reshape(3, 2)
    data = {
        "nmse": 0.5,
        "failed": np.int8(1),
        "error": "",
        "rmse": (("time",), np.array([1.0, 2.0, 3.0])),
        "mean": (("time", "state"), mean),
        "crps": ((), np.asarray(0.1)),
        "rmse2": ("time", [1.0, 2.0, 3.0]),
        "noted": (("time",), np.zeros(3), {"units": "m"}),
        "copied": CellVar(("state",), np.ones(2), {"a": 1}),
    }
    coords = {"time": np.array([0.1, 0.2, 0.3]), "state": ("state", np.arange(2))}
    fast, slow = CellRecord.from_arrays(data, coords), CellRecord(data, coords)
    for mine, theirs in ((fast.data_vars, slow.data_vars), (fast.coords, slow.coords)):
        assert list(mine) == list(theirs)
        for name in mine:
            a, b = mine[name], theirs[name]
            assert a.dims == b.dims and a.attrs == b.attrs and a.values.dtype == b.values.dtype
            np.testing.assert_array_equal(a.values, b.values)
    assert fast["mean"].values is mean and fast.attrs == slow.attrs == {}
    for bad in ({"x": (("time",), np.zeros((2, 2)))}, {"x": (("a", "b"), np.zeros(2))}):
        with pytest.raises(ValueError, match="do not match the shape"):
            CellRecord.from_arrays(bad, {})
        with pytest.raises(ValueError, match="do not match the shape"):
            CellRecord(bad, {})
    with pytest.raises(ValueError, match="do not match the shape"):
        CellRecord.from_arrays({}, {"time": np.zeros((2, 2))})


def test_a_record_batch_unpickles_to_the_same_pairs_bit_for_bit():
    """A worker's task goes back pickled by columns (RecordBatch): records of one layout stacked,
    any other (a variable attribute, an object array) as it is; the same pairs come back in
    their order, with the same dims, types, values (NaN payloads, -0.0) and attributes."""
    import pickle

    from cpfw.harness.record import RecordBatch

    def rec(i: int, **extra) -> CellRecord:
        r = _record(big=i)
        r["nmse"] = np.float64(-0.0) if i == 1 else np.float64(i) / 7
        r["rmse"] = ("time", np.array([i, np.nan, -0.0]))
        for name, value in extra.items():
            r[name] = value
        r.attrs["run"] = i
        return r

    payload = np.array([np.nan]).view(np.uint64) ^ np.uint64(5)  # a NaN with a payload
    items = [
        ("a", rec(0)),
        ("b", rec(1, error="ValueError: bad\nline two")),  # a longer text: another layout
        ("c", rec(2)),
        ("d", rec(3, extra=("time", np.array([1.0, 2.0, 3.0]), {"units": "s"}))),  # var attrs
        ("e", rec(4, objects=("time", np.array([1, "x", None], dtype=object)))),
        ("f", rec(5, runtime=payload.view(np.float64).reshape(()))),
    ]
    back = pickle.loads(pickle.dumps(RecordBatch(items), protocol=pickle.HIGHEST_PROTOCOL))
    assert type(back) is list and [k for k, _ in back] == [k for k, _ in items]
    for (_, a), (_, b) in zip(items, back, strict=True):
        assert a.attrs == b.attrs and list(a.data_vars) == list(b.data_vars)
        assert list(a.coords) == list(b.coords)
        for name, v in a.variables().items():
            w = b.variables()[name]
            assert (w.dims, w.values.dtype, w.values.shape, w.attrs) == (
                v.dims, v.values.dtype, v.values.shape, v.attrs
            ), name  # fmt: skip
            if v.values.dtype.hasobject:
                assert v.values.tolist() == w.values.tolist()
            else:
                assert v.values.tobytes() == w.values.tobytes(), name
    back[0][1]["rmse"].values[0] = 99.0  # a cell's arrays are its own
    assert back[2][1]["rmse"].values[0] == 2.0
