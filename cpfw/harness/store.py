"""The output directory of an experiment (docs/architecture.md#storage)::

    DIR/spec.json        the spec (JSON), its hash and the cpfw version; a rerun must match it
    DIR/cells/*.nc       one small netCDF file per finished cell (written to a temp name, renamed)
    DIR/results.nc       the assembled results Dataset

Cell files are the durable record: a rerun skips every cell whose file exists. Per-run estimates
and kept particles live only there; :func:`open_cell` and :func:`kept_particles` open them lazily.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import xarray as xr

from .._version import __version__
from ..errors import CpfwError, ParameterError
from ..results import cf_attrs
from .cells import CellKey
from .spec import Spec

__all__ = [
    "SpecMismatchError",
    "prepare_dir",
    "cell_path",
    "write_atomic",
    "assemble",
    "load",
    "open_cell",
    "kept_particles",
    "read_dir_spec",
]

METRICS = ("nmse", "rmse", "ess", "runtime", "failed", "n_collapsed", "error")


class SpecMismatchError(CpfwError):
    """The output directory holds cells of a different spec."""


def _flatten(d, prefix=()):
    out = {}
    if isinstance(d, Mapping):
        for k, v in d.items():
            out.update(_flatten(v, prefix + (str(k),)))
    else:
        out[".".join(prefix)] = json.dumps(d, sort_keys=True)
    return out


def read_dir_spec(out: str | Path) -> Spec:
    """The spec stored in an output directory."""
    path = Path(out) / "spec.json"
    if not path.exists():
        raise ParameterError("out", f"{out} is not an experiment directory (no spec.json)")
    stored = json.loads(path.read_text(encoding="utf-8"))
    return Spec.from_dict(stored["spec"], source=str(path))


def prepare_dir(out: str | Path, spec: Spec) -> Path:
    """Create ``out`` (and ``out/cells``), or check that it holds the same spec.

    Raises :class:`SpecMismatchError` naming the changed keys when ``out`` holds another spec.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ParameterError("out", f"{out} exists and is not a directory")
    (out / "cells").mkdir(parents=True, exist_ok=True)
    spec_file = out / "spec.json"
    if spec_file.exists():
        stored = json.loads(spec_file.read_text(encoding="utf-8"))
        if stored.get("hash") != spec.hash:
            old = _flatten(Spec.from_dict(stored["spec"]).numbers_dict())
            new = _flatten(spec.numbers_dict())
            changed = sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))
            raise SpecMismatchError(
                f"{out} holds results of a different spec (changed: {', '.join(changed) or '?'}; "
                f"hash {stored.get('hash', '?')[:12]} there, {spec.hash[:12]} now). A directory "
                "holds one experiment: use a new --out directory, or delete this one to start over."
            )
    doc = {"spec": spec.to_dict(), "hash": spec.hash, "cpfw": __version__}
    write_atomic(spec_file, json.dumps(doc, indent=2).encode("utf-8"))
    return out


def cell_path(out: str | Path, spec: Spec, key: CellKey) -> Path:
    return Path(out) / "cells" / f"{key.name(spec)}.nc"


def write_atomic(path: Path, payload: bytes | xr.Dataset) -> None:
    """Write to ``.<name>.tmp-<pid>`` in the same directory, then ``os.replace`` onto ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        if isinstance(payload, xr.Dataset):
            payload.to_netcdf(tmp, engine="netcdf4")
        else:
            tmp.write_bytes(payload)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def read_metrics(path: Path) -> xr.Dataset:
    """The metric variables of a cell file, loaded into memory (the file is closed)."""
    with xr.open_dataset(path, engine="netcdf4") as ds:
        keep = [v for v in METRICS if v in ds]
        return ds[keep].load()


def _coord(values: tuple) -> np.ndarray:
    if all(isinstance(v, bool | int) for v in values):
        return np.asarray(values, dtype=np.int64)
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return np.asarray(values, dtype=float)
    if all(isinstance(v, str) for v in values):
        return np.asarray(values, dtype=object)
    return np.asarray([json.dumps(v, sort_keys=True) for v in values], dtype=object)


_ATTRS = {
    "nmse": ("normalised MSE sum_n ||X_n - X^_n||^2 / sum_n ||X_n||^2 over n = 1..M", "1"),
    "rmse": ("root-mean-square error of the filter mean over the state", "state units"),
    "ess": ("effective sample size before resampling (NaN for non-particle filters)", "1"),
    "runtime": ("wall time of building the filter and batch_filter", "s"),
    "failed": ("the cell raised (1) or completed (0)", "1"),
    "n_collapsed": ("steps with total weight collapse", "1"),
    "error": ("traceback text of a failed cell (empty when it completed)", ""),
}


def assemble(spec: Spec, cells: Mapping[CellKey, xr.Dataset]) -> xr.Dataset:
    """The results Dataset over ``(filter, run, *sweep dims[, time])`` from every cell's metrics.

    A filter that does not sweep a filter-parameter dim of another filter is broadcast along it
    (its numbers do not depend on that dim).
    """
    labels = list(spec.filters)
    dims = spec.dims
    sizes = [len(spec.sweeps[d].values) for d in dims]
    times = [c["time"].values for c in cells.values() if "time" in c.coords]
    time = np.unique(np.round(np.concatenate(times), 12)) if times else np.zeros(0)
    base = (len(labels), spec.n_runs, *sizes)
    nmse = np.full(base, np.nan)
    runtime = np.full(base, np.nan)
    failed = np.ones(base, dtype=np.int8)  # a missing cell counts as failed
    collapsed = np.zeros(base, dtype=np.int64)
    error = np.full(base, "cell missing", dtype=object)
    rmse = np.full(base + (time.size,), np.nan)
    ess = np.full(base + (time.size,), np.nan)
    for key, c in cells.items():
        own = spec.filter_dims(key.label)
        idx: list = [labels.index(key.label), key.run]
        for d in dims:
            if d in spec.model_dims:
                idx.append(key.model_point[spec.model_dims.index(d)])
            elif d in own:
                idx.append(key.filter_point[own.index(d)])
            else:
                idx.append(slice(None))
        ix = tuple(idx)
        nmse[ix] = float(c["nmse"])
        runtime[ix] = float(c["runtime"])
        failed[ix] = int(c["failed"])
        collapsed[ix] = int(c["n_collapsed"])
        error[ix] = str(c["error"].values)
        if "time" in c.coords:
            pos = np.searchsorted(time, np.round(c["time"].values, 12))
            rmse[ix][..., pos] = c["rmse"].values  # rmse[ix] is a view (basic indexing)
            ess[ix][..., pos] = c["ess"].values
    vdims = ("filter", "run", *dims)
    ds = xr.Dataset(
        {
            "nmse": (vdims, nmse),
            "rmse": (vdims + ("time",), rmse),
            "ess": (vdims + ("time",), ess),
            "runtime": (vdims, runtime),
            "failed": (vdims, failed),
            "n_collapsed": (vdims, collapsed),
            "error": (vdims, error),
        },
        coords={
            "filter": np.asarray(labels, dtype=object),
            "run": np.arange(spec.n_runs),
            "time": time,
            **{d: _coord(spec.sweeps[d].values) for d in dims},
        },
    )
    for name, (long_name, units) in _ATTRS.items():
        ds[name].attrs.update(long_name=long_name, units=units)
    ds["time"].attrs.update(long_name="observation time t_n", units="model time units")
    ds["filter"].attrs.update(long_name="filter label of the spec")
    ds["run"].attrs.update(long_name="independent run (data redrawn per run)")
    for d in dims:
        ds[d].attrs.update(long_name=f"sweep of {'.'.join(spec.sweeps[d].path)}")
    stamp = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    ds.attrs = cf_attrs(spec.title or "cpfw comparison", f"{stamp} cpfw.compare", spec.to_dict())
    ds.attrs["spec"] = spec.to_json()
    ds.attrs["spec_hash"] = spec.hash
    ds.attrs["filters"] = json.dumps(
        {k: v.get("filter") for k, v in spec.filters.items()}, sort_keys=True
    )
    return ds


def load(path: str | Path) -> xr.Dataset:
    """Reopen results: a ``results.nc`` file or an experiment directory holding one (loaded)."""
    path = Path(path)
    if path.is_dir():
        path = path / "results.nc"
    if not path.exists():
        raise ParameterError("path", f"no results at {path} (run cpfw.compare with out= first)")
    with xr.open_dataset(path, engine="netcdf4") as ds:
        return ds.load()


def open_cell(out: str | Path, label: str, run: int = 0, **point) -> xr.Dataset:
    """Open one cell file lazily (xarray reads arrays on access); ``point``: sweep values by dim.

    Example: ``open_cell("results/", "CPF", run=3, d_x=400)["mean"]``.
    """
    spec = read_dir_spec(out)
    if label not in spec.filters:
        raise ParameterError("label", f"no filter {label!r}; filters: {', '.join(spec.filters)}")
    idx = {}
    for d, v in point.items():
        if d not in spec.sweeps:
            raise ParameterError(d, f"not a sweep dim; sweep dims: {', '.join(spec.dims)}")
        vals = list(spec.sweeps[d].values)
        if v not in vals:
            raise ParameterError(d, f"{v!r} is not a swept value; values: {vals}")
        idx[d] = vals.index(v)
    for d in spec.model_dims + spec.filter_dims(label):
        if d not in idx:
            if len(spec.sweeps[d].values) == 1:
                idx[d] = 0
            else:
                raise ParameterError(d, f"give a value of the sweep dim {d!r}")
    key = CellKey(
        label,
        tuple(idx[d] for d in spec.model_dims),
        tuple(idx[d] for d in spec.filter_dims(label)),
        int(run),
    )
    path = cell_path(out, spec, key)
    if not path.exists():
        raise ParameterError("run", f"cell {key.name(spec)} has not been computed")
    return xr.open_dataset(path, engine="netcdf4")


def kept_particles(out: str | Path, run: int = 0, **point) -> xr.Dataset:
    """Kept particles of every filter at one (run, sweep point), stacked along ``filter``.

    Returns ``particles`` (filter, kept_time, particle, state), ``log_weights`` (filter,
    kept_time, particle) and ``truth`` (kept_time, state). Filters whose cell failed or kept no
    particles are left out.
    """
    spec = read_dir_spec(out)
    parts, labels, truth = [], [], None
    for label in spec.filters:
        with open_cell(out, label, run, **point) as c:
            if "particles" not in c:
                continue
            parts.append(c[["particles", "log_weights"]].load())
            truth = c["truth_kept"].load()
            labels.append(label)
    if not parts:
        raise ParameterError(
            "out", f"no cell of run {run} at {point or 'this point'} kept particles"
        )
    ds = xr.concat(parts, dim="filter", join="outer")
    ds = ds.assign_coords(filter=np.asarray(labels, dtype=object))
    ds["truth"] = truth
    return ds
