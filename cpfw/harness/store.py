"""The output directory of an experiment (docs/architecture.md#storage)::

    DIR/spec.json        the spec (JSON), its hash and the cpfw version; a rerun must match it
    DIR/cells/*.nc       one small netCDF file per finished cell (written to a temp name, renamed)
    DIR/results.nc       the assembled results Dataset
    DIR/.cpfw.lock       held by the run in progress (:mod:`cpfw.harness.lock`)

Cell files are the durable record: a rerun reuses every cell file that opens and whose stored cell
key and spec hash are the expected ones (:func:`read_cell`); any other file is recomputed with a
:class:`~cpfw.errors.StorageWarning` naming it. A cell's file name is its readable key when that is
a plain name (``CPF__run0003__d_x-2.nc``), else a sanitised prefix plus a hash of the key, so no spec
content can place a file outside ``DIR/cells``. Per-run estimates and kept particles live only in
the cell files; :func:`open_cell` and :func:`kept_particles` open them lazily.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import xarray as xr

from .._fileio import ensure_dir, storage_error
from .._fileio import write_atomic as _write_atomic
from .._version import __version__
from ..errors import CpfwError, ParameterError, StorageError
from ..results import cf_attrs
from .cells import CellKey
from .classic_header import header_problem
from .filter_coords import filter_coords
from .integrity import seal, verify
from .observed import PREDICTIVE, PREDICTIVE_TIME, add_predictive, data_attrs
from .record import CellRecord, write_sealed
from .scoring import SCORES, CellIndex, add_scores
from .spec import Spec

__all__ = [
    "SpecMismatchError",
    "prepare_dir",
    "cell_path",
    "cell_stem",
    "read_cell",
    "write_atomic",
    "write_cell",
    "verify_results",
    "assemble",
    "load",
    "open_cell",
    "kept_particles",
    "read_dir_spec",
]

METRICS = (
    ("nmse", "rmse", "ess", "runtime", "failed", "n_collapsed", "error")
    + SCORES
    + PREDICTIVE
    + PREDICTIVE_TIME
)


class SpecMismatchError(CpfwError):
    """The output directory holds cells of a different spec."""


def _flatten(d, prefix=()):
    out = {}
    if isinstance(d, Mapping):
        for k, v in d.items():
            out.update(_flatten(v, prefix + (str(k),)))
    else:
        out[".".join(prefix)] = json.dumps(d, sort_keys=True)
    return out


def _read_spec_doc(path: Path) -> dict:
    """The JSON document of ``DIR/spec.json``; a corrupt one is a one-line StorageError."""
    advice = (
        "restore it, or delete it to resume with the spec you pass now (every cell file is "
        "checked against that spec's hash), or use a new --out"
    )
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if not (isinstance(doc, dict) and isinstance(doc.get("spec"), dict) and "hash" in doc):
            raise ValueError("no 'spec' and 'hash' entries")
        return doc
    except OSError as exc:
        raise storage_error(exc, path, advice) from exc
    except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise StorageError(f"{path} is corrupt ({exc}): {advice}") from exc


def read_dir_spec(out: str | Path) -> Spec:
    """The spec stored in an output directory."""
    path = Path(out) / "spec.json"
    if not path.exists():
        raise ParameterError("out", f"{out} is not an experiment directory (no spec.json)")
    stored = _read_spec_doc(path)
    try:
        spec = Spec.from_dict(stored["spec"], source=str(path))
    except ParameterError as exc:
        raise StorageError(
            f"{path} holds an invalid spec ({exc}): restore it, or rerun the experiment into a "
            "new --out"
        ) from exc
    if spec.hash != stored.get("hash"):
        raise StorageError(
            f"{path} was changed: its spec hashes to {spec.hash[:12]}, it records "
            f"{str(stored.get('hash'))[:12]}; restore it, or rerun the experiment into a new --out"
        )
    return spec


def verify_results(results: Path, ds: xr.Dataset) -> None:
    """Refuse (StorageError naming the file) a ``results.nc`` whose checksums do not match, or
    whose ``spec_hash`` is not the one of the ``spec.json`` beside it (a copied file), or that is
    not a results file at all (a cell file copied onto it)."""
    reason = ""
    if "filter" not in ds.dims or "run" not in ds.dims or "nmse" not in ds:
        cell = ds.attrs.get("cell")
        reason = "it is not a results file (no nmse over filter and run)" + (
            f"; it is the cell file of {cell!r}" if cell else ""
        )
    reason = reason or verify(ds)
    if not reason:
        spec_file = results.parent / "spec.json"
        if spec_file.is_file():
            own = read_dir_spec(results.parent).hash
            if str(ds.attrs.get("spec_hash")) != own:
                reason = (
                    f"it records the spec hash {str(ds.attrs.get('spec_hash'))[:12]}, not "
                    f"{own[:12]} of {spec_file} (a results.nc of another experiment)"
                )
    if reason:
        raise StorageError(
            f"{results} is not trusted: {reason}; run the same `cpfw run SPEC --out "
            f"{results.parent}` again to rebuild it from the cell files"
        )


def prepare_dir(out: str | Path, spec: Spec) -> Path:
    """Create ``out`` (and ``out/cells``), or check that it holds the same spec.

    Raises :class:`SpecMismatchError` naming the changed keys when ``out`` holds another spec, and
    :class:`StorageError` naming the path when ``out`` is a file, is not writable, or holds a
    corrupt ``spec.json``. Hold the directory's lock (:class:`~cpfw.harness.lock.DirLock`) around
    it and the whole run.
    """
    out = ensure_dir(out)
    ensure_dir(out / "cells")
    spec_file = out / "spec.json"
    if spec_file.exists():
        stored = _read_spec_doc(spec_file)
        if stored.get("hash") != spec.hash:
            try:
                old = _flatten(Spec.from_dict(stored["spec"]).numbers_dict())
            except ParameterError:
                old = {}
            new = _flatten(spec.numbers_dict())
            changed = sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))
            raise SpecMismatchError(
                f"{out} holds results of a different spec (changed: {', '.join(changed) or '?'}; "
                f"hash {str(stored.get('hash', '?'))[:12]} there, {spec.hash[:12]} now). A "
                "directory holds one experiment: use a new --out directory, or delete this one to "
                "start over."
            )
    doc = {"spec": spec.to_dict(), "hash": spec.hash, "cpfw": __version__}
    write_atomic(spec_file, json.dumps(doc, indent=2).encode("utf-8"))
    return out


#: A cell file stem kept as it is: a plain name (no path separator, no leading dot) of bounded length.
_PLAIN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.=+-]{0,119}")


def cell_stem(spec: Spec, key: CellKey, name: str | None = None) -> str:
    """The file-name stem of a cell: ``key.name(spec)`` when it is a plain name of at most 120
    characters, else its sanitised first 80 characters, ``~`` and 16 hex digits of a SHA-256 of
    the key. The stem never holds a path separator and stays far below the 255-byte name limit.
    ``name``: ``key.name(spec)`` when the caller has it (a cell's ``cell`` attribute).
    """
    name = key.name(spec) if name is None else name
    if _PLAIN.fullmatch(name) and ".." not in name:
        return name
    dims = spec.model_dims + spec.filter_dims(key.label)
    ident = json.dumps([key.label, dims, list(key.model_point), list(key.filter_point), key.run])
    digest = hashlib.sha256(ident.encode("utf-8")).hexdigest()[:16]
    slug = re.sub(r"[^A-Za-z0-9_.=+-]+", "_", name).replace("..", "_").lstrip("._-=+")[:80]
    return f"{slug}~{digest}"


def cell_path(out: str | Path, spec: Spec, key: CellKey, name: str | None = None) -> Path:
    """``out/cells/<stem>.nc`` (:func:`cell_stem`, ``name`` its ``key.name(spec)`` if the caller
    has it); always a direct child of ``out/cells``."""
    name = f"{cell_stem(spec, key, name)}.nc"  # never "." or ".."
    if os.sep in name or (
        os.altsep and os.altsep in name
    ):  # pragma: no cover - cell_stem's guarantee
        raise StorageError(f"cell file name {name!r} would leave {Path(out) / 'cells'}")
    return Path(os.fspath(out), "cells", name)  # one parse (two joins cost twice as much)


def write_atomic(path: Path, payload: bytes | xr.Dataset) -> None:
    """Write to ``.<name>.tmp-<pid>`` in the same directory, then ``os.replace`` onto ``path``.

    An OS error (disk full, read-only folder) is a :class:`StorageError` naming ``path``; files
    already written are untouched.
    """
    _write_atomic(path, payload, note="finished cells are kept")


def write_cell(path: Path, ds: CellRecord | xr.Dataset) -> None:
    """Write a cell (a :class:`~.record.CellRecord` or a Dataset) with its checksums
    (:func:`.integrity.seal`) atomically: a record as a classic netCDF file without building a
    Dataset, sealed and encoded in one pass (:func:`.record.write_sealed`), a Dataset through
    xarray."""
    if isinstance(ds, CellRecord):
        write_sealed(path, ds, note="finished cells are kept")
    else:
        write_atomic(path, seal(ds))


def read_metrics(path: Path) -> xr.Dataset:
    """The metric variables of a cell file, loaded into memory (the file is closed)."""
    with xr.open_dataset(path, engine="netcdf4") as ds:
        keep = [v for v in METRICS if v in ds]
        return ds[keep].load()


def read_cell(path: Path, spec: Spec, key: CellKey) -> tuple[xr.Dataset | None, str]:
    """The metrics of the cell file ``path`` if it can be trusted as cell ``key`` of ``spec``.

    Returns ``(metrics, "")``, or ``(None, reason)`` when the file does not open (truncated,
    empty, corrupt, a classic header whose counts do not fit the file: :mod:`.classic_header`),
    lacks a metric, records another cell key or spec hash (a file copied from another cell or
    another experiment), or its values do not match its checksums (:mod:`.integrity`: a
    flipped bit, an edit). Every variable is read to check it.
    """
    damaged_header = header_problem(path)  # before libnetcdf, which can take a minute on it
    if damaged_header:
        return None, f"its netCDF header is damaged ({damaged_header})"
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            attrs = dict(ds.attrs)
            missing = [
                v for v in ("nmse", "runtime", "failed", "n_collapsed", "error") if v not in ds
            ]
            metrics = None if missing else ds[[v for v in METRICS if v in ds]].load()
            damaged = "" if missing else verify(ds)
    except Exception as exc:  # netCDF4/HDF5 raise OSError, RuntimeError, ValueError, KeyError ...
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        return None, f"it cannot be read ({type(exc).__name__}: {text})"
    if missing:
        return None, f"it lacks {', '.join(missing)}"
    try:
        stored = (
            str(attrs["label"]),
            int(attrs["run"]),
            tuple(json.loads(attrs["model_point"])),
            tuple(json.loads(attrs["filter_point"])),
        )
        stored_hash = str(attrs["spec_hash"])
    except (KeyError, TypeError, ValueError) as exc:
        return None, f"it records no valid cell key ({type(exc).__name__}: {exc})"
    expected = (key.label, key.run, key.model_point, key.filter_point)
    if stored != expected:
        return None, f"it records the cell {attrs.get('cell', stored)!r}, not {key.name(spec)!r}"
    if stored_hash != spec.hash:
        return None, f"it records the spec hash {stored_hash[:12]}, not {spec.hash[:12]}"
    if damaged:
        return None, damaged
    return metrics, ""


def _coord(values: tuple) -> np.ndarray:
    if all(isinstance(v, bool | int) for v in values):
        return np.asarray(values, dtype=np.int64)
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return np.asarray(values, dtype=float)
    if all(isinstance(v, str) for v in values):
        return np.asarray(values, dtype=object)
    return np.asarray([json.dumps(v, sort_keys=True) for v in values], dtype=object)


_ATTRS = {
    "nmse": ("normalised MSE sum_n ||X_n - X^_n||^2 / sum_n ||X_n||^2 over n = 1..M", "1"),
    "rmse": ("root-mean-square error of the filter mean over the state", "state units"),
    "ess": ("effective sample size before resampling (NaN for non-particle filters)", "1"),
    "runtime": (
        "wall time of building the filter and batch_filter, after a JIT warm-up and without "
        "the scoring (compile_time is the warm-up)",
        "s",
    ),
    "failed": ("the cell raised (1) or completed (0)", "1"),
    "n_collapsed": ("steps with total weight collapse", "1"),
    "error": ("traceback text of a failed cell (empty when it completed)", ""),
}


def assemble(spec: Spec, cells: Mapping[CellKey, xr.Dataset]) -> xr.Dataset:
    """The results Dataset over ``(filter, run, *sweep dims[, time])`` from every cell's metrics.

    A filter that does not sweep a filter-parameter dim of another filter is broadcast along it
    (its numbers do not depend on that dim).
    """
    labels = list(spec.filters)
    dims = spec.dims
    sizes = [len(spec.sweeps[d].values) for d in dims]
    times = [c["time"].values for c in cells.values() if "time" in c.coords]
    time = np.unique(np.round(np.concatenate(times), 12)) if times else np.zeros(0)
    base = (len(labels), spec.n_runs, *sizes)
    nmse = np.full(base, np.nan)
    runtime = np.full(base, np.nan)
    failed = np.ones(base, dtype=np.int8)  # a missing cell counts as failed
    collapsed = np.zeros(base, dtype=np.int64)
    error = np.full(base, "cell missing", dtype=object)
    rmse = np.full(base + (time.size,), np.nan)
    ess = np.full(base + (time.size,), np.nan)
    index = CellIndex(spec, time)  # cell_index and the time positions, memoised
    for key, c in cells.items():
        ix = index(key)
        nmse[ix] = float(c["nmse"])
        runtime[ix] = float(c["runtime"])
        failed[ix] = int(c["failed"])
        collapsed[ix] = int(c["n_collapsed"])
        error[ix] = str(c["error"].values)
        if "time" in c.coords:
            pos = index.positions(c["time"].values)
            rmse[ix][..., pos] = c["rmse"].values  # rmse[ix] is a view (basic indexing)
            ess[ix][..., pos] = c["ess"].values
    vdims = ("filter", "run", *dims)
    ds = xr.Dataset(
        {
            "nmse": (vdims, nmse),
            "rmse": (vdims + ("time",), rmse),
            "ess": (vdims + ("time",), ess),
            "runtime": (vdims, runtime),
            "failed": (vdims, failed),
            "n_collapsed": (vdims, collapsed),
            "error": (vdims, error),
        },
        coords={
            "filter": np.asarray(labels, dtype=object),
            "run": np.arange(spec.n_runs),
            "time": time,
            **{d: _coord(spec.sweeps[d].values) for d in dims},
        },
    )
    ds = add_scores(ds, spec, cells, index)  # crps, coverage, rank_hist, log_likelihood, ...
    if spec.data:  # observations from a file: the predictive scores
        ds = add_predictive(ds, spec, cells)
    ds = ds.assign_coords(filter_coords(spec))  # plugin, constraint, N, kernel along filter
    for name, (long_name, units) in _ATTRS.items():
        ds[name].attrs.update(long_name=long_name, units=units)
    ds["time"].attrs.update(long_name="observation time t_n", units="model time units")
    ds["filter"].attrs.update(long_name="filter label of the spec")
    ds["run"].attrs.update(long_name="independent run (data redrawn per run)")
    for d in dims:
        ds[d].attrs.update(long_name=f"sweep of {'.'.join(spec.sweeps[d].path)}")
    stamp = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    ds.attrs = cf_attrs(spec.title or "cpfw comparison", f"{stamp} cpfw.compare", spec.to_dict())
    ds.attrs["spec"] = spec.to_json()
    ds.attrs["spec_hash"] = spec.hash
    ds.attrs["filters"] = json.dumps(
        {k: v.get("filter") for k, v in spec.filters.items()}, sort_keys=True
    )
    if spec.data:
        ds.attrs.update(data_attrs(spec))
    return ds


def load(path: str | Path) -> xr.Dataset:
    """Reopen results: a ``results.nc`` file or an experiment directory holding one (loaded)."""
    path = Path(path)
    if path.is_dir():
        path = path / "results.nc"
    if not path.exists():
        raise ParameterError("path", f"no results at {path} (run cpfw.compare with out= first)")
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            ds = ds.load()
    except Exception as exc:
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise StorageError(
            f"{path} cannot be read ({text}): run the same `cpfw run SPEC --out {path.parent}` "
            "again to rebuild it from the cell files"
        ) from exc
    verify_results(path, ds)
    return ds


def open_cell(out: str | Path, label: str, run: int = 0, **point) -> xr.Dataset:
    """Open one cell file lazily (xarray reads arrays on access); ``point``: sweep values by dim.

    Example: ``open_cell("results/", "CPF", run=3, d_x=400)["mean"]``.
    """
    spec = read_dir_spec(out)
    if label not in spec.filters:
        raise ParameterError("label", f"no filter {label!r}; filters: {', '.join(spec.filters)}")
    idx = {}
    for d, v in point.items():
        if d not in spec.sweeps:
            raise ParameterError(d, f"not a sweep dim; sweep dims: {', '.join(spec.dims)}")
        vals = list(spec.sweeps[d].values)
        if v not in vals:
            raise ParameterError(d, f"{v!r} is not a swept value; values: {vals}")
        idx[d] = vals.index(v)
    for d in spec.model_dims + spec.filter_dims(label):
        if d not in idx:
            if len(spec.sweeps[d].values) == 1:
                idx[d] = 0
            else:
                raise ParameterError(d, f"give a value of the sweep dim {d!r}")
    key = CellKey(
        label,
        tuple(idx[d] for d in spec.model_dims),
        tuple(idx[d] for d in spec.filter_dims(label)),
        int(run),
    )
    path = cell_path(out, spec, key)
    if not path.exists():
        raise ParameterError("run", f"cell {key.name(spec)} has not been computed")
    _, reason = read_cell(path, spec, key)
    if reason:
        raise StorageError(f"{path}: {reason}; run the experiment again to recompute this cell")
    return xr.open_dataset(path, engine="netcdf4")


def kept_particles(out: str | Path, run: int = 0, **point) -> xr.Dataset:
    """Kept particles of every filter at one (run, sweep point), stacked along ``filter``.

    Returns ``particles`` (filter, kept_time, particle, state), ``log_weights`` (filter,
    kept_time, particle) and ``truth`` (kept_time, state; none on observed data). Filters whose
    cell failed or kept no particles (a Kalman filter has none) are left out.
    """
    spec = read_dir_spec(out)
    parts, labels, truth = [], [], None
    for label in spec.filters:
        with open_cell(out, label, run, **point) as c:
            if "particles" not in c:
                continue
            part = c[["particles", "log_weights"]].load()
            # filters with different N: pad the shorter ones with NaN along ``particle``
            parts.append(part.assign_coords(particle=np.arange(part.sizes["particle"])))
            if "truth_kept" in c:  # observed data: no truth
                truth = c["truth_kept"].load()
            labels.append(label)
    if not parts:
        raise ParameterError(
            "out", f"no cell of run {run} at {point or 'this point'} kept particles"
        )
    ds = xr.concat(parts, dim="filter", join="outer")
    ds = ds.assign_coords(filter=np.asarray(labels, dtype=object))
    if truth is not None:
        ds["truth"] = truth
    return ds
