"""The comparison harness: filters compared on identical data over sweeps (docs/architecture.md#running-at-scale).

    import cpfw
    res = cpfw.compare("spec.toml", out="results/")          # processes (default), serial or dask
    res["nmse"].mean("run")                                   # filter x sweep dims
    cpfw.load("results/")                                     # reopens results.nc
    cpfw.load("erdogan2026-quick/")                           # a DataTree of fig1/, fig2/
    cpfw.load_estimates("results/")                           # every cell's estimates, lazily
    cpfw.harness.open_cell("results/", "CPF", run=0, d_x=400) # per-run estimates, lazily

See :mod:`cpfw.harness.spec` for the spec format, :mod:`cpfw.harness.cells` for the seeding rule
and :mod:`cpfw.harness.executors` for where cells run.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TextIO

import xarray as xr

from .._fileio import ensure_dir
from ..errors import ParameterError, StorageWarning
from ..threads import check_threads
from ..validation import check_memory
from .cells import (
    CellKey,
    cell_cost,
    ensure_plugins,
    keeps_particles,
    make_data,
    make_filter_for,
    written,
)
from .executors import EXECUTORS, run_cells
from .integrity import seal
from .lock import DirLock
from .progress import Progress
from .provenance import code_provenance, provenance_attrs
from .spec import KEEP_CHOICES, Spec, SpecError, load_spec
from .store import (
    METRICS,
    SpecMismatchError,
    assemble,
    cell_path,
    kept_particles,
    open_cell,
    prepare_dir,
    read_cell,
    read_dir_spec,
    write_atomic,
    write_cell,
)
from .tree import load, load_estimates
from .warmup import warm_before_workers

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
    "load_estimates",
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


#: Memory the parent holds per cell (its metrics Dataset, measured at about 28 KiB) and per
#: entry of results.nc (a metric of one filter, run and sweep point).
CELL_BYTES = 32 * 1024
RESULT_BYTES = 16 * 8
#: Sweeps of at most this many points are built point by point; larger ones value by value.
FULL_CHECK = 2000


def _prod(values) -> int:
    out = 1
    for v in values:
        out *= v
    return out


def size_estimate(spec: Spec) -> tuple[int, float]:
    """(cells, bytes): the number of cells of ``spec`` and the memory their results need in the
    parent process (the metrics of every cell, then results.nc), from the sweep sizes alone."""
    size = {d: len(s.values) for d, s in spec.sweeps.items()}
    per_run = _prod(size[d] for d in spec.model_dims) * sum(
        _prod(size[d] for d in spec.filter_dims(label)) for label in spec.filters
    )
    cells = spec.n_runs * per_run
    entries = len(spec.filters) * spec.n_runs * _prod(size.values())
    return cells, float(cells) * CELL_BYTES + float(entries) * RESULT_BYTES


def _check_size(spec: Spec) -> int:
    """Refuse, before any work, a spec whose cells cannot fit in memory (the key named is n_runs
    or the largest sweep, with the estimate). Returns the number of cells."""
    from ..validation import MEMORY_FRACTION, format_bytes, memory_limit

    cells, need = size_estimate(spec)
    limit = memory_limit()
    if need > limit:
        biggest = max(spec.sweeps.values(), key=lambda s: len(s.values), default=None)
        if biggest is None or spec.n_runs >= len(biggest.values):
            path, what = ("n_runs",), f"n_runs = {spec.n_runs}"
        else:
            path, what = biggest.path, f"the sweep of {len(biggest.values)} values"
        raise SpecError(
            ".".join(path),
            f"{what} makes {cells:,} cells, whose results need about {format_bytes(need)} of "
            f"memory, more than the {format_bytes(limit)} allowed ({MEMORY_FRACTION:.0%} of this "
            f"machine's memory); split the experiment or make it smaller {spec.locate(path)}",
        )
    return cells


def _points_to_check(sizes: list[int]) -> list[tuple[int, ...]]:
    """The sweep points a dry build checks: all of them up to FULL_CHECK, else each value of each
    dim once (the other dims at their first value), so the work is linear in the sweep sizes."""
    import itertools

    if _prod(sizes) <= FULL_CHECK:
        return list(itertools.product(*(range(n) for n in sizes)))
    points = {tuple(0 for _ in sizes)}
    for axis, n in enumerate(sizes):
        for i in range(n):
            points.add(tuple(i if a == axis else 0 for a in range(len(sizes))))
    return sorted(points)


def validate(spec: Spec, stream: TextIO | None = None) -> None:
    """Check a spec before any work: its size (cells and memory, :func:`size_estimate`), plugin
    and parameter names, then a dry build of every model sweep point and every filter
    configuration (run 0 streams), so a bad value fails at once with the key and line named. A
    sweep of more than FULL_CHECK points is built value by value (each value of each dim once;
    a line on ``stream`` says so); a combination that fails is then a failed cell. Also refused
    here: a ``plugins`` module that does not import, ``particle_times`` beyond a model's
    n_obs, and ``keep = "particles"`` when no filter of the spec has particles (all Gaussian:
    :func:`~cpfw.harness.cells.keeps_particles`)."""
    from ..references import add_search_path

    _check_size(spec)

    add_search_path(spec.import_path())
    for name in spec.plugins:
        try:
            ensure_plugins([name])
        except Exception as exc:  # noqa: BLE001  (any import failure of a user module)
            raise SpecError(
                "plugins",
                f"cannot import the plugin module {name!r}: {type(exc).__name__}: {exc} "
                f"{spec.locate(('plugins',))}",
            ) from None
    spec.check_plugins()
    first_model = None
    pt = spec.output.get("particle_times") if spec.output.get("keep") == "particles" else None
    model_sizes = [len(spec.sweeps[d].values) for d in spec.model_dims]
    model_points = _points_to_check(model_sizes)
    if stream is not None and len(model_points) < _prod(model_sizes):
        print(
            f"checking {len(model_points):,} of {_prod(model_sizes):,} model sweep points "
            "(each swept value once)",
            file=stream,
        )
    for mp in model_points:
        try:
            # observations from a file: read and checked against the model's window and d_y
            model, _ = make_data(spec, mp, 0) if spec.data else _dry_model(spec, mp)
        except ParameterError as exc:
            if isinstance(exc, SpecError):
                raise
            if exc.parameter.startswith("data."):
                raise SpecError(exc.parameter, f"{exc} {spec.locate(('data', 'file'))}") from None
            raise SpecError(
                f"model.{exc.parameter}", f"{exc} {spec.locate(('model', exc.parameter))}"
            ) from None
        first_model = first_model or model
        try:
            check_memory(
                "n_obs",
                4 * 8 * (model.n_obs + 1) * float(model.d_x),
                f"a cell's truth and estimates ({model.n_obs + 1} times x d_x = {model.d_x})",
            )
        except ParameterError as exc:
            path = ("model", "n_obs") if "n_obs" in spec.model else ("model",)
            raise SpecError(".".join(path), f"{exc} {spec.locate(path)}") from None
        if pt and max(pt) > model.n_obs:
            path = ("output", "particle_times")
            raise SpecError(
                ".".join(path),
                f"observation index {max(pt)} is beyond the model's n_obs = {model.n_obs} "
                f"(indices run 1..{model.n_obs}) {spec.locate(path)}",
            )
    mp0 = model_points[0]
    without_particles: dict[str, str] = {}  # label -> plugin, of the filters that have none
    for label in spec.filters:
        cfg = spec.filters[label]
        sizes = [len(spec.sweeps[d].values) for d in spec.filter_dims(label)]
        points = _points_to_check(sizes)
        if stream is not None and len(points) < _prod(sizes):
            print(
                f"checking {len(points):,} of {_prod(sizes):,} filter sweep points of {label!r} "
                "(each swept value once)",
                file=stream,
            )
        for fp in points:
            try:
                filt = make_filter_for(spec, CellKey(label, mp0, fp, 0), first_model)
            except ParameterError as exc:
                if isinstance(exc, SpecError):
                    raise
                if exc.parameter in cfg:
                    path = ("filters", label, exc.parameter)
                elif exc.parameter in cfg.get("constraint_params", {}):
                    path = ("filters", label, "constraint_params", exc.parameter)
                else:  # a parameter the spec does not set (e.g. model): the filter's table
                    path = ("filters", label)
                raise SpecError(".".join(path), f"{exc} {spec.locate(path)}") from None
            if pt and not keeps_particles(filt):
                without_particles[label] = str(cfg.get("filter", getattr(filt, "name", "?")))
    if pt and len(without_particles) == len(spec.filters):
        path = ("output", "keep")
        which = ", ".join(f"{label} ({plugin})" for label, plugin in without_particles.items())
        raise SpecError(
            ".".join(path),
            "'particles' keeps the particles of particle and ensemble filters, and no filter "
            f"of this spec has any: {which}; accepted: {', '.join(KEEP_CHOICES)} ('estimates' "
            "keeps their mean and var), or add a particle or ensemble filter "
            f"{spec.locate(path)}",
        )


def _dry_model(spec: Spec, mp):
    import numpy as np

    import cpfw

    from .cells import data_streams

    model_ss, _ = data_streams(spec.seed, mp, 0)
    name, params = spec.model_params(mp)
    return cpfw.make_model(name, rng=np.random.default_rng(model_ss), **params), None


def _workers_used(executor: Any, max_workers: int | None, todo: list) -> int | None:
    """Worker processes of this call: 1 serial; the pool size for processes; None if unknown."""
    from .executors import _default_workers

    if executor == "serial":
        return 1
    if executor in ("processes", "dask"):
        n = int(max_workers or _default_workers())
        return max(1, min(n, len(todo))) if executor == "processes" and todo else n
    return max_workers


class Summary(dict):
    """Counts of the last :func:`compare` call: total, computed, skipped, failed, wall (s)."""


#: Counts of the most recent :func:`compare` in this process (for the CLI's report).
last_summary = Summary()


def compare(
    spec: Spec | Mapping | str | Path,
    out: str | Path | None = None,
    executor: Any = "processes",
    *,
    scheduler: str | None = None,
    scheduler_timeout: float = 10.0,
    max_workers: int | None = None,
    quiet: bool = False,
    retry_failed: bool = False,
    progress_stream: TextIO | None = None,
    threads: int = 1,
) -> xr.Dataset:
    """Run every (sweep point, run, filter) cell of ``spec`` and return the results Dataset.

    Parameters
    ----------
    spec : Spec, dict or path to a TOML file
    out : directory, optional
        Where cell files, ``spec.json`` and ``results.nc`` go. A rerun with the same spec skips
        the finished cells whose files check out (they open and record this cell's key and this
        spec's hash; any other is recomputed with a :class:`~cpfw.errors.StorageWarning`);
        another spec is refused (:class:`SpecMismatchError`). One run at a time per directory:
        a second is refused with :class:`~cpfw.errors.LockedError`. None keeps everything in
        memory (docs/architecture.md#storage).
    executor : "processes" (default), "serial", "dask", a ``distributed.Client`` or an address
    scheduler : str, optional
        Scheduler address with ``executor="dask"`` (without one a LocalCluster is started).
    scheduler_timeout : float
        Seconds to wait for the scheduler to answer before giving up (default 10).
    max_workers : int, optional
        Worker processes (default: one per core).
    quiet : bool
        No progress bar (it is also off when the stream is not a TTY).
    retry_failed : bool
        Recompute cells recorded as failed instead of keeping their record.
    threads : int
        numba threads of each cell's filter (default 1: with one worker per core, processes and
        threads do not stack; docs/performance.md#threads). The numbers do not depend on it.

    Returns
    -------
    xarray.Dataset
        dims ``filter``, ``run``, the sweep dims, ``time``: ``nmse``, ``rmse``, ``ess``,
        ``runtime``, ``failed``, ``n_collapsed``, ``error``; the scores ``crps``,
        ``crps_time``, ``coverage`` (``level``), ``rank_hist`` (``pit_bin``),
        ``log_likelihood`` and ``compile_time`` (docs/method.md#calibration-scores); the filter
        coordinates ``plugin``, ``constraint``, ``N``, ``kernel``; the spec as the JSON
        attributes ``spec`` and ``config`` (docs/architecture.md#results) and the provenance attributes
        of :mod:`cpfw.harness.provenance`.
    """
    t_start = time.perf_counter()
    spec = load_spec(spec)
    if not (executor in EXECUTORS or isinstance(executor, str) and "://" in executor) and not (
        type(executor).__name__ == "Client"
    ):
        raise ParameterError(
            "executor",
            f"must be one of {', '.join(EXECUTORS)}, a dask.distributed Client or a scheduler "
            f"address; got {executor!r}",
        )
    threads = check_threads(threads)
    if threads is None:
        raise ParameterError("threads", "must be an int >= 1, got None")
    validate(spec, None if quiet else (progress_stream or sys.stderr))
    keys = cell_keys(spec)
    with contextlib.ExitStack() as stack:
        outdir = None
        if out is not None:
            stack.enter_context(DirLock(ensure_dir(out)))
            outdir = prepare_dir(out, spec)
        progress = Progress(len(keys), quiet=quiet, stream=progress_stream or sys.stderr)
        cells, todo = _reusable_cells(spec, keys, outdir, retry_failed, progress)
        # longest first: no idle worker at the end (a cell's cost does not depend on its run)
        costs: dict[tuple, float] = {}

        def cost(k: CellKey) -> float:
            point = (k.label, k.model_point, k.filter_point)
            got = costs.get(point)
            if got is None:
                got = costs[point] = cell_cost(spec, k)
            return -got

        todo.sort(key=cost)
        if todo and _spawns_local_workers(executor, scheduler):
            warm_before_workers(spec, todo, threads)  # compile once here, not once per worker
        computed = failed = 0
        try:
            for key, ds in run_cells(
                spec.to_json(),
                todo,
                executor,
                scheduler=scheduler,
                scheduler_timeout=scheduler_timeout,
                max_workers=max_workers,
                threads=threads,
                out=outdir,
            ):
                if outdir is not None and written(ds):
                    cells[key] = ds  # its metrics alone already (run_cell_stored)
                else:
                    if outdir is not None:  # a remote cluster's cell
                        write_cell(cell_path(outdir, spec, key), ds)
                    cells[key] = ds[[v for v in METRICS if v in ds]]
                computed += 1
                failed += int(ds["failed"])
                progress.finish_cell(bool(int(ds["failed"])))
        finally:
            progress.close()
        results = assemble(spec, cells)
        results.attrs.update(
            provenance_attrs(executor, _workers_used(executor, max_workers, todo), threads)
        )
        results.attrs.update(code_provenance(spec))
        results = seal(results)  # checksums, checked by every reader (docs/architecture.md#storage)
        if outdir is not None:
            write_atomic(outdir / "results.nc", results)
    last_summary.clear()
    last_summary.update(
        total=len(keys),
        computed=computed,
        skipped=len(keys) - len(todo),
        failed=sum(int(c["failed"]) for c in cells.values()),
        failed_now=failed,
        wall=time.perf_counter() - t_start,
    )
    return results


def _spawns_local_workers(executor: Any, scheduler: str | None) -> bool:
    """Whether ``executor`` starts worker processes on this machine (processes, a LocalCluster)."""
    return executor == "processes" or (executor == "dask" and not scheduler)


def _reusable_cells(spec, keys, outdir, retry_failed, progress):
    """({key: metrics} of the trusted cell files in ``outdir``, [keys still to compute]).

    A cell file that does not open or records another cell key or spec hash is recomputed, with a
    :class:`~cpfw.errors.StorageWarning` naming it (docs/architecture.md#storage).
    """
    cells: dict[CellKey, xr.Dataset] = {}
    todo: list[CellKey] = []
    # the names in the cells folder, read once: a name not in it is no file (one listing
    # instead of a stat a cell); a name in it is checked as before
    try:
        present = set(os.listdir(outdir / "cells")) if outdir is not None else set()
    except OSError:
        present = None  # no listing: a stat a cell
    for key in keys:
        path = cell_path(outdir, spec, key) if outdir is not None else None
        if path is None or (present is not None and path.name not in present):
            todo.append(key)
            continue
        if path.exists():
            m, reason = read_cell(path, spec, key)
            if m is None:
                warnings.warn(
                    f"cell file {path} is not trusted and is recomputed: {reason}",
                    StorageWarning,
                    stacklevel=3,
                )
            elif not (retry_failed and int(m["failed"])):
                cells[key] = m
                progress.skip()
                continue
        todo.append(key)
    return cells, todo


from . import cli as _cli  # noqa: E402  (registers run / plot / reproduce with cpfw.cli)

_cli.register_commands()
