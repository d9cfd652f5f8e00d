"""One cell of an experiment: (filter, model sweep point, filter sweep point, run).

:func:`run_cell` is a pure function of the spec and the cell key, so every executor gives the same
numbers (docs/architecture.md#shapes-and-seeding):

- the data of a (model sweep point, run) come from ``keyed_seed_sequence(seed, "data", *model_point,
  run)``, spawned into a model stream (H, observed indices, spin-up) and a simulation stream (truth
  and noise); every filter of that run rebuilds the same data from it;
- filter ``label`` draws from ``keyed_seed_sequence(seed, "filter", *model_point, *filter_point, run,
  label)``, so adding a filter, reordering filters or changing the executor changes no other number;
- the PIT's tie-breaking uniforms of the calibration scores draw from the same key with the role
  ``"scores"`` (:func:`score_stream`), so scoring moves no filter number.

A cell that raises returns a Dataset with ``failed = 1`` and the traceback text in ``error``; a
cell whose filter estimates are not finite everywhere (or whose NMSE is not finite) is failed too,
with the reason in ``error`` (docs/architecture.md#failures), so no NaN is counted as a success.
"""

from __future__ import annotations

import functools
import importlib
import json
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from ..rng import keyed_generator, keyed_seed_sequence
from ..scores import ScoreCollector
from ..threads import default_threads
from .record import CellRecord, RecordBatch
from .spec import Spec
from .warmup import warm_up

__all__ = [
    "CellKey",
    "run_cell",
    "run_cell_stored",
    "run_cells_stored",
    "written",
    "data_streams",
    "data_stream",
    "filter_stream",
    "ensure_plugins",
    "keeps_particles",
]


@dataclass(frozen=True, order=True)
class CellKey:
    """Where a cell sits: filter label, model sweep point, the filter's own sweep point, run."""

    label: str
    model_point: tuple[int, ...]
    filter_point: tuple[int, ...]
    run: int

    def name(self, spec: Spec) -> str:
        """A file-name stem, e.g. ``CPF__run0003__d_x-2``."""
        parts = [self.label, f"run{self.run:04d}"]
        dims = spec.model_dims + spec.filter_dims(self.label)
        idx = self.model_point + self.filter_point
        parts += [f"{d}-{i}" for d, i in zip(dims, idx, strict=True)]
        return "__".join(parts)


def data_streams(seed: int, model_point: tuple[int, ...], run: int):
    """(model SeedSequence, simulation SeedSequence) of a (model sweep point, run)."""
    model_ss, sim_ss = keyed_seed_sequence(seed, "data", *model_point, run).spawn(2)
    return model_ss, sim_ss


def data_stream(seed: int, model_point: tuple[int, ...], run: int, which: int):
    """``data_streams(seed, model_point, run)[which]`` (0: the model's, 1: the simulation's),
    the same SeedSequence made directly, without the parent and its other child (a spawned
    child is ``SeedSequence(entropy, spawn_key=parent.spawn_key + (i,))``)."""
    return keyed_seed_sequence(seed, "data", *model_point, run, which)


def filter_stream(seed: int, key: CellKey) -> np.random.Generator:
    """The filter's own Generator, keyed by (model point, filter point, run, label):
    ``default_rng(keyed_seed_sequence(seed, "filter", ...))`` (:func:`~cpfw.rng.keyed_generator`)."""
    return keyed_generator(seed, "filter", *key.model_point, *key.filter_point, key.run, key.label)


def score_stream(seed: int, key: CellKey) -> np.random.Generator:
    """The Generator of the PIT's tie-breaking uniforms (its own role: no filter number moves)."""
    return keyed_generator(seed, "scores", *key.model_point, *key.filter_point, key.run, key.label)


_IMPORTED: set[str] = set()
_RESOLVED: dict[str, str] = {}  # an absolute spec folder -> its resolved path


def ensure_plugins(modules: list[str], base_dir: str | None = None) -> None:
    """Import and register the spec's ``plugins`` modules once per process, with ``base_dir``
    (the spec's own directory) first on ``sys.path`` (docs/user-guide.md#spec-references)."""
    import os
    import sys

    from ..references import add_search_path
    from ..registry import get_registry

    # an absolute folder is resolved once per process (a realpath a cell before) and then
    # only looked up on sys.path (add_search_path adds it when it is not there)
    resolved = _RESOLVED.get(base_dir) if base_dir is not None else None
    if resolved is None or resolved not in sys.path:
        add_search_path(base_dir)
        if base_dir is not None and os.path.isabs(base_dir) and len(_RESOLVED) < 64:
            _RESOLVED[base_dir] = str(Path(base_dir).resolve())
    for name in modules:
        if name in _IMPORTED:
            continue
        mod = importlib.import_module(name)
        get_registry().register(mod, name=f"spec plugin {name}")
        _IMPORTED.add(name)


_SPECS: dict[str, tuple[Spec, str, str | None]] = {}


def _spec_entry(spec_json: str) -> tuple[Spec, str, str | None]:
    """The Spec of ``spec_json``, its hash and its ``import_path()``, made once per process (a
    cell's worker gets the spec as JSON; hashing it cost about 0.1 ms a cell, twice, issue 23)."""
    got = _SPECS.get(spec_json)
    if got is None:
        spec = Spec.from_dict(json.loads(spec_json))
        got = _SPECS[spec_json] = (spec, spec.hash, spec.import_path())
    return got


def _spec(spec_json: str) -> Spec:
    return _spec_entry(spec_json)[0]


@functools.lru_cache(maxsize=4096)
def _point_json(point: tuple[int, ...]) -> str:
    """A sweep point as a cell file's attribute (JSON list)."""
    return json.dumps(list(point))


def make_data(spec: Spec, model_point: tuple[int, ...], run: int):
    """(model, data Dataset) of a (model sweep point, run)."""
    import cpfw

    if spec.data:  # observations from a file: no truth (docs/user-guide.md#your-own-data)
        return _observed_data(spec, model_point, run)
    model_ss, sim_ss = data_streams(spec.seed, model_point, run)
    name, params = spec.model_params(model_point)
    model = cpfw.make_model(name, rng=np.random.default_rng(model_ss), **params)
    return model, cpfw.simulate(model, rng=np.random.default_rng(sim_ss))


def _observed_data(spec: Spec, model_point: tuple[int, ...], run: int):
    from .observed import observed_model

    model_ss, _ = data_streams(spec.seed, model_point, run)
    name, params = spec.model_params(model_point)
    return observed_model(spec, name, params, lambda: np.random.default_rng(model_ss))


def _simulated(spec: Spec, model_point: tuple[int, ...], run: int, spec_hash: str | None = None):
    """(model, (truth, y)) of a (model sweep point, run) as arrays on t_0..t_M (the numbers of
    :func:`make_data`, without its Dataset); the model is a copy of the sweep point's when its
    build draws nothing from the stream (:func:`.model_cache.cell_model`)."""
    from ..simulate import simulate_arrays
    from .model_cache import cell_model

    seed = spec.seed
    # the model stream is made only if the model is built (not for a copy of the point's)
    model = cell_model(
        spec, spec_hash or spec.hash, model_point, lambda: data_stream(seed, model_point, run, 0)
    )
    # default_rng(data_stream(seed, model_point, run, 1))
    return model, simulate_arrays(model, keyed_generator(seed, "data", *model_point, run, 1))


def cell_cost(spec: Spec, key: CellKey) -> float:
    """A relative cost estimate of cell ``key``: d_x N n_obs, times 3 for a constrained filter.

    Used only to order the cells (longest first, so no worker idles at the end of a sweep); it
    never changes a number, since every cell draws from its own keyed stream. Parameters that a
    spec leaves to the plugin's defaults count as 100 (N, n_obs) or 1 (d_x).
    """
    _, model = spec.model_params(key.model_point)
    cfg = spec.filter_params(key.label, key.filter_point)

    def number(value, default: float) -> float:
        return (
            float(value)
            if isinstance(value, int | float) and not isinstance(value, bool)
            else default
        )

    d_x = number(model.get("d_x"), 1.0)
    n_obs = number(model.get("n_obs"), 100.0)
    n = number(cfg.get("N"), 100.0)
    constrained = "constraint" in cfg or cfg.get("filter") == "constrained"
    return d_x * n * n_obs * (3.0 if constrained else 1.0)


def make_filter_for(spec: Spec, key: CellKey, model) -> Any:
    """The filter of cell ``key`` on ``model``: constraint built first, then the filter."""
    import cpfw

    cfg = spec.filter_params(key.label, key.filter_point)
    params = {
        k: v for k, v in cfg.items() if k not in ("filter", "constraint", "constraint_params")
    }
    if "constraint" in cfg:
        params["constraint"] = cpfw.make_constraint(
            cfg["constraint"], **cfg.get("constraint_params", {})
        )
    return cpfw.make_filter(cfg["filter"], model, rng=filter_stream(spec.seed, key), **params)


def _nonfinite_reason(mean: np.ndarray, times: np.ndarray, failed: Any, nmse: float) -> str:
    """Why a filter's results are not a success ("" when its estimates and NMSE are finite);
    ``mean`` (M, d_x) on ``times`` (M,), ``failed`` the filter's per-step flags or None."""
    bad = ~np.isfinite(mean).all(axis=1)
    if not bad.any() and np.isfinite(nmse):
        return ""
    n_failed = int(np.nansum(failed)) if failed is not None else 0  # NaN: a step not reporting
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        where = (
            f"the filter mean is not finite at {int(bad.sum())} of {bad.size} observation "
            f"times, first at t = {float(times[first]):g} (observation {first + 1})"
        )
    else:
        where = f"the NMSE is {nmse} although the filter mean is finite"
    return f"non-finite estimates: {where}; {n_failed} steps marked failed by the filter"


def _divergence(spec: Spec, model, y: np.ndarray, truth: np.ndarray | None, mean) -> str:
    """Why finite estimates ``mean`` (M, d_x) diverged (:mod:`cpfw.harness.divergence`), "" when
    they did not; ``y`` the observations and ``truth`` the simulated truth (None: observed data)."""
    from .divergence import DIVERGENCE_FACTOR, divergence_reason, sane_bound

    user = spec.output.get("divergence_bound")
    if user is None and np.abs(mean).max(initial=0.0) <= DIVERGENCE_FACTOR:
        return ""  # within every default bound (B >= 1000): no need to compute this one
    bound = sane_bound(model, y, truth, user)
    return divergence_reason(mean, model.times[1:], bound, user is not None)


def _takes(filt: Any, name: str) -> bool:
    """Whether ``filt.batch_filter`` accepts the keyword ``name`` (FilterBase takes
    ``keep_particles`` and ``step_callback``; a plugin's ``batch_filter(zs)`` may not)."""
    import inspect

    from ..references import cached_signature

    method = filt.batch_filter
    sig = cached_signature(getattr(method, "__func__", method))  # per class, not per instance
    if sig is None:
        return False
    params = sig.parameters
    return name in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def _takes_step_callback(filt: Any) -> bool:
    """Whether ``filt.batch_filter`` accepts ``step_callback=`` (FilterBase does; a plugin may not)."""
    return _takes(filt, "step_callback")


def keeps_particles(filt: Any) -> bool:
    """Whether ``filt`` can keep ``particles`` and ``log_weights`` at chosen times (the spec's
    ``keep = "particles"``): a particle filter its weighted particles, an ensemble filter (EnKF,
    ETKF, LETKF, filterpy's EnKF) its members with equal weights 1/N. A Gaussian filter (Kalman,
    EKF, UKF) has none: its cells keep ``mean`` and ``var`` only. A
    :class:`~cpfw.filtering.FilterBase` filter keeps them when it overrides ``_kept``; another
    filter when its ``batch_filter`` takes ``keep_particles``."""
    from ..filtering import FilterBase

    if not _takes(filt, "keep_particles"):
        return False
    return not isinstance(filt, FilterBase) or type(filt)._kept is not FilterBase._kept


def run_cell(spec_json: str, key: CellKey, threads: int = 1) -> xr.Dataset:
    """Compute one cell; never raises for an error of the filter (it is recorded instead).

    The cell's filters run their fused kernels on ``threads`` numba threads unless the spec gives
    a filter its own ``threads`` (docs/performance.md#threads); the numbers do not depend on it.

    Returns a Dataset with scalars ``nmse``, ``runtime`` (without the JIT warm-up, which is
    ``compile_time``; see :mod:`cpfw.harness.warmup`), ``failed``, ``n_collapsed``, ``error``
    (traceback text, "" when the cell succeeded), per-time ``rmse`` and ``ess`` (NaN for
    non-particle filters), the scores of :class:`cpfw.scores.ScoreCollector` (``crps``,
    ``crps_time``, ``coverage`` over ``level``, ``rank_hist`` over ``pit_bin``; scoring time is
    not in ``runtime``), ``log_likelihood`` (the filter's log marginal likelihood estimate),
    ``estimates_log_likelihood`` (1 when that number estimates log p(y_1:M) of the model, 0 when
    it does not, docs/method.md#what-the-log-likelihood-estimates), ``log_evidence_constrained``
    (a constrained filter's log evidence of its constrained model; ``log_likelihood`` is then
    NaN), and
    with ``keep`` = "estimates"/"particles" the ``mean``, ``var`` and ``truth`` (time, state),
    plus ``particles``/``log_weights`` and ``truth_kept`` at the kept times.
    """
    with default_threads(threads):
        return _run_cell(spec_json, key).to_dataset()


#: Attribute of a record from :func:`run_cell_stored` whose cell file is already written.
WRITTEN = "cpfw_cell_file_written"


def run_cell_stored(
    spec_json: str, key: CellKey, threads: int = 1, out: str | None = None
) -> CellRecord:
    """:func:`run_cell` as a :class:`~.record.CellRecord` (plain arrays, no Dataset), and with
    ``out`` (an output directory) the cell's file written here.

    The process that computed the cell writes it (atomically, with its checksums: `write_cell`),
    so the parent of a pool of workers does not write every file while they hold the cores; the
    record returned is then the cell's metrics alone, marked :func:`written`. A storage fault is
    raised here as in the parent (a :class:`~cpfw.errors.StorageError`).
    """
    with default_threads(threads):
        rec = _run_cell(spec_json, key)
    if out is None:
        return rec
    from .store import METRICS, cell_path, write_cell

    write_cell(cell_path(out, _spec(spec_json), key, rec.attrs.get("cell")), rec)
    # the metrics alone, the record's own variables (it is not used again: no copies)
    data = {v: rec.data_vars[v] for v in METRICS if v in rec.data_vars}
    dims = {d for v in data.values() for d in v.dims}
    metrics = CellRecord._of(
        data, {c: v for c, v in rec.coords.items() if c in dims}, {**rec.attrs, WRITTEN: 1}
    )
    return metrics


def run_cells_stored(
    spec_json: str, keys: list[CellKey], threads: int = 1, out: str | None = None
) -> list[tuple[CellKey, CellRecord]]:
    """:func:`run_cell_stored` of each of ``keys`` in turn (one task of a worker process: a few
    small cells per round trip, docs/performance.md#per-cell-overhead); each cell's file is
    written as soon as it is computed. A :class:`~.record.RecordBatch`: it goes back to the
    parent pickled by columns."""
    return RecordBatch((key, run_cell_stored(spec_json, key, threads, out)) for key in keys)


def written(ds: CellRecord | xr.Dataset) -> bool:
    """Whether ``ds`` came from :func:`run_cell_stored` with its cell file already written (the
    mark is removed from ``ds``)."""
    return bool(ds.attrs.pop(WRITTEN, 0))


def _run_cell(spec_json: str, key: CellKey) -> CellRecord:
    spec, spec_hash, import_path = _spec_entry(spec_json)
    ensure_plugins(spec.plugins, import_path)
    t_start = time.perf_counter()
    try:
        if spec.data:  # observations from a file
            from .observed import observed_cell

            model, data = _observed_data(spec, key.model_point, key.run)
            compile_time = warm_up(spec, key, model, data["y"].values, spec_hash)
            rec = CellRecord.from_dataset(observed_cell(spec, key, model, data, compile_time))
        else:
            model, (truth, y) = _simulated(spec, key.model_point, key.run, spec_hash)
            compile_time = warm_up(spec, key, model, y, spec_hash)
            rec = _truth_cell(spec, key, model, truth, y, compile_time)
    except Exception:
        rec = CellRecord(
            {
                "nmse": np.nan,
                "runtime": time.perf_counter() - t_start,
                "failed": np.int8(1),
                "n_collapsed": 0,
                "error": traceback.format_exc(),
            }
        )
    rec.attrs.update(
        cell=key.name(spec),
        label=key.label,
        run=key.run,
        model_point=_point_json(key.model_point),
        filter_point=_point_json(key.filter_point),
        spec_hash=spec_hash,
    )
    return rec


class _FilterOutput:
    """What a cell reads of a filter's run: arrays by name (``mean``, ``var`` (M, d_x); ``ess``,
    ``failed`` (M,); ``particles``, ``log_weights``, ``kept_time`` when kept) and ``attrs``.

    A :class:`~cpfw.filtering.FilterBase` filter runs :meth:`~cpfw.filtering.FilterBase.
    batch_records` (its numbers without the Dataset that ``batch_filter`` would build, about
    1.5 ms and, in a fresh worker, xarray's import of dask, issue 23); any other filter runs
    ``batch_filter`` and its Dataset is read.
    """

    def __init__(self, arrays: dict[str, np.ndarray], attrs: dict[str, Any]):
        self.arrays, self.attrs = arrays, attrs
        self.mean = np.asarray(arrays["mean"], dtype=float)

    def get(self, name: str, default: Any = None) -> Any:
        return self.arrays.get(name, default)

    @classmethod
    def run(cls, filt: Any, zs: np.ndarray, extra: dict) -> _FilterOutput:
        from ..filtering import FilterBase

        if isinstance(filt, FilterBase) and type(filt).batch_filter is FilterBase.batch_filter:
            records, kept, kept_n = filt.batch_records(zs, **extra)
            d_x = filt.model.d_x
            arrays = {}
            for name in ("mean", "var", "ess", "failed"):  # as FilterBase._dataset keeps them
                if name in records:
                    a = np.asarray(records[name])
                    if a.ndim == 1 or (a.ndim == 2 and a.shape[1] == d_x):
                        arrays[name] = a
            if kept_n:
                arrays["kept_time"] = filt.model.times[kept_n]
                for name, vals in kept.items():
                    arrays[name] = np.stack(vals)
            return cls(arrays, filt._summary())
        ds = filt.batch_filter(zs, **extra)
        arrays = {
            name: ds[name].transpose(*[d for d in dims if d in ds[name].dims]).values
            for name, dims in (
                ("mean", ("time", "state")),
                ("var", ("time", "state")),
                ("ess", ("time",)),
                ("failed", ("time",)),
                ("particles", ("kept_time", "particle", "state")),
                ("log_weights", ("kept_time", "particle")),
                ("kept_time", ("kept_time",)),
            )
            if name in ds
        }
        return cls(arrays, dict(ds.attrs))


def _nearest(times: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Indices into ``times`` of the times ``at`` (each within 1e-9 of one; else a KeyError, as
    ``xarray``'s ``sel(method="nearest", tolerance=1e-9)``)."""
    at = np.asarray(at, dtype=float)
    idx = np.abs(times[None, :] - at[:, None]).argmin(axis=1) if at.size else np.zeros(0, int)
    if at.size and np.abs(times[idx] - at).max() > 1e-9:
        raise KeyError(f"times {at} are not all model times")
    return idx


def _truth_cell(
    spec: Spec, key: CellKey, model, truth: np.ndarray, y: np.ndarray, compile_time: float
) -> CellRecord:
    """The record of a cell on simulated data (scored against the truth); ``truth`` (M + 1, d_x)
    and ``y`` (M + 1, d_y) on t_0..t_M."""
    keep = spec.output["keep"]
    times = model.times[1:]
    truth_m = truth[1:]
    collector = ScoreCollector(truth_m, score_stream(spec.seed, key))
    t0 = time.perf_counter()
    filt = make_filter_for(spec, key, model)
    kp = spec.output.get("particle_times") if keep == "particles" else None
    # a filter without particles (Kalman, EKF, UKF) is not asked for them: its cell keeps its
    # mean and var, no particle variables (a plugin's batch_filter(zs) is enough)
    kp = kp if kp and keeps_particles(filt) else None
    extra = {"keep_particles": kp} if kp else {}
    if _takes_step_callback(filt):
        extra["step_callback"] = collector
    # else: a third-party filter without the hook gets no calibration scores (NaN), no error
    out = _FilterOutput.run(filt, y[1:], extra)
    runtime = time.perf_counter() - t0 - collector.seconds
    # plain arrays to the end: each Dataset.__setitem__ aligns and merges, which cost a small
    # cell more than its filtering (issue 23); the metrics of cpfw.metrics on (M, d_x) arrays
    mean = out.mean
    err2 = (mean - truth_m) ** 2
    nmse_value = float(np.sum(err2) / np.sum(truth_m**2))
    rmse = np.sqrt(np.mean(err2, axis=tuple(range(1, err2.ndim))))
    ess = out.get("ess", np.full(times.size, np.nan))
    failed = out.get("failed")
    reason = _nonfinite_reason(mean, times, failed, nmse_value) or _divergence(
        spec, model, y, truth, mean
    )
    scores, score_coords = collector.arrays()  # crps, crps_time, coverage, rank_hist
    variables: dict[str, Any] = {
        "nmse": nmse_value,
        "rmse": (("time",), rmse),
        "ess": (("time",), np.asarray(ess, dtype=float)),
        "runtime": runtime,
        "n_collapsed": int(np.nansum(failed)) if failed is not None else 0,
        "failed": np.int8(bool(reason)),
        "error": reason,
        **scores,
        # NaN for a filter whose number is not about log p(y) of the model: the CPF records its
        # constrained model's evidence instead (docs/method.md#what-the-log-likelihood-estimates)
        "log_likelihood": float(out.attrs.get("log_likelihood_total", np.nan)),
        "log_evidence_constrained": float(out.attrs.get("log_evidence_constrained_total", np.nan)),
        # whether that number estimates log p(y_1:M) of the model (a filter that does not say: no)
        "estimates_log_likelihood": np.int8(int(out.attrs.get("estimates_log_likelihood", 0))),
        "compile_time": compile_time,
    }
    coords: dict[str, Any] = {"time": times, **score_coords}
    if keep in ("estimates", "particles"):
        coords["state"] = np.arange(model.d_x)
        variables["mean"] = (("time", "state"), mean)
        variables["var"] = (("time", "state"), out.get("var"))
        variables["truth"] = (("time", "state"), truth_m)
    if kp and out.get("particles") is not None and out.get("log_weights") is not None:
        kept_time = out.get("kept_time")
        coords["kept_time"] = kept_time
        variables["particles"] = (("kept_time", "particle", "state"), out.get("particles"))
        variables["log_weights"] = (("kept_time", "particle"), out.get("log_weights"))
        variables["truth_kept"] = (("kept_time", "state"), truth[_nearest(model.times, kept_time)])
    return CellRecord.from_arrays(variables, coords)
