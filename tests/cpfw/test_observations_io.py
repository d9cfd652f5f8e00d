"""cpfw.read_observations: netCDF, CSV and Parquet in; bad files refused with a line naming the
file, the column and the row (issue 21, item 1)."""

import numpy as np
import pytest
import xarray as xr

import cpfw
from cpfw.observations_io import check_for_model, observations_for


def write(tmp_path, text, name="obs.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_csv_irregular_times_and_missing_values(tmp_path):
    p = write(tmp_path, "t,a,b\n0.5,1.0,\n0.7,NaN,2.5\n1.3, 3.0 ,4.0\n")
    obs = cpfw.read_observations(p, time="t")
    assert obs["y"].dims == ("time", "obs")
    np.testing.assert_array_equal(obs["time"].values, [0.5, 0.7, 1.3])
    assert list(obs["obs"].values) == ["a", "b"]
    y = obs["y"].values
    assert np.isnan(y[0, 1]) and np.isnan(y[1, 0])
    np.testing.assert_array_equal(y[2], [3.0, 4.0])
    assert len(obs.attrs["sha256"]) == 64
    # columns= selects and orders
    obs2 = cpfw.read_observations(p, time="t", columns=["b"])
    assert list(obs2["obs"].values) == ["b"] and obs2["y"].shape == (3, 1)


@pytest.mark.parametrize(
    ("text", "kwargs", "parameter", "match"),
    [
        (
            "time,a\n0.1,1\n0.3,2\n0.2,3\n",
            {},
            "time",
            r"column 'time', row 3 \(line 4\): time 0.2 "
            r"is not after the previous time 0.3",
        ),
        ("time,a\n0.1,1\n0.1,2\n", {}, "time", "row 2 .*times must increase strictly"),
        (
            "time,a,b\n0.1,1,2\n0.2,x7,3\n",
            {},
            "columns",
            r"column 'a', row 2 \(line 3\): 'x7' is "
            "not a number",
        ),
        ("time,a\n0.1,1\n,2\n", {}, "time", r"row 2 \(line 3\): the time is missing"),
        ("when,a\n0.1,1\n", {}, "time", "no time column 'time'; columns: when, a"),
        ("time,a\n0.1,1\n", {"columns": ["z"]}, "columns", "no column 'z'"),
        ("time\n0.1\n", {}, "columns", "no observation columns"),
    ],
)
def test_bad_csv_files_name_file_column_and_row(tmp_path, text, kwargs, parameter, match):
    p = write(tmp_path, text)
    with pytest.raises(cpfw.ParameterError, match=match) as err:
        cpfw.read_observations(p, **kwargs)
    assert err.value.parameter == parameter
    assert str(p) in str(err.value) and len(str(err.value).splitlines()) == 1


def test_unknown_suffix_and_missing_file(tmp_path):
    with pytest.raises(cpfw.ParameterError, match="no such file"):
        cpfw.read_observations(tmp_path / "none.csv")
    p = write(tmp_path, "time,a\n1,2\n", name="obs.dat")
    with pytest.raises(cpfw.ParameterError, match="cannot tell the format"):
        cpfw.read_observations(p)
    assert cpfw.read_observations(p, format="csv")["y"].shape == (1, 1)


def test_netcdf_variables_along_time_and_a_2d_variable(tmp_path):
    t = np.array([0.1, 0.25, 0.4])
    ds = xr.Dataset(
        {"u": ("time", [1.0, np.nan, 3.0]), "v": ("time", [4.0, 5.0, 6.0])}, coords={"time": t}
    )
    ds.to_netcdf(tmp_path / "a.nc", engine="netcdf4")
    obs = cpfw.read_observations(tmp_path / "a.nc")
    assert list(obs["obs"].values) == ["u", "v"] and np.isnan(obs["y"].values[1, 0])
    two = xr.Dataset({"y": (("time", "sensor"), np.arange(6.0).reshape(3, 2))}, coords={"time": t})
    two.to_netcdf(tmp_path / "b.nc", engine="netcdf4")
    np.testing.assert_array_equal(
        cpfw.read_observations(tmp_path / "b.nc", variable="y")["y"].values,
        np.arange(6.0).reshape(3, 2),
    )
    bad = xr.Dataset({"u": ("time", [1.0, 2.0])}, coords={"time": [0.2, 0.1]})
    bad.to_netcdf(tmp_path / "c.nc", engine="netcdf4")
    with pytest.raises(cpfw.ParameterError, match="row 2: time 0.1 is not after"):
        cpfw.read_observations(tmp_path / "c.nc")


def test_parquet_round_trip(tmp_path):
    import pandas as pd

    frame = pd.DataFrame({"time": [0.1, 0.2], "a": [1.0, np.nan], "b": [2.0, 3.0]})
    frame.to_parquet(tmp_path / "o.parquet")
    obs = cpfw.read_observations(tmp_path / "o.parquet")
    np.testing.assert_array_equal(obs["y"].values, frame[["a", "b"]].to_numpy())


def test_model_checks_d_y_and_window(tmp_path):
    model = cpfw.make_model("ornstein_uhlenbeck", d_x=2, times=[0.0, 1.0], rng=0)
    p = write(tmp_path, "time,a,b\n0.5,1,2\n1.2,3,4\n")
    obs = cpfw.read_observations(p)
    with pytest.raises(
        cpfw.ParameterError,
        match=r"row 2: time 1.2 is outside the model's "
        r"window \(t_0, t_M\] = \(0, 1\]",
    ):
        check_for_model(obs, model)
    one = cpfw.read_observations(p, columns=["a"])
    with pytest.raises(cpfw.ParameterError, match="1 observation columns .* d_y = 2"):
        check_for_model(one, model)
    ok = cpfw.make_model("ornstein_uhlenbeck", d_x=2, times=[0.0, 0.5, 1.2], rng=0)
    y = observations_for(ok, obs)
    assert y.shape == (3, 2) and np.isnan(y.values[0]).all()
    out = cpfw.make_filter("bootstrap", ok, N=50, rng=1).batch_filter(y)
    assert np.isfinite(out["mean"].values).all()
