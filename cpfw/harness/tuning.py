"""Tuning a filter's parameters on identical data: the ``[tune]`` table and ``cpfw tune``.

    [tune]
    filter = "CPF"                 # the label whose parameters are tuned
    objective = "nmse"             # a variable of the cell results, mean over runs
    direction = "minimize"         # or "maximize"
    trials = 40                    # finished trials the study ends with
    [tune.params]
    "constraint_params.mu" = { low = 0.5, high = 150, log = true }    # float (log scale)
    "constraint_params.k" = { low = 5.0, high = 100.0 }                # float
    "N" = { low = 50, high = 400, step = 50 }                          # int (low, high ints)
    "constraint_params.p" = { choices = [2.0, 4.0, 8.0] }              # categorical

Optional keys: ``seed`` (the sampler's, default the spec's), ``startup_trials`` (random trials
before TPE models the objective, default 10), ``pruner`` ("median" or "none"), ``warmup_runs``
(runs a trial completes before it may be pruned, default 1), ``study`` (the study name; default
from the tuning's hash) and ``baseline`` (default true: the first trial uses the spec's own values
of the tuned parameters that lie in the search space).

A tuned key is a parameter of the filter plugin (``N``) or, written ``constraint_params.NAME``, of
its constraint; it must be a real parameter of that plugin and must not be a sweep. A range with
integer ``low`` and ``high`` is an integer parameter unless ``type = "float"``.

Common random numbers (docs/architecture.md#shapes-and-seeding): the data of run r come from a
stream keyed by (seed, model sweep point, r) and the filter's draws from one keyed by (seed,
model point, filter point, r, label); a tuned value enters neither key, so every trial filters the
same data with the same random numbers, and a difference between trials is the parameters'.

A trial runs the label's cells through the harness executors, reports the running mean of the
objective after each completed run, and Optuna's median pruner may stop it there. The study is
kept in ``DIR/study.db`` (SQLite, no server) or in ``storage`` (any Optuna RDB URL, shared by
several machines); a killed tuning resumes: trials left running are recorded as failed and rerun
with their parameters. The sampler is a seeded TPE sampler reseeded from (seed, number of finished
trials), so a resumed tuning proposes what an uninterrupted one would have.

Outputs in ``DIR``: ``tuning.nc`` (a Dataset over ``trial``), ``best.toml`` (the tuned filter's
table with the best values, ready to replace the spec's), ``history.png`` and ``params.png``.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import json
import math
import os
import socket
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import xarray as xr

from .._version import __version__
from ..errors import CpfwError, LockedError, ParameterError
from ..registry import accepted_parameters, get_registry
from ..rng import keyed_seed_sequence
from .cells import CellKey, ensure_plugins
from .spec import FILTER_META, Spec, SpecError, load_spec
from .store import SpecMismatchError, write_atomic

__all__ = [
    "TUNINGS",
    "MissingExtraError",
    "TunedParam",
    "TuneSpec",
    "TuningError",
    "tune",
    "tuning_spec_path",
    "to_toml",
]

TUNE_KEYS = (
    "filter",
    "objective",
    "direction",
    "trials",
    "seed",
    "startup_trials",
    "pruner",
    "warmup_runs",
    "study",
    "baseline",
    "params",
)
RANGE_KEYS = ("low", "high", "log", "step", "type")
DIRECTIONS = ("minimize", "maximize")
PRUNERS = ("median", "none")
#: Cell variables that are bookkeeping, not metrics.
NOT_OBJECTIVES = ("failed", "error")
#: Shipped tuning specs: ``cpfw tune NAME [--quick]`` (files in cpfw/harness/specs).
TUNINGS = {"erdogan2026-barrier": "erdogan2026_barrier_tune"}
#: Pruner warm-up in trials: the median pruner stops nothing before this many trials finished.
PRUNER_STARTUP_TRIALS = 5

_ERROR_ATTR = "cpfw_error"  # a trial whose cells failed (a finished trial, state FAIL)
_RETRY_ATTR = "cpfw_retry_of"  # an interrupted trial rerun with the same parameters


class MissingExtraError(CpfwError):
    """An optional dependency of a command is not installed."""


class TuningError(CpfwError):
    """A tuning cannot go on (every trial fails, no trial finished)."""


def _optuna():
    try:
        import optuna
    except ImportError:
        raise MissingExtraError(
            'cpfw tune needs Optuna, which is not installed: pip install "cpfw[tune]"'
        ) from None
    return optuna


def tuning_spec_path(name: str, quick: bool = False) -> Path:
    """Path of a shipped tuning spec (``"erdogan2026-barrier"``; ``quick`` its small variant)."""
    if name not in TUNINGS:
        raise ParameterError("name", f"unknown tuning {name!r}; shipped: {', '.join(TUNINGS)}")
    stem = TUNINGS[name] + ("_quick" if quick else "")
    return Path(str(resources.files("cpfw.harness") / "specs" / f"{stem}.toml"))


# -- the [tune] table -------------------------------------------------------------------------------
@dataclass(frozen=True)
class TunedParam:
    """One tuned parameter: ``key`` ("constraint_params.mu"), its search space and spec path."""

    key: str
    kind: str  # "float" | "int" | "categorical"
    low: float | int | None = None
    high: float | int | None = None
    log: bool = False
    step: float | int | None = None
    choices: tuple = ()
    path: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        """The variable name in the results: the key's last part (``mu``)."""
        return self.key.rsplit(".", 1)[-1]

    def suggest(self, trial: Any) -> Any:
        if self.kind == "categorical":
            return trial.suggest_categorical(self.key, list(self.choices))
        if self.kind == "int":
            return trial.suggest_int(
                self.key, int(self.low), int(self.high), step=int(self.step or 1), log=self.log
            )
        return trial.suggest_float(
            self.key, float(self.low), float(self.high), step=self.step, log=self.log
        )

    def contains(self, value: Any) -> bool:
        """Whether a spec value lies in the search space (the baseline trial)."""
        if self.kind == "categorical":
            return any(value == c and type(value) is type(c) for c in self.choices)
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False
        if self.kind == "int" and (not float(value).is_integer()):
            return False
        if not self.low <= value <= self.high:
            return False
        if self.step is not None:
            k = (value - self.low) / self.step
            return abs(k - round(k)) < 1e-9
        return True

    def as_dict(self) -> dict:
        d = {"key": self.key, "kind": self.kind}
        if self.kind == "categorical":
            d["choices"] = list(self.choices)
        else:
            d.update(low=self.low, high=self.high, log=self.log, step=self.step)
        return d


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


@dataclass
class TuneSpec:
    """A checked ``[tune]`` table and the spec it tunes; see the module docstring."""

    spec: Spec
    label: str
    objective: str
    direction: str
    trials: int
    seed: int
    startup_trials: int
    pruner: str
    warmup_runs: int
    study: str | None
    baseline: bool
    params: tuple[TunedParam, ...]

    @classmethod
    def from_spec(cls, spec: Spec | Mapping | str | Path) -> TuneSpec:
        """Check the ``[tune]`` table of ``spec``; a :class:`SpecError` names the key and line."""
        spec = load_spec(spec)
        err = spec._err
        ensure_plugins(spec.plugins)
        spec.check_plugins()  # plugin names first: a tuned key is checked against its plugin
        t = dict(spec.tune)
        if not t:
            raise err(("tune",), "the spec has no [tune] table: cpfw tune needs one")
        for key in t:
            if key not in TUNE_KEYS:
                raise err(("tune", key), f"unknown key; accepted: {', '.join(TUNE_KEYS)}")
        if "filter" in t:
            label = spec._str(("tune", "filter"), t["filter"])
        elif len(spec.filters) == 1:
            label = next(iter(spec.filters))
        else:
            raise err(("tune", "filter"), 'name the label to tune: filter = "<label>"')
        if label not in spec.filters:
            raise err(
                ("tune", "filter"),
                f"{label!r} is not a filter label of the spec; labels: {', '.join(spec.filters)}",
            )
        objective = spec._str(("tune", "objective"), t.get("objective", "nmse"))
        if objective in NOT_OBJECTIVES:
            raise err(("tune", "objective"), f"{objective!r} is bookkeeping, not a metric")
        direction = t.get("direction", "minimize")
        if direction not in DIRECTIONS:
            raise err(
                ("tune", "direction"), f"must be one of {', '.join(DIRECTIONS)}; got {direction!r}"
            )
        pruner = t.get("pruner", "median")
        if pruner not in PRUNERS:
            raise err(("tune", "pruner"), f"must be one of {', '.join(PRUNERS)}; got {pruner!r}")
        study = t.get("study")
        if study is not None:
            spec._str(("tune", "study"), study)
        baseline = t.get("baseline", True)
        if not isinstance(baseline, bool):
            raise err(("tune", "baseline"), f"expected true or false, got {baseline!r}")
        if "params" not in t:
            raise err(("tune", "params"), "the [tune.params] table is required")
        raw = spec._table(("tune", "params"), t["params"])
        flat: dict[tuple[str, ...], Any] = {}
        _flatten_params(raw, (), flat, spec)
        if not flat:
            raise err(("tune", "params"), "at least one tuned parameter is required")
        params = tuple(
            _parse_param(spec, label, keyparts, value) for keyparts, value in flat.items()
        )
        names = [p.name for p in params]
        for p in params:
            if names.count(p.name) > 1:
                raise err(p.path, f"two tuned parameters are named {p.name!r}")
        return cls(
            spec=spec,
            label=label,
            objective=objective,
            direction=direction,
            trials=spec._int(("tune", "trials"), t.get("trials", 20), 1),
            seed=spec._int(("tune", "seed"), t.get("seed", spec.seed), 0),
            startup_trials=spec._int(("tune", "startup_trials"), t.get("startup_trials", 10), 0),
            pruner=pruner,
            warmup_runs=spec._int(("tune", "warmup_runs"), t.get("warmup_runs", 1), 0),
            study=study,
            baseline=baseline,
            params=params,
        )

    # -- the specs of trials --------------------------------------------------------------------
    def filter_table(self, values: Mapping[str, Any]) -> dict:
        """The tuned label's filter table with ``values`` ({key: value}) put in."""
        cfg = copy.deepcopy(self.spec.filters[self.label])
        for p in self.params:
            if p.key not in values:
                continue
            if p.key.startswith("constraint_params."):
                cfg.setdefault("constraint_params", {})[p.name] = values[p.key]
            else:
                cfg[p.key] = values[p.key]
        return cfg

    def trial_spec(self, values: Mapping[str, Any]) -> Spec:
        """The spec a trial runs: only the tuned label, ``values`` put in, metrics kept."""
        d = self.spec.to_dict()
        d.pop("tune", None)
        d["plot"] = {}
        d["output"] = {"keep": "metrics"}
        d["filters"] = {self.label: self.filter_table(values)}
        return Spec.from_dict(d, source=self.spec.source)

    def baseline_values(self) -> dict[str, Any]:
        """The spec's own values of the tuned parameters that lie in the search space."""
        cfg = self.spec.filters[self.label]
        out = {}
        for p in self.params:
            if p.key.startswith("constraint_params."):
                v = cfg.get("constraint_params", {}).get(p.name)
            else:
                v = cfg.get(p.key)
            if v is not None and p.contains(v):
                out[p.key] = v
        return out

    def cell_keys(self) -> list[CellKey]:
        """The trial's cells, run-major."""
        spec = self.spec
        return [
            CellKey(self.label, mp, fp, run)
            for run in range(spec.n_runs)
            for mp in spec.model_points()
            for fp in spec.filter_points(self.label)
        ]

    def identity(self) -> dict:
        """What decides the study's numbers (``trials`` is not in it: a study may be extended)."""
        base = self.trial_spec({}).numbers_dict()
        return {
            "spec": base,
            "label": self.label,
            "objective": self.objective,
            "direction": self.direction,
            "seed": self.seed,
            "startup_trials": self.startup_trials,
            "pruner": self.pruner,
            "warmup_runs": self.warmup_runs,
            "baseline": self.baseline,
            "params": [p.as_dict() for p in self.params],
        }

    @property
    def hash(self) -> str:
        text = json.dumps(self.identity(), sort_keys=True)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    @property
    def study_name(self) -> str:
        return self.study or f"cpfw-{self.label}-{self.hash[:12]}"


def _flatten_params(d: Mapping, prefix: tuple[str, ...], out: dict, spec: Spec) -> None:
    """``{"constraint_params": {"mu": {...}}}`` and ``{"constraint_params.mu": {...}}`` alike."""
    for key, value in d.items():
        parts = prefix + tuple(str(key).split("."))
        if isinstance(value, Mapping) and value and not (set(value) & {*RANGE_KEYS, "choices"}):
            _flatten_params(value, parts, out, spec)
        else:
            out[parts] = (value, ("tune", "params") + prefix + (str(key),))


def _parse_param(spec: Spec, label: str, parts: tuple[str, ...], item) -> TunedParam:
    value, path = item
    err = spec._err
    key = ".".join(parts)
    cfg = spec.filters[label]
    reg = get_registry()
    if len(parts) == 2 and parts[0] == "constraint_params":
        if "constraint" not in cfg:
            raise err(path, f"filter {label!r} has no constraint to take {parts[1]!r}")
        plugin = reg.get("constraints", cfg["constraint"])
        current = cfg.get("constraint_params", {}).get(parts[1])
        where = f"constraint {cfg['constraint']!r}"
    elif len(parts) == 1 and parts[0] not in FILTER_META:
        plugin = reg.get("filters", cfg["filter"])
        current = cfg.get(parts[0])
        where = f"filter {cfg['filter']!r}"
    else:
        raise err(
            path,
            f"not a tunable key: write a parameter of filter {cfg['filter']!r} (N) or "
            "constraint_params.NAME",
        )
    accepted = accepted_parameters(plugin.factory)
    if accepted is not None:
        accepted = [a for a in accepted if a not in ("model", "rng", "constraint")]
        if parts[-1] not in accepted:
            raise err(
                path, f"not a parameter of {where}; accepted: {', '.join(accepted) or '(none)'}"
            )
    if isinstance(current, list):
        raise err(path, f"is a sweep in filters.{label}; a tuned parameter cannot also be swept")
    if not isinstance(value, Mapping):
        raise err(path, "expected a table {low, high[, log, step]} or {choices = [...]}")
    if "choices" in value:
        extra = set(value) - {"choices"}
        if extra:
            raise err(path + (sorted(extra)[0],), "a categorical parameter takes only choices")
        choices = value["choices"]
        if not isinstance(choices, list) or not choices:
            raise err(path + ("choices",), f"expected a non-empty list, got {choices!r}")
        if not all(isinstance(c, bool | int | float | str) for c in choices):
            raise err(path + ("choices",), f"choices must be scalars, got {choices!r}")
        if len({json.dumps(c) for c in choices}) != len(choices):
            raise err(path + ("choices",), f"repeated choices: {choices!r}")
        return TunedParam(key, "categorical", choices=tuple(choices), path=path)
    for k in value:
        if k not in RANGE_KEYS:
            raise err(path + (k,), f"unknown key; accepted: {', '.join(RANGE_KEYS)}, choices")
    for k in ("low", "high"):
        if k not in value:
            raise err(path + (k,), f"a range needs {k} (or give choices = [...])")
        if not _number(value[k]) or not math.isfinite(value[k]):
            raise err(path + (k,), f"expected a finite number, got {value[k]!r}")
    low, high = value["low"], value["high"]
    log = value.get("log", False)
    if not isinstance(log, bool):
        raise err(path + ("log",), f"expected true or false, got {log!r}")
    step = value.get("step")
    if step is not None and (not _number(step) or not step > 0):
        raise err(path + ("step",), f"expected a number > 0, got {step!r}")
    kind = value.get("type")
    if kind is None:
        ints = all(isinstance(v, int) for v in (low, high)) and (step is None or type(step) is int)
        kind = "int" if ints else "float"
    elif kind not in ("int", "float"):
        raise err(path + ("type",), f'must be "int" or "float"; got {kind!r}')
    if kind == "int":
        for k, v in (("low", low), ("high", high), ("step", step)):
            if v is not None and not float(v).is_integer():
                raise err(path + (k,), f"an integer parameter needs an integer {k}, got {v!r}")
    if not low < high:
        raise err(path + ("high",), f"must be > low = {low}, got {high}")
    if log and low <= 0:
        raise err(path + ("low",), f"a log scale needs low > 0, got {low}")
    if log and step is not None and not (kind == "int" and step == 1):
        raise err(path + ("step",), "a log scale takes no step")
    if kind == "int":
        low, high, step = int(low), int(high), None if step is None else int(step)
    else:
        low, high, step = float(low), float(high), None if step is None else float(step)
    return TunedParam(key, kind, low=low, high=high, log=log, step=step, path=path)


# -- TOML output ----------------------------------------------------------------------------------
def _toml_key(k: str) -> str:
    import re

    return k if re.fullmatch(r"[A-Za-z0-9_\-]+", k) else json.dumps(k)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return (
            "{" + ", ".join(f"{_toml_key(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
        )
    raise TypeError(f"no TOML form for {type(v).__name__} {v!r}")


def to_toml(table: str, d: Mapping, comments: tuple[str, ...] = ()) -> str:
    """``[table]`` and one ``key = value`` line per entry (nested tables inline)."""
    lines = [f"# {c}" for c in comments]
    lines.append(f"[{table}]")
    lines += [f"{_toml_key(str(k))} = {_toml_value(v)}" for k, v in d.items()]
    return "\n".join(lines) + "\n"


# -- executors held for the whole study ----------------------------------------------------------
@contextlib.contextmanager
def _study_executor(executor: Any, scheduler: str | None, max_workers: int | None, n_cells: int):
    """The executor object trials hand to :func:`run_cells`: one pool or cluster for all trials."""
    from .executors import EXECUTORS, _default_workers, _is_client, process_pool, worker_env

    if max_workers is not None and int(max_workers) < 1:
        raise ParameterError("max_workers", f"must be >= 1, got {max_workers}")
    if executor == "serial" or _is_client(executor):
        yield executor
        return
    if executor == "processes":
        pool = process_pool(min(int(max_workers or _default_workers()), n_cells))
        try:
            yield pool
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        return
    if executor == "dask" or isinstance(executor, str) and "://" in executor:
        try:
            from distributed import Client, LocalCluster
        except ImportError:  # pragma: no cover - the extra is installed in development
            raise ParameterError(
                "executor", "dask needs the extra: pip install 'cpfw[dask]'"
            ) from None
        address = scheduler or (executor if executor != "dask" else None)
        if address:
            with Client(address) as client:
                yield client
            return
        with worker_env():
            cluster = LocalCluster(
                n_workers=int(max_workers or _default_workers()),
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
            )
        try:
            with Client(cluster) as client:
                yield client
        finally:
            cluster.close()
        return
    raise ParameterError(
        "executor",
        f"must be one of {', '.join(EXECUTORS)}, a dask.distributed Client or a scheduler "
        f"address; got {executor!r}",
    )


# -- one trial ------------------------------------------------------------------------------------
class _CellsFailed(Exception):
    """Some cells of a trial failed or gave a non-finite objective (the trial is recorded FAIL)."""


def _cell_value(ds: xr.Dataset, objective: str, tspec: TuneSpec) -> float:
    """The objective of one cell: the variable's mean over its dims (a per-time metric's time mean)."""
    if objective not in ds.data_vars or not np.issubdtype(ds[objective].dtype, np.number):
        names = sorted(
            v
            for v in ds.data_vars
            if v not in NOT_OBJECTIVES and np.issubdtype(ds[v].dtype, np.number)
        )
        raise tspec.spec._err(
            ("tune", "objective"),
            f"{objective!r} is not a numeric variable of the cell results; present: "
            f"{', '.join(names)}",
        )
    return float(ds[objective].mean(skipna=False))


def _run_trial(trial, tspec: TuneSpec, executor, optuna) -> float:
    from .executors import run_cells

    values = {p.key: p.suggest(trial) for p in tspec.params}
    spec_json = tspec.trial_spec(values).to_json()
    keys = tspec.cell_keys()
    n_runs = tspec.spec.n_runs
    per_run: dict[int, list[float]] = {r: [] for r in range(n_runs)}
    per_run_cells = len(keys) // n_runs
    run_values: list[float] = []
    cells = run_cells(spec_json, keys, executor)
    try:
        for key, ds in cells:
            if int(ds["failed"]):
                last = str(ds["error"].values).strip().splitlines() or ["(no traceback)"]
                trial.set_user_attr(_ERROR_ATTR, f"cell {key.name(tspec.spec)}: {last[-1]}")
                raise _CellsFailed(last[-1])
            try:
                value = _cell_value(ds, tspec.objective, tspec)
            except SpecError as exc:
                trial.set_user_attr(_ERROR_ATTR, str(exc))
                raise
            if not math.isfinite(value):
                trial.set_user_attr(
                    _ERROR_ATTR, f"cell {key.name(tspec.spec)}: {tspec.objective} = {value}"
                )
                raise _CellsFailed(f"{tspec.objective} = {value}")
            per_run[key.run].append(value)
            # report every run whose cells are all in, in run order
            while len(run_values) < n_runs and len(per_run[len(run_values)]) == per_run_cells:
                run_values.append(float(np.mean(per_run[len(run_values)])))
                trial.set_user_attr("cpfw_run_values", run_values)
                trial.report(float(np.mean(run_values)), step=len(run_values))
                if len(run_values) < n_runs and trial.should_prune():
                    raise optuna.TrialPruned()
    finally:
        cells.close()  # a pruned or failed trial cancels its cells not yet started
    return float(np.mean(run_values))


def _finished(trial, optuna) -> bool:
    """COMPLETE, PRUNED, or FAIL because of its cells (not an interrupted trial)."""
    s = optuna.trial.TrialState
    return trial.state in (s.COMPLETE, s.PRUNED) or (
        trial.state == s.FAIL and _ERROR_ATTR in trial.user_attrs
    )


def _sampler(tspec: TuneSpec, n_finished: int, shared: bool, optuna):
    """A TPE sampler seeded from (seed, finished trials): a resume proposes the same trials."""
    keys: list[str | int] = ["tune", n_finished]
    if shared:  # several workers at the same count must not propose the same point
        keys += [socket.gethostname(), os.getpid()]
    seed = int(keyed_seed_sequence(tspec.seed, *keys).generate_state(1)[0])
    return optuna.samplers.TPESampler(
        seed=seed, n_startup_trials=tspec.startup_trials, multivariate=True
    )


# -- the study ------------------------------------------------------------------------------------
def _redact(url: str) -> str:
    try:
        from sqlalchemy.engine import make_url

        return make_url(url).render_as_string(hide_password=True)
    except Exception:
        return url.split("@")[-1]


@contextlib.contextmanager
def _dir_lock(out: Path):
    """An exclusive lock on ``DIR/.tune.lock`` (released by the kernel if the process dies)."""
    import fcntl

    fd = os.open(out / ".tune.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise LockedError(
                f"{out} is being tuned by another live process (its study.db is in use); wait "
                "for it, or use --storage URL to share one study between processes"
            ) from None
        yield
    finally:
        os.close(fd)


def _check_dir(out: Path, tspec: TuneSpec) -> None:
    """``DIR/tuning.json`` holds the tuning's identity; another tuning is refused."""
    path = out / "tuning.json"
    if path.exists():
        stored = json.loads(path.read_text(encoding="utf-8"))
        if stored.get("hash") != tspec.hash:
            old, new = _flat(stored.get("identity", {})), _flat(tspec.identity())
            changed = sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))
            raise SpecMismatchError(
                f"{out} holds the study of another tuning (changed: {', '.join(changed) or '?'}); "
                "use a new --out directory, or delete this one to start over"
            )
    doc = {"identity": tspec.identity(), "hash": tspec.hash, "spec": tspec.spec.to_dict()}
    doc["cpfw"] = __version__
    write_atomic(path, json.dumps(doc, indent=2).encode("utf-8"))


def _flat(d: Any, prefix: tuple[str, ...] = ()) -> dict[str, str]:
    if isinstance(d, Mapping):
        out: dict[str, str] = {}
        for k, v in d.items():
            out.update(_flat(v, prefix + (str(k),)))
        return out
    return {".".join(prefix): json.dumps(d, sort_keys=True)}


def _sqlite_wal(storage) -> None:
    """Write-ahead log with ``synchronous = NORMAL``: a commit is not an fsync (Optuna commits
    several times per trial), and a killed process still loses no committed trial."""
    from sqlalchemy import event

    def on_connect(dbapi_connection, _record) -> None:
        cur = dbapi_connection.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    event.listen(storage.engine, "connect", on_connect)
    storage.engine.dispose()  # connections opened while the tables were made get it too


def _open_study(tspec: TuneSpec, url: str, shared: bool, optuna):
    import warnings

    kw: dict[str, Any] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if shared:  # a dead worker's trial goes stale after the grace period and is rerun
            kw = dict(heartbeat_interval=60, grace_period=180)
            retry = getattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", None)
            if retry is not None:  # Optuna >= 4.9
                kw["heartbeat_stale_trial_callback"] = retry(max_retry=2)
            else:
                kw["failed_trial_callback"] = optuna.storages.RetryFailedTrialCallback(max_retry=2)
        storage = optuna.storages.RDBStorage(url, **kw)
    if url.startswith("sqlite"):
        _sqlite_wal(storage)
    pruner = (
        optuna.pruners.MedianPruner(
            n_startup_trials=PRUNER_STARTUP_TRIALS, n_warmup_steps=tspec.warmup_runs
        )
        if tspec.pruner == "median"
        else optuna.pruners.NopPruner()
    )
    study = optuna.create_study(
        storage=storage,
        study_name=tspec.study_name,
        direction=tspec.direction,
        pruner=pruner,
        sampler=_sampler(tspec, 0, shared, optuna),
        load_if_exists=True,
    )
    stored = study.user_attrs.get("cpfw_hash")
    if stored is None:
        study.set_user_attr("cpfw_hash", tspec.hash)
        if tspec.baseline and tspec.baseline_values() and not study.trials:
            study.enqueue_trial(tspec.baseline_values(), user_attrs={"cpfw_baseline": True})
    elif stored != tspec.hash:
        raise SpecMismatchError(
            f"study {tspec.study_name!r} in {_redact(url)} belongs to another tuning (hash "
            f"{stored[:12]} there, {tspec.hash[:12]} here); set [tune] study to another name"
        )
    return study


def _recover(study, optuna) -> list[int]:
    """With the directory lock held: trials left RUNNING were killed; record them FAIL and rerun
    every interrupted trial (FAIL without a cell error) once with its parameters."""
    s = optuna.trial.TrialState
    for t in study.get_trials(deepcopy=False, states=(s.RUNNING,)):
        study.tell(t.number, state=s.FAIL)
    trials = study.get_trials(deepcopy=False)
    retried = {t.user_attrs.get(_RETRY_ATTR) for t in trials}
    rerun = []
    for t in trials:
        if t.state == s.FAIL and _ERROR_ATTR not in t.user_attrs and t.number not in retried:
            attrs = {_RETRY_ATTR: t.number}
            if "cpfw_baseline" in t.user_attrs:
                attrs["cpfw_baseline"] = True
            study.enqueue_trial(t.params, user_attrs=attrs)
            rerun.append(t.number)
    return rerun


# -- results ----------------------------------------------------------------------------------------
def results_dataset(study, tspec: TuneSpec, storage: str) -> xr.Dataset:
    """Every trial of ``study`` as a Dataset over ``trial`` (see :func:`tune`)."""
    trials = sorted(study.get_trials(deepcopy=False), key=lambda t: t.number)
    n_runs = tspec.spec.n_runs
    number = np.array([t.number for t in trials], dtype=np.int64)
    run_obj = np.full((len(trials), n_runs), np.nan)
    for i, t in enumerate(trials):
        rv = t.user_attrs.get("cpfw_run_values", [])
        run_obj[i, : len(rv)] = rv
    n_done = np.sum(np.isfinite(run_obj), axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n_done > 0, np.nansum(run_obj, axis=1) / np.maximum(n_done, 1), np.nan)
        dev = np.where(np.isfinite(run_obj), run_obj - mean[:, None], 0.0)
        var = np.sum(dev**2, axis=1) / (n_done - 1)
        se = np.where(n_done > 1, np.sqrt(var / n_done), np.nan)
    ds = xr.Dataset(coords={"trial": number, "run": np.arange(n_runs)})
    for p in tspec.params:
        if p.kind == "categorical" and not all(_number(c) for c in p.choices):
            vals = np.array([str(t.params.get(p.key, "")) for t in trials], dtype=object)
        else:
            vals = np.array([float(t.params.get(p.key, np.nan)) for t in trials])
        ds[p.name] = ("trial", vals, {"key": p.key, "search_space": json.dumps(p.as_dict())})
    obj = tspec.objective
    ds["objective"] = ("trial", mean, {"long_name": f"{obj}, mean over the runs evaluated"})
    ds["objective_se"] = ("trial", se, {"long_name": f"standard error of the mean {obj}"})
    ds["run_objective"] = (("trial", "run"), run_obj, {"long_name": f"{obj} of each run"})
    ds["n_runs_done"] = ("trial", n_done.astype(np.int64))
    ds["state"] = ("trial", np.array([t.state.name for t in trials], dtype=object))
    dur = [t.duration.total_seconds() if t.duration is not None else np.nan for t in trials]
    ds["duration"] = ("trial", np.array(dur, dtype=float), {"units": "s"})
    ds["error"] = (
        "trial",
        np.array([str(t.user_attrs.get(_ERROR_ATTR, "")) for t in trials], dtype=object),
    )
    best = _best(study, optuna=_optuna())
    ds.attrs.update(
        objective=obj,
        direction=tspec.direction,
        filter=tspec.label,
        study_name=tspec.study_name,
        storage=_redact(storage),
        best_trial=-1 if best is None else int(best.number),
        sampler=f"TPE (multivariate), seed {tspec.seed}, {tspec.startup_trials} startup trials",
        pruner=tspec.pruner,
        spec=json.dumps(tspec.spec.to_dict()),
        cpfw_version=__version__,
    )
    return ds


def _best(study, optuna):
    done = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    if not done:
        return None
    return study.best_trial


def _write_best(out: Path, tspec: TuneSpec, ds: xr.Dataset, best) -> Path:
    i = int(np.flatnonzero(ds["trial"].values == best.number)[0])
    mean, se = float(ds["objective"][i]), float(ds["objective_se"][i])
    pm = f" +- {se:.3g}" if math.isfinite(se) else ""
    state = ds["state"].values
    n = int(np.sum((state == "COMPLETE") | (state == "PRUNED") | (ds["error"].values != "")))
    comments = (
        f"cpfw tune: the best of {n} finished trials "
        f"(trial {best.number}): {tspec.objective} = {mean:.6g}{pm} over {tspec.spec.n_runs} runs",
        f"replace the [filters.{tspec.label}] table of the spec with this one",
    )
    text = to_toml(f"filters.{tspec.label}", tspec.filter_table(best.params), comments)
    path = out / "best.toml"
    write_atomic(path, text.encode("utf-8"))
    return path


def _trial_line(t, tspec: TuneSpec, optuna) -> str:
    rv = t.user_attrs.get("cpfw_run_values", [])
    val = f"{tspec.objective} = {np.mean(rv):.4g}" if rv else "no value"
    if len(rv) > 1:
        val += f" +- {np.std(rv, ddof=1) / np.sqrt(len(rv)):.2g}"
    params = ", ".join(f"{k.rsplit('.', 1)[-1]}={_fmt(v)}" for k, v in t.params.items())
    dur = t.duration.total_seconds() if t.duration is not None else float("nan")
    extra = f": {t.user_attrs[_ERROR_ATTR]}" if _ERROR_ATTR in t.user_attrs else ""
    runs = f"{len(rv)}/{tspec.spec.n_runs} runs"
    return f"trial {t.number} {t.state.name}: {val} ({params}; {runs}; {dur:.1f} s){extra}"


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


# -- the entry point --------------------------------------------------------------------------------
#: What the last :func:`tune` call of this process found (for the command line's report).
last_report: dict[str, Any] = {}


def tune(
    spec: Spec | Mapping | str | Path,
    out: str | Path,
    *,
    storage: str | None = None,
    trials: int | None = None,
    executor: Any = "processes",
    scheduler: str | None = None,
    max_workers: int | None = None,
    quiet: bool = False,
    progress_stream: TextIO | None = None,
    plot: bool = True,
) -> xr.Dataset:
    """Tune the ``[tune]`` table's parameters of one filter of ``spec``; resume a killed tuning.

    Parameters
    ----------
    spec : Spec, dict or path to a TOML file with a ``[tune]`` table
    out : directory
        Gets ``study.db`` (without ``storage``), ``tuning.json``, ``tuning.nc``, ``best.toml``,
        ``history.png`` and ``params.png``. A rerun continues the study in it.
    storage : str, optional
        An Optuna RDB URL (``postgresql://user@host/db``, ``mysql+pymysql://...``,
        ``sqlite:///path``) holding a study shared by every process pointed at it.
    trials : int, optional
        Finished trials to reach (default ``[tune] trials``); a study already there runs none.
    executor, scheduler, max_workers
        Where the cells of a trial run, as in :func:`cpfw.compare`; one pool or cluster serves
        every trial.
    quiet : bool
        No line per trial on ``progress_stream`` (default stderr).
    plot : bool
        Draw ``history.png`` and ``params.png``.

    Returns
    -------
    xarray.Dataset
        dims ``trial`` (the Optuna trial numbers) and ``run``: one variable per tuned parameter
        (named by the key's last part, the key in its ``key`` attribute), ``objective`` (mean
        over the runs evaluated), ``objective_se`` (its standard error over runs),
        ``run_objective`` (trial, run), ``n_runs_done``, ``state`` (COMPLETE, PRUNED, FAIL,
        RUNNING, WAITING), ``duration`` (s) and ``error``; attributes ``objective``,
        ``direction``, ``filter``, ``best_trial`` (-1 without a complete trial), ``study_name``,
        ``storage`` (password hidden) and ``spec``.
    """
    optuna = _optuna()
    tspec = TuneSpec.from_spec(spec)
    n_target = tspec.trials if trials is None else trials
    if isinstance(n_target, bool) or not isinstance(n_target, int) or n_target < 0:
        raise ParameterError("trials", f"must be an integer >= 0, got {n_target!r}")
    ensure_plugins(tspec.spec.plugins)
    from . import validate

    validate(tspec.trial_spec(tspec.baseline_values()))
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ParameterError("out", f"{out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    shared = storage is not None
    url = storage if shared else f"sqlite:///{(out / 'study.db').resolve()}"
    stream = progress_stream or sys.stderr
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    lock = contextlib.nullcontext() if shared else _dir_lock(out)
    with lock:
        _check_dir(out, tspec)
        study = _open_study(tspec, url, shared, optuna)
        rerun = [] if shared else _recover(study, optuna)
        if rerun and not quiet:
            print(f"resuming: rerunning interrupted trials {rerun}", file=stream)

        def n_finished() -> int:
            return sum(_finished(t, optuna) for t in study.get_trials(deepcopy=False))

        failures: list[str] = []
        started = time.perf_counter()
        completed_here = 0

        def after_trial(study_, frozen) -> None:
            nonlocal completed_here
            if not quiet:
                print(_trial_line(frozen, tspec, optuna), file=stream, flush=True)
            if frozen.state == optuna.trial.TrialState.COMPLETE:
                completed_here += 1
            elif _ERROR_ATTR in frozen.user_attrs:
                failures.append(frozen.user_attrs[_ERROR_ATTR])
            n = n_finished()
            study_.sampler = _sampler(tspec, n, shared, optuna)
            if n >= n_target or (len(failures) >= 3 and completed_here == 0):
                study_.stop()

        n0 = n_finished()
        if n0 < n_target:
            study.sampler = _sampler(tspec, n0, shared, optuna)
            with _study_executor(executor, scheduler, max_workers, len(tspec.cell_keys())) as ex:
                study.optimize(
                    lambda trial: _run_trial(trial, tspec, ex, optuna),
                    callbacks=[after_trial],
                    catch=(_CellsFailed,),
                    gc_after_trial=False,
                )
        if len(failures) >= 3 and completed_here == 0:
            raise TuningError(
                f"the first {len(failures)} trials failed, the last with: {failures[-1]}"
            )
        ds = results_dataset(study, tspec, url)
        write_atomic(out / "tuning.nc", ds)
        best = _best(study, optuna)
        paths = [out / "tuning.nc"]
        if best is not None:
            paths.append(_write_best(out, tspec, ds, best))
        if plot:
            from .tuning_plot import plot_tuning

            paths += plot_tuning(ds, out)
    last_report.clear()
    last_report.update(
        best=best,
        paths=paths,
        n_finished=n_finished(),
        elapsed=time.perf_counter() - started,
        tspec=tspec,
        best_toml=(out / "best.toml").read_text(encoding="utf-8") if best is not None else None,
    )
    return ds
