"""Tidy export of the per-cell metrics for pandas or R (docs/architecture.md#results).

    cpfw export DIR --csv metrics.csv          # DIR: an experiment, or a directory of them
    cpfw export DIR --parquet metrics.parquet  # needs pyarrow (pip install pyarrow)

One row per cell (filter, run, sweep point); columns: ``experiment`` (for a directory of
experiments), ``filter`` and its coordinates (``plugin``, ``constraint``, ``N``, ``kernel``),
``run``, the sweep dims, then the scalar metrics ``nmse``, ``crps``, ``coverage_50``,
``coverage_90`` (one column per nominal level, in percent), ``log_likelihood`` (NaN for the
CPF), ``log_evidence_constrained`` (the CPF's number, NaN for the others), ``runtime``,
``compile_time``, ``failed``, ``n_collapsed``. Per-time series (``rmse``, ``ess``,
``crps_time``) and the rank histograms stay in results.nc.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import xarray as xr

from ..errors import ParameterError

__all__ = ["metrics_frame", "export", "add_export_command", "own_cells", "SCALARS"]

#: Scalar metrics exported (those present), in column order.
SCALARS = (
    "nmse",
    "crps",
    "log_likelihood",
    "log_evidence_constrained",
    "runtime",
    "compile_time",
    "failed",
    "n_collapsed",
)
_FILTER_COORDS = ("plugin", "constraint", "N", "kernel")


def _not_swept(ds: xr.Dataset) -> dict[str, list[str]]:
    """{filter label: the filter-parameter sweep dims of ``ds`` that this filter does not sweep}."""
    import json

    from .spec import Spec

    dims = [d for d in ds["nmse"].dims if d not in ("filter", "run")]
    if "spec" not in ds.attrs:
        return {}
    spec = Spec.from_dict(json.loads(ds.attrs["spec"]))
    filter_dims = [d for d in dims if d in spec.dims and d not in spec.model_dims]
    out = {}
    for label in ds["filter"].values:
        own = spec.filter_dims(str(label)) if str(label) in spec.filters else filter_dims
        out[str(label)] = [d for d in filter_dims if d not in own]
    return out


def own_cells(ds: xr.Dataset) -> xr.DataArray:
    """True (filter, sweep dims) where an entry of the results is a cell of its own.

    A filter that does not sweep another filter's parameter dim is broadcast along it in
    ``results.nc`` (its numbers do not depend on it); only the first entry along such a dim is
    its cell. ``res["failed"].where(own_cells(res)).sum()`` counts each failed cell once, as
    ``cpfw run`` reports it.
    """
    dims = [d for d in ds["nmse"].dims if d not in ("filter", "run")]
    mask = xr.DataArray(
        np.ones([ds.sizes["filter"], *(ds.sizes[d] for d in dims)], dtype=bool),
        dims=["filter", *dims],
        coords={d: ds[d].values for d in ("filter", *dims)},
    )
    for i, label in enumerate(ds["filter"].values):
        for d in _not_swept(ds).get(str(label), []):
            idx = [slice(None)] * mask.ndim
            idx[0] = i
            idx[1 + dims.index(d)] = slice(1, None)
            mask.values[tuple(idx)] = False
    return mask


def metrics_frame(ds: xr.Dataset):
    """A pandas DataFrame with one row per cell of the results Dataset ``ds``: a filter broadcast
    along another filter's sweep dim (:func:`own_cells`) gives one row, with that column empty."""
    import pandas as pd

    cell_dims = list(ds["nmse"].dims)  # filter, run, sweep dims
    cols = [v for v in SCALARS if v in ds]
    flat = ds[cols]
    if "coverage" in ds:
        for a in ds["level"].values:
            name = f"coverage_{int(round(100 * float(a)))}"
            flat[name] = ds["coverage"].sel(level=a, drop=True)
            cols.append(name)
    df = flat.drop_vars([c for c in flat.coords if c not in cell_dims]).to_dataframe()
    df = df.reset_index()[cell_dims + cols]
    own = own_cells(ds)
    if not bool(own.all()):
        keep = own.to_dataframe(name="_own").reset_index()
        df = df.merge(keep, on=list(own.dims), how="left")
        df = df[df.pop("_own").to_numpy()].reset_index(drop=True)
        for label, dims in _not_swept(ds).items():  # a dim the row's filter does not sweep: empty
            for d in dims:
                df[d] = df[d].astype(object)
                df.loc[df["filter"] == label, d] = None
    coords = [c for c in _FILTER_COORDS if c in ds.coords and ds[c].dims == ("filter",)]
    if coords:
        info = pd.DataFrame({c: ds[c].values for c in coords}, index=ds["filter"].values)
        for i, c in enumerate(coords):
            df.insert(1 + i, c, df["filter"].map(info[c]).to_numpy())
    return df


def export(
    path: str | Path,
    *,
    csv: str | Path | None = None,
    parquet: str | Path | None = None,
    name: str = "DIR",
):
    """Write the metrics of ``path`` (an experiment or a directory of them) as CSV and/or Parquet.

    Returns the DataFrame. Parquet needs pyarrow; without it a ParameterError names ``--parquet``.
    """
    import pandas as pd

    from .tree import load

    if csv is None and parquet is None:
        raise ParameterError("--csv", "give --csv FILE and/or --parquet FILE")
    if parquet is not None:
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise ParameterError(
                "--parquet", "needs pyarrow (pip install pyarrow); --csv works without it"
            ) from None
    res = load(path, name=name)
    if isinstance(res, xr.DataTree):
        frames = []
        for key, node in res.children.items():
            df = metrics_frame(node.to_dataset())
            df.insert(0, "experiment", key)
            frames.append(df)
        df = pd.concat(frames, ignore_index=True)
    else:
        df = metrics_frame(res)
    if csv is not None:
        df.to_csv(csv, index=False)
    if parquet is not None:
        df.to_parquet(parquet, index=False)
    return df


def _cmd_export(args) -> int:
    df = export(args.dir, csv=args.csv, parquet=args.parquet)
    for target in (args.csv, args.parquet):
        if target is not None:
            print(f"wrote {target}: {len(df)} rows, {len(df.columns)} columns")
    return 0


def add_export_command(sub: argparse._SubParsersAction) -> None:
    """Add ``cpfw export DIR --csv FILE [--parquet FILE]``."""
    e = sub.add_parser("export", help="write the per-cell metrics as a tidy CSV or Parquet table")
    e.add_argument("dir", metavar="DIR", help="an experiment directory or a directory of them")
    e.add_argument("--csv", default=None, metavar="FILE", help="CSV output path")
    e.add_argument(
        "--parquet", default=None, metavar="FILE", help="Parquet output path (needs pyarrow)"
    )
    e.set_defaults(func=_cmd_export)
