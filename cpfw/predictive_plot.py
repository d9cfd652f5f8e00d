"""Figures of filters run on observed data, without a truth (docs/user-guide.md#your-own-data).

- :func:`predictive_bands`: per observed component, each filter's central 90 % one-step-ahead
  predictive band of y_n and its median, over the observations (black dots);
- :func:`innovation_histogram`: the normalised innovations of each filter against N(0, 1).

Both read the per-cell variables of :mod:`cpfw.harness.observed` (``pred_lo``, ``pred_mid``,
``pred_hi``, ``innovation``, ``y``) of one run, stacked along ``filter``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from .plot import _figure, _title, save
from .predictive import BAND_LEVEL

__all__ = ["predictive_bands", "innovation_histogram"]


def predictive_bands(
    cells: Mapping[str, xr.Dataset],
    path: str | Path | None = None,
    *,
    components: int = 4,
    title: str = "",
    fig: Figure | None = None,
) -> Figure:
    """Bands of ``cells`` ({filter label: cell Dataset}) over the observations; the first
    ``components`` components of y, one panel each. Saved as a PNG at ``path`` when given; drawn
    on ``fig`` when given (e.g. ``plt.figure()``). Returns the figure."""
    first = next(iter(cells.values()))
    names = [str(v) for v in first["obs"].values][:components]
    if fig is None:
        fig = _figure(width=7.2, height=1.0 + 2.2 * len(names))
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    colors = [f"C{i}" for i in range(10)]
    t = first["time"].values
    for j, (ax, name) in enumerate(zip(axes, names, strict=True)):
        for i, (label, c) in enumerate(cells.items()):
            lo, mid, hi = (c[v].values[:, j] for v in ("pred_lo", "pred_mid", "pred_hi"))
            col = colors[i % len(colors)]
            ax.fill_between(t, lo, hi, color=col, alpha=0.2, lw=0)
            ax.plot(t, mid, color=col, lw=1.0, label=f"{label}")
        y = first["y"].values[:, j]
        ax.plot(t, y, "k.", ms=3.5, label="observation")
        ax.set_ylabel(name)
    axes[0].legend(fontsize=7, ncols=min(4, len(cells) + 1), loc="best")
    axes[-1].set_xlabel("time")
    _title(
        axes[0],
        title
        or f"One-step-ahead predictive of y: {int(BAND_LEVEL * 100)} % band and median (run 0)",
    )
    if path is not None:
        save(fig, path)
    return fig


def innovation_histogram(
    cells: Mapping[str, xr.Dataset], path: str | Path, *, title: str = ""
) -> Path:
    """Histogram of each filter's normalised innovations with the N(0, 1) density."""
    from scipy.stats import norm

    fig = _figure()
    ax = fig.subplots()
    grid = np.linspace(-4.0, 4.0, 201)
    bins = np.linspace(-4.0, 4.0, 25)
    for i, (label, c) in enumerate(cells.items()):
        e = c["innovation"].values
        e = e[np.isfinite(e)]
        if e.size:
            ax.hist(
                np.clip(e, -4.0, 4.0),
                bins=bins,
                density=True,
                histtype="step",
                color=f"C{i % 10}",
                label=f"{label}: mean {e.mean():.2f}, var {e.var(ddof=1) if e.size > 1 else np.nan:.2f}",
            )
    ax.plot(grid, norm.pdf(grid), "k--", lw=1.0, label="N(0, 1)")
    ax.set_xlabel("normalised innovation (y_n - E[y_n]) / sd (clipped to [-4, 4])")
    ax.set_ylabel("density")
    ax.legend(fontsize=7)
    _title(ax, title or "Normalised innovations against N(0, 1) (run 0)")
    return save(fig, path)
