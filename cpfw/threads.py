"""Threads for one filter (docs/performance.md#threads).

The fused numba kernels run their particles on several threads (``numba.prange``). A filter's
``threads`` picks how many: an int, or None for the process default, which is every core numba may
use (``NUMBA_NUM_THREADS``, by default the machine's cores) unless :func:`default_threads` says
otherwise. The harness runs each cell with one thread (or ``cpfw run --threads``), so worker
processes and threads never stack. The numbers never depend on the thread count: each particle
draws from its own stream (:mod:`cpfw.streams`).

Threads never make a run slower (docs/performance.md#threads-under-load): a kernel opens one
parallel region per window (or per tile), never per step; a region with less work than
:data:`MIN_PARALLEL_WORK` runs on the calling thread alone (:func:`region_threads`); and OpenMP's
idle threads sleep instead of spinning (``OMP_WAIT_POLICY=PASSIVE`` unless the environment sets
it), so that threads waiting for work do not take the cores from other processes.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from .errors import ParameterError

__all__ = [
    "MIN_PARALLEL_WORK",
    "default_threads",
    "launch_deferred",
    "threads_launched",
    "max_threads",
    "region_threads",
    "resolve_threads",
    "serial_region",
    "window_call",
    "thread_limit",
]

# libgomp (numba's OpenMP layer) reads this when numba first loads it, at the first parallel call:
# idle threads then sleep at once instead of spinning for about 300,000 iterations, which on a
# loaded machine took the cores from other processes (docs/performance.md#threads-under-load).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

#: Fewest units of work (particles x components x steps) in one parallel region for it to run
#: on more than one thread: below it, waking a second thread costs more than it saves (measured
#: crossover of Lorenz-96's fused Euler-Maruyama window, docs/performance.md#threads-under-load).
MIN_PARALLEL_WORK = 250_000

_local = threading.local()


def max_threads() -> int:
    """The most threads numba may run in this process (``numba.config.NUMBA_NUM_THREADS``)."""
    import numba

    return int(numba.config.NUMBA_NUM_THREADS)


def check_threads(threads: int | None, name: str = "threads") -> int | None:
    """``threads`` as None or an int in 1..max_threads(), else a ParameterError naming ``name``."""
    if threads is None:
        return None
    if isinstance(threads, bool | np.bool_) or not isinstance(threads, int | np.integer):
        raise ParameterError(name, f"must be None or an int >= 1, got {threads!r}")
    n = int(threads)
    top = max_threads()
    if not 1 <= n <= top:
        raise ParameterError(
            name,
            f"must be between 1 and {top} (NUMBA_NUM_THREADS, the threads numba may use here), "
            f"got {n}",
        )
    return n


def resolve_threads(threads: int | None) -> int:
    """The thread count for ``threads``: the int itself, or (None) the current default."""
    n = check_threads(threads)
    if n is not None:
        return n
    return getattr(_local, "default", None) or max_threads()


@contextlib.contextmanager
def default_threads(threads: int | None) -> Iterator[None]:
    """Within the block, filters with ``threads=None`` in this thread use ``threads`` (None: all)."""
    n = check_threads(threads)
    old = getattr(_local, "default", None)
    _local.default = n
    try:
        yield
    finally:
        _local.default = old


def threads_launched() -> bool:
    """Whether numba's threading layer is up in this process (a parallel kernel ran, or numba's
    thread count was read or set); ``numba.threading_layer()`` raises ValueError before that."""
    import numba

    try:
        numba.threading_layer()
    except ValueError:
        return False
    return True


@contextlib.contextmanager
def launch_deferred() -> Iterator[None]:
    """Within the block, :func:`thread_limit` and :func:`region_threads` leave numba's threading
    layer down in this thread if it is not up yet (they would start it to read the thread count).

    For the harness's throwaway JIT warm-up before worker processes are forked
    (docs/performance.md#per-cell-overhead): a process whose layer is up cannot fork workers that
    run parallel kernels (GNU OpenMP is not fork-safe; numba ends such a child). Kernels with a
    serial twin run it in the block (:func:`serial_region`); another parallel kernel called in
    the block still starts the layer itself, on numba's default thread count. The numbers do not
    depend on it.
    """
    old = getattr(_local, "defer", False)
    _local.defer = True
    try:
        yield
    finally:
        _local.defer = old


def _deferred() -> bool:
    return getattr(_local, "defer", False) and not threads_launched()


@contextlib.contextmanager
def thread_limit(threads: int | None) -> Iterator[int]:
    """Run numba's parallel kernels called in the block on ``resolve_threads(threads)`` threads.

    numba's thread count is local to the calling thread; the old value comes back afterwards.
    Inside :func:`launch_deferred` with numba's threading layer still down, numba is not touched.
    """
    import numba

    n = resolve_threads(threads)
    if _deferred():
        yield n
        return
    old = numba.get_num_threads()
    if n != old:
        numba.set_num_threads(n)
    try:
        yield n
    finally:
        if n != old:
            numba.set_num_threads(old)


def serial_region(work: float) -> bool:
    """Whether a parallel region of ``work`` units runs on the calling thread alone, so that a
    kernel's serial twin (the same numbers bit for bit) can run it without numba's threading
    layer: ``work`` < MIN_PARALLEL_WORK, or inside :func:`launch_deferred` with the layer still
    down, or numba's thread count here is 1. Never starts the layer itself.

    Kernels of a model the harness prepares in the calling process (a spin-up, ``simulate``'s
    one-particle windows, the JIT warm-up) take this path, so that the process can still fork its
    workers (docs/performance.md#per-cell-overhead).
    """
    if work < MIN_PARALLEL_WORK:
        return True
    if not threads_launched():
        return getattr(_local, "defer", False)
    import numba

    return numba.get_num_threads() == 1


def window_call(work: float, parallel: Callable, serial: Callable, *args: Any) -> Any:
    """``serial(*args)`` when :func:`serial_region` says ``work`` runs on one thread (the serial
    twin: the same numbers bit for bit, numba's threading layer left down), else
    ``parallel(*args)`` inside :func:`region_threads`."""
    if serial_region(work):
        return serial(*args)
    with region_threads(work):
        return parallel(*args)


@contextlib.contextmanager
def region_threads(work: float) -> Iterator[int]:
    """Run the parallel region called in the block on one thread if ``work`` < MIN_PARALLEL_WORK.

    ``work``: the region's particles x components x steps (e.g. N d_x J for a window). Otherwise
    the region keeps numba's current thread count (set by :func:`thread_limit`). Yields the count.
    """
    import numba

    if _deferred():
        yield 1
        return
    old = numba.get_num_threads()
    if old == 1 or work >= MIN_PARALLEL_WORK:
        yield old
        return
    numba.set_num_threads(1)
    try:
        yield 1
    finally:
        numba.set_num_threads(old)
