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

import xarray as xr

from ..errors import ParameterError

__all__ = ["metrics_frame", "export", "add_export_command", "SCALARS"]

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


def metrics_frame(ds: xr.Dataset):
    """A pandas DataFrame with one row per cell of the results Dataset ``ds``."""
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
