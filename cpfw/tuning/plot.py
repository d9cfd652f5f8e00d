"""Figures of a tuning (the Dataset of :func:`cpfw.tuning.study.tune`), saved as PNG.

- :func:`history`: the objective of every trial against the trial number (mean over runs with
  +-1 standard error bars), pruned trials at their value when stopped, and the best so far.
- :func:`objective_vs_params`: one panel per tuned parameter, the objective against its value
  (log axis for a log-scale parameter), coloured by trial number, the best trial starred.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from ..plot import save

__all__ = ["history", "objective_vs_params", "plot_tuning"]


def _ylog(ax, values: np.ndarray) -> None:
    v = values[np.isfinite(values)]
    if v.size and np.all(v > 0) and v.max() / v.min() > 20:
        ax.set_yscale("log")


def history(ds: xr.Dataset, path: str | Path | None = None) -> Figure:
    """Objective against trial number; see the module docstring."""
    fig = Figure(figsize=(7.0, 4.2), layout="constrained")
    ax = fig.add_subplot()
    n = ds["trial"].values
    y, se = ds["objective"].values, ds["objective_se"].values
    state = ds["state"].values
    done = state == "COMPLETE"
    pruned = state == "PRUNED"
    ax.errorbar(
        n[done],
        y[done],
        yerr=np.nan_to_num(se[done]),
        fmt="o",
        ms=5,
        capsize=2,
        color="C0",
        label=f"complete ({done.sum()})",
    )
    if pruned.any():
        ax.plot(n[pruned], y[pruned], "x", color="0.5", label=f"pruned ({pruned.sum()})")
    failed = state == "FAIL"
    if failed.any():
        ax.plot([], [], " ", label=f"failed or interrupted ({failed.sum()})")
    if done.any():
        sign = 1.0 if ds.attrs.get("direction", "minimize") == "minimize" else -1.0
        best = np.where(done, sign * y, np.inf)
        run_best = sign * np.minimum.accumulate(best)
        ok = np.isfinite(run_best)
        ax.step(n[ok], run_best[ok], where="post", color="C3", label="best so far")
    _ylog(ax, y)
    obj = ds.attrs.get("objective", "objective")
    ax.set_xlabel("trial")
    ax.set_ylabel(f"{obj} (mean over runs, $\\pm$1 s.e.)")
    ax.set_title(f"Tuning {ds.attrs.get('filter', '')}: {obj} per trial")
    ax.legend(fontsize=8)
    if path is not None:
        save(fig, path)
    return fig


def _param_names(ds: xr.Dataset) -> list[str]:
    return [v for v in ds.data_vars if "search_space" in ds[v].attrs]


def objective_vs_params(ds: xr.Dataset, path: str | Path | None = None) -> Figure:
    """Objective against each tuned parameter; see the module docstring."""
    names = _param_names(ds)
    fig = Figure(figsize=(4.0 * len(names), 3.8), layout="constrained")
    axes = fig.subplots(1, len(names), squeeze=False)[0]
    y = ds["objective"].values
    state = ds["state"].values
    ok = ((state == "COMPLETE") | (state == "PRUNED")) & np.isfinite(y)
    best = int(ds.attrs.get("best_trial", -1))
    is_best = ds["trial"].values == best
    obj = ds.attrs.get("objective", "objective")
    sc = None
    for ax, name in zip(axes, names, strict=True):
        space = json.loads(ds[name].attrs["search_space"])
        x = ds[name].values
        if space["kind"] == "categorical":
            choices = space["choices"]
            labels = [str(c) for c in choices]
            numeric = all(isinstance(c, int | float) and not isinstance(c, bool) for c in choices)
            keys = [float(c) for c in choices] if numeric else labels
            x = np.array([keys.index(v) if v in keys else np.nan for v in x], dtype=float)
            ax.set_xticks(range(len(labels)), labels)
        x = x.astype(float)
        done = ok & (state == "COMPLETE")
        sc = ax.scatter(
            x[done], y[done], c=ds["trial"].values[done], cmap="viridis", s=22, label="complete"
        )
        pr = ok & (state == "PRUNED")
        if pr.any():
            ax.scatter(x[pr], y[pr], marker="x", color="0.5", s=18, label="pruned")
        if is_best.any():
            ax.scatter(
                x[is_best], y[is_best], marker="*", s=180, color="C3", zorder=3, label="best"
            )
        if space.get("log"):
            ax.set_xscale("log")
        _ylog(ax, y[ok])
        ax.set_xlabel(f"{ds[name].attrs.get('key', name)}")
        ax.set_ylabel(obj)
        ax.legend(fontsize=7)
    if sc is not None:
        fig.colorbar(sc, ax=list(axes), label="trial", shrink=0.9)
    fig.suptitle(f"Tuning {ds.attrs.get('filter', '')}: {obj} against each parameter")
    if path is not None:
        save(fig, path)
    return fig


def plot_tuning(ds: xr.Dataset, out: str | Path) -> list[Path]:
    """Write ``history.png`` and ``params.png`` into ``out``; returns their paths."""
    out = Path(out)
    paths = [out / "history.png", out / "params.png"]
    history(ds, paths[0])
    objective_vs_params(ds, paths[1])
    return paths
