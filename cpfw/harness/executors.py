"""Executors: where cells run (docs/architecture.md#running-at-scale). Each yields (key, cell Dataset) as cells finish.

- ``serial``: in this process, in cell order.
- ``processes`` (the default): a ``concurrent.futures.ProcessPoolExecutor`` with one long-lived
  worker per core, started with the ``spawn`` context. The thread limits
  (``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``, ``NUMBA_NUM_THREADS`` = 1) are
  put into the parent's environment while the workers start, so each worker has them before it
  imports numpy (an initializer alone runs too late: unpickling it imports cpfw, hence numpy).
  With spawn, a script that calls ``cpfw.compare`` must guard it with ``if __name__ == "__main__"``.
- ``dask``: a ``distributed.Client``, a scheduler address, or (no address) a LocalCluster started
  here with one single-threaded worker process per core. Workers of an existing cluster should be
  started with the thread limits in their environment; each cell also calls
  ``numba.set_num_threads(1)``.

Runtime registrations (``cpfw.register`` in the parent) are not seen by worker processes: list
such modules in the spec's ``plugins`` so every worker imports them.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Iterator, Sequence
from typing import Any

import xarray as xr

from ..errors import ParameterError
from .cells import CellKey, run_cell

__all__ = [
    "EXECUTORS",
    "THREAD_LIMITS",
    "run_cells",
    "worker_env",
    "process_pool",
    "thread_limits_here",
]

EXECUTORS = ("serial", "processes", "dask")
THREAD_LIMITS = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
}


@contextlib.contextmanager
def worker_env():
    """Set the thread limits in ``os.environ`` for workers started inside; restore afterwards."""
    old = {k: os.environ.get(k) for k in THREAD_LIMITS}
    os.environ.update(THREAD_LIMITS)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _init_worker() -> None:
    """Worker initializer: the limits again (for grandchildren) and numba's thread count."""
    os.environ.update(THREAD_LIMITS)
    _limit_numba()


def _limit_numba() -> None:
    try:
        import numba

        if numba.get_num_threads() != 1:
            numba.set_num_threads(1)
    except Exception:  # numba missing or its threading layer not up: nothing to limit
        pass


def thread_limits_here() -> tuple[dict[str, str | None], int]:
    """The thread-limit variables of this process and numba's thread count (run it in a worker
    to check that the limits were in place before numpy and numba were imported)."""
    import numba

    return {k: os.environ.get(k) for k in THREAD_LIMITS}, int(numba.config.NUMBA_NUM_THREADS)


def _dask_cell(spec_json: str, key: CellKey) -> xr.Dataset:
    _limit_numba()
    return run_cell(spec_json, key)


def process_pool(max_workers: int):
    """A spawn-context ProcessPoolExecutor; create and submit inside :func:`worker_env`."""
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(
        max_workers=max_workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker,
    )


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def run_cells(
    spec_json: str,
    keys: Sequence[CellKey],
    executor: Any = "processes",
    *,
    scheduler: str | None = None,
    max_workers: int | None = None,
) -> Iterator[tuple[CellKey, xr.Dataset]]:
    """Run ``keys`` and yield ``(key, Dataset)`` in completion order."""
    if not keys:
        return
    if executor == "serial":
        for key in keys:
            yield key, run_cell(spec_json, key)
        return
    if executor == "processes":
        if max_workers is not None and int(max_workers) < 1:
            raise ParameterError("max_workers", f"must be >= 1, got {max_workers}")
        n = min(int(max_workers or _default_workers()), len(keys))
        yield from _run_processes(spec_json, keys, n)
        return
    if executor == "dask" or _is_client(executor):
        yield from _run_dask(spec_json, keys, executor, scheduler, max_workers)
        return
    if isinstance(executor, str) and "://" in executor:  # a scheduler address given directly
        yield from _run_dask(spec_json, keys, "dask", executor, max_workers)
        return
    raise ParameterError(
        "executor",
        f"must be one of {', '.join(EXECUTORS)}, a dask.distributed Client or a scheduler address; "
        f"got {executor!r}",
    )


def _run_processes(spec_json, keys, n) -> Iterator[tuple[CellKey, xr.Dataset]]:
    from concurrent.futures import as_completed

    pool = process_pool(n)
    try:
        with worker_env():  # every worker is spawned during these submits
            futures = {pool.submit(run_cell, spec_json, k): k for k in keys}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _is_client(obj: Any) -> bool:
    return type(obj).__name__ == "Client" and hasattr(obj, "submit") and hasattr(obj, "scheduler")


def _run_dask(spec_json, keys, executor, scheduler, max_workers):
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:  # pragma: no cover - the extra is installed in development
        raise ParameterError("executor", "dask needs the extra: pip install 'cpfw[dask]'") from None
    owned: list = []
    if _is_client(executor):
        client = executor
    elif scheduler:
        client = Client(scheduler)
        owned.append(client)
    else:
        with worker_env():
            cluster = LocalCluster(
                n_workers=int(max_workers or _default_workers()),
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
            )
        client = Client(cluster)
        owned += [client, cluster]
    try:
        import hashlib

        tag = hashlib.sha1(spec_json.encode()).hexdigest()[:10]
        futures = {}
        for k in keys:
            pts = "-".join(map(str, k.model_point + k.filter_point))
            fut = client.submit(
                _dask_cell, spec_json, k, key=f"cpfw-{tag}-{k.label}-r{k.run}-p{pts}", pure=False
            )
            futures[fut.key] = (fut, k)
        for fut in as_completed([f for f, _ in futures.values()]):
            yield futures[fut.key][1], fut.result()
    finally:
        for obj in owned:
            obj.close()
