"""A cell's model, built once per (spec, model sweep point) in a process when that is safe.

Every cell of a (model sweep point, run) builds its model with ``rng`` a Generator on the
model stream of that point and run (:func:`~.cells.data_streams`). Many models draw nothing
from it (``linear_gaussian``: its matrices are parameters), so the models of all runs of a sweep
point are the same; building one (the plugin factory, its checks, Cholesky factors) cost about
1 ms of a small cell's 12 ms (issue 23). :func:`cell_model` builds the model of the first cell
of a sweep point and, when that build left the stream untouched, keeps a pickled copy of it:
later cells of the point get their own copy (``pickle.loads``, 0.08 ms), never a shared object,
so a filter that changes its model changes that cell's copy only.

The build is taken to be a function of the model's parameters alone when, after it, the
Generator's state is unchanged (no draw), no child stream was spawned from the SeedSequence,
neither the Generator, its bit generator nor the SeedSequence gained a reference (the model did
not keep the stream to draw from later), and a second build on another stream pickles to the
same bytes (a model that read its stream some other way, a jumped or copied bit generator, would
differ). A model whose build touches the stream (Lorenz-96's spin-up, a random H) is built for
every cell, as before. Models that do not pickle, pickle to different bytes each time, or load
slower than they build are built for every cell too. None of this changes a number: a copy has
the same arrays, bit for bit, as a new build.
"""

from __future__ import annotations

import pickle
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["cell_model", "clear", "same"]

#: (spec hash, model point, factory) -> the pickled model, or None when it must be built for every cell.
_MODELS: dict[tuple[str, tuple[int, ...]], bytes | None] = {}
#: Bytes of pickled models kept at most (a big model is a big cell: its build does not matter).
MAX_BYTES = 16 * 2**20
_size = [0]


def clear() -> None:
    """Forget every kept model (tests; a long-lived process that wants the memory back)."""
    _MODELS.clear()
    _size[0] = 0


def _stream_state(ss: np.random.SeedSequence, gen: np.random.Generator) -> tuple:
    bg = gen.bit_generator
    # getrefcount's own argument is one of the references: the same +1 before and after
    return (
        bg.state,
        ss.n_children_spawned,
        sys.getrefcount(gen),
        sys.getrefcount(bg),
        sys.getrefcount(ss),
    )


def cell_model(
    spec: Any,
    spec_hash: str,
    model_point: tuple[int, ...],
    model_ss: np.random.SeedSequence | Callable[[], np.random.SeedSequence],
) -> Any:
    """The model of ``model_point`` of ``spec`` whose random parts come from ``model_ss`` (the
    model stream of a cell's (sweep point, run), or a function that makes it, called only when
    the model is built): a copy of the point's model when its build draws nothing from the
    stream (module docstring), else a new build."""
    import cpfw

    from ..registry import get_registry

    name = spec.model["name"]  # spec.model_params' name; its params only for a build
    # the factory too: a plugin registered again under the same name is another model
    key = (spec_hash, tuple(model_point), get_registry().get("models", name).factory)
    try:
        blob = _MODELS.get(key, b"")
    except TypeError:  # an unhashable factory
        key, blob = None, None
    if blob:
        return pickle.loads(blob)
    _, params = spec.model_params(model_point)
    if callable(model_ss):
        model_ss = model_ss()
    gen = np.random.default_rng(model_ss)
    if blob is None:  # known to draw from its stream, or not to copy well
        return cpfw.make_model(name, rng=gen, **params)
    before = _stream_state(model_ss, gen)
    t0 = time.perf_counter()
    model = cpfw.make_model(name, rng=gen, **params)
    built = time.perf_counter() - t0
    blob = None
    if _stream_state(model_ss, gen) == before:
        blob = _keepable(model, built, lambda rng: cpfw.make_model(name, rng=rng, **params))
    if len(_MODELS) >= 1024:
        clear()
    _MODELS[key] = blob
    if blob is not None:
        _size[0] += len(blob)
    return model


#: The other stream of the second build (any stream other than the cells' would do).
_OTHER_STREAM = (2026, 12, 17)


def _keepable(model: Any, built: float, build) -> bytes | None:
    """The pickle of a fresh ``model`` if it loads as an equal, cheap copy and ``build(rng)`` on
    another stream gives an equal model too, else None (equal: :func:`same`)."""
    try:
        blob = pickle.dumps(model, protocol=pickle.HIGHEST_PROTOCOL)
        if _size[0] + len(blob) > MAX_BYTES:
            return None
        t0 = time.perf_counter()
        copy = pickle.loads(blob)
        loaded = time.perf_counter() - t0
        if not same(copy, model):
            return None  # a pickle that does not come back equal is not a copy
        if not same(build(np.random.default_rng(np.random.SeedSequence(_OTHER_STREAM))), model):
            return None  # the build depends on its stream after all
    except Exception:  # noqa: BLE001 - a model that does not pickle (or build twice) is built every time
        return None
    return blob if loaded < built else None


_LEAVES = (str, bytes, int, bool, complex, type(None))


def same(a: Any, b: Any, _depth: int = 0) -> bool:
    """Whether ``a`` and ``b`` hold the same state: the same types, arrays of the same dtype,
    shape and bytes, equal scalars (NaN equal to NaN), containers and instance attributes
    compared item by item; anything else (functions, classes, modules) must be the same
    object. Too deep a structure is not compared (False)."""
    if a is b:
        return True
    if type(a) is not type(b) or _depth > 40:
        return False
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, np.generic):
        return a.dtype == b.dtype and a.tobytes() == b.tobytes()
    if isinstance(a, float):
        return a == b or (a != a and b != b)
    if isinstance(a, _LEAVES):
        return a == b
    d = _depth + 1
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same(x, y, d) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return list(a) == list(b) and all(same(a[k], b[k], d) for k in a)
    if isinstance(a, set | frozenset):
        return a == b
    state_a, state_b = getattr(a, "__dict__", None), getattr(b, "__dict__", None)
    slots = [n for c in type(a).__mro__ for n in getattr(c, "__slots__", ())]
    if state_a is None and not slots:
        return False  # an object whose state cannot be read: not taken for a copy
    missing = object()
    return same(state_a, state_b, d) and all(
        same(getattr(a, n, missing), getattr(b, n, missing), d) for n in slots
    )
