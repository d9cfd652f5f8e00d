"""The comparison harness: filters compared on identical data over sweeps (docs/architecture.md#running-at-scale).

    import cpfw
    res = cpfw.compare("spec.toml", out="results/")          # processes (default), serial or dask
    res["nmse"].mean("run")                                   # filter x sweep dims
    cpfw.load("results/")                                     # reopens results.nc
    cpfw.harness.open_cell("results/", "CPF", run=0, d_x=400) # per-run estimates, lazily

See :mod:`cpfw.harness.spec` for the spec format, :mod:`cpfw.harness.cells` for the seeding rule
and :mod:`cpfw.harness.executors` for where cells run.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TextIO

import xarray as xr

from ..errors import ParameterError
from .cells import CellKey, ensure_plugins, make_data, make_filter_for
from .executors import EXECUTORS, run_cells
from .progress import Progress
from .spec import Spec, SpecError, load_spec
from .store import (
    SpecMismatchError,
    assemble,
    cell_path,
    kept_particles,
    load,
    open_cell,
    prepare_dir,
    read_dir_spec,
    read_metrics,
    write_atomic,
)

__all__ = [
    "CellKey",
    "Spec",
    "SpecError",
    "SpecMismatchError",
    "Summary",
    "cell_keys",
    "compare",
    "kept_particles",
    "load",
    "load_spec",
    "make_data",
    "open_cell",
    "read_dir_spec",
    "validate",
]


def cell_keys(spec: Spec) -> list[CellKey]:
    """Every cell, run-major (run, model point, filter, filter point): early runs finish first."""
    keys = []
    for run in range(spec.n_runs):
        for mp in spec.model_points():
            for label in spec.filters:
                for fp in spec.filter_points(label):
                    keys.append(CellKey(label, mp, fp, run))
    return keys


def validate(spec: Spec) -> None:
    """Check a spec before any work: plugin and parameter names, then a dry build of every model
    sweep point and every filter configuration (run 0 streams), so a bad value fails at once with
    the key and line named."""
    ensure_plugins(spec.plugins)
    spec.check_plugins()
    first_model = None
    for mp in spec.model_points():
        try:
            model, _ = _dry_model(spec, mp)
        except ParameterError as exc:
            if isinstance(exc, SpecError):
                raise
            raise SpecError(
                f"model.{exc.parameter}", f"{exc} {spec.locate(('model', exc.parameter))}"
            ) from None
        first_model = first_model or model
    for label in spec.filters:
        for fp in spec.filter_points(label):
            try:
                make_filter_for(spec, CellKey(label, spec.model_points()[0], fp, 0), first_model)
            except ParameterError as exc:
                path = ("filters", label, exc.parameter)
                if exc.parameter not in spec.filters[label]:
                    path = ("filters", label, "constraint_params", exc.parameter)
                raise SpecError(".".join(path), f"{exc} {spec.locate(path)}") from None


def _dry_model(spec: Spec, mp):
    import numpy as np

    import cpfw

    from .cells import data_streams

    model_ss, _ = data_streams(spec.seed, mp, 0)
    name, params = spec.model_params(mp)
    return cpfw.make_model(name, rng=np.random.default_rng(model_ss), **params), None


class Summary(dict):
    """Counts of the last :func:`compare` call: total, computed, skipped, failed."""


#: Counts of the most recent :func:`compare` in this process (for the CLI's report).
last_summary = Summary()


def compare(
    spec: Spec | Mapping | str | Path,
    out: str | Path | None = None,
    executor: Any = "processes",
    *,
    scheduler: str | None = None,
    max_workers: int | None = None,
    quiet: bool = False,
    retry_failed: bool = False,
    progress_stream: TextIO | None = None,
) -> xr.Dataset:
    """Run every (sweep point, run, filter) cell of ``spec`` and return the results Dataset.

    Parameters
    ----------
    spec : Spec, dict or path to a TOML file
    out : directory, optional
        Where cell files, ``spec.json`` and ``results.nc`` go. A rerun with the same spec skips
        the finished cells; another spec is refused (:class:`SpecMismatchError`). None keeps
        everything in memory.
    executor : "processes" (default), "serial", "dask", a ``distributed.Client`` or an address
    scheduler : str, optional
        Scheduler address with ``executor="dask"`` (without one a LocalCluster is started).
    max_workers : int, optional
        Worker processes (default: one per core).
    quiet : bool
        No progress bar (it is also off when the stream is not a TTY).
    retry_failed : bool
        Recompute cells recorded as failed instead of keeping their record.

    Returns
    -------
    xarray.Dataset
        dims ``filter``, ``run``, the sweep dims, ``time``: ``nmse``, ``rmse``, ``ess``,
        ``runtime``, ``failed``, ``n_collapsed``, ``error``; the spec as the JSON attributes
        ``spec`` and ``config`` (docs/architecture.md#results).
    """
    spec = load_spec(spec)
    if not (executor in EXECUTORS or isinstance(executor, str) and "://" in executor) and not (
        type(executor).__name__ == "Client"
    ):
        raise ParameterError(
            "executor",
            f"must be one of {', '.join(EXECUTORS)}, a dask.distributed Client or a scheduler "
            f"address; got {executor!r}",
        )
    validate(spec)
    keys = cell_keys(spec)
    outdir = prepare_dir(out, spec) if out is not None else None
    progress = Progress(len(keys), quiet=quiet, stream=progress_stream or sys.stderr)
    cells: dict[CellKey, xr.Dataset] = {}
    todo: list[CellKey] = []
    for key in keys:
        path = cell_path(outdir, spec, key) if outdir is not None else None
        if path is not None and path.exists():
            m = read_metrics(path)
            if not (retry_failed and int(m["failed"])):
                cells[key] = m
                progress.skip()
                continue
        todo.append(key)
    computed = failed = 0
    spec_json = spec.to_json()
    try:
        for key, ds in run_cells(
            spec_json, todo, executor, scheduler=scheduler, max_workers=max_workers
        ):
            if outdir is not None:
                write_atomic(cell_path(outdir, spec, key), ds)
            cells[key] = ds[
                [
                    v
                    for v in ("nmse", "rmse", "ess", "runtime", "failed", "n_collapsed", "error")
                    if v in ds
                ]
            ]
            computed += 1
            failed += int(ds["failed"])
            progress.finish_cell(bool(int(ds["failed"])))
    finally:
        progress.close()
    results = assemble(spec, cells)
    if outdir is not None:
        write_atomic(outdir / "results.nc", results)
    last_summary.clear()
    last_summary.update(
        total=len(keys),
        computed=computed,
        skipped=len(keys) - len(todo),
        failed=sum(int(c["failed"]) for c in cells.values()),
        failed_now=failed,
    )
    return results


from . import cli as _cli  # noqa: E402  (registers run / plot / reproduce with cpfw.cli)

_cli.register_commands()
