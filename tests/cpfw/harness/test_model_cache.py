"""A cell's model built once per (spec, model sweep point) when its build draws nothing from its
stream (issue 23, item 3, round 5): each cell gets its own copy, equal to a new build; a model
whose build reads its stream in any way is built for every cell; the numbers and the files'
checksums are those of a build per cell."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr
from cpfw_plugins.models.linear_gaussian import LinearGaussian

import cpfw
from cpfw.harness import cell_keys, load_spec, model_cache
from cpfw.harness.cells import data_streams


class RandomH(LinearGaussian):
    """H drawn from the model stream at build time: every run has its own model."""

    def __init__(self, *, rng=0, n_obs: int = 4):
        super().__init__(H=np.random.default_rng(rng).standard_normal((1, 2)), n_obs=n_obs)


class LaterDraw(LinearGaussian):
    """Keeps the Generator and draws from it later (the initial truth): per run."""

    def __init__(self, *, rng=0, n_obs: int = 4):
        super().__init__(n_obs=n_obs)
        self.rng = rng

    def initial_truth(self, rng):
        return self.rng.standard_normal(self.d_x)


class Jumped(LinearGaussian):
    """Reads its stream without drawing from it (a jumped copy of the bit generator)."""

    def __init__(self, *, rng=0, n_obs: int = 4):
        offset = np.random.Generator(rng.bit_generator.jumped()).standard_normal(2)
        super().__init__(m0=offset, n_obs=n_obs)


class Plugin:
    @cpfw.hookimpl
    def cpfw_models(self):
        return [
            cpfw.PluginSpec("mc_random_h", RandomH, "H drawn at build"),
            cpfw.PluginSpec("mc_later_draw", LaterDraw, "draws from its kept stream later"),
            cpfw.PluginSpec("mc_jumped", Jumped, "reads a jumped bit generator"),
        ]


@pytest.fixture
def registered():
    plugin = Plugin()
    cpfw.register(plugin)
    model_cache.clear()
    yield
    cpfw.unregister(plugin)
    model_cache.clear()


@pytest.fixture
def builds(monkeypatch):
    """Counts the model builds of the cache (cpfw.make_model)."""
    count = {"n": 0}
    real = cpfw.make_model

    def counting(*args, **kwargs):
        count["n"] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(cpfw, "make_model", counting)
    return count


def _spec(model: str):
    return load_spec(
        {
            "seed": 5,
            "n_runs": 3,
            "model": {"name": model, "n_obs": 4},
            "filters": {"PF": {"filter": "bootstrap", "N": 16}},
        }
    )


def _models(spec, runs):
    return [
        model_cache.cell_model(spec, spec.hash, (), data_streams(spec.seed, (), run)[0])
        for run in runs
    ]


def _fresh(spec, run):
    model_ss, _ = data_streams(spec.seed, (), run)
    name, params = spec.model_params(())
    return cpfw.make_model(name, rng=np.random.default_rng(model_ss), **params)


def test_a_model_that_draws_nothing_is_built_once_and_each_cell_gets_its_own_copy(
    registered, builds
):
    spec = _spec("linear_gaussian")
    models = _models(spec, range(4))
    assert builds["n"] == 2  # the first cell's build and the check on another stream
    assert len({id(m) for m in models}) == 4  # never a shared object
    fresh = _fresh(spec, 3)
    for m in models:
        assert model_cache.same(m, fresh)
    # a filter that changes its model changes that cell's copy only
    models[0].A[0, 0] = 99.0
    models[1].A[0, 0] = 98.0
    (later,) = _models(spec, [5])
    np.testing.assert_array_equal(later.A, fresh.A)
    assert model_cache.same(later, fresh)


@pytest.mark.parametrize("name", ["mc_random_h", "mc_later_draw", "mc_jumped"])
def test_a_model_that_reads_its_stream_is_built_for_every_cell(registered, builds, name):
    spec = _spec(name)
    models = _models(spec, range(3))
    assert builds["n"] >= 3
    for run, m in enumerate(models):
        assert model_cache.same(m, _fresh(spec, run)) or name == "mc_later_draw"
    if name == "mc_later_draw":  # the kept streams are each run's own
        draws = [m.initial_truth(None) for m in models]
        assert not np.array_equal(draws[0], draws[1])
    else:  # each run's own model
        assert not model_cache.same(models[0], models[1])


def _swap_plugin(B):
    class Swap(LinearGaussian):
        def __init__(self, *, rng=0, n_obs: int = 4):
            super().__init__(B=B, n_obs=n_obs)

    class SwapPlugin:
        @cpfw.hookimpl
        def cpfw_models(self):
            return [cpfw.PluginSpec("mc_swap", Swap, "B given")]

    return SwapPlugin()


def test_a_model_registered_again_under_its_name_is_not_taken_from_the_cache(registered):
    spec = _spec("mc_swap")  # the same spec (and hash) for both factories
    for B in (0.5 * np.eye(2), np.eye(2)):
        plugin = _swap_plugin(B)
        cpfw.register(plugin)
        try:
            models = _models(spec, range(3))
        finally:
            cpfw.unregister(plugin)
        for m in models:
            np.testing.assert_array_equal(m.B, B)


def _cell_digests(out):
    """Each cell file's variable checksums (the wall times left out), its own checked first."""
    from cpfw.harness.integrity import verify

    digests = {}
    for path in sorted((out / "cells").glob("*.nc")):
        with xr.open_dataset(path, engine="netcdf4") as ds:
            assert verify(ds) == ""
            digests[path.name] = {
                v: ds[v].attrs["sha256"]
                for v in (*ds.data_vars, *ds.coords)
                if v not in ("runtime", "compile_time")
            }
    return digests


def test_cells_on_copies_give_the_numbers_and_files_of_a_build_per_cell(
    tmp_path, monkeypatch, registered
):
    spec = {
        "seed": 11,
        "n_runs": 3,
        "model": {"name": "linear_gaussian", "n_obs": 4},
        "filters": {"PF": {"filter": "bootstrap", "N": 16}, "KF": {"filter": "kalman"}},
    }
    shared = cpfw.compare(spec, out=tmp_path / "a", executor="serial", quiet=True)
    assert any(v for v in model_cache._MODELS.values())  # the model was kept
    model_cache.clear()
    monkeypatch.setattr(model_cache, "MAX_BYTES", 0)  # nothing kept: a build per cell
    built = cpfw.compare(spec, out=tmp_path / "b", executor="serial", quiet=True)
    assert not any(v for v in model_cache._MODELS.values())
    for v in ("nmse", "rmse", "crps", "coverage", "rank_hist", "log_likelihood"):
        np.testing.assert_array_equal(shared[v].values, built[v].values)
    assert _cell_digests(tmp_path / "a") == _cell_digests(tmp_path / "b")
    assert len(_cell_digests(tmp_path / "a")) == len(cell_keys(load_spec(spec)))


def _arrays(obj):
    """Every array in ``obj``'s state, in walk order: (shape, strides, dtype, writeable)."""
    return model_cache._layouts(obj)


def test_a_cells_plain_copy_is_the_state_of_its_pickle_and_its_own(registered):
    """The copy a cell gets (model_cache.plain_copier of the kept model, issue 23, round 8) has
    the state, the arrays' memory layouts and flags of ``pickle.loads`` of the kept pickle (the
    copy before), and no array, list, dict or object shared with another cell's copy."""
    import pickle

    spec = _spec("linear_gaussian")
    models = _models(spec, range(3))  # the first is the build, the others copies
    ((key, blob),) = model_cache._MODELS.items()
    assert key in model_cache._PROTOTYPES  # copied by the plain copier, not unpickled
    loaded = pickle.loads(blob)
    for m in models[1:]:
        assert model_cache.same(m, loaded)
        assert _arrays(m) == _arrays(loaded)
    a, b = models[1], models[2]
    for name, value in vars(a).items():
        if not isinstance(value, str | int | float | type(None)):
            assert value is not getattr(b, name), name
    # a cell that changes its copy (arrays in place, its caches) changes no later copy
    a.A[0, 0] = 99.0
    a.obs._cache["x"] = None
    a._transitions.clear()
    a.params["A"][0][0] = 7.0
    (later,) = _models(spec, [7])
    assert model_cache.same(later, loaded)


class _Plain:
    pass


class _Slotted:
    __slots__ = ("a",)

    def __init__(self):
        self.a = np.zeros(2)


class _Reduced:
    def __init__(self):
        self.a = np.zeros(2)

    def __reduce__(self):
        return (_Reduced, ())


def test_the_plain_copier_copies_plain_parts_and_refuses_the_others():
    shared_array = np.zeros(3)
    fortran = np.asfortranarray(np.arange(6.0).reshape(2, 3))
    view = np.arange(10.0)[::2]
    state = {
        "t": (1, "a", np.float64(2.0), (3.5, None)),
        "l": [[1.0, 2.0], [3.0]],
        "f": fortran,
        "v": view,
        "i": np.arange(4, dtype=np.int32),
        "s": {1, 2},
        "fs": frozenset({"x"}),
        "fn": np.exp,
        "cls": LinearGaussian,
        "tup_with_array": (shared_array,),
    }
    copy = model_cache.plain_copier(state)()
    assert model_cache.same(copy, pickle_copy(state))
    assert model_cache._layouts(copy) == model_cache._layouts(pickle_copy(state))
    assert copy["f"].flags.f_contiguous and not copy["f"].flags.c_contiguous
    assert copy["l"] is not state["l"] and copy["l"][0] is not state["l"][0]
    assert copy["tup_with_array"][0] is not shared_array
    assert copy["t"] is state["t"] and copy["fn"] is np.exp  # immutable parts shared
    for bad in (
        _Slotted(),
        _Reduced(),
        np.array([object()]),
        [shared_array, shared_array],  # a mutable part reached twice: pickle keeps one copy
        {"s": {(1, 2), _Plain()}},  # a set of mutable parts
    ):
        with pytest.raises(model_cache.NotPlain):
            model_cache.plain_copier(bad)


def pickle_copy(obj):
    import pickle

    return pickle.loads(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))


def test_a_model_with_parts_of_its_own_pickling_is_unpickled_for_each_cell(registered):
    class Plugin2:
        @cpfw.hookimpl
        def cpfw_models(self):
            return [cpfw.PluginSpec("mc_reduced", _WithReduced, "a part with __reduce__")]

    plugin = Plugin2()
    cpfw.register(plugin)
    try:
        spec = _spec("mc_reduced")
        models = _models(spec, range(3))
    finally:
        cpfw.unregister(plugin)
    assert any(v for v in model_cache._MODELS.values())  # kept as a pickle
    assert not model_cache._PROTOTYPES  # not plain: loaded from its pickle
    for m in models[1:]:
        assert model_cache.same(m, models[0])


class _WithReduced(LinearGaussian):
    def __init__(self, *, rng=0, n_obs: int = 4):
        super().__init__(n_obs=n_obs)
        self.extra = _Reduced()


def _slow_loads(monkeypatch, slow_calls):
    """pickle.loads that sleeps 50 ms (a preempted load, far above a linear_gaussian build)
    on the calls whose index is in ``slow_calls`` (None: every call)."""
    import pickle
    import time

    real, calls = pickle.loads, []

    def loads(*args, **kwargs):
        calls.append(1)
        if slow_calls is None or len(calls) - 1 in slow_calls:
            time.sleep(0.05)
        return real(*args, **kwargs)

    monkeypatch.setattr(pickle, "loads", loads)
    return calls


def test_one_preempted_load_does_not_stop_a_model_being_kept(registered, monkeypatch):
    """Whether a model is copied rather than built is timed (a load must be cheaper than the
    build); the best of up to LOAD_TRIES loads counts, so one load that another process
    preempted (the first, here) does not make a cheap model look slow (CI's busy machine)."""
    spec = _spec("linear_gaussian")
    _slow_loads(monkeypatch, {0})
    _models(spec, range(2))
    ((key, blob),) = model_cache._MODELS.items()
    assert blob is not None and key in model_cache._PROTOTYPES


def test_a_model_slower_to_load_than_to_build_is_built_for_every_cell(registered, monkeypatch):
    spec = _spec("linear_gaussian")
    calls = _slow_loads(monkeypatch, None)
    _models(spec, range(2))
    ((key, blob),) = model_cache._MODELS.items()
    assert blob is None and key not in model_cache._PROTOTYPES
    assert len(calls) == model_cache.LOAD_TRIES  # every try was timed, then it was built again
