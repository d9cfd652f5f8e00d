"""The experiment specification: a Python object or a TOML file (docs/architecture.md#running-at-scale).

A spec names a model with parameters, a table of named filter configurations, ``n_runs``, a
``seed`` and what to keep. Any model or filter parameter (also inside ``constraint_params``) given
as a list is a *sweep*; the sweep dimension is named after the parameter. A parameter whose value
really is a list (``observed``, ``x0``, a matrix) is written ``{value = [...]}``.

TOML layout::

    title = "NMSE against d_x"          # optional, free text
    seed = 0                            # int >= 0
    n_runs = 30                         # int >= 1
    plugins = ["mypkg.myfilters"]       # optional: modules imported and registered in every worker

    [model]
    name = "lorenz96"
    d_x = [50, 100, 150]                # a sweep
    n_obs = 100

    [filters.PF]
    filter = "bootstrap"
    N = 100

    [filters.CPF]
    filter = "bootstrap"
    N = 100
    constraint = "barrier"
    constraint_params = {p = 4}

    [output]
    keep = "estimates"                  # "metrics" | "estimates" | "particles"
    particle_times = [75]               # observation indices n (1..M), with keep = "particles"
                                        # (particle and ensemble filters; a Kalman keeps none)

    [plot]                              # optional: what ``cpfw plot DIR`` draws (no effect on numbers)
    nmse_vs = "d_x"
    kde = {run = 0, n = 75, components = [1, 10, 50, 60], component_base = 1}

    [expected]                          # optional: the scores a run must give (--check), see
    cpfw = "0.1.0"                      # cpfw.harness.expected; no effect on numbers or hash
    date = "2026-12-14"
    runs = 30
    k_se = 4.0
    floor = 0.05
    d_x = [50, 100, 150]
    nmse.pf = [1.01, 1.09, 1.12]
    tol.pf = [0.051, 0.055, 0.056]
    nmse.cpf = [0.086, 0.086, 0.1]
    tol.cpf = [0.0052, 0.0051, 0.0066]
    [tune]                              # optional: what ``cpfw tune`` tunes (cpfw.tuning)
    filter = "CPF"
    [infer]                             # optional: what ``cpfw infer`` infers (cpfw.inference)
    filter = "PF"

Errors (unknown keys, wrong types, empty sweeps, conflicting sweeps) are :class:`SpecError`, a
:class:`cpfw.errors.ParameterError` whose parameter is the dotted key (``filters.CPF.N``) and
whose message names the file and line.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ParameterError
from ..registry import accepted_parameters
from ..results import to_jsonable

__all__ = ["Spec", "SpecError", "Sweep", "load_spec", "KEEP_CHOICES"]

KEEP_CHOICES = ("metrics", "estimates", "particles")
TOP_KEYS = (
    "title",
    "seed",
    "n_runs",
    "plugins",
    "model",
    "filters",
    "output",
    "plot",
    "expected",
    "tune",
    "infer",
    "base_dir",
    "data",
)
OUTPUT_KEYS = ("keep", "particle_times", "divergence_bound")
PLOT_KEYS = ("nmse_vs", "rmse_at", "kde")
KDE_KEYS = ("run", "n", "components", "component_base", "point")
RESERVED_DIMS = ("filter", "run", "time", "state", "obs", "particle", "kept_time")
_LABEL_RE = re.compile(r"^[A-Za-z0-9_\-]+$")
#: Keys of a filter table read by the harness (the rest go to the filter factory).
FILTER_META = ("filter", "constraint", "constraint_params")
#: Parameters whose string values name plugins of a kind, checked against the registry.
PLUGIN_NAME_PARAMS = {"scheme": "schemes", "kernel": "schemes", "resampler": "resamplers"}


#: Deepest nesting of arrays and tables a spec may have (a sweep of lists is three or four).
MAX_NESTING = 32


def _nesting(value) -> int:
    """The nesting depth of dicts and lists in ``value`` (iterative: no recursion limit)."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        v, depth = stack.pop()
        deepest = max(deepest, depth)
        if depth > MAX_NESTING:
            break
        if isinstance(v, dict):
            stack.extend((c, depth + 1) for c in v.values())
        elif isinstance(v, list):
            stack.extend((c, depth + 1) for c in v)
    return deepest


class SpecError(ParameterError):
    """A bad experiment spec; ``parameter`` is the dotted key, the message names file and line."""


class _Locator:
    """Line numbers of dotted keys in a TOML text (tomllib keeps none)."""

    _header = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
    _key = re.compile(
        r"^\s*((?:[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*')(?:\s*\.\s*(?:[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*'))*)\s*="
    )
    _inline_key = re.compile(r"[{,]\s*([A-Za-z0-9_\-]+)\s*=")

    def __init__(self, text: str | None, source: str | None):
        self.source = source
        self.lines: dict[tuple[str, ...], int] = {}
        if text is None:
            return
        table: tuple[str, ...] = ()
        for i, line in enumerate(text.splitlines(), start=1):
            m = self._header.match(line)
            if m:
                table = self._split(m.group(1))
                self.lines.setdefault(table, i)
                continue
            m = self._key.match(line)
            if m:
                path = table + self._split(m.group(1))
                self.lines.setdefault(path, i)
                rest = line[m.end() :]
                for km in self._inline_key.finditer(rest):
                    self.lines.setdefault(path + (km.group(1),), i)

    @staticmethod
    def _split(dotted: str) -> tuple[str, ...]:
        parts = re.findall(r"\"[^\"]*\"|'[^']*'|[^.\s]+", dotted)
        return tuple(p.strip("\"'") for p in parts)

    def where(self, path: tuple[str, ...]) -> str:
        """ "(spec.toml, line 12)" for the key, or its nearest enclosing key found."""
        for k in range(len(path), 0, -1):
            if path[:k] in self.lines:
                return f"({self.source}, line {self.lines[path[:k]]})"
        if self.source is None:
            return "(in the spec object)"
        return f"({self.source})"

    def error(self, path: tuple[str, ...], message: str) -> SpecError:
        return SpecError(".".join(path) or "spec", f"{message} {self.where(path)}")


@dataclass(frozen=True)
class Sweep:
    """One sweep dimension: its name, values, and where it was given."""

    name: str
    values: tuple
    path: tuple[str, ...]


def _sweep_key(value: Any) -> tuple:
    """What makes two sweep values the same: numbers by value (8 == 8.0), bools apart from them."""
    if isinstance(value, bool):
        return ("bool", value)
    if isinstance(value, int | float):
        return ("number", float(value))
    return ("other", json.dumps(to_jsonable(value), sort_keys=True))


def _is_literal(value: Any) -> bool:
    return isinstance(value, Mapping) and set(value) == {"value"}


def _scalar_ok(value: Any) -> bool:
    return isinstance(value, bool | int | float | str)


@dataclass
class Spec:
    """An experiment: model (with sweeps), named filters, runs, seed and outputs.

    Parameters
    ----------
    model : dict
        ``{"name": "lorenz96", "d_x": [8, 12], ...}``: a list value is a sweep, ``{"value": [...]}``
        a literal list.
    filters : dict
        ``{label: {"filter": "bootstrap", "N": 100, "constraint": "barrier",
        "constraint_params": {"p": 4}}}``; labels are ``[A-Za-z0-9_-]+``.
    n_runs, seed : int
    output : dict
        ``keep`` in "metrics" | "estimates" | "particles" (default "estimates"); ``particle_times``.
    plugins : list of str
        Modules with ``@cpfw.hookimpl`` functions, imported and registered in every worker.
    plot : dict
        What ``cpfw plot`` draws; does not enter the spec hash.
    expected : dict
        The scores a run must give (:mod:`cpfw.harness.expected`); does not enter the spec hash.
    tune : dict
        What ``cpfw tune`` tunes (checked by :mod:`cpfw.tuning.study`); not in the spec hash.
    infer : dict
        What ``cpfw infer`` infers (checked by :mod:`cpfw.inference.spec`); not in the spec hash.
    base_dir : str, optional
        The directory put on ``sys.path`` before the ``plugins`` and ``"module:attribute"``
        references are imported, and against which a relative ``[data] file`` is read (a TOML
        spec: its own directory unless it says otherwise; docs/user-guide.md#spec-references).
        Not in the spec hash.
    data : dict
        Observations from a file instead of simulated data (:mod:`cpfw.harness.observed`):
        ``file``, optional ``time``, ``columns``, ``variable``, ``format``; the file's SHA-256 is
        recorded as ``sha256`` and enters the spec hash (its path does not).
    """

    model: dict
    filters: dict
    n_runs: int = 1
    seed: int = 0
    output: dict = field(default_factory=dict)
    plugins: list = field(default_factory=list)
    title: str = ""
    plot: dict = field(default_factory=dict)
    expected: dict = field(default_factory=dict)
    tune: dict = field(default_factory=dict)
    infer: dict = field(default_factory=dict)
    base_dir: str | None = None
    data: dict = field(default_factory=dict)
    source: str | None = field(default=None, repr=False, compare=False)
    _locator: _Locator | None = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        if self._locator is None:
            self._locator = _Locator(None, self.source)
        self._validate()

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: Mapping, *, source: str | None = None, text: str | None = None) -> Spec:
        """A Spec from a (TOML-shaped) dict; ``text`` (the TOML source) gives line numbers."""
        loc = _Locator(text, source)
        if not isinstance(d, Mapping):
            raise loc.error((), f"a spec must be a table/dict, got {type(d).__name__}")
        if _nesting(d) > MAX_NESTING:
            raise loc.error(
                (),
                f"arrays or tables nested more than {MAX_NESTING} levels deep; a spec needs a few",
            )
        for key in d:
            if key not in TOP_KEYS:
                raise loc.error((key,), f"unknown key; accepted: {', '.join(TOP_KEYS)}")
        for key in ("model", "filters"):
            if key not in d:
                raise loc.error((key,), f"the [{key}] table is required")
        kw = {k: copy.deepcopy(d[k]) for k in TOP_KEYS if k in d}
        if source is not None and text is not None:  # a spec file: paths relative to its folder
            folder = Path(source).resolve().parent
            base = kw.get("base_dir")
            if base is None or (isinstance(base, str) and base and not Path(base).is_absolute()):
                kw["base_dir"] = str((folder / (base or ".")).resolve())
        return cls(**kw, source=source, _locator=loc)

    @classmethod
    def from_toml(cls, path: str | Path) -> Spec:
        """Read a TOML spec file (tomllib); errors name the key and the line."""
        path = Path(path)
        text = read_spec_text(path)
        too_deep = SpecError(
            "spec",
            f"{path}: arrays or tables nested more than {MAX_NESTING} levels deep; a spec needs "
            "a few",
        )
        try:
            d = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise SpecError("spec", f"{path}: not valid TOML: {exc}") from None
        except RecursionError:  # tomllib parses nested arrays recursively
            raise too_deep from None
        return cls.from_dict(d, source=str(path), text=text)

    # -- validation -----------------------------------------------------------------------------
    def _err(self, path: tuple[str, ...], message: str) -> SpecError:
        return self._locator.error(path, message)

    def _int(self, path, value, minimum) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self._err(path, f"expected an integer, got {type(value).__name__} {value!r}")
        if value < minimum:
            raise self._err(path, f"must be an integer >= {minimum}, got {value}")
        return value

    def _str(self, path, value) -> str:
        if not isinstance(value, str) or not value:
            raise self._err(path, f"expected a non-empty string, got {value!r}")
        return value

    def _table(self, path, value) -> dict:
        if not isinstance(value, Mapping):
            raise self._err(path, f"expected a table, got {type(value).__name__} {value!r}")
        return dict(value)

    def _check_value(self, path, value) -> None:
        """A parameter value: a scalar, a non-empty list of scalars (a sweep) or {value = ...}."""
        if _is_literal(value):
            return
        if isinstance(value, list):
            if not value:
                raise self._err(path, "an empty sweep: a list needs at least one value")
            bad = [v for v in value if not (_scalar_ok(v) or _is_literal(v))]
            if bad:
                raise self._err(
                    path,
                    f"a sweep takes scalars (write a list-valued parameter as {{value = [...]}}), "
                    f"got {bad[0]!r}",
                )
            keys = [_sweep_key(v) for v in value]
            if len(set(keys)) != len(value):
                first = next(v for i, v in enumerate(value) if keys[i] in keys[:i])
                raise self._err(
                    path,
                    f"a sweep has repeated values ({first!r} twice, 8 and 8.0 count as one): {value!r}",
                )
            return
        if isinstance(value, Mapping):
            raise self._err(
                path,
                f"a table is not a parameter value (a literal is {{value = ...}}), got {value!r}",
            )
        if not _scalar_ok(value):
            raise self._err(path, f"unsupported value {value!r}")

    def _validate(self) -> None:
        self.seed = self._int(("seed",), self.seed, 0)
        self.n_runs = self._int(("n_runs",), self.n_runs, 1)
        if not isinstance(self.title, str):
            raise self._err(("title",), f"expected a string, got {self.title!r}")
        if not isinstance(self.plugins, list) or not all(
            isinstance(p, str) and p for p in self.plugins
        ):
            raise self._err(("plugins",), f"expected a list of module names, got {self.plugins!r}")
        if self.base_dir is not None:
            self.base_dir = str(self._str(("base_dir",), self.base_dir))
        self.model = self._table(("model",), self.model)
        if "name" not in self.model:
            raise self._err(("model", "name"), 'the model needs a name, e.g. name = "lorenz96"')
        self._str(("model", "name"), self.model["name"])
        for key, value in self.model.items():
            if key == "rng":
                raise self._err(("model", key), "is set by the harness from seed; remove it")
            if key != "name":
                self._check_value(("model", key), value)
        self.filters = self._table(("filters",), self.filters)
        if not self.filters:
            raise self._err(("filters",), "at least one filter is required")
        for label, cfg in self.filters.items():
            path = ("filters", label)
            if not isinstance(label, str) or not _LABEL_RE.match(label):
                raise self._err(path, "a filter label may use only letters, digits, '_' and '-'")
            cfg = self.filters[label] = self._table(path, cfg)
            if "filter" not in cfg:
                raise self._err(path + ("filter",), 'each filter needs filter = "<plugin name>"')
            self._str(path + ("filter",), cfg["filter"])
            if "constraint" in cfg:
                self._str(path + ("constraint",), cfg["constraint"])
            if "constraint_params" in cfg:
                if "constraint" not in cfg:
                    raise self._err(
                        path + ("constraint_params",), 'given without a constraint = "<name>"'
                    )
                cp = cfg["constraint_params"] = self._table(
                    path + ("constraint_params",), cfg["constraint_params"]
                )
                for k, v in cp.items():
                    self._check_value(path + ("constraint_params", k), v)
            for key, value in cfg.items():
                if key in ("rng", "model"):
                    raise self._err(path + (key,), "is set by the harness; remove it")
                if key not in FILTER_META:
                    self._check_value(path + (key,), value)
        self.output = self._table(("output",), self.output)
        for key in self.output:
            if key not in OUTPUT_KEYS:
                raise self._err(("output", key), f"unknown key; accepted: {', '.join(OUTPUT_KEYS)}")
        bound = self.output.get("divergence_bound")
        if bound is not None and (
            isinstance(bound, bool)
            or not isinstance(bound, int | float)
            or not 0 < bound < float("inf")
        ):
            raise self._err(
                ("output", "divergence_bound"),
                f"must be a positive number (the largest sane |estimate|), got {bound!r}",
            )
        keep = self.output.setdefault("keep", "estimates")
        if keep not in KEEP_CHOICES:
            raise self._err(
                ("output", "keep"), f"must be one of {', '.join(KEEP_CHOICES)}; got {keep!r}"
            )
        pt = self.output.get("particle_times")
        if keep == "particles":
            if not isinstance(pt, list) or not pt:
                raise self._err(
                    ("output", "particle_times"),
                    'keep = "particles" needs particle_times = [n, ...] (observation indices)',
                )
            for n in pt:
                self._int(("output", "particle_times"), n, 1)
        elif pt is not None:
            raise self._err(("output", "particle_times"), 'is only used with keep = "particles"')
        self.plot = self._table(("plot",), self.plot)
        for key in self.plot:
            if key not in PLOT_KEYS:
                raise self._err(("plot", key), f"unknown key; accepted: {', '.join(PLOT_KEYS)}")
        if "nmse_vs" in self.plot:
            self._str(("plot", "nmse_vs"), self.plot["nmse_vs"])
        if "kde" in self.plot:
            kde = self._table(("plot", "kde"), self.plot["kde"])
            for key in kde:
                if key not in KDE_KEYS:
                    raise self._err(
                        ("plot", "kde", key), f"unknown key; accepted: {', '.join(KDE_KEYS)}"
                    )
        self.tune = self._table(("tune",), self.tune)
        self.infer = self._table(("infer",), self.infer)
        self._validate_data()
        self._sweeps = self._collect_sweeps()
        if "nmse_vs" in self.plot and self.plot["nmse_vs"] not in self.dims:
            raise self._err(
                ("plot", "nmse_vs"),
                f"{self.plot['nmse_vs']!r} is not a sweep dim; sweep dims: {', '.join(self.dims) or '(none)'}",
            )
        from .expected import validate_expected

        self.expected = validate_expected(self, self.expected)

    def _validate_data(self) -> None:
        """The [data] table: keys and types; the file's SHA-256 recorded when not given."""
        from .observed import DATA_KEYS, data_path

        self.data = self._table(("data",), self.data)
        if not self.data:
            return
        for key in self.data:
            if key not in DATA_KEYS:
                raise self._err(("data", key), f"unknown key; accepted: {', '.join(DATA_KEYS)}")
        if "file" not in self.data:
            raise self._err(("data", "file"), 'the [data] table needs file = "<path>"')
        for key in ("file", "time", "variable", "format", "sha256"):
            if key in self.data:
                self._str(("data", key), self.data[key])
        cols = self.data.get("columns")
        if cols is not None and not (
            isinstance(cols, list) and cols and all(isinstance(c, str) and c for c in cols)
        ):
            raise self._err(("data", "columns"), f"expected a list of column names, got {cols!r}")
        if "sha256" not in self.data:
            from ..observations_io import file_sha256

            path = data_path(self)
            if not path.is_file():
                raise self._err(("data", "file"), f"{path}: no such file")
            self.data["sha256"] = file_sha256(path)

    def _collect_sweeps(self) -> dict[str, Sweep]:
        sweeps: dict[str, Sweep] = {}
        model_names = set()

        def add(name: str, values: list, path: tuple[str, ...], from_model: bool) -> None:
            if name in RESERVED_DIMS:
                raise self._err(path, f"cannot sweep a parameter named {name!r} (a reserved dim)")
            if not (name.isidentifier() and name.isascii()):
                # a sweep names a dim of results.nc, and netCDF refuses "/", a leading dot and
                # more; cell files are named by a safe encoding in any case
                # (docs/architecture.md#storage)
                raise self._err(
                    path,
                    f"cannot sweep a parameter named {name!r}: a sweep dim name is a Python "
                    "identifier (ASCII letters, digits and _, not starting with a digit)",
                )
            vals = tuple(to_jsonable(values))
            if name in sweeps:
                old = sweeps[name]
                if from_model or old.path[0] == "model" or old.values != vals:
                    raise self._err(
                        path,
                        f"the sweep {name!r} is also given at {'.'.join(old.path)} "
                        f"{self._locator.where(old.path)} with "
                        + ("other values" if old.values != vals else "the model")
                        + "; a sweep dim must have one meaning",
                    )
                return
            sweeps[name] = Sweep(name, vals, path)
            if from_model:
                model_names.add(name)

        for key, value in self.model.items():
            if isinstance(value, list):
                add(key, value, ("model", key), True)
        for label, cfg in self.filters.items():
            for key, value in cfg.items():
                if isinstance(value, list):
                    add(key, value, ("filters", label, key), False)
            for key, value in cfg.get("constraint_params", {}).items():
                if isinstance(value, list):
                    add(key, value, ("filters", label, "constraint_params", key), False)
        return sweeps

    # -- sweeps -------------------------------------------------------------------------------
    @property
    def sweeps(self) -> dict[str, Sweep]:
        """Every sweep dim: model sweeps first (spec order), then filter sweeps."""
        return self._sweeps

    @property
    def dims(self) -> list[str]:
        return list(self._sweeps)

    @property
    def model_dims(self) -> list[str]:
        return [n for n, s in self._sweeps.items() if s.path[0] == "model"]

    def filter_dims(self, label: str) -> list[str]:
        """The sweep dims of filter ``label``'s own parameters."""
        cfg = self.filters[label]
        own = {k for k, v in cfg.items() if isinstance(v, list)}
        own |= {k for k, v in cfg.get("constraint_params", {}).items() if isinstance(v, list)}
        return [n for n, s in self._sweeps.items() if s.path[0] == "filters" and n in own]

    def model_points(self) -> list[tuple[int, ...]]:
        """Index tuples over the model sweep dims (``[()]`` without model sweeps)."""
        return list(
            itertools.product(*(range(len(self._sweeps[d].values)) for d in self.model_dims))
        )

    def filter_points(self, label: str) -> list[tuple[int, ...]]:
        dims = self.filter_dims(label)
        return list(itertools.product(*(range(len(self._sweeps[d].values)) for d in dims)))

    def model_params(self, point: tuple[int, ...]) -> tuple[str, dict]:
        """(model name, parameters) at a model sweep point."""
        values = dict(zip(self.model_dims, point, strict=True))
        params = {}
        for key, value in self.model.items():
            if key == "name":
                continue
            params[key] = _resolve(value, self._sweeps.get(key), values.get(key))
        return self.model["name"], params

    def filter_params(self, label: str, point: tuple[int, ...]) -> dict:
        """The filter config (with ``constraint_params``) at filter ``label``'s own sweep point."""
        values = dict(zip(self.filter_dims(label), point, strict=True))
        cfg = self.filters[label]
        out: dict[str, Any] = {}
        for key, value in cfg.items():
            if key == "constraint_params":
                out[key] = {
                    k: _resolve(v, self._sweeps.get(k), values.get(k)) for k, v in value.items()
                }
            elif key in ("filter", "constraint"):
                out[key] = value
            else:
                out[key] = _resolve(value, self._sweeps.get(key), values.get(key))
        return out

    # -- deep checks ----------------------------------------------------------------------------
    def check_plugins(self) -> None:
        """Check plugin names and parameter names against the registry (no objects are built)."""
        from ..registry import get_registry

        reg = get_registry()
        self._check_factory(reg, "models", self.model["name"], ("model",), self.model, {"name"})
        self._check_plugin_names(reg, ("model",), self.model)
        for label, cfg in self.filters.items():
            path = ("filters", label)
            self._check_plugin_names(reg, path, cfg)
            self._check_factory(reg, "filters", cfg["filter"], path, cfg, set(FILTER_META))
            if "constraint" in cfg:
                self._check_factory(
                    reg,
                    "constraints",
                    cfg["constraint"],
                    path + ("constraint_params",),
                    cfg.get("constraint_params", {}),
                    set(),
                    name_path=path + ("constraint",),
                )

    def _check_plugin_names(self, reg, path, params) -> None:
        """``scheme``, ``kernel``, ``resampler`` values (each value of a sweep) name plugins."""
        for key, kind in PLUGIN_NAME_PARAMS.items():
            if key not in params:
                continue
            value = params[key]
            for v in value if isinstance(value, list) else [value]:
                if not isinstance(v, str):
                    raise self._err(path + (key,), f"expected a {kind[:-1]} name, got {v!r}")
                known = reg.catalogue()[kind]
                if v not in known:
                    raise self._err(
                        path + (key,),
                        f"unknown {kind[:-1]} {v!r}; registered: {', '.join(sorted(known))}",
                    )

    def _check_factory(self, reg, kind, name, path, params, skip, name_path=None) -> None:
        from ..errors import UnknownPluginError

        try:
            plugin = reg.get(kind, name)
        except UnknownPluginError as exc:
            raise self._err(
                name_path or path + ("name" if kind == "models" else "filter",), str(exc)
            ) from None
        accepted = accepted_parameters(plugin.factory)
        if accepted is None:
            return
        accepted = [a for a in accepted if a not in ("model", "rng")]
        for key in params:
            if key not in skip and key not in accepted:
                raise self._err(
                    path + (key,),
                    f"unknown key: not a parameter of {kind[:-1]} {name!r}; accepted: "
                    f"{', '.join(accepted)}",
                )

    def references(self) -> list[tuple[tuple[str, ...], str]]:
        """Every ``"module:attribute"`` string among the parameters (sweep values included), with
        its dotted key path (docs/user-guide.md#spec-references)."""
        from ..references import is_reference

        found: list[tuple[tuple[str, ...], str]] = []

        def scan(path: tuple[str, ...], value: Any) -> None:
            for v in value if isinstance(value, list) else [value]:
                if is_reference(v):
                    found.append((path, v))

        for key, value in self.model.items():
            if key != "name":
                scan(("model", key), value)
        for label, cfg in self.filters.items():
            for key, value in cfg.items():
                if key == "constraint_params":
                    for k, v in value.items():
                        scan(("filters", label, key, k), v)
                elif key not in ("filter", "constraint"):
                    scan(("filters", label, key), value)
        return found

    def import_path(self) -> str | None:
        """The directory to put on ``sys.path`` for this spec's code (None: it names no code)."""
        return self.base_dir if (self.plugins or self.references()) else None

    def locate(self, path: tuple[str, ...]) -> str:
        """ "(file, line N)" for a dotted key path."""
        return self._locator.where(path)

    # -- identity -----------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The spec as a TOML-shaped dict (round-trips through :meth:`from_dict`), without the
        ``[expected]`` table: that belongs to the spec file, not to the experiment (an output
        directory's spec.json and the results' ``spec`` attribute do not carry it)."""
        d = {
            "title": self.title,
            "seed": self.seed,
            "n_runs": self.n_runs,
            "plugins": list(self.plugins),
            "model": copy.deepcopy(self.model),
            "filters": copy.deepcopy(self.filters),
            "output": copy.deepcopy(self.output),
            "plot": copy.deepcopy(self.plot),
        }
        if self.tune:
            d["tune"] = copy.deepcopy(self.tune)
        if self.infer:
            d["infer"] = copy.deepcopy(self.infer)
        if self.base_dir is not None:
            d["base_dir"] = self.base_dir
        if self.data:
            d["data"] = copy.deepcopy(self.data)
        return to_jsonable(d)

    def to_json(self) -> str:
        """JSON of :meth:`to_dict`, keys in spec order (filter order is kept; the hash sorts)."""
        return json.dumps(self.to_dict())

    def numbers_dict(self) -> dict:
        """The parts that decide the numbers (no title, no plot, tune or infer table, no base_dir)."""
        d = self.to_dict()
        d.pop("title")
        d.pop("plot")
        d.pop("tune", None)
        d.pop("infer", None)
        d.pop("base_dir", None)
        if "data" in d:  # the file's content (sha256) decides the numbers, not its path
            d["data"] = {k: v for k, v in d["data"].items() if k != "file"}
        return d

    @property
    def hash(self) -> str:
        """SHA-256 of the canonical JSON of :meth:`numbers_dict`."""
        text = json.dumps(self.numbers_dict(), sort_keys=True)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()


def read_spec_text(path: Path) -> str:
    """The UTF-8 text of a spec file; a missing, unreadable, non-file or non-UTF-8 path is a
    SpecError (parameter ``spec``) saying which."""
    if path.is_dir():
        raise SpecError("spec", f"{path} is a directory; give the spec's TOML file")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise SpecError("spec", f"{path}: no such file") from None
    except PermissionError:
        raise SpecError("spec", f"{path}: permission denied (cannot read the spec)") from None
    except OSError as exc:
        raise SpecError("spec", f"{path}: cannot be read ({exc.strerror or exc})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise SpecError(
            "spec", f"{path}: not UTF-8 text (byte 0x{data[exc.start]:02x} on line {line})"
        ) from None


def _resolve(value: Any, sweep: Sweep | None, index: int | None) -> Any:
    if isinstance(value, list):
        assert sweep is not None and index is not None
        value = value[index]
    if _is_literal(value):
        return copy.deepcopy(value["value"])
    return value


def load_spec(spec: Spec | Mapping | str | Path) -> Spec:
    """A Spec from a Spec, a dict, or a path to a TOML file."""
    if isinstance(spec, Spec):
        return spec
    if isinstance(spec, str | Path):
        return Spec.from_toml(spec)
    if isinstance(spec, Mapping):
        return Spec.from_dict(spec)
    raise ParameterError(
        "spec", f"expected a Spec, a dict or a path to a TOML file, got {type(spec).__name__}"
    )
