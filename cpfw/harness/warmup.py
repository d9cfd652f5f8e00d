"""JIT warm-up of a cell, so that ``runtime`` measures filtering and not compilation.

numba compiles (or loads from its cache) a kernel the first time a process calls it; that cost
(up to seconds) would otherwise land in the first cell each worker runs. Before a cell is timed,
:func:`warm_up` runs two observation cycles of a throwaway copy of the cell's filter on the cell's
model and data, once per process and (filter, sweep point): the copy is built by the same
factory with the same keyed stream (a fresh Generator from the same SeedSequence), so the real
filter draws exactly the numbers it would draw without the warm-up. The warm-up's wall time is
recorded as ``compile_time`` (0 when the process was already warm); see
docs/architecture.md#results. Per-model preparations the warm-up triggers (such as a prepared
observation matrix cached on the model) then also fall outside ``runtime``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

__all__ = ["warm_up", "warm_before_workers"]

_WARM: set[tuple] = set()


def warm_up(spec: Any, key: Any, model: Any, y: Any, spec_hash: str | None = None) -> float:
    """Run two cycles of a throwaway copy of ``key``'s filter once per process; seconds spent.

    ``y``: the cell's observations on t_0..t_M, an (M + 1, d_y) array (row 0, t_0, unused);
    ``spec_hash``: ``spec.hash`` when the caller has it already.
    """
    from ..scores import warm_scores
    from .cells import make_filter_for

    tag = (spec_hash or spec.hash, key.label, key.model_point, key.filter_point)
    if tag in _WARM:
        return 0.0
    t0 = time.perf_counter()
    try:
        warm_scores()  # the calibration scores' kernel, once per process
        filt = make_filter_for(spec, key, model)
        for z in np.asarray(y, dtype=float)[1:3]:
            filt.predict(z)
            filt.update(z)
    except Exception:  # noqa: BLE001 - the timed run itself reports any fault of the filter
        pass
    _WARM.add(tag)
    return time.perf_counter() - t0


def warm_before_workers(spec: Any, keys: list, threads: int = 1) -> float:
    """Compile (or load) the kernels of the filters of ``keys`` in this process, once, before
    worker processes start; seconds spent.

    With a cold numba cache every worker would compile the same kernels at the same time (a cold
    ``cpfw reproduce --quick`` spent 39 % of its wall compiling, twice over, issue 23). Here the
    cheapest cell of each filter label runs :func:`warm_up` on the first two observations of its
    data; numba writes its cache and the workers load it. No number changes: the warm-up's filter
    is a throwaway copy on its own keyed stream, and the data are simulated from the cell's own
    stream. A fault is left to the cell itself to report.

    numba's threading layer stays down unless a parallel kernel runs
    (:func:`cpfw.threads.launch_deferred`), so that local workers can then be forked with the
    loaded kernels instead of spawned (:func:`cpfw.harness.executors.start_method`).
    """
    from ..simulate import simulate_arrays
    from ..threads import default_threads, launch_deferred
    from .cells import _observed_data, cell_cost, data_streams

    t0 = time.perf_counter()
    cheapest: dict[str, Any] = {}
    for key in keys:
        best = cheapest.get(key.label)
        if best is None or cell_cost(spec, key) < cell_cost(spec, best):
            cheapest[key.label] = key
    for key in cheapest.values():
        try:
            with default_threads(threads), launch_deferred():
                if spec.data:
                    model, data = _observed_data(spec, key.model_point, key.run)
                    y = data["y"].values
                else:
                    from .model_cache import cell_model

                    model_ss, sim_ss = data_streams(spec.seed, key.model_point, key.run)
                    model = cell_model(spec, spec.hash, key.model_point, model_ss)
                    _, y = simulate_arrays(model, np.random.default_rng(sim_ss), until=2)
                warm_up(spec, key, model, y)
        except Exception:  # noqa: BLE001 - the cell reports its own fault
            pass
    return time.perf_counter() - t0
