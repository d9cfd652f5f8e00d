"""The expected scores of a spec (its ``[expected]`` table) and the check of a run against them.

A paper spec carries the mean NMSE each filter gave, per value of one sweep dim, with a tolerance
per row; ``cpfw run SPEC --check`` and ``cpfw reproduce NAME --check`` compare a run with it and
exit with status 1 on any drift, so a change that moves the science (a kernel that is faster and
quietly worse) does not land unnoticed. TOML layout::

    [expected]
    cpfw = "0.1.0"                 # the cpfw version the numbers were measured with
    date = "2026-12-14"            # the UTC date of the measurement
    runs = 4                       # measured over runs 0..runs-1 (normally n_runs)
    k_se = 4.0                     # tol = max(k_se * SE, floor * nmse), SE over the spec's runs
    floor = 0.05                   # a relative floor: never less than 5 % of the expected NMSE
    d_x = [20, 40, 60, 80]         # the sweep dim the lists follow, and its values
    nmse.PF = [1.01, 1.05, 1.08, 1.10]
    tol.PF = [0.061, 0.072, 0.061, 0.07]

A row (filter, sweep value) is *ok* when ``|measured - expected| <= tol``, where ``measured`` is
the mean NMSE of the new run over its runs ``0..runs-1`` (the runs are seeded, so these are the
runs the table was measured on); a failed run makes the row's mean NaN, a DRIFT.
Other sweep dims of the spec must have a single value. The standard error of the mean is
``std(ddof=1) / sqrt(n_runs)`` of the per-run NMSE of the measuring run; ``floor`` guards the
rows whose runs happened to agree closely (a small spec has few runs, and its SE estimate is
noisy). ``k_se`` and ``floor`` are the rule :func:`expected_table` applies (kept across updates;
edit them and update again to change it); ``--check`` reads only ``tol``. :func:`expected_table` measures a table, :func:`update_spec_file` rewrites only the
``[expected]`` block of a TOML file (comments and the rest of the layout are kept). When a
rewrite is legitimate: docs/architecture.md#results and CONTRIBUTING.md.
"""

from __future__ import annotations

import difflib
import json
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, date, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import xarray as xr

    from .spec import Spec

__all__ = [
    "K_SE",
    "FLOOR",
    "Row",
    "validate_expected",
    "expected_dim",
    "rows_json",
    "check",
    "check_run",
    "format_rows",
    "expected_table",
    "render_block",
    "replace_block",
    "update_spec_file",
    "finished_results",
]

#: Default tolerance rule of a new table: K_SE standard errors of the mean, at least FLOOR x nmse.
K_SE = 4.0
FLOOR = 0.05
META_KEYS = ("cpfw", "date", "runs", "k_se", "floor")
TABLE_KEYS = ("nmse", "tol")
_DATE_RE = re.compile(r"^\d{4}-\d{2}-\d{2}$")


# -- validation (called by Spec._validate) ------------------------------------------------------
def _number(spec: Spec, path: tuple[str, ...], value: Any, *, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise spec._err(path, f"expected a finite number, got {value!r}")
    if value < 0 or (positive and value == 0):
        raise spec._err(path, f"must be {'> 0' if positive else '>= 0'}, got {value}")
    return float(value)


def expected_dim(spec: Spec) -> str | None:
    """The sweep dim the ``[expected]`` lists follow (None when the spec names none)."""
    dims = [k for k in spec.expected if k not in META_KEYS + TABLE_KEYS]
    return dims[0] if dims else None


def validate_expected(spec: Spec, expected: Any) -> dict:
    """Check an ``[expected]`` table against ``spec`` (its filters and sweeps); return it.

    Errors are :class:`cpfw.harness.SpecError` naming the dotted key (``expected.nmse.CPF``) and
    the line. An empty table means "no expected scores".
    """
    root = ("expected",)
    exp = spec._table(root, expected)
    if not exp:
        return exp
    dims = [k for k in exp if k not in META_KEYS + TABLE_KEYS]
    for key in dims:
        if key not in spec.sweeps:
            accepted = ", ".join(META_KEYS + TABLE_KEYS + tuple(spec.dims))
            raise spec._err(root + (key,), f"unknown key; accepted: {accepted} (a sweep dim)")
    if len(dims) > 1:
        raise spec._err(
            root + (dims[1],), f"[expected] follows one sweep dim; got {', '.join(dims)}"
        )
    dim = dims[0] if dims else None
    for d, sweep in spec.sweeps.items():
        if d != dim and len(sweep.values) > 1:
            raise spec._err(
                root,
                f"the spec sweeps {d!r} over {len(sweep.values)} values: give it as "
                f"{d} = [...] (the values the lists follow), or [expected] cannot name a row",
            )
    for key in META_KEYS + TABLE_KEYS:
        if key not in exp:
            raise spec._err(root + (key,), f"[expected] needs {key} (see cpfw.harness.expected)")
    spec._str(root + ("cpfw",), exp["cpfw"])
    if isinstance(exp["date"], date):  # an unquoted TOML date
        exp["date"] = exp["date"].isoformat()
    if not isinstance(exp["date"], str) or not _DATE_RE.match(exp["date"]):
        raise spec._err(root + ("date",), f'expected "YYYY-MM-DD", got {exp["date"]!r}')
    exp["runs"] = spec._int(root + ("runs",), exp["runs"], 2)
    if exp["runs"] > spec.n_runs:
        raise spec._err(root + ("runs",), f"must be <= n_runs = {spec.n_runs}, got {exp['runs']}")
    exp["k_se"] = _number(spec, root + ("k_se",), exp["k_se"], positive=True)
    exp["floor"] = _number(spec, root + ("floor",), exp["floor"], positive=False)
    n_rows = 1
    if dim is not None:
        values = exp[dim]
        swept = list(spec.sweeps[dim].values)
        if not isinstance(values, list) or not values:
            raise spec._err(root + (dim,), f"expected a non-empty list of {dim} values")
        for v in values:
            if v not in swept:
                raise spec._err(root + (dim,), f"{v!r} is not a swept value; values: {swept}")
        if len(set(values)) != len(values):
            raise spec._err(root + (dim,), f"repeated values: {values!r}")
        n_rows = len(values)
    for key in TABLE_KEYS:
        table = exp[key] = spec._table(root + (key,), exp[key])
        if not table:
            raise spec._err(root + (key,), "needs one list per filter label")
        for label, vals in table.items():
            path = root + (key, label)
            if label not in spec.filters:
                raise spec._err(
                    path,
                    f"{label!r} is not a filter of the spec; filters: {', '.join(spec.filters)}",
                )
            if not isinstance(vals, list) or len(vals) != n_rows:
                raise spec._err(
                    path,
                    f"expected a list of {n_rows} numbers"
                    + (f" (one per {dim} value)" if dim else "")
                    + f", got {vals!r}",
                )
            table[label] = [_number(spec, path, v, positive=key == "tol") for v in vals]
    if set(exp["tol"]) != set(exp["nmse"]):
        missing = sorted(set(exp["nmse"]) ^ set(exp["tol"]))
        raise spec._err(
            root + ("tol",), f"nmse and tol must name the same filters; differ in {missing}"
        )
    return exp


# -- the check ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Row:
    """One compared row: filter label, sweep value (None without a dim), measured mean NMSE over
    the runs (NaN when a run failed), expected mean NMSE, tolerance."""

    label: str
    value: Any
    measured: float
    expected: float
    tol: float

    @property
    def ok(self) -> bool:
        return bool(np.isfinite(self.measured) and abs(self.measured - self.expected) <= self.tol)

    @property
    def status(self) -> str:
        return "ok" if self.ok else "DRIFT"


def _values(spec: Spec) -> list:
    dim = expected_dim(spec)
    return list(spec.expected[dim]) if dim is not None else [None]


def check(spec: Spec, ds: xr.Dataset) -> list[Row]:
    """Measured against expected for every row of ``spec.expected`` (filter order of the table)."""
    if not spec.expected:
        from .spec import SpecError

        raise SpecError("expected", f"the spec has no [expected] table {spec.locate(())}")
    rows = []
    probe = _Probe(spec, expected_dim(spec), spec.expected["runs"])
    for label, means in spec.expected["nmse"].items():
        for value, mean, tol in zip(_values(spec), means, spec.expected["tol"][label], strict=True):
            runs = probe.runs(ds, label, value)
            rows.append(Row(label, value, float(np.mean(runs)), float(mean), float(tol)))
    return rows


def rows_json(spec: Spec, rows: list[Row]) -> str:
    """The comparison as JSON (the ``expected_check`` attribute of the results)."""
    dim = expected_dim(spec)
    return json.dumps(
        {
            "status": "ok" if all(r.ok for r in rows) else "drift",
            "rule": "|measured - expected| <= tol, measured = mean NMSE over the runs",
            "expected_cpfw": spec.expected["cpfw"],
            "expected_date": spec.expected["date"],
            "dim": dim,
            "rows": [
                {
                    "filter": r.label,
                    **({dim: r.value} if dim else {}),
                    "measured": r.measured if np.isfinite(r.measured) else None,
                    "expected": r.expected,
                    "tol": r.tol,
                    "status": r.status,
                }
                for r in rows
            ],
        }
    )


def check_run(spec: Spec, ds: xr.Dataset, out: str | Path | None = None) -> list[Row]:
    """:func:`check`, and store the comparison in ``ds.attrs["expected_check"]`` (JSON; also in
    ``out/results.nc`` when ``out`` is given)."""
    rows = check(spec, ds)
    ds.attrs["expected_check"] = rows_json(spec, rows)
    if out is not None:
        from .store import write_atomic

        write_atomic(Path(out) / "results.nc", ds)
    return rows


def format_rows(spec: Spec, rows: list[Row]) -> list[str]:
    """The comparison as text lines: a header and one line per row, ok or DRIFT."""
    dim = expected_dim(spec)
    width = max([6] + [len(r.label) for r in rows])
    head = f"{'filter':<{width}} " + (f"{dim:>8} " if dim else "")
    head += f"{'measured':>10} {'expected':>10} {'tol':>9}  status"
    lines = [
        f"expected mean NMSE (cpfw {spec.expected['cpfw']}, {spec.expected['date']}): "
        f"ok when |measured - expected| <= tol",
        head,
    ]
    for r in rows:
        line = f"{r.label:<{width}} " + (f"{r.value!s:>8} " if dim else "")
        line += f"{r.measured:>10.4g} {r.expected:>10.4g} {r.tol:>9.3g}  {r.status}"
        lines.append(line)
    return lines


# -- measuring and rewriting ---------------------------------------------------------------------
def expected_table(
    spec: Spec,
    ds: xr.Dataset,
    *,
    k_se: float | None = None,
    floor: float | None = None,
    version: str | None = None,
    on: str | None = None,
    runs: int | None = None,
) -> dict:
    """A new ``[expected]`` table measured from the results ``ds`` of ``spec``.

    ``k_se`` and ``floor`` default to the spec's current table, else :data:`K_SE` and
    :data:`FLOOR`; ``version`` to the running cpfw, ``on`` (the date) to today (UTC). The sweep
    dim is the spec's current one, else its only sweep dim, else its only sweep dim with more
    than one value. ``runs``: measure over runs ``0..runs-1`` only (default: all ``n_runs``; fewer
    when only those have finished, see :func:`finished_results`).
    Raises ParameterError when one of those runs failed or there are fewer than 2 (no spread).
    """
    from .._version import __version__
    from ..errors import ParameterError

    old = spec.expected or {}
    k_se = float(k_se if k_se is not None else old.get("k_se", K_SE))
    floor = float(floor if floor is not None else old.get("floor", FLOOR))
    runs = spec.n_runs if runs is None else int(runs)
    if not 2 <= runs <= spec.n_runs:
        raise ParameterError(
            "runs",
            f"an [expected] table needs 2 <= runs <= n_runs = {spec.n_runs} (its tolerance is the "
            f"spread over the runs); got {runs}",
        )
    n_failed = int(ds["failed"].isel(run=slice(0, runs)).sum())
    if n_failed:
        raise ParameterError(
            "results", f"{n_failed} cells failed: no expected scores from this run"
        )
    dim = expected_dim(spec)
    if dim is None and len(spec.dims) == 1:
        dim = spec.dims[0]
    elif dim is None:
        multi = [d for d, s in spec.sweeps.items() if len(s.values) > 1]
        if len(multi) > 1:
            raise ParameterError("spec", f"sweeps {multi}: [expected] follows one sweep dim")
        dim = multi[0] if multi else None
    values = list(spec.sweeps[dim].values) if dim is not None else [None]
    table: dict[str, Any] = {
        "cpfw": version or __version__,
        "date": on or datetime.now(UTC).date().isoformat(),
        "runs": runs,
        "k_se": k_se,
        "floor": floor,
    }
    if dim is not None:
        table[dim] = values
    probe = _Probe(spec, dim, runs)
    nmse: dict[str, list[float]] = {}
    tol: dict[str, list[float]] = {}
    for label in spec.filters:
        nmse[label], tol[label] = [], []
        for value in values:
            runs = probe.runs(ds, label, value)
            mean = float(np.mean(runs))
            se = float(np.std(runs, ddof=1) / np.sqrt(runs.size))
            nmse[label].append(_round(mean, 5))
            tol[label].append(_round_up(max(k_se * se, floor * abs(mean)), 3))
    table["nmse"], table["tol"] = nmse, tol
    return table


class _Probe:
    """Per-run NMSE at a sweep value, for a (possibly not yet set) expected dim."""

    def __init__(self, spec: Spec, dim: str | None, n_runs: int):
        self.spec, self.dim, self.n_runs = spec, dim, n_runs

    def runs(self, ds, label, value) -> np.ndarray:
        da = ds["nmse"].sel(filter=label)
        for d in self.spec.dims:
            i = list(self.spec.sweeps[d].values).index(value) if d == self.dim else 0
            da = da.isel({d: i})
        return np.asarray(da.isel(run=slice(0, self.n_runs)).values, dtype=float)


def finished_results(out: str | Path, spec: Spec) -> tuple[xr.Dataset, int]:
    """The results of the finished cells of experiment directory ``out`` (read only: nothing is
    computed or written there) and the number of leading runs whose every cell finished.

    Raises ParameterError when ``out`` holds another experiment than ``spec``.
    """
    from ..errors import ParameterError
    from . import cell_keys
    from .store import assemble, cell_path, read_dir_spec, read_metrics

    stored = read_dir_spec(out)
    if stored.hash != spec.hash:
        raise ParameterError("out", f"{out} holds another experiment than {spec.source}")
    cells = {}
    for key in cell_keys(spec):
        path = cell_path(out, spec, key)
        if path.exists():
            cells[key] = read_metrics(path)
    ds = assemble(spec, cells)
    bad = ds["failed"].sum([d for d in ds["failed"].dims if d != "run"]).values
    complete = int(np.argmax(bad > 0)) if (bad > 0).any() else spec.n_runs
    return ds, complete


def _round(x: float, sig: int) -> float:
    return float(f"{x:.{sig}g}")


def _round_up(x: float, sig: int) -> float:
    """``x`` to ``sig`` significant digits, rounded up (a tolerance never shrinks by rounding)."""
    if x <= 0:
        return x
    e = math.floor(math.log10(x)) - sig + 1
    return float(f"{math.ceil(x / 10.0**e - 1e-9) * 10.0**e:.{sig}g}")


def _toml_value(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def render_block(table: Mapping) -> str:
    """The ``[expected]`` table as TOML text (header to last key, newline-terminated)."""
    lines = ["[expected]"]
    notes = {
        "cpfw": "the cpfw version measured with",
        "date": "UTC date of the measurement",
        "runs": "the runs measured: 0..runs-1",
        "k_se": "tol = max(k_se x SE of the mean over the runs, floor x nmse)",
        "floor": "relative floor of tol",
    }
    keys = list(META_KEYS) + [k for k in table if k not in META_KEYS + TABLE_KEYS]
    body = [(k, _toml_value(table[k]), notes.get(k)) for k in keys]
    for key in TABLE_KEYS:
        for label, vals in table[key].items():
            body.append((f"{key}.{label}", _toml_value(vals), None))
    width = max(len(f"{k} = {v}") for k, v, n in body if n)
    for k, v, note in body:
        text = f"{k} = {v}"
        lines.append(f"{text:<{width}}   # {note}" if note else text)
    return "\n".join(lines) + "\n"


_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")

NEW_BLOCK_COMMENT = (
    "# The scores this spec is expected to give (cpfw run/reproduce --check). Rewrite them only with\n"
    "# --update-expected, for a model or method change the changelog explains: CONTRIBUTING.md.\n"
)


def replace_block(text: str, block: str) -> str:
    """``text`` with its ``[expected]`` table's lines replaced by ``block``; the block ends at its
    last key line (comments and blank lines before the next table stay). Without an
    ``[expected]`` table the block is appended, after a short comment."""
    lines = text.splitlines(keepends=True)
    start = None
    for i, line in enumerate(lines):
        m = _HEADER.match(line)
        if m and m.group(1).split(".")[0].strip().strip("\"'") == "expected":
            start = i
            break
    if start is None:
        sep = "" if not text or text.endswith("\n\n") else ("\n" if text.endswith("\n") else "\n\n")
        return text + sep + NEW_BLOCK_COMMENT + block
    stop = start + 1
    last = start
    while stop < len(lines):
        m = _HEADER.match(lines[stop])
        if m and m.group(1).split(".")[0].strip().strip("\"'") != "expected":
            break
        stripped = lines[stop].strip()
        if stripped and not stripped.startswith("#"):
            last = stop
        stop += 1
    return "".join(lines[:start]) + block + "".join(lines[last + 1 :])


def update_spec_file(path: str | Path, spec: Spec, ds: xr.Dataset, **kwargs: Any) -> str:
    """Rewrite the ``[expected]`` table of the TOML spec at ``path`` from the results ``ds``;
    return the unified diff (empty when nothing changed). ``kwargs`` go to :func:`expected_table`.

    Only the table's text block changes. The new file is read back before it is written: it
    must be a valid spec with the same numbers (the same hash) and the new table.
    """
    from .spec import Spec as _Spec
    from .store import write_atomic

    path = Path(path)
    old_text = path.read_text(encoding="utf-8")
    table = expected_table(spec, ds, **kwargs)
    new_text = replace_block(old_text, render_block(table))
    reread = _Spec.from_dict(tomllib.loads(new_text), source=str(path), text=new_text)
    if reread.hash != spec.hash or reread.expected != table:  # pragma: no cover (a bug guard)
        raise RuntimeError(f"rewriting {path} would change more than its [expected] table")
    if new_text != old_text:
        write_atomic(path, new_text.encode("utf-8"))
    return "".join(
        difflib.unified_diff(
            old_text.splitlines(keepends=True),
            new_text.splitlines(keepends=True),
            fromfile=f"{path} (old)",
            tofile=f"{path} (new)",
        )
    )
