"""Figures of comparison results (matplotlib, Agg, PNG; docs/architecture.md#results).

- :func:`nmse_vs`: NMSE against a sweep dim, mean over runs with a band of +-1 standard deviation
  per filter (the CPF paper's Fig. 1).
- :func:`rmse_vs_time`: RMSE against time, mean over runs with a +-1 std band.
- :func:`posterior_kde`: marginal posterior densities of chosen state components at one time,
  a weighted Gaussian KDE of the kept particles (scipy.stats.gaussian_kde with weights), the true
  value marked (the paper's Fig. 2).

Every function takes the Dataset, returns the matplotlib Figure and, with ``path``, saves a PNG.
Figures are built on :class:`matplotlib.figure.Figure` with the Agg canvas: no pyplot state and no
display are needed. Failed cells are NaN in the results and left out of the means (the legend
counts them).
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .errors import ParameterError

__all__ = ["nmse_vs", "rmse_vs_time", "posterior_kde", "save", "select_point"]


def save(fig: Figure, path: str | Path, dpi: int = 120) -> Path:
    """Write ``fig`` as a PNG at ``path`` (parent directories created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=dpi, format="png")
    return path


def select_point(da: xr.DataArray, keep: Sequence[str], sel: dict) -> xr.DataArray:
    """Select ``sel`` on ``da``; every other sweep dim (not in ``keep``) must have size 1.

    Raises ParameterError naming the dims left to select.
    """
    for d, v in sel.items():
        if d not in da.dims:
            raise ParameterError(d, f"not a dim of the results; dims: {', '.join(da.dims)}")
        da = da.sel({d: v})
    left = [d for d in da.dims if d not in keep and da.sizes[d] > 1]
    if left:
        raise ParameterError(
            left[0], f"select a value of the sweep dims {left} (e.g. {left[0]}=...)"
        )
    drop = [d for d in da.dims if d not in keep]
    return da.isel({d: 0 for d in drop})


def _band(ax, x, vals: np.ndarray, label: str, color) -> None:
    """Mean over axis 0 with a +-1 std band; NaN (failed) runs are left out."""
    ok = np.isfinite(vals)
    n = ok.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, np.nansum(vals, axis=0) / np.maximum(n, 1), np.nan)
        dev = np.where(ok, vals - mean, 0.0)
        std = np.sqrt(np.sum(dev**2, axis=0) / np.maximum(n - 1, 1))
    n_failed = int((~ok).any(axis=tuple(range(1, vals.ndim))).sum()) if vals.ndim > 1 else 0
    lab = label + (f" ({n_failed} runs failed)" if n_failed else "")
    (line,) = ax.plot(x, mean, marker="o" if len(x) < 30 else None, label=lab, color=color)
    ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2, linewidth=0)


def _title(ax, text: str) -> None:
    ax.set_title("\n".join(textwrap.wrap(text, 64)), fontsize=10)


def _figure(width=6.4, height=4.2) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def nmse_vs(
    ds: xr.Dataset,
    dim: str | None = None,
    *,
    path: str | Path | None = None,
    logy: bool = False,
    title: str | None = None,
    **sel,
) -> Figure:
    """NMSE against sweep dim ``dim``: mean over runs and a +-1 std band per filter.

    ``ds`` is a results Dataset (``nmse`` over filter, run, sweep dims); other sweep dims must be
    of size 1 or selected with ``sel`` (e.g. ``N=100``). ``dim=None`` takes the only sweep dim.
    """
    sweep = [d for d in ds["nmse"].dims if d not in ("filter", "run")]
    if dim is None:
        if len(sweep) != 1:
            raise ParameterError("dim", f"choose one of the sweep dims {sweep}")
        dim = sweep[0]
    if dim not in sweep:
        raise ParameterError("dim", f"{dim!r} is not a sweep dim; sweep dims: {sweep}")
    da = select_point(ds["nmse"], ("filter", "run", dim), sel).transpose("filter", "run", dim)
    fig = _figure()
    ax = fig.add_subplot()
    x = ds[dim].values
    colors = [f"C{i}" for i in range(da.sizes["filter"])]
    for i, f in enumerate(da["filter"].values):
        _band(ax, x, da.sel(filter=f).values, str(f), colors[i])
    ax.set_xlabel(dim)
    ax.set_ylabel("NMSE")
    if logy:
        ax.set_yscale("log")
    _title(ax, title or f"NMSE against {dim} (mean ± 1 std over {da.sizes['run']} runs)")
    ax.grid(alpha=0.3)
    ax.legend()
    if path is not None:
        save(fig, path)
    return fig


def rmse_vs_time(
    ds: xr.Dataset, *, path: str | Path | None = None, title: str | None = None, **sel
) -> Figure:
    """RMSE against time per filter: mean over runs and a +-1 std band (sweep dims selected)."""
    da = select_point(ds["rmse"], ("filter", "run", "time"), sel).transpose("filter", "run", "time")
    fig = _figure()
    ax = fig.add_subplot()
    t = ds["time"].values
    for i, f in enumerate(da["filter"].values):
        _band(ax, t, da.sel(filter=f).values, str(f), f"C{i}")
    ax.set_xlabel("time")
    ax.set_ylabel("RMSE")
    where = ", ".join(f"{k}={v}" for k, v in sel.items())
    _title(ax, title or ("RMSE against time" + (f" ({where})" if where else "")))
    ax.grid(alpha=0.3)
    ax.legend()
    if path is not None:
        save(fig, path)
    return fig


def _weighted_kde(x: np.ndarray, w: np.ndarray, grid: np.ndarray):
    """Density on ``grid`` (None when the weights sit on one point: ESS < 2 or zero spread)."""
    from scipy.stats import gaussian_kde

    ok = np.isfinite(x) & np.isfinite(w) & (w > 0)
    x, w = x[ok], w[ok]
    if x.size < 2:
        return None
    w = w / w.sum()
    mean = w @ x
    if 1.0 / np.sum(w**2) < 2 or np.sqrt(w @ (x - mean) ** 2) < 1e-12:
        return None
    try:
        return gaussian_kde(x, weights=w)(grid)
    except np.linalg.LinAlgError:
        return None


def posterior_kde(
    kept: xr.Dataset,
    components: Sequence[int],
    *,
    time: float | None = None,
    label_base: int = 1,
    path: str | Path | None = None,
    n_grid: int = 400,
    title: str | None = None,
) -> Figure:
    """Weighted Gaussian KDEs of the marginal posteriors of ``components`` at ``time``.

    Parameters
    ----------
    kept : Dataset
        ``particles`` (filter, kept_time, particle, state), ``log_weights`` (filter, kept_time,
        particle) and ``truth`` (kept_time, state), e.g. from :func:`cpfw.harness.kept_particles`.
    components : state indices, 0-based (the ``state`` coordinate)
        Panels are labelled X_{i + label_base}: ``label_base=1`` gives the paper's 1-based names
        (state index 0 is X_1).
    time : kept time (model units); None takes the only kept time.
    """
    kts = kept["kept_time"].values
    if time is None:
        if kts.size != 1:
            raise ParameterError("time", f"choose a kept time: {kts.tolist()}")
        time = float(kts[0])
    k = int(np.argmin(np.abs(kts - time)))
    if abs(kts[k] - time) > 1e-9 * max(1.0, abs(time)):
        raise ParameterError("time", f"{time} is not a kept time; kept: {kts.tolist()}")
    d_x = kept.sizes["state"]
    bad = [c for c in components if not 0 <= int(c) < d_x]
    if bad:
        raise ParameterError("components", f"state indices must lie in 0..{d_x - 1}, got {bad}")
    n = len(components)
    cols = min(n, 2) if n > 1 else 1
    rows = int(np.ceil(n / cols))
    fig = _figure(4.2 * cols, 3.2 * rows)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    filters = [str(f) for f in kept["filter"].values]
    for ax, c in zip(axes, components, strict=False):
        c = int(c)
        xs = kept["particles"].values[:, k, :, c]
        ws = np.exp(kept["log_weights"].values[:, k, :])
        truth = float(kept["truth"].values[k, c])
        finite = xs[np.isfinite(xs)]
        lo = min(finite.min(), truth) if finite.size else truth - 1
        hi = max(finite.max(), truth) if finite.size else truth + 1
        pad = 0.25 * (hi - lo) + 0.5
        grid = np.linspace(lo - pad, hi + pad, n_grid)
        for i, f in enumerate(filters):
            dens = _weighted_kde(xs[i], ws[i], grid)
            if dens is None:
                ok = np.isfinite(xs[i]) & np.isfinite(ws[i])
                w = ws[i][ok] / ws[i][ok].sum()
                ax.axvline(
                    float(w @ xs[i][ok]), color=f"C{i}", lw=2, label=f"{f} (point mass, ESS < 2)"
                )
            else:
                ax.plot(grid, dens, color=f"C{i}", label=f)
        ax.axvline(truth, color="k", ls="--", lw=1.2, label="true value")
        ax.set_title(f"X_{c + label_base}")
        ax.set_xlabel("value")
        ax.set_ylabel("density")
        ax.grid(alpha=0.3)
    for ax in axes[n:]:
        ax.set_visible(False)
    axes[0].legend(fontsize=8)
    fig.suptitle(
        "\n".join(textwrap.wrap(title or "", 80))
        or f"Marginal posteriors at t = {kts[k]:g} (weighted Gaussian KDE)",
        fontsize=11,
    )
    if path is not None:
        save(fig, path)
    return fig
