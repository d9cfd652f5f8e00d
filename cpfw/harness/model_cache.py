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

A cell's copy is made by a :func:`plain_copier` of a pristine prototype (the kept pickle loaded once
and never handed out) when the model is made of plain parts only (numbers, strings, numpy arrays,
lists, tuples, dicts, sets and instances of classes that pickle by their ``__dict__``): the
state ``pickle.loads`` would give, each array a new one in pickle's memory order, the shared
objects shared, without pickle's decoding (docs/performance.md#per-cell-round-8). A model with
any other part (a class of its own pickling, ``__slots__``, an array of objects) is loaded from
its pickle as before.
"""

from __future__ import annotations

import copyreg
import functools
import pickle
import sys
import time
import types
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["cell_model", "clear", "same", "plain_copier", "NotPlain"]

#: (spec hash, model point, factory) -> the pickled model, or None when it must be built for every cell.
_MODELS: dict[tuple[str, tuple[int, ...]], bytes | None] = {}
#: The same keys -> a plain_copier of the model loaded from its pickle (a copy per cell).
_PROTOTYPES: dict[tuple, Callable[[], Any]] = {}
#: Bytes of pickled models kept at most (a big model is a big cell: its build does not matter).
MAX_BYTES = 16 * 2**20
#: Loads timed at most against the build when deciding whether a model is cheaper to copy.
LOAD_TRIES = 5
_size = [0]


def clear() -> None:
    """Forget every kept model (tests; a long-lived process that wants the memory back)."""
    _MODELS.clear()
    _PROTOTYPES.clear()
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
        copier = _PROTOTYPES.get(key)
        return copier() if copier is not None else pickle.loads(blob)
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
        proto = _prototype(blob)
        if proto is not None:
            _PROTOTYPES[key] = proto
    return model


def _prototype(blob: bytes) -> Callable[[], Any] | None:
    """A :func:`plain_copier` of the model of ``blob`` (loaded here, never handed out) for each
    cell's copy, or None when the model is not made of plain parts or its copy is not the state
    of its pickle (:func:`same`, and each array's memory order and flags)."""
    try:
        copier = plain_copier(pickle.loads(blob))
        copy = copier()
    except NotPlain:
        return None
    loaded = pickle.loads(blob)
    if not (same(copy, loaded) and _layouts(copy) == _layouts(loaded)):
        return None
    return copier


def _layouts(obj: Any) -> list[tuple]:
    """Each array's (shape, strides, dtype, writeable) in ``obj``'s state, in a fixed order."""
    found: list[tuple] = []
    seen: set[int] = set()

    def walk(x: Any) -> None:
        if id(x) in seen:
            return
        seen.add(id(x))
        if type(x) is np.ndarray:
            found.append((x.shape, x.strides, x.dtype.str, x.flags.writeable))
        elif type(x) in (list, tuple, set, frozenset):
            for v in x if type(x) in (list, tuple) else sorted(x, key=repr):
                walk(v)
        elif type(x) is dict:
            for k, v in x.items():
                walk(k)
                walk(v)
        elif hasattr(x, "__dict__") and not isinstance(x, type | types.ModuleType):
            walk(vars(x))

    walk(obj)
    return found


class NotPlain(TypeError):
    """A part of an object that :func:`plain_copier` does not copy (it is pickled instead)."""


#: Immutable parts a copy shares (pickle makes equal new ones, or the same object for classes,
#: functions and modules, which it pickles by reference).
_SHARED = (
    str, bytes, int, float, bool, complex, type(None), np.generic, type, types.FunctionType,
    types.BuiltinFunctionType, types.ModuleType, np.ufunc,
)  # fmt: skip

#: Per class: whether its instances pickle by their ``__dict__`` alone (cls.__new__, then the
#: state into ``__dict__``), as a class without pickling methods, slots or a ``copyreg`` entry does.
_PLAIN_CLASSES: dict[type, bool] = {}


def _plain_class(cls: type) -> bool:
    got = _PLAIN_CLASSES.get(cls)
    if got is None:
        got = (
            cls not in copyreg.dispatch_table
            and cls.__reduce_ex__ is object.__reduce_ex__
            and cls.__reduce__ is object.__reduce__
            and getattr(cls, "__getstate__", object.__getstate__) is object.__getstate__
            and not hasattr(cls, "__setstate__")
            and not hasattr(cls, "__getnewargs_ex__")
            and not hasattr(cls, "__getnewargs__")
            and cls.__new__ is object.__new__
            and all(not getattr(c, "__slots__", ()) for c in cls.__mro__)
            and "__dict__" in dir(cls)
        )
        _PLAIN_CLASSES[cls] = got
    return got


def plain_copier(obj: Any) -> Callable[[], Any]:
    """A function that returns a new copy of ``obj`` on each call, with the state
    ``pickle.loads(pickle.dumps(obj))`` gives, for an object made of plain parts.

    Numpy arrays (numbers, any shape) are copied into new arrays with pickle's memory order
    (Fortran when the array is Fortran- and not C-contiguous, else C), writeable; lists, dicts,
    sets, tuples and instances of plain classes (no pickling methods, ``__new__`` or slots of
    their own) are new ones with their parts copied; numbers, strings, numpy scalars, classes,
    functions and modules are shared (immutable; pickle makes equal ones, or pickles the same
    class or function by reference). ``obj`` is walked once here: a call only copies. Raises
    :class:`NotPlain` for any other part, or for a mutable part reached twice (pickle's memo
    would make one copy of it; this copier would make two)."""
    seen: set[int] = set()

    def plan(x: Any) -> tuple[bool, Callable[[], Any] | None]:
        # (immutable, copier); an immutable part is shared: its copier is None
        cls = type(x)
        if cls in _SHARED or (isinstance(x, _SHARED) and issubclass(cls, np.generic | type)):
            return True, None
        if cls is tuple:
            parts = [plan(v) for v in x]
            if all(immutable for immutable, _ in parts):
                return True, None
            fs = [(f, v) for (_, f), v in zip(parts, x, strict=True)]
            return False, lambda: tuple(v if f is None else f() for f, v in fs)
        if id(x) in seen:
            raise NotPlain(f"a {cls.__qualname__} reached twice")
        seen.add(id(x))
        if cls is np.ndarray:
            if x.dtype.hasobject:
                raise NotPlain(f"an array of {x.dtype}")
            order = "F" if x.flags.f_contiguous and not x.flags.c_contiguous else "C"
            return False, functools.partial(x.copy, order=order)
        if cls is list or cls is set:
            parts = [plan(v) for v in x]
            if all(immutable for immutable, _ in parts):
                return False, x.copy
            if cls is set:
                raise NotPlain("a set of mutable parts")
            fs = [(f, v) for (_, f), v in zip(parts, x, strict=True)]
            return False, lambda: [v if f is None else f() for f, v in fs]
        if cls is frozenset:
            if all(plan(v)[0] for v in x):
                return True, None
            raise NotPlain("a frozenset of mutable parts")
        if cls is dict:
            return False, dict_plan(x)
        if _plain_class(cls):
            state = dict_plan(x.__dict__)
            new = object.__new__

            def instance() -> Any:
                got = new(cls)
                got.__dict__.update(state())
                return got

            return False, instance
        raise NotPlain(f"a {cls.__module__}.{cls.__qualname__}")

    def dict_plan(d: dict) -> Callable[[], dict]:
        if not all(plan(k)[0] for k in d):
            raise NotPlain("a dict with mutable keys")
        parts = [(k, *plan(v), v) for k, v in d.items()]
        if all(immutable for _, immutable, _, _ in parts):
            return d.copy
        fs = [(k, f, v) for k, _, f, v in parts]
        return lambda: {k: v if f is None else f() for k, f, v in fs}

    return plan(obj)[1] or (lambda: obj)


#: The other stream of the second build (any stream other than the cells' would do).
_OTHER_STREAM = (2026, 12, 17)


def _keepable(model: Any, built: float, build) -> bytes | None:
    """The pickle of a fresh ``model`` if it loads as an equal, cheap copy and ``build(rng)`` on
    another stream gives an equal model too, else None (equal: :func:`same`)."""
    try:
        blob = pickle.dumps(model, protocol=pickle.HIGHEST_PROTOCOL)
        if _size[0] + len(blob) > MAX_BYTES:
            return None
        # the best of up to LOAD_TRIES loads: one load preempted by another process (a busy
        # machine) must not make a model that loads in a tenth of its build look slower
        for _ in range(LOAD_TRIES):
            t0 = time.perf_counter()
            copy = pickle.loads(blob)
            loaded = time.perf_counter() - t0
            if loaded < built:
                break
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
