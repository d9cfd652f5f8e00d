"""Cells on observations read from a file: a spec's ``[data]`` table (docs/user-guide.md#your-own-data).

    [data]
    file = "nile.csv"        # relative to the spec's directory (base_dir); netCDF, CSV, Parquet
    time = "year"            # the time column (default "time")
    columns = ["volume"]     # the observation columns in the order of y (default: all others)

Every filter of the spec runs on the same observations; the model is built from the spec (its
window (t_0, t_M] from its times, or dt_obs and n_obs), then again on ``t_0`` followed by the
file's times. Without a truth the scores are predictive (:mod:`cpfw.predictive`): per cell

- ``pred_log_density`` (and ``pred_log_density_time`` per t_n): sum_n log p^(y_n | y_1:n-1), the
  filter's log-likelihood, where ``estimates_log_likelihood`` says it estimates log p(y) of the
  model, else NaN;
- ``crps_obs`` (and ``crps_obs_time``): the CRPS of the observations under the one-step
  predictive;
- ``innovation_mean``, ``innovation_var``, ``n_innovations`` of the normalised innovations
  (against 0 and 1), and ``innovation`` (time, obs);
- ``ess`` (time), ``runtime``, ``failed`` (non-finite estimates), and with ``keep`` =
  "estimates" the filter's ``mean``, ``var``, the observations ``y`` and the 90 % predictive band
  ``pred_lo``, ``pred_mid``, ``pred_hi`` (time, obs) that ``cpfw plot`` draws; with ``keep`` =
  "particles" also ``particles`` (kept_time, particle, state) and ``log_weights`` (kept_time,
  particle) at ``particle_times`` for the filters that have them
  (:func:`cpfw.harness.cells.keeps_particles`; no ``truth_kept``: there is no truth).

``nmse``, ``rmse`` and the truth-based scores are NaN (there is no truth).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from ..errors import ParameterError
from ..observations_io import check_for_model, observations_for, read_observations

__all__ = [
    "DATA_KEYS",
    "PREDICTIVE",
    "PREDICTIVE_TIME",
    "add_predictive",
    "data_path",
    "read_spec_data",
    "observed_model",
    "observed_cell",
]

#: Keys of a spec's [data] table (``sha256`` is filled in from the file when the spec is loaded).
DATA_KEYS = ("file", "time", "columns", "variable", "format", "sha256")
#: Scalar predictive scores of a cell, put on the results grid by :func:`add_predictive`.
PREDICTIVE = ("pred_log_density", "crps_obs", "innovation_mean", "innovation_var", "n_innovations")
#: Time series of a cell put on the grid (filter, run, sweep dims, time).
PREDICTIVE_TIME = ("pred_log_density_time", "crps_obs_time")

_ATTRS = {
    "pred_log_density": (
        "sum over n of log p^(y_n | y_1:n-1), where the filter estimates log p(y) (else NaN)",
        "1",
    ),
    "crps_obs": (
        "CRPS of the observations under the one-step predictive, per component",
        "obs units",
    ),
    "innovation_mean": ("mean of the normalised innovations (0 when calibrated)", "1"),
    "innovation_var": ("variance of the normalised innovations (1 when calibrated)", "1"),
    "n_innovations": ("normalised innovations scored", "1"),
    "pred_log_density_time": ("log p^(y_n | y_1:n-1) at t_n (NaN: not estimated)", "1"),
    "crps_obs_time": (
        "CRPS of y_n under the one-step predictive, mean over components",
        "obs units",
    ),
}

_CACHE: dict[tuple[str, str], xr.Dataset] = {}


def data_path(spec: Any) -> Path:
    """The ``[data] file`` of ``spec``, relative to its ``base_dir`` (else the working directory)."""
    p = Path(spec.data["file"])
    if not p.is_absolute() and spec.base_dir:
        p = Path(spec.base_dir) / p
    return p


def read_spec_data(spec: Any) -> xr.Dataset:
    """The observations of ``spec``'s [data] table (cached per process by file and SHA-256); a
    file whose SHA-256 differs from the one recorded in the spec is refused."""
    path = data_path(spec)
    want = spec.data.get("sha256")
    key = (str(path), str(want))
    if key in _CACHE:
        return _CACHE[key]
    opts = {k: spec.data[k] for k in ("time", "columns", "variable", "format") if k in spec.data}
    try:
        obs = read_observations(path, **opts)
    except ParameterError as exc:
        raise ParameterError(f"data.{exc.parameter}", str(exc)) from None
    if want is not None and obs.attrs["sha256"] != want:
        raise ParameterError(
            "data.file",
            f"{path} has changed since the spec was loaded (SHA-256 {obs.attrs['sha256'][:12]}, "
            f"expected {str(want)[:12]}): an experiment directory holds one data file",
        )
    _CACHE[key] = obs
    return obs


def observed_model(spec: Any, name: str, params: dict, rng_factory) -> tuple[Any, xr.Dataset]:
    """(model on t_0 and the file's times, data Dataset with ``y``); ``rng_factory()`` gives the
    model's Generator (called twice: the same stream both times)."""
    import cpfw

    obs = read_spec_data(spec)
    window = cpfw.make_model(name, rng=rng_factory(), **params)
    check_for_model(obs, window, parameter="data.file")
    rest = {k: v for k, v in params.items() if k not in ("times", "dt_obs", "n_obs")}
    times = np.concatenate([[float(window.times[0])], obs["time"].values])
    model = cpfw.make_model(name, rng=rng_factory(), times=times, **rest)
    y = observations_for(model, obs)
    return model, xr.Dataset({"y": y}, attrs={"source": obs.attrs["source"]})


def observed_cell(spec: Any, key: Any, model: Any, data: xr.Dataset, compile_time: float):
    """The Dataset of one cell on observed data (see the module docstring)."""
    import inspect

    from ..predictive import PredictiveCollector
    from .cells import keeps_particles, make_filter_for, score_stream

    times = model.times[1:]
    y = data["y"].values[1:]
    collector = PredictiveCollector(model, y, score_stream(spec.seed, key))
    t0 = time.perf_counter()
    filt = make_filter_for(spec, key, model)
    try:
        takes = "predict_callback" in inspect.signature(filt.batch_filter).parameters
    except (TypeError, ValueError):
        takes = False
    extra = {"predict_callback": collector} if takes else {}  # else: NaN predictive scores
    kp = spec.output.get("particle_times") if spec.output["keep"] == "particles" else None
    if kp and keeps_particles(filt):  # a filter without particles keeps its mean and var
        extra["keep_particles"] = kp
    out = filt.batch_filter(data["y"], **extra)
    runtime = time.perf_counter() - t0 - collector.seconds
    ds = xr.Dataset(coords={"time": times, "obs": data["obs"].values})
    ds["nmse"] = np.nan
    ds["rmse"] = ("time", np.full(times.size, np.nan))
    ess = out["ess"].values if "ess" in out else np.full(times.size, np.nan)
    ds["ess"] = ("time", np.asarray(ess, dtype=float))
    ds["runtime"] = runtime
    ds["n_collapsed"] = int(out["failed"].sum()) if "failed" in out else 0
    bad = ~np.isfinite(out["mean"].values).all(axis=1)
    reason = ""
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        reason = (
            f"non-finite estimates: the filter mean is not finite at {int(bad.sum())} of "
            f"{bad.size} observation times, first at t = {times[first]:g} (observation {first + 1})"
        )
    if not reason:
        from .cells import _divergence

        reason = _divergence(spec, model, data["y"].values, None, out["mean"].values)
    ds["failed"] = np.int8(bool(reason))
    ds["error"] = reason
    proper = bool(int(out.attrs.get("estimates_log_likelihood", 0)))
    # the CPF records log_evidence_constrained, not log_likelihood (issue 19)
    name = out.attrs.get("log_likelihood_name", "log_likelihood")
    ll = np.asarray(out[name].values if name in out else np.full(times.size, np.nan), dtype=float)
    observed = np.isfinite(y).any(axis=1)
    ll_time = np.where(observed, ll, np.nan) if proper else np.full(times.size, np.nan)
    ds["pred_log_density_time"] = ("time", ll_time)
    ds["pred_log_density"] = float(np.sum(ll[observed])) if proper else np.nan
    ds["log_likelihood"] = float(out.attrs.get("log_likelihood_total", np.nan))
    ds["estimates_log_likelihood"] = np.int8(proper)
    ds["compile_time"] = compile_time
    ds = ds.merge(collector.dataset())
    if spec.output["keep"] in ("estimates", "particles"):
        ds = ds.assign_coords(state=np.arange(model.d_x))
        ds["mean"] = (("time", "state"), out["mean"].values)
        ds["var"] = (("time", "state"), out["var"].values)
        ds["y"] = (("time", "obs"), y)
        if "particles" in out and "log_weights" in out and "kept_time" in out.coords:
            ds = ds.assign_coords(kept_time=out["kept_time"].values)
            ds["particles"] = (
                ("kept_time", "particle", "state"),
                out["particles"].transpose("kept_time", "particle", "state").values,
            )
            ds["log_weights"] = (
                ("kept_time", "particle"),
                out["log_weights"].transpose("kept_time", "particle").values,
            )
    else:
        ds = ds.drop_vars(["innovation", "pred_lo", "pred_mid", "pred_hi"])
    return ds


def add_predictive(ds: xr.Dataset, spec: Any, cells) -> xr.Dataset:
    """``ds`` (a results Dataset) with the predictive scores of ``cells`` on its grid."""
    from .scoring import cell_index

    base = (ds.sizes["filter"], ds.sizes["run"], *(ds.sizes[d] for d in spec.dims))
    tgrid = ds["time"].values
    scal = {v: np.full(base, np.nan) for v in PREDICTIVE}
    series = {v: np.full(base + (tgrid.size,), np.nan) for v in PREDICTIVE_TIME}
    for key, c in cells.items():
        if "crps_obs" not in c:
            continue
        ix = cell_index(spec, key)
        for v in PREDICTIVE:
            scal[v][ix] = float(c[v])
        if "time" in c.coords:
            pos = np.searchsorted(tgrid, np.round(c["time"].values, 12))
            for v in PREDICTIVE_TIME:
                series[v][ix][..., pos] = c[v].values
    vdims = ("filter", "run", *spec.dims)
    out = ds.assign(
        {v: (vdims, a) for v, a in scal.items()}
        | {v: (vdims + ("time",), a) for v, a in series.items()}
    )
    for name, (long_name, units) in _ATTRS.items():
        out[name].attrs.update(long_name=long_name, units=units)
    return out


def data_attrs(spec: Any) -> dict[str, str]:
    """Global attributes naming the data file of an observed-data experiment and its SHA-256."""
    return {"data_source": str(data_path(spec)), "data_sha256": str(spec.data.get("sha256"))}
