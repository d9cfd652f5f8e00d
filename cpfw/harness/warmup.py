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

__all__ = ["warm_up"]

_WARM: set[tuple] = set()


def warm_up(spec: Any, key: Any, model: Any, data: Any) -> float:
    """Run two cycles of a throwaway copy of ``key``'s filter once per process; seconds spent."""
    from .cells import make_filter_for

    tag = (spec.hash, key.label, key.model_point, key.filter_point)
    if tag in _WARM:
        return 0.0
    t0 = time.perf_counter()
    y = data["y"].sel(time=model.times[1:3], method="nearest", tolerance=1e-9).values
    try:
        filt = make_filter_for(spec, key, model)
        for z in y:
            filt.predict(z)
            filt.update(z)
    except Exception:  # noqa: BLE001 - the timed run itself reports any fault of the filter
        pass
    _WARM.add(tag)
    return time.perf_counter() - t0
