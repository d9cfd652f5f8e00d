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

import importlib
import json
import time
import traceback
from dataclasses import dataclass
from typing import Any

import numpy as np
import xarray as xr

from ..rng import keyed_seed_sequence
from ..scores import ScoreCollector
from ..threads import default_threads
from .spec import Spec
from .warmup import warm_up

__all__ = [
    "CellKey",
    "run_cell",
    "run_cell_stored",
    "written",
    "data_streams",
    "filter_stream",
    "ensure_plugins",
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


def filter_stream(seed: int, key: CellKey) -> np.random.Generator:
    """The filter's own Generator, keyed by (model point, filter point, run, label)."""
    ss = keyed_seed_sequence(
        seed, "filter", *key.model_point, *key.filter_point, key.run, key.label
    )
    return np.random.default_rng(ss)


def score_stream(seed: int, key: CellKey) -> np.random.Generator:
    """The Generator of the PIT's tie-breaking uniforms (its own role: no filter number moves)."""
    ss = keyed_seed_sequence(
        seed, "scores", *key.model_point, *key.filter_point, key.run, key.label
    )
    return np.random.default_rng(ss)


_IMPORTED: set[str] = set()


def ensure_plugins(modules: list[str], base_dir: str | None = None) -> None:
    """Import and register the spec's ``plugins`` modules once per process, with ``base_dir``
    (the spec's own directory) first on ``sys.path`` (docs/user-guide.md#spec-references)."""
    from ..references import add_search_path
    from ..registry import get_registry

    add_search_path(base_dir)
    for name in modules:
        if name in _IMPORTED:
            continue
        mod = importlib.import_module(name)
        get_registry().register(mod, name=f"spec plugin {name}")
        _IMPORTED.add(name)


_SPECS: dict[str, Spec] = {}


def _spec(spec_json: str) -> Spec:
    s = _SPECS.get(spec_json)
    if s is None:
        s = _SPECS[spec_json] = Spec.from_dict(json.loads(spec_json))
    return s


def make_data(spec: Spec, model_point: tuple[int, ...], run: int):
    """(model, data Dataset) of a (model sweep point, run)."""
    import cpfw

    model_ss, sim_ss = data_streams(spec.seed, model_point, run)
    name, params = spec.model_params(model_point)
    if spec.data:  # observations from a file: no truth (docs/user-guide.md#your-own-data)
        from .observed import observed_model

        return observed_model(spec, name, params, lambda: np.random.default_rng(model_ss))
    model = cpfw.make_model(name, rng=np.random.default_rng(model_ss), **params)
    data = cpfw.simulate(model, rng=np.random.default_rng(sim_ss))
    return model, data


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


def _nonfinite_reason(out: xr.Dataset, nmse: float) -> str:
    """Why a filter's results are not a success ("" when its estimates and NMSE are finite)."""
    bad = ~np.isfinite(out["mean"].values).all(axis=1)
    if not bad.any() and np.isfinite(nmse):
        return ""
    n_failed = int(out["failed"].sum()) if "failed" in out else 0
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        where = (
            f"the filter mean is not finite at {int(bad.sum())} of {bad.size} observation "
            f"times, first at t = {float(out['time'].values[first]):g} (observation {first + 1})"
        )
    else:
        where = f"the NMSE is {nmse} although the filter mean is finite"
    return f"non-finite estimates: {where}; {n_failed} steps marked failed by the filter"


def _divergence(spec: Spec, model, data: xr.Dataset, out: xr.Dataset) -> str:
    """Why finite estimates diverged (:mod:`cpfw.harness.divergence`), "" when they did not."""
    from .divergence import divergence_reason, sane_bound

    user = spec.output.get("divergence_bound")
    truth = data["truth"].values if "truth" in data else None
    bound = sane_bound(model, data["y"].values, truth, user)
    return divergence_reason(out["mean"].values, model.times[1:], bound, user is not None)


def _takes_step_callback(filt: Any) -> bool:
    """Whether ``filt.batch_filter`` accepts ``step_callback=`` (FilterBase does; a plugin may not)."""
    import inspect

    try:
        params = inspect.signature(filt.batch_filter).parameters
    except (TypeError, ValueError):
        return False
    return "step_callback" in params or any(
        p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()
    )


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
        return _run_cell(spec_json, key)


#: Attribute of a Dataset from :func:`run_cell_stored` whose cell file is already written.
WRITTEN = "cpfw_cell_file_written"


def run_cell_stored(
    spec_json: str, key: CellKey, threads: int = 1, out: str | None = None
) -> xr.Dataset:
    """:func:`run_cell`, and with ``out`` (an output directory) the cell's file written here.

    The process that computed the cell writes it (atomically, with its checksums: `write_cell`),
    so the parent of a pool of workers does not write every file while they hold the cores; the
    Dataset returned is then the cell's metrics alone, marked :func:`written`. A storage fault is
    raised here as in the parent (a :class:`~cpfw.errors.StorageError`).
    """
    ds = run_cell(spec_json, key, threads=threads)
    if out is None:
        return ds
    from .store import METRICS, cell_path, write_cell

    write_cell(cell_path(out, _spec(spec_json), key), ds)
    metrics = ds[[v for v in METRICS if v in ds]]
    metrics.attrs[WRITTEN] = 1
    return metrics


def written(ds: xr.Dataset) -> bool:
    """Whether ``ds`` came from :func:`run_cell_stored` with its cell file already written (the
    mark is removed from ``ds``)."""
    return bool(ds.attrs.pop(WRITTEN, 0))


def _run_cell(spec_json: str, key: CellKey) -> xr.Dataset:
    spec = _spec(spec_json)
    ensure_plugins(spec.plugins, spec.import_path())
    t_start = time.perf_counter()
    try:
        model, data = make_data(spec, key.model_point, key.run)
        compile_time = warm_up(spec, key, model, data)
        if "truth" not in data:  # observations from a file
            from .observed import observed_cell

            ds = observed_cell(spec, key, model, data, compile_time)
        else:
            ds = _truth_cell(spec, key, model, data, compile_time)
    except Exception:
        ds = xr.Dataset()
        ds["nmse"] = np.nan
        ds["runtime"] = time.perf_counter() - t_start
        ds["failed"] = np.int8(1)
        ds["n_collapsed"] = 0
        ds["error"] = traceback.format_exc()
    ds.attrs.update(
        cell=key.name(spec),
        label=key.label,
        run=key.run,
        model_point=json.dumps(list(key.model_point)),
        filter_point=json.dumps(list(key.filter_point)),
        spec_hash=spec.hash,
    )
    return ds


def _truth_cell(spec: Spec, key: CellKey, model, data: xr.Dataset, compile_time: float):
    """The Dataset of a cell on simulated data (scored against the truth)."""
    from ..metrics import nmse, rmse

    keep = spec.output["keep"]
    times = model.times[1:]
    truth = data["truth"].sel(time=times, method="nearest", tolerance=1e-9)
    collector = ScoreCollector(truth.values, score_stream(spec.seed, key))
    t0 = time.perf_counter()
    filt = make_filter_for(spec, key, model)
    kp = spec.output.get("particle_times") if keep == "particles" else None
    extra = {"keep_particles": kp} if kp else {}  # a plugin's batch_filter(zs) is enough
    if _takes_step_callback(filt):
        extra["step_callback"] = collector
    # else: a third-party filter without the hook gets no calibration scores (NaN), no error
    out = filt.batch_filter(data["y"], **extra)
    runtime = time.perf_counter() - t0 - collector.seconds
    # plain arrays first, one Dataset at the end: each Dataset.__setitem__ aligns and merges,
    # which cost a small cell more than its filtering (issue 23)
    nmse_value = float(nmse(out["mean"], data["truth"]))
    ess = out["ess"].values if "ess" in out else np.full(times.size, np.nan)
    reason = _nonfinite_reason(out, nmse_value) or _divergence(spec, model, data, out)
    scores = collector.dataset()  # crps, crps_time, coverage, rank_hist
    variables: dict[str, Any] = {
        "nmse": nmse_value,
        "rmse": ("time", rmse(out["mean"], data["truth"])),
        "ess": ("time", np.asarray(ess, dtype=float)),
        "runtime": runtime,
        "n_collapsed": int(out["failed"].sum()) if "failed" in out else 0,
        "failed": np.int8(bool(reason)),
        "error": reason,
        **{name: (v.dims, v.values) for name, v in scores.data_vars.items()},
        # NaN for a filter whose number is not about log p(y) of the model: the CPF records its
        # constrained model's evidence instead (docs/method.md#what-the-log-likelihood-estimates)
        "log_likelihood": float(out.attrs.get("log_likelihood_total", np.nan)),
        "log_evidence_constrained": float(out.attrs.get("log_evidence_constrained_total", np.nan)),
        # whether that number estimates log p(y_1:M) of the model (a filter that does not say: no)
        "estimates_log_likelihood": np.int8(int(out.attrs.get("estimates_log_likelihood", 0))),
        "compile_time": compile_time,
    }
    coords: dict[str, Any] = {"time": times, **{c: scores[c].values for c in scores.coords}}
    if keep in ("estimates", "particles"):
        coords["state"] = np.arange(model.d_x)
        variables["mean"] = (("time", "state"), out["mean"].values)
        variables["var"] = (("time", "state"), out["var"].values)
        variables["truth"] = (("time", "state"), truth.values)
    if kp:
        coords["kept_time"] = out["kept_time"].values
        variables["particles"] = (("kept_time", "particle", "state"), out["particles"].values)
        variables["log_weights"] = (("kept_time", "particle"), out["log_weights"].values)
        tk = data["truth"].sel(time=out["kept_time"], method="nearest", tolerance=1e-9)
        variables["truth_kept"] = (("kept_time", "state"), tk.values)
    ds = xr.Dataset(variables, coords=coords)
    return ds
