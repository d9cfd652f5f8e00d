"""The per-cell calibration scores gathered into the results Dataset.

Each cell records the scores of :class:`cpfw.scores.ScoreCollector` (formulas:
docs/method.md#calibration-scores) and the filter's log marginal likelihood estimate;
:func:`add_scores` puts them on the results grid (filter, run, sweep dims[, level | pit_bin |
time]), NaN (or 0 counts) where a cell failed or is missing:

- ``crps`` : CRPS per component, averaged over components and t_1..t_M (state units);
- ``crps_time`` (time) : the CRPS at each t_n, averaged over components;
- ``coverage`` (level) : fraction of (component, time) pairs whose truth lies in the central
  interval of nominal level 0.5 / 0.9;
- ``rank_hist`` (pit_bin) : counts of PIT values in 10 equal bins (uniform when calibrated);
- ``log_likelihood`` : log p^(y_1..y_M), the sum of the filter's increments (NaN for a filter
  of a constrained model, the CPF, whose number is not about p(y));
- ``log_evidence_constrained`` : the CPF's number, the log evidence of its constrained model
  (data-dependent: not comparable with log_likelihood nor across constraint parameters);
- ``estimates_log_likelihood`` : 1 when that number estimates log p(y_1..y_M) of the stated
  model, 0 when it does not (a constrained model's evidence, an ensemble filter's Gaussian
  approximation; docs/method.md#what-the-log-likelihood-estimates), -1 where the cell is missing;
- ``compile_time`` : the JIT warm-up left out of ``runtime`` (s).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import xarray as xr

from ..scores import LEVELS, PIT_BINS

__all__ = ["SCORES", "CellIndex", "add_scores", "cell_index"]

#: Score variables of a cell file (read back with the metrics).
SCORES = (
    "crps",
    "crps_time",
    "coverage",
    "rank_hist",
    "log_likelihood",
    "log_evidence_constrained",
    "estimates_log_likelihood",
    "compile_time",
)

_ATTRS = {
    "crps": (
        "CRPS of the filter marginal, per component, averaged over components and time",
        "state units",
    ),
    "crps_time": ("CRPS of the filter marginal at t_n, averaged over components", "state units"),
    "coverage": (
        "fraction of (component, time) with the truth in the central interval of nominal level",
        "1",
    ),
    "rank_hist": ("counts of PIT values of the truth per bin (rank histogram)", "1"),
    "log_likelihood": ("log marginal likelihood estimate log p^(y_1..y_M)", "1"),
    "log_evidence_constrained": (
        "log evidence of the constrained model (the CPF's number; not an estimate of log p(y))",
        "1",
    ),
    "estimates_log_likelihood": (
        "log_likelihood estimates log p(y_1..y_M) of the model (1), does not (0), cell missing (-1)",
        "1",
    ),
    "compile_time": ("JIT warm-up before the cell was timed (0: process already warm)", "s"),
}


def cell_index(spec: Any, key: Any) -> tuple:
    """The index of cell ``key`` in a ``(filter, run, *sweep dims)`` array (slices where broadcast)."""
    own = spec.filter_dims(key.label)
    idx: list = [list(spec.filters).index(key.label), key.run]
    for d in spec.dims:
        if d in spec.model_dims:
            idx.append(key.model_point[spec.model_dims.index(d)])
        elif d in own:
            idx.append(key.filter_point[own.index(d)])
        else:
            idx.append(slice(None))
    return tuple(idx)


class CellIndex:
    """:func:`cell_index` for the cells of one spec, and the positions of a cell's times on the
    results' ``time`` grid; what does not depend on the run is computed once per (label, model
    point, filter point), the positions once per time grid (the assembly of 400 small cells
    spent about 0.1 ms a cell on them, issue 23)."""

    def __init__(self, spec: Any, time: np.ndarray):
        self.spec, self.time = spec, time
        self._parts: dict[tuple, tuple] = {}
        self._positions: dict[bytes, np.ndarray] = {}

    def __call__(self, key: Any) -> tuple:
        """``cell_index(spec, key)``."""
        where = (key.label, key.model_point, key.filter_point)
        part = self._parts.get(where)
        if part is None:
            ix = cell_index(self.spec, key)
            part = self._parts[where] = (ix[0], ix[2:])
        return (part[0], key.run, *part[1])

    def positions(self, times: np.ndarray) -> np.ndarray:
        """Indices into the ``time`` grid of a cell's ``times`` (rounded to 1e-12)."""
        times = np.asarray(times, dtype=float)
        tag = times.tobytes()
        pos = self._positions.get(tag)
        if pos is None:
            pos = self._positions[tag] = np.searchsorted(self.time, np.round(times, 12))
        return pos


def add_scores(
    ds: xr.Dataset, spec: Any, cells: Mapping[Any, xr.Dataset], index: CellIndex | None = None
) -> xr.Dataset:
    """``ds`` with the score variables of ``cells`` (a results Dataset from ``assemble``);
    ``index``: the assembly's :class:`CellIndex` (one over ``ds``'s time grid if None)."""
    base = (ds.sizes["filter"], ds.sizes["run"], *(ds.sizes[d] for d in spec.dims))
    levels = np.asarray(LEVELS)
    time = ds["time"].values
    crps = np.full(base, np.nan)
    loglik = np.full(base, np.nan)
    estimates = np.full(base, -1, dtype=np.int8)
    evidence = np.full(base, np.nan)
    compile_time = np.full(base, np.nan)
    crps_time = np.full(base + (time.size,), np.nan)
    coverage = np.full(base + (levels.size,), np.nan)
    rank_hist = np.zeros(base + (PIT_BINS,), dtype=np.int64)
    index = index if index is not None else CellIndex(spec, time)
    for key, c in cells.items():
        if "crps" not in c:
            continue
        ix = index(key)
        crps[ix] = float(c["crps"])
        loglik[ix] = float(c["log_likelihood"])
        if "log_evidence_constrained" in c:
            evidence[ix] = float(c["log_evidence_constrained"])
        if "estimates_log_likelihood" in c:  # a cell file of an older cpfw: not known (-1)
            estimates[ix] = int(c["estimates_log_likelihood"])
        compile_time[ix] = float(c["compile_time"])
        coverage[ix] = c["coverage"].values
        rank_hist[ix] = c["rank_hist"].values
        if "time" in c.coords:
            crps_time[ix][..., index.positions(c["time"].values)] = c["crps_time"].values
    vdims = ("filter", "run", *spec.dims)
    out = ds.assign(
        crps=(vdims, crps),
        crps_time=(vdims + ("time",), crps_time),
        coverage=(vdims + ("level",), coverage),
        rank_hist=(vdims + ("pit_bin",), rank_hist),
        log_likelihood=(vdims, loglik),
        log_evidence_constrained=(vdims, evidence),
        estimates_log_likelihood=(vdims, estimates),
        compile_time=(vdims, compile_time),
    )
    out = out.assign_coords(level=levels, pit_bin=(np.arange(PIT_BINS) + 0.5) / PIT_BINS)
    out["level"].attrs.update(long_name="nominal level of the central interval", units="1")
    out["pit_bin"].attrs.update(long_name="centre of the PIT bin", units="1")
    for name, (long_name, units) in _ATTRS.items():
        out[name].attrs.update(long_name=long_name, units=units)
    return out
