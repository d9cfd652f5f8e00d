"""Executors: where cells run (docs/architecture.md#running-at-scale). Each yields (key, cell Dataset) as cells finish.

- ``serial``: in this process, in cell order.
- ``processes`` (the default): a ``concurrent.futures.ProcessPoolExecutor`` with one long-lived
  worker per core. On Linux the workers are forked when that is safe (:func:`start_method`: numba's
  threading layer not yet up, no other thread running), so they start with cpfw, the plugins and
  the warmed-up kernels of the parent already loaded; otherwise, and on macOS and Windows, they
  are spawned. For spawned workers the thread limits
  (``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``, ``NUMBA_NUM_THREADS`` = 1) are
  put into the parent's environment while the workers start, so each worker has them before it
  imports numpy (an initializer alone runs too late: unpickling it imports cpfw, hence numpy); a
  forked worker has a single-threaded BLAS by the rule and sets numba's thread count.
  With spawn, a script that calls ``cpfw.compare`` must guard it with ``if __name__ == "__main__"``.
  Workers exit when their parent dies (kill -9 included): on Linux the kernel sends them SIGKILL
  (``PR_SET_PDEATHSIG``), elsewhere a thread waits on the parent's sentinel and ends the worker.
- ``dask``: a ``distributed.Client``, a scheduler address, or (no address) a LocalCluster started
  here with one single-threaded worker process per core. Workers of an existing cluster should be
  started with the thread limits in their environment; each cell also calls
  ``numba.set_num_threads(1)``. A scheduler that does not answer within ``scheduler_timeout``
  seconds is a :class:`SchedulerUnreachableError` naming its address.
- a ``concurrent.futures.Executor`` made by :func:`process_pool`: cells go to its workers, which
  outlive the call (``cpfw tune`` keeps one pool for all its trials). Closing the iterator early
  cancels the cells not yet started.

Runtime registrations (``cpfw.register`` in the parent) are not seen by worker processes: list
such modules in the spec's ``plugins`` so every worker imports them.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Iterator, Sequence
from concurrent.futures import Executor
from typing import Any

import xarray as xr

from ..errors import ParameterError, StorageError
from ..threads import check_threads, threads_launched
from .cells import CellKey, _spec, cell_cost, run_cell_stored, run_cells_stored

__all__ = [
    "EXECUTORS",
    "THREAD_LIMITS",
    "SchedulerUnreachableError",
    "run_cells",
    "worker_env",
    "process_pool",
    "fork_refusal",
    "start_method",
    "thread_limits_here",
]

EXECUTORS = ("serial", "processes", "dask")
THREAD_LIMITS = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
}


def _limits(threads: int = 1) -> dict[str, str]:
    """THREAD_LIMITS with numba's thread count set to ``threads`` (BLAS stays at one)."""
    return {**THREAD_LIMITS, "NUMBA_NUM_THREADS": str(int(threads))}


@contextlib.contextmanager
def worker_env(threads: int = 1):
    """Set the thread limits in ``os.environ`` for workers started inside; restore afterwards.

    ``threads``: numba threads per worker (``cpfw run --threads``; BLAS stays at one).
    """
    limits = _limits(threads)
    numba = sys.modules.get("numba")
    old = {k: os.environ.get(k) for k in limits}
    os.environ.update(limits)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        if numba is not None and not threads_launched():
            # a compilation here inside the block read the workers' value into numba's config
            numba.core.config.reload_config()


class SchedulerUnreachableError(StorageError, ConnectionError):
    """The dask scheduler did not answer in time (a runtime fault: the command line exits 1)."""


@contextlib.contextmanager
def sigint_ignored() -> Iterator[None]:
    """Hold SIGINT back while workers are spawned, so that they start with it blocked.

    A Ctrl-C at a terminal goes to the whole process group: the parent stops the run and keeps
    the finished cells (one line); workers that took it too printed a ``KeyboardInterrupt``
    traceback each. The signal is blocked (``pthread_sigmask``), not ignored: a blocked signal
    stays pending, so a Ctrl-C that arrives while the pool starts reaches the parent as soon as
    the spawn is over (with SIG_IGN it was lost and the run went on to the end), and the mask
    is inherited through fork and exec, so a worker cannot take it while it is still importing;
    its initializer ignores SIGINT and then unblocks it, which discards a pending one
    (:func:`_init_worker`). Only the main thread handles signals.
    """
    if threading.current_thread() is not threading.main_thread() or not hasattr(
        signal, "pthread_sigmask"
    ):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)  # a pending SIGINT is delivered here


def stop_workers(pool, out: str | None = None) -> None:
    """End the worker processes of a ProcessPoolExecutor now (an interrupted run: the running
    cells are abandoned; finished cells are on disk). The temporary files the stopped workers
    were writing under ``out`` (``.<name>.tmp-<pid>``) are removed."""
    procs = list((getattr(pool, "_processes", None) or {}).values())  # no public API for this
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(timeout=5)
    if out is None:
        return
    from pathlib import Path

    for proc in procs:
        for tmp in Path(out).rglob(f".*.tmp-{proc.pid}"):
            try:
                tmp.unlink()
            except OSError:
                pass


def _init_worker(threads: int = 1) -> None:
    """Worker initializer: the limits again (for grandchildren), numba's thread count, SIGINT
    ignored (the parent handles Ctrl-C), SIGTERM at its default (a forked worker would otherwise
    keep the handler of a parent's ``cpfw run``), and an end to the worker when its parent dies."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if hasattr(signal, "pthread_sigmask"):  # blocked since the spawn (sigint_ignored)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    os.environ.update(_limits(threads))
    _numba_follows_env()
    _limit_numba(threads)
    _exit_with_parent()


def _numba_follows_env() -> None:
    """Make numba's configuration agree with ``NUMBA_NUM_THREADS`` in this process's environment.

    numba reads the variable when it is imported and again at every compilation, and once its
    threading layer is up a compilation that finds another value fails ("Cannot set
    NUMBA_NUM_THREADS to a different value once the threads have been launched"). A forked
    worker has its parent's numba, configured from the parent's environment (by default every
    core), and the worker's limit in ``os.environ``: without this, every kernel the worker had to
    compile itself (one the parent's warm-up did not compile, with a cold cache) failed its cell.
    So numba's configuration is read again here, before the layer starts; where the layer is
    already up, the environment takes numba's value instead.
    """
    numba = sys.modules.get("numba")
    if numba is None:
        return
    if threads_launched():
        os.environ["NUMBA_NUM_THREADS"] = str(int(numba.config.NUMBA_NUM_THREADS))
    else:
        numba.core.config.reload_config()


def _exit_with_parent() -> None:
    """End this worker process as soon as its parent is gone (no orphans after a kill -9).

    On Linux the kernel kills it (``prctl(PR_SET_PDEATHSIG, SIGKILL)``), even inside a long
    compiled call; a daemon thread waiting on the parent's sentinel covers other platforms.
    """
    parent = multiprocessing.parent_process()
    if parent is None:
        return
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - no prctl: the thread does it
            pass
        if os.getppid() != parent.pid:  # the parent died before the prctl took effect
            os._exit(1)

    def watch() -> None:
        parent.join()  # returns when the parent's end of the pipe closes
        os._exit(1)

    threading.Thread(target=watch, name="cpfw-parent-watch", daemon=True).start()


def _limit_numba(threads: int = 1) -> None:
    try:
        import numba

        n = min(int(threads), int(numba.config.NUMBA_NUM_THREADS))
        if numba.get_num_threads() != n:
            numba.set_num_threads(n)
    except Exception:  # numba missing or its threading layer not up: nothing to limit
        pass


def thread_limits_here() -> tuple[dict[str, str | None], int]:
    """The thread-limit variables of this process and numba's thread count (run it in a worker
    to check that the limits were in place before numpy and numba were imported)."""
    import numba

    return {k: os.environ.get(k) for k in THREAD_LIMITS}, int(numba.config.NUMBA_NUM_THREADS)


def _dask_cells(spec_json: str, keys: list[CellKey], threads: int = 1, out: str | None = None):
    _limit_numba(threads)
    return run_cells_stored(spec_json, keys, threads, out)


#: Names of the native threads that do not forbid a fork: jemalloc's background threads (pyarrow's
#: allocator, imported with pandas), which jemalloc's own fork handlers take care of.
FORK_SAFE_THREADS = frozenset({"jemalloc_bg_thd"})

#: Environment variable that sets the workers' start method: ``auto`` (the default:
#: :func:`start_method`'s rule) or ``spawn`` (never fork).
START_METHOD_ENV = "CPFW_START_METHOD"


def _native_threads() -> list[str] | None:
    """Names of this process's OS threads other than the calling one and jemalloc's (Linux's
    ``/proc/self/task``), or None when they cannot be listed."""
    try:
        me = threading.get_native_id()
        names = []
        for tid in os.listdir("/proc/self/task"):
            if int(tid) == me:
                continue
            with open(f"/proc/self/task/{tid}/comm", encoding="utf-8", errors="replace") as f:
                name = f.read().strip()
            if name not in FORK_SAFE_THREADS:
                names.append(name)
        return names
    except (OSError, ValueError):
        return None


def fork_refusal() -> str:
    """Why worker processes may not be forked from this process now ("" when they may).

    Forking is safe when the process is single-threaded apart from jemalloc's background threads
    (a fork copies only the calling thread: a lock another thread held stays locked in the child),
    and numba's threading layer is not up: a child of a process that started GNU OpenMP is ended
    by numba at its first parallel kernel, and TBB does not survive a fork. A single OS thread
    also means a single-threaded BLAS (OpenBLAS starts its threads when numpy loads it, unless
    ``OPENBLAS_NUM_THREADS=1``). Only on Linux: macOS's system libraries do not support a fork
    without exec, and Windows has no fork.
    """
    if not sys.platform.startswith("linux"):
        return f"workers are spawned on {sys.platform}"
    if "fork" not in multiprocessing.get_all_start_methods():  # pragma: no cover
        return "this Python has no fork start method"
    if os.environ.get(START_METHOD_ENV, "auto") == "spawn":
        return f"{START_METHOD_ENV}=spawn"
    if threads_launched():
        return "numba's threading layer is up in this process (a parallel kernel ran here)"
    if threading.active_count() > 1:
        names = [t.name for t in threading.enumerate() if t is not threading.current_thread()]
        return f"other Python threads run: {', '.join(names)}"
    if threading.current_thread() is not threading.main_thread():
        return "called from a thread other than the main one"
    native = _native_threads()
    for _ in range(20):  # a thread just joined (a finished pool's) leaves the OS a moment later
        if not native:
            break
        time.sleep(0.005)
        native = _native_threads()
    if native is None:
        return "the threads of this process cannot be listed (/proc/self/task)"
    if native:
        return f"{len(native)} other native thread(s) run ({', '.join(sorted(set(native)))})"
    return ""


def start_method() -> str:
    """``"fork"`` when :func:`fork_refusal` finds no reason against it, else ``"spawn"``.

    ``CPFW_START_METHOD`` = ``auto`` (default) or ``spawn``; another value is a ParameterError.
    A forked worker starts with what the parent had loaded (cpfw, the plugins, the kernels the
    JIT warm-up compiled or loaded), so it costs milliseconds instead of the seconds a spawned
    worker spends importing (docs/performance.md#per-cell-overhead); the numbers are the same.
    """
    choice = os.environ.get(START_METHOD_ENV, "auto")
    if choice not in ("auto", "spawn"):
        raise ParameterError(START_METHOD_ENV, f"must be 'auto' or 'spawn', got {choice!r}")
    return "spawn" if fork_refusal() else "fork"


def _noop() -> None:
    return None


def process_pool(max_workers: int, threads: int = 1, method: str | None = None):
    """A ProcessPoolExecutor of ``max_workers`` workers; submit inside ``worker_env(threads)``.

    ``method``: ``"fork"``, ``"spawn"`` or None (:func:`start_method` decides, now). Forked
    workers are started here, at once, so that nothing the caller does later (a parallel kernel,
    a thread) can make the fork unsafe.
    """
    from concurrent.futures import ProcessPoolExecutor

    method = start_method() if method is None else method
    if method not in ("fork", "spawn"):
        raise ParameterError("start_method", f"must be 'fork' or 'spawn', got {method!r}")
    pool = ProcessPoolExecutor(
        max_workers=max_workers,
        mp_context=multiprocessing.get_context(method),
        initializer=_init_worker,
        initargs=(int(threads),),
    )
    if method == "fork":
        with worker_env(threads), sigint_ignored(), warnings.catch_warnings():
            # Python >= 3.12 warns of a fork in a process with threads; jemalloc's are the only ones
            warnings.filterwarnings("ignore", message=".*fork.*", category=DeprecationWarning)
            pool.submit(_noop)  # a fork-context pool starts every worker at its first submit
    return pool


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
    scheduler_timeout: float = 10.0,
    max_workers: int | None = None,
    threads: int = 1,
    out: str | os.PathLike | None = None,
) -> Iterator[tuple[CellKey, xr.Dataset]]:
    """Run ``keys`` and yield ``(key, Dataset)`` in completion order.

    ``threads``: numba threads of each cell's filter (docs/performance.md#threads); the numbers do
    not depend on it. A pool handed in keeps the thread count it was made with.

    ``out``: an output directory (made by :func:`cpfw.harness.store.prepare_dir`) where the
    process that computed a cell writes its file (atomically); the Dataset yielded is then its
    metrics alone. On a dask cluster given by a Client or an address the workers write the files
    too if they all see ``out`` (:func:`workers_see`: the same machine or a shared file system);
    otherwise the cells come back whole with their file unwritten and the caller writes those
    (``written(ds)`` says which).
    """
    if not keys:
        return
    threads = check_threads(threads)
    if threads is None:
        raise ParameterError("threads", "must be an int >= 1 in the harness, got None")
    if isinstance(executor, Executor):
        yield from _run_pool(spec_json, keys, executor, None if out is None else os.fspath(out))
        return
    out = None if out is None else os.fspath(out)
    if executor == "serial":
        for key in keys:
            yield key, run_cell_stored(spec_json, key, threads, out)
        return
    if executor == "processes":
        if max_workers is not None and int(max_workers) < 1:
            raise ParameterError("max_workers", f"must be >= 1, got {max_workers}")
        n = min(int(max_workers or _default_workers()), len(keys))
        yield from _run_processes(spec_json, keys, n, threads, out)
        return
    if executor == "dask" or _is_client(executor):
        # a LocalCluster started here shares this machine's folders; another cluster may not
        local = not _is_client(executor) and not scheduler
        yield from _run_dask(
            spec_json, keys, executor, scheduler, max_workers, scheduler_timeout, threads,
            out, local,
        )  # fmt: skip
        return
    if isinstance(executor, str) and "://" in executor:  # a scheduler address given directly
        yield from _run_dask(
            spec_json, keys, "dask", executor, max_workers, scheduler_timeout, threads, out
        )
        return
    raise ParameterError(
        "executor",
        f"must be one of {', '.join(EXECUTORS)}, a dask.distributed Client or a scheduler address; "
        f"got {executor!r}",
    )


#: Cells whose cost estimate (:func:`~.cells.cell_cost`, d_x N n_obs) is at most this go to a
#: worker in groups of up to :data:`BATCH_CELLS` (one round trip each instead of one a cell);
#: bigger cells go one by one.
SMALL_CELL_COST = 20_000.0
#: Most small cells to a task (with at least eight tasks a worker). 32 rather than 8 (issue 23,
#: round 5): a dask task costs the scheduler and the client several times a pool's round trip,
#: and 400 small cells on 2 dask workers took 2.4-2.9 ms of the calling process's CPU a cell in
#: 16 tasks against 3.6 ms in 50.
BATCH_CELLS = 32


def cell_batches(spec_json: str, keys: Sequence[CellKey], workers: int) -> list[list[CellKey]]:
    """``keys`` (in their order) cut into the tasks of a pool of ``workers`` processes.

    Consecutive small cells are grouped, at most :data:`BATCH_CELLS` to a task and with at
    least eight tasks a worker; a big cell is a task alone. A task's round trip (pickling,
    queues, the pool's threads) costs about 1 ms of CPU on a process pool and more on dask
    (docs/performance.md#per-cell-overhead). The last tasks get smaller (guided scheduling,
    docs/performance.md#per-cell-round-6-pool): once fewer than ``2 workers size`` small cells
    are left, a task takes a ``2 workers``-th of those left, down to an eighth of the full
    size (at least two cells), so that the workers end within a few cells of each other instead of up to a whole
    task apart. The grouping changes no number."""
    spec = _spec(spec_json)
    w = max(1, int(workers))
    size = max(1, min(BATCH_CELLS, len(keys) // (8 * w)))
    costs: dict[tuple, float] = {}  # a cell's cost does not depend on its run
    small = []
    for key in keys:
        point = (key.label, key.model_point, key.filter_point)
        if point not in costs:
            costs[point] = cell_cost(spec, key)
        small.append(size > 1 and costs[point] <= SMALL_CELL_COST)
    left = sum(small)  # small cells not yet in a task
    floor = min(size, max(2, size // 8))
    batches: list[list[CellKey]] = []
    group: list[CellKey] = []
    target = 0
    for key, is_small in zip(keys, small, strict=True):
        if not is_small:
            batches.append([key])
            continue
        if not group:
            target = min(size, max(floor, -(-left // (2 * w))))
        group.append(key)
        if len(group) == target:
            batches.append(group)
            left -= len(group)
            group = []
    if group:
        batches.append(group)
    return batches


def _run_processes(spec_json, keys, n, threads=1, out=None) -> Iterator[tuple[CellKey, xr.Dataset]]:
    from concurrent.futures import as_completed

    batches = cell_batches(spec_json, keys, n)
    pool = process_pool(n, threads)
    finished = False
    try:
        with worker_env(threads), sigint_ignored():  # spawned workers start in these submits
            futures = [pool.submit(run_cells_stored, spec_json, b, threads, out) for b in batches]
        for fut in as_completed(futures):
            yield from fut.result()
        finished = True
    finally:
        if not finished:  # interrupted, terminated or failed: do not wait for running cells
            stop_workers(pool, out)
        pool.shutdown(wait=True, cancel_futures=True)


def _run_pool(spec_json, keys, pool, out=None) -> Iterator[tuple[CellKey, xr.Dataset]]:
    """The cells of ``keys`` on a pool handed in (``cpfw tune`` keeps one for its trials), the
    small ones in batches as :func:`_run_processes` does (:func:`cell_batches`); closing the
    iterator cancels the batches not yet started (a pruned trial)."""
    from concurrent.futures import as_completed

    workers = getattr(pool, "_max_workers", None) or _default_workers()
    batches = cell_batches(spec_json, keys, workers)
    with worker_env():  # a pool starts its workers during submits
        futures = [pool.submit(run_cells_stored, spec_json, b, 1, out) for b in batches]
    try:
        for fut in as_completed(futures):
            yield from fut.result()
    finally:
        for fut in futures:
            fut.cancel()


def _is_client(obj: Any) -> bool:
    return type(obj).__name__ == "Client" and hasattr(obj, "submit") and hasattr(obj, "scheduler")


def _connect(scheduler: str, timeout: float):
    """A ``distributed.Client`` of ``scheduler``; no answer within ``timeout`` s is an error."""
    from distributed import Client

    if not (isinstance(timeout, int | float) and 0 < timeout < float("inf")):
        raise ParameterError(
            "scheduler_timeout", f"must be a positive number of seconds, got {timeout!r}"
        )
    try:
        return Client(scheduler, timeout=float(timeout))
    except (OSError, TimeoutError) as exc:
        raise SchedulerUnreachableError(
            f"the dask scheduler at {scheduler} could not be reached within {timeout:g} s "
            f"({type(exc).__name__}): check the address and that the scheduler runs, or give "
            "a longer --scheduler-timeout"
        ) from exc


#: dask settings of the LocalCluster cpfw starts: no statistical profiler in the workers (a
#: thread that samples every thread's stack every 10 ms), and the event loops' health tick and
#: system monitor every 1 s and 5 s instead of 20 ms and 500 ms: each wakes a worker's event
#: loop, which takes the GIL from the thread running the cells (docs/performance.md#targets-amd).
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
}


def local_cluster(max_workers: int | None, threads: int = 1):
    """A dask LocalCluster on this machine: ``max_workers`` single-threaded worker processes
    (default: one per core), started with the thread limits (numba: ``threads``) and
    :data:`LOCAL_CLUSTER_CONFIG`."""
    import dask
    from distributed import LocalCluster

    with worker_env(threads), dask.config.set(LOCAL_CLUSTER_CONFIG):
        return LocalCluster(
            n_workers=int(max_workers or _default_workers()),
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        )


def _read_probe(path: str) -> str | None:
    try:
        with open(path, encoding="ascii") as f:
            return f.read()
    except OSError:
        return None


def workers_see(client, out: str) -> bool:
    """Whether every worker of ``client`` sees the folder ``out`` as this process does (the
    same machine, or a shared file system): a file with a random token is written there and
    each worker reads it back. Then the workers write their cells' files themselves."""
    import secrets

    token = secrets.token_hex(16)
    path = os.path.join(out, f".cpfw-probe-{token}")
    try:
        with open(path, "w", encoding="ascii") as f:
            f.write(token)
        seen = client.run(_read_probe, path)
    except Exception:  # noqa: BLE001 - no answer, no file: this process writes the cells
        return False
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)
    return bool(seen) and all(v == token for v in seen.values())


def _run_dask(
    spec_json,
    keys,
    executor,
    scheduler,
    max_workers,
    scheduler_timeout=10.0,
    threads=1,
    out=None,
    local=False,
):
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - the extra is installed in development
        raise ParameterError("executor", "dask needs the extra: pip install 'cpfw[dask]'") from None
    owned: list = []
    if _is_client(executor):
        client = executor
    elif scheduler:
        client = _connect(scheduler, scheduler_timeout)
        owned.append(client)
    else:
        cluster = local_cluster(max_workers, threads)
        client = Client(cluster)
        owned += [client, cluster]
    try:
        import hashlib
        import secrets

        if out is not None and not local and not workers_see(client, out):
            out = None  # the cells come back whole and the caller writes them
        # the spec's digest names the tasks on the dashboard; the call's own token keeps a
        # second run of the same spec on this client (another ``out``, say) from being given
        # the first run's results, which the scheduler may still hold under the same key
        tag = f"{hashlib.sha1(spec_json.encode()).hexdigest()[:10]}-{secrets.token_hex(4)}"
        try:
            n_workers = len(client.scheduler_info()["workers"])
        except Exception:  # noqa: BLE001 - an old scheduler: no batches
            n_workers = len(keys)
        futures = []
        for batch in cell_batches(spec_json, keys, max(1, n_workers)):
            k = batch[0]
            pts = "-".join(map(str, k.model_point + k.filter_point))
            futures.append(
                client.submit(
                    _dask_cells,
                    spec_json,
                    batch,
                    threads,
                    out,
                    key=f"cpfw-{tag}-{k.label}-r{k.run}-p{pts}-n{len(batch)}",
                    pure=False,
                )
            )
        for fut in as_completed(futures):
            yield from fut.result()
    finally:
        for obj in owned:
            obj.close()
