"""Observations read from a file: netCDF, CSV or Parquet (docs/user-guide.md#your-own-data).

    obs = cpfw.read_observations("gauge.csv")               # a "time" column, then one per sensor
    obs = cpfw.read_observations("log.parquet", time="t", columns=["v", "w"])
    obs = cpfw.read_observations("run.nc", variable="y")    # an xarray Dataset with a time coord
    out = pf.batch_filter(cpfw.observations_for(model, obs))

The result is an ``xarray.Dataset`` with ``y`` (time, obs): the observation times from the file
(strictly increasing, irregular allowed), one ``obs`` entry per observation column (its name is
the ``obs`` coordinate), NaN for a missing value, which every filter treats as an unobserved
component (docs/architecture.md#shapes-and-seeding). Attributes: ``source`` (the file),
``sha256`` (of its bytes) and ``time_column``.

Every problem is a :class:`cpfw.ParameterError` whose message names the file, and the column and
row where there is one: a missing time column, non-numeric cells, non-monotone or repeated times,
non-finite times, no observation columns; :func:`check_for_model` adds the columns that do not
match the model's d_y and the times outside the model's window (t_0, t_M].
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from ._optional import require
from .errors import ParameterError

__all__ = ["FORMATS", "read_observations", "check_for_model", "observations_for", "file_sha256"]

#: File formats by name, and the suffixes that select them.
FORMATS = {"csv": (".csv", ".txt"), "parquet": (".parquet", ".pq"), "netcdf": (".nc", ".nc4")}


def file_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _format_of(path: Path, fmt: str | None, parameter: str) -> str:
    if fmt is not None:
        if fmt not in FORMATS:
            raise ParameterError("format", f"must be one of {', '.join(FORMATS)}, got {fmt!r}")
        return fmt
    for name, suffixes in FORMATS.items():
        if path.suffix.lower() in suffixes:
            return name
    raise ParameterError(
        parameter,
        f"{path}: cannot tell the format from the suffix {path.suffix!r}; give format = "
        f"{' | '.join(repr(f) for f in FORMATS)}",
    )


def _numeric(frame, path: Path, what: str, line_offset: int) -> np.ndarray:
    """The columns of ``frame`` as float64; a cell that is not a number names column and row."""
    import pandas as pd

    out = np.empty(frame.shape, dtype=float)
    for j, col in enumerate(frame.columns):
        raw = frame[col]
        if pd.api.types.is_bool_dtype(raw):
            raise ParameterError(what, f"{path}: column {col!r} holds booleans, not numbers")
        vals = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
        given = np.array(raw.notna(), dtype=bool)
        if raw.dtype == object or pd.api.types.is_string_dtype(raw):
            text = raw.astype(str).str.strip().str.lower()
            given &= ~np.array(text.isin(["", "nan", "na", "n/a", "null", "none"]), dtype=bool)
        bad = np.flatnonzero(given & np.isnan(vals))
        if bad.size:
            i = int(bad[0])
            where = f"row {i + 1}" + (f" (line {i + line_offset})" if line_offset else "")
            raise ParameterError(
                what,
                f"{path}: column {col!r}, {where}: {raw.iloc[i]!r} is not a number (a missing "
                "value is an empty cell or NaN)",
            )
        out[:, j] = vals
    return out


def _read_table(path: Path, fmt: str, parameter: str):
    import pandas as pd

    if fmt == "csv":
        try:
            return pd.read_csv(path, dtype=str, keep_default_na=False, skipinitialspace=True), 2
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
            raise ParameterError(parameter, f"{path}: not a readable CSV table ({exc})") from None
    require("pyarrow", "parquet", "reading Parquet observations")
    try:
        return pd.read_parquet(path), 0
    except Exception as exc:  # noqa: BLE001  (pyarrow raises its own kinds)
        raise ParameterError(parameter, f"{path}: not a readable Parquet file ({exc})") from None


def read_observations(
    path: str | Path,
    *,
    time: str = "time",
    columns: Sequence[str] | None = None,
    variable: str | None = None,
    format: str | None = None,
) -> xr.Dataset:
    """Read observations y_1..y_M and their times from a file.

    Parameters
    ----------
    path : str or Path
        A CSV or Parquet table (a time column plus observation columns) or a netCDF file (an
        xarray Dataset with a ``time`` coordinate).
    time : str
        The time column (CSV, Parquet) or coordinate (netCDF); default ``"time"``.
    columns : list of str, optional
        The observation columns, in the model's order of y (default: every other column; for
        netCDF every data variable along ``time`` only, or the one ``variable``).
    variable : str, optional
        netCDF only: a (time, obs) variable holding the observations.
    format : {"csv", "parquet", "netcdf"}, optional
        Default: from the suffix (.csv/.txt, .parquet/.pq, .nc/.nc4).

    Returns
    -------
    xarray.Dataset
        ``y`` (time, obs) float64 with NaN for missing values; coordinate ``obs`` the column names.
    """
    p = Path(path)
    if not p.is_file():
        raise ParameterError("path", f"{p}: no such file")
    fmt = _format_of(p, format, "path")
    if fmt == "netcdf":
        times, y, names = _read_netcdf(p, time, columns, variable)
    else:
        if variable is not None:
            raise ParameterError("variable", "is for netCDF files; give columns= for a table")
        frame, offset = _read_table(p, fmt, "path")
        if time not in frame.columns:
            raise ParameterError(
                "time",
                f"{p}: no time column {time!r}; columns: {', '.join(map(str, frame.columns))}",
            )
        names = [str(c) for c in frame.columns if c != time] if columns is None else list(columns)
        missing = [c for c in names if c not in frame.columns]
        if missing:
            raise ParameterError(
                "columns",
                f"{p}: no column {missing[0]!r}; columns: {', '.join(map(str, frame.columns))}",
            )
        times = _numeric(frame[[time]], p, "time", offset)[:, 0]
        y = _numeric(frame[names], p, "columns", offset) if names else np.zeros((len(frame), 0))
        _check_times(times, p, time, offset)
    if not names:
        raise ParameterError("columns", f"{p}: no observation columns besides {time!r}")
    ds = xr.Dataset(
        {"y": (("time", "obs"), y, {"long_name": "observation y_n (NaN: missing)"})},
        coords={"time": times, "obs": np.asarray(names, dtype=object)},
        attrs={"source": str(p.resolve()), "sha256": file_sha256(p), "time_column": time},
    )
    ds["time"].attrs.update(long_name="observation time t_n", units="model time units")
    return ds


def _check_times(times: np.ndarray, path: Path, col: str, offset: int) -> None:
    def where(i: int) -> str:
        return f"row {i + 1}" + (f" (line {i + offset})" if offset else "")

    bad = np.flatnonzero(~np.isfinite(times))
    if bad.size:
        i = int(bad[0])
        raise ParameterError("time", f"{path}: column {col!r}, {where(i)}: the time is missing")
    if times.size == 0:
        raise ParameterError("time", f"{path}: no rows")
    step = np.flatnonzero(np.diff(times) <= 0)
    if step.size:
        i = int(step[0]) + 1
        raise ParameterError(
            "time",
            f"{path}: column {col!r}, {where(i)}: time {times[i]:g} is not after the previous "
            f"time {times[i - 1]:g}; times must increase strictly",
        )


def _read_netcdf(path: Path, time: str, columns, variable):
    try:
        ds = xr.open_dataset(path, engine="netcdf4")
    except Exception as exc:  # noqa: BLE001  (netCDF4/HDF5 raise many kinds)
        raise ParameterError("path", f"{path}: not a readable netCDF file ({exc})") from None
    with ds:
        if time not in ds.coords and time not in ds.variables:
            raise ParameterError(
                "time", f"{path}: no {time!r} coordinate; it has {list(ds.coords)}"
            )
        tvals = ds[time].values
        if np.issubdtype(tvals.dtype, np.datetime64):
            raise ParameterError(
                "time",
                f"{path}: {time!r} holds dates; store the times as numbers in the model's time "
                "units (e.g. days since the first observation)",
            )
        times = np.asarray(tvals, dtype=float)
        if variable is not None:
            if variable not in ds.data_vars:
                raise ParameterError(
                    "variable", f"{path}: no variable {variable!r}; it has {list(ds.data_vars)}"
                )
            da = ds[variable]
            if da.ndim == 1:
                da = da.expand_dims("obs", axis=1)
            if da.ndim != 2 or da.dims[0] != time:
                raise ParameterError(
                    "variable", f"{path}: {variable!r} has dims {da.dims}; expected ({time!r}, obs)"
                )
            other = da.dims[1]
            names = (
                [str(v) for v in da[other].values]
                if other in da.coords
                else [f"{variable}{j}" for j in range(da.shape[1])]
            )
            y = np.asarray(da.values, dtype=float)
        else:
            names = (
                [v for v in ds.data_vars if ds[v].dims == (time,)]
                if columns is None
                else list(columns)
            )
            for v in names:
                if v not in ds.data_vars or ds[v].dims != (time,):
                    raise ParameterError(
                        "columns", f"{path}: no variable {v!r} along {time!r} alone"
                    )
            y = (
                np.stack([np.asarray(ds[v].values, dtype=float) for v in names], axis=1)
                if names
                else np.zeros((times.size, 0))
            )
    _check_times(times, path, time, 0)
    return times, y, names


def check_for_model(obs: xr.Dataset, model: Any, *, parameter: str = "data") -> None:
    """Refuse observations that do not fit ``model``: the number of columns must be its d_y and
    every time must lie in its window (t_0, t_M]; the message names the file and the row."""
    src = obs.attrs.get("source", "the observations")
    names = [str(v) for v in obs["obs"].values]
    if len(names) != model.d_y:
        raise ParameterError(
            parameter,
            f"{src}: {len(names)} observation columns ({', '.join(names)}) but the model has "
            f"d_y = {model.d_y}; select them with columns = [...]",
        )
    t = obs["time"].values
    t0, t_end = float(model.times[0]), float(model.times[-1])
    out = np.flatnonzero((t <= t0) | (t > t_end + 1e-9 * max(1.0, abs(t_end))))
    if out.size:
        i = int(out[0])
        raise ParameterError(
            parameter,
            f"{src}: row {i + 1}: time {t[i]:g} is outside the model's window (t_0, t_M] = "
            f"({t0:g}, {t_end:g}]; set the model's times (or t_0 and dt_obs, n_obs) to cover the "
            "data",
        )


def observations_for(model: Any, obs: xr.Dataset) -> xr.DataArray:
    """``y`` on the model's times t_0..t_M with the t_0 row NaN (what ``batch_filter`` takes).

    The model's observation times must be t_0 followed by the file's times (build it with
    ``times=[t_0, *obs.time]``); :func:`check_for_model` is applied first.
    """
    check_for_model(obs, model)
    t = obs["time"].values
    if model.times.size != t.size + 1 or not np.allclose(model.times[1:], t, rtol=1e-12, atol=0):
        raise ParameterError(
            "model",
            "its observation times are not t_0 followed by the file's times; build it with "
            "times=[t_0, *obs.time.values]",
        )
    y = np.vstack([np.full((1, model.d_y), np.nan), obs["y"].values])
    return xr.DataArray(
        y, dims=("time", "obs"), coords={"time": model.times, "obs": obs["obs"].values}, name="y"
    )
