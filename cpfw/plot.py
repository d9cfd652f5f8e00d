"""Figures of comparison results (matplotlib, Agg, PNG; docs/architecture.md#results).

- :func:`nmse_vs`: NMSE against a sweep dim per filter (the CPF paper's Fig. 1), with a reference
  line at NMSE = 1 ("no skill": the error of estimating 0).
- :func:`nmse_by_filter`: NMSE per filter at one point (a spec without a sweep), every run shown.
- :func:`rmse_vs_time`: RMSE against time per filter.
- :func:`posterior_kde`: marginal posterior densities of chosen state components at one time,
  a weighted Gaussian KDE of the kept particles (scipy.stats.gaussian_kde with weights), the true
  value marked, filters whose weights sit on one point drawn as marked lines (the paper's Fig. 2).
- :func:`calibration`: coverage of the central intervals against their nominal level, and the
  rank (PIT) histograms per filter (scores: docs/method.md#calibration-scores).

Bands over runs (``band=``): ``"sem"`` (the default) draws the mean over runs with +-1 standard
error of the mean (std / sqrt(runs)); ``"quantile"`` draws the median with the 10-90 % quantile
band (never below zero for a positive metric). The legend says which. Legends sit outside the
axes, so they never cover data.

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

__all__ = [
    "BANDS",
    "nmse_vs",
    "nmse_by_filter",
    "rmse_vs_time",
    "posterior_kde",
    "calibration",
    "save",
    "select_point",
]

#: Band kinds over runs: mean +- 1 standard error of the mean, or median with a 10-90 % band.
BANDS = ("sem", "quantile")
_QUANTILES = (0.1, 0.9)


def save(fig: Figure, path: str | Path, dpi: int = 120) -> Path:
    """Write ``fig`` as a PNG at ``path`` (parent directories created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=dpi, format="png")
    return path


def _succeeded(ds: xr.Dataset, name: str) -> xr.DataArray:
    """``ds[name]`` with the failed cells NaN: drawn as failed, kept out of the axis scales (a
    diverged cell's finite 1e236 included; docs/architecture.md#failures)."""
    da = ds[name]
    if "failed" in ds:
        da = da.where(ds["failed"] == 0)
    return da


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


def _check_band(band: str) -> str:
    if band not in BANDS:
        raise ParameterError("band", f"must be one of {', '.join(BANDS)}; got {band!r}")
    return band


def _runs(n: int) -> str:
    return f"{n} run{'' if n == 1 else 's'}"


def band_label(band: str, n_runs: int) -> str:
    """What the band of :func:`_band` shows, for the legend (one run has no band)."""
    if n_runs == 1:
        return "line: the one run (no band: a band needs 2 runs or more)"
    if band == "sem":
        return f"line: mean, band: ±1 standard error of the mean over {_runs(n_runs)}"
    lo, hi = (int(round(100 * q)) for q in _QUANTILES)
    return f"line: median, band: {lo}–{hi} % quantiles over {_runs(n_runs)}"


def failed_label(vals: np.ndarray, unit: str) -> str:
    """The legend's count of failed (NaN) entries of ``vals`` (runs, points), or ``""``.

    ``unit="cells"``: each NaN entry is a failed cell (NMSE against a sweep dim: a run fails at
    some sweep values and not others), ``"(10 of 40 cells failed)"``. ``unit="runs"``: a run with
    any NaN entry failed (RMSE against time: a failed run is NaN from its failed step on),
    ``"(2 of 5 runs failed)"``.
    """
    bad = ~np.isfinite(vals)
    if unit == "cells":
        n, of = int(bad.sum()), int(bad.size)
    else:
        n, of = int(bad.reshape(bad.shape[0], -1).any(axis=1).sum()), int(bad.shape[0])
    return f" ({n} of {of} {unit} failed)" if n else ""


def _band(
    ax, x, vals: np.ndarray, label: str, color, band: str = "sem", unit: str = "cells"
) -> None:
    """Per column of ``vals`` (runs, len(x)): mean +- 1 s.e.m., or median and a quantile band.

    NaN (failed) entries are left out and counted in the legend (:func:`failed_label`).
    """
    ok = np.isfinite(vals)
    n = ok.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        if band == "sem":
            centre = np.where(n > 0, np.nansum(vals, axis=0) / np.maximum(n, 1), np.nan)
            dev = np.where(ok, vals - centre, 0.0)
            std = np.sqrt(np.sum(dev**2, axis=0) / np.maximum(n - 1, 1))
            sem = np.where(n > 1, std / np.sqrt(np.maximum(n, 1)), np.nan)
            lo, hi = centre - sem, centre + sem
        else:
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN column stays NaN
                centre = np.nanmedian(vals, axis=0)
                lo, hi = np.nanquantile(vals, _QUANTILES, axis=0)
    lab = label + (failed_label(vals, unit) if vals.ndim > 1 else "")
    (line,) = ax.plot(x, centre, marker="o" if len(x) < 30 else None, label=lab, color=color)
    ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)


def _legend(
    fig: Figure, ax, extra: list | None = None, loc: str = "outside right upper", ncol: int = 1
) -> None:
    """One legend outside the axes (it never covers data); ``extra``: (handle, label) pairs."""
    handles, labels = ax.get_legend_handles_labels()
    for h, lab in extra or []:
        handles.append(h)
        labels.append(lab)
    fig.legend(handles, labels, loc=loc, fontsize=8, frameon=False, ncol=ncol)


def _band_handle(band: str, n_runs: int):
    from matplotlib.patches import Patch

    return Patch(facecolor="0.6", alpha=0.4, linewidth=0), band_label(band, n_runs)


def _title(ax, text: str, width: int = 64) -> None:
    ax.set_title("\n".join(textwrap.wrap(text, width)), fontsize=10)


def _wrap_width(fig: Figure, fontsize: float) -> int:
    """Characters of a line that fits the figure width at ``fontsize`` (about 0.6 em a char)."""
    return max(20, int(fig.get_figwidth() * 72 / (0.6 * fontsize)))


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
    band: str = "sem",
    **sel,
) -> Figure:
    """NMSE against sweep dim ``dim`` per filter, a band over runs and a "no skill" line at 1.

    ``ds`` is a results Dataset (``nmse`` over filter, run, sweep dims); other sweep dims must be
    of size 1 or selected with ``sel`` (e.g. ``N=100``). ``dim=None`` takes the only sweep dim.
    ``band``: ``"sem"`` (mean +- 1 standard error of the mean) or ``"quantile"`` (median, 10-90 %);
    the legend says which.
    """
    _check_band(band)
    sweep = [d for d in ds["nmse"].dims if d not in ("filter", "run")]
    if dim is None:
        if len(sweep) != 1:
            raise ParameterError("dim", f"choose one of the sweep dims {sweep}")
        dim = sweep[0]
    if dim not in sweep:
        raise ParameterError("dim", f"{dim!r} is not a sweep dim; sweep dims: {sweep}")
    da = select_point(_succeeded(ds, "nmse"), ("filter", "run", dim), sel).transpose(
        "filter", "run", dim
    )
    fig = _figure(6.8, 4.8)
    ax = fig.add_subplot()
    x = ds[dim].values
    colors = [f"C{i}" for i in range(da.sizes["filter"])]
    for i, f in enumerate(da["filter"].values):
        _band(ax, x, da.sel(filter=f).values, str(f), colors[i], band)
    ax.axhline(1.0, color="k", ls=":", lw=1.2, label="NMSE = 1: no skill")
    ax.set_xlabel(dim)
    ax.set_ylabel("NMSE")
    if logy:
        ax.set_yscale("log")
    _title(ax, title or f"NMSE against {dim}", width=_wrap_width(fig, 10))
    ax.grid(alpha=0.3)
    _legend(fig, ax, [_band_handle(band, da.sizes["run"])], loc="outside lower center", ncol=2)
    if path is not None:
        save(fig, path)
    return fig


def nmse_by_filter(
    ds: xr.Dataset,
    *,
    path: str | Path | None = None,
    title: str | None = None,
    **sel,
) -> Figure:
    """NMSE per filter at one point (a spec that sweeps nothing): each run's NMSE as a dot, the
    mean over runs with +-1 standard error of the mean, and the "no skill" line at 1.

    ``ds``: a results Dataset; sweep dims of size > 1 are selected with ``sel``. Failed runs
    (NaN) are left out and counted in the tick label.
    """
    da = select_point(_succeeded(ds, "nmse"), ("filter", "run"), sel).transpose("filter", "run")
    filters = [str(f) for f in da["filter"].values]
    fig = _figure(max(4.8, 1.1 * len(filters) + 2.4), 4.4)
    ax = fig.add_subplot()
    labels = []
    for i, f in enumerate(filters):
        v = da.sel(filter=f).values.astype(float)
        ok = v[np.isfinite(v)]
        jitter = np.linspace(-0.15, 0.15, v.size) if v.size > 1 else np.zeros(1)
        ax.plot(i + jitter[np.isfinite(v)], ok, "o", color=f"C{i}", alpha=0.45, ms=4)
        if ok.size:
            sem = ok.std(ddof=1) / np.sqrt(ok.size) if ok.size > 1 else 0.0
            ax.errorbar(i, ok.mean(), yerr=sem, fmt="s", color=f"C{i}", ms=8, capsize=6)
        labels.append(f + failed_label(v[None, :], "cells"))
    ax.axhline(1.0, color="k", ls=":", lw=1.2, label="NMSE = 1: no skill")
    ax.set_xticks(range(len(filters)), labels, fontsize=8)
    ax.set_ylabel("NMSE")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3, axis="y")
    runs = da.sizes["run"]
    where = ", ".join(f"{k} = {v}" for k, v in sel.items())
    head = title or "NMSE per filter" + (f" ({where})" if where else "")
    _title(ax, head, width=_wrap_width(fig, 10))
    from matplotlib.lines import Line2D

    dots = Line2D([], [], marker="o", ls="", color="0.4", alpha=0.45)
    mean = Line2D([], [], marker="s", ls="", color="0.3")
    extra = [(dots, f"one run ({_runs(runs)})"), (mean, "mean ± 1 s.e.m. over runs")]
    _legend(fig, ax, extra, loc="outside lower center", ncol=3)
    if path is not None:
        save(fig, path)
    return fig


def rmse_vs_time(
    ds: xr.Dataset,
    *,
    path: str | Path | None = None,
    title: str | None = None,
    band: str = "sem",
    **sel,
) -> Figure:
    """RMSE against time per filter with a band over runs (sweep dims selected with ``sel``).

    The default title names the point (``sel``), and ``d_x`` when the results record the state
    dimension (a ``state`` dim or a ``d_x`` attribute) and it is not a sweep dim.
    """
    _check_band(band)
    da = select_point(_succeeded(ds, "rmse"), ("filter", "run", "time"), sel).transpose(
        "filter", "run", "time"
    )
    if "d_x" not in sel and "d_x" not in ds.dims:
        d_x = ds.attrs.get("d_x", ds.sizes.get("state"))
        if d_x is not None:
            sel = {"d_x": int(d_x), **sel}
    fig = _figure(6.8, 4.8)
    ax = fig.add_subplot()
    t = ds["time"].values
    for i, f in enumerate(da["filter"].values):
        _band(ax, t, da.sel(filter=f).values, str(f), f"C{i}", band, unit="runs")
    ax.set_xlabel("time")
    ax.set_ylabel("RMSE")
    where = ", ".join(f"{k}={v}" for k, v in sel.items())
    runs = da.sizes["run"]
    _title(ax, title or ("RMSE against time" + f" ({where + ', ' if where else ''}{_runs(runs)})"))
    ax.grid(alpha=0.3)
    _legend(fig, ax, [_band_handle(band, da.sizes["run"])], loc="outside lower center", ncol=2)
    if path is not None:
        save(fig, path)
    return fig


def calibration(
    ds: xr.Dataset,
    *,
    path: str | Path | None = None,
    title: str | None = None,
    **sel,
) -> Figure:
    """Coverage of the central intervals against the nominal level, and rank histograms.

    Left: per filter, the coverage (``coverage`` over ``level``) averaged over runs with +-1
    standard error of the mean, against the diagonal of a calibrated filter. Right: per filter,
    the rank (PIT) histogram pooled over runs (``rank_hist`` over ``pit_bin``) as a density, 1 for
    a calibrated filter; a U shape means too narrow, a hump too wide. Sweep dims of size > 1 are
    selected with ``sel`` (e.g. ``d_x=400``).
    """
    for v in ("coverage", "rank_hist"):
        if v not in ds:
            raise ParameterError("ds", f"no {v!r} variable: results from before the scores")
    cov = select_point(ds["coverage"], ("filter", "run", "level"), sel)
    cov = cov.transpose("filter", "run", "level")
    hist = select_point(ds["rank_hist"], ("filter", "run", "pit_bin"), sel)
    hist = hist.transpose("filter", "run", "pit_bin")
    filters = [str(f) for f in cov["filter"].values]
    nf = len(filters)
    fig = _figure(9.0, max(3.6, 1.25 * nf + 1.4))
    grid = fig.add_gridspec(nf, 2, width_ratios=(1.0, 1.1))
    ax = fig.add_subplot(grid[:, 0])
    levels = cov["level"].values
    ax.plot([0, 1], [0, 1], color="k", ls="--", lw=1, label="calibrated (coverage = nominal)")
    for i, f in enumerate(filters):
        v = cov.sel(filter=f).values
        ok = np.isfinite(v)
        n = ok.sum(axis=0)
        mean = np.where(n > 0, np.nansum(v, axis=0) / np.maximum(n, 1), np.nan)
        dev = np.where(ok, v - mean, 0.0)
        sem = np.sqrt(np.sum(dev**2, axis=0) / np.maximum(n - 1, 1)) / np.sqrt(np.maximum(n, 1))
        ax.errorbar(levels, mean, yerr=sem, marker="o", capsize=3, color=f"C{i}", label=f, ls="-")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.set_xlabel("nominal level of the central interval")
    ax.set_ylabel("coverage (fraction of components × times)")
    runs = cov.sizes["run"]
    ax.set_title(f"coverage, mean ± 1 s.e.m. over {runs} run{'s' if runs > 1 else ''}", fontsize=9)
    ax.grid(alpha=0.3)
    bins = hist["pit_bin"].values
    width = 1.0 / bins.size
    hax = None
    for i, f in enumerate(filters):
        hax = fig.add_subplot(grid[i, 1], sharex=hax)
        counts = hist.sel(filter=f).values.sum(axis=0).astype(float)
        total = counts.sum()
        dens = counts / total / width if total else np.full(bins.size, np.nan)
        hax.bar(bins, dens, width=0.9 * width, color=f"C{i}")
        hax.axhline(1.0, color="k", ls="--", lw=1)
        top = np.nanmax(dens) if np.isfinite(dens).any() else 1.0
        hax.set_ylim(0, max(2.0, 1.15 * top))
        hax.set_ylabel("density", fontsize=8)
        hax.text(0.5, 0.95, f, transform=hax.transAxes, ha="center", va="top", fontsize=9)
        hax.tick_params(labelsize=7)
        if i == 0:
            hax.set_title("rank (PIT) histogram, pooled over runs; 1 = calibrated", fontsize=9)
    if hax is not None:
        hax.set_xlim(0, 1)
        hax.set_xlabel("PIT of the truth under the filter marginal")
    where = ", ".join(f"{k} = {v}" for k, v in sel.items())
    head = title or "Calibration of the filter marginals" + (f" ({where})" if where else "")
    fig.suptitle("\n".join(textwrap.wrap(head, _wrap_width(fig, 11))), fontsize=11)
    _legend(fig, ax, loc="outside lower center", ncol=min(4, nf + 1))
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


def _weighted_quantiles(x: np.ndarray, w: np.ndarray, qs: Sequence[float]) -> np.ndarray:
    order = np.argsort(x)
    c = np.cumsum(w[order]) / w.sum()
    return x[order][np.minimum(np.searchsorted(c, qs), x.size - 1)]


def _focus(kept: xr.Dataset, focus: str | None) -> int:
    """Index of the filter whose marginal sets the x-range: ``focus``, else the first filter
    with a constraint (the ``constraint`` coordinate), else the first filter."""
    filters = [str(f) for f in kept["filter"].values]
    if focus is not None:
        if focus not in filters:
            raise ParameterError("focus", f"no filter {focus!r}; filters: {', '.join(filters)}")
        return filters.index(focus)
    if "constraint" in kept.coords:
        cons = [str(c) for c in kept["constraint"].values]
        for i, c in enumerate(cons):
            if c != "none":
                return i
    return 0


def _spread(x: np.ndarray, w: np.ndarray) -> bool:
    """Whether a marginal is drawn as a density (ESS >= 2 and a spread), not a point mass."""
    ok = np.isfinite(x) & np.isfinite(w) & (w > 0)
    if ok.sum() < 2:
        return False
    w = w[ok] / w[ok].sum()
    x = x[ok]
    return 1.0 / float(np.sum(w**2)) >= 2 and float(np.sqrt(w @ (x - w @ x) ** 2)) >= 1e-12


def _x_range(x: np.ndarray, w: np.ndarray, truth: float) -> tuple[float, float]:
    """The focus marginal's 0.5-99.5 % weighted quantiles widened by 3 KDE bandwidths, and the
    truth, with a margin."""
    ok = np.isfinite(x) & np.isfinite(w) & (w > 0)
    x, w = x[ok], w[ok]
    if x.size == 0:
        return truth - 1.0, truth + 1.0
    w = w / w.sum()
    lo, hi = _weighted_quantiles(x, w, (0.005, 0.995))
    sd = float(np.sqrt(w @ (x - w @ x) ** 2))
    n_eff = 1.0 / float(np.sum(w**2))
    bw = sd * n_eff ** (-0.2)  # Scott's factor with the effective sample size
    lo, hi = min(lo - 3 * bw, truth), max(hi + 3 * bw, truth)
    pad = 0.08 * (hi - lo) if hi > lo else 1.0
    return float(lo - pad), float(hi + pad)


def posterior_kde(
    kept: xr.Dataset,
    components: Sequence[int],
    *,
    time: float | None = None,
    label_base: int = 1,
    path: str | Path | None = None,
    n_grid: int = 400,
    title: str | None = None,
    run: int | None = None,
    focus: str | None = None,
) -> Figure:
    """Weighted Gaussian KDEs of the marginal posteriors of ``components`` at ``time``.

    Parameters
    ----------
    kept : Dataset
        ``particles`` (filter, kept_time, particle, state), ``log_weights`` (filter, kept_time,
        particle) and ``truth`` (kept_time, state), e.g. from :func:`cpfw.harness.kept_particles`
        (one run). An optional ``constraint`` coordinate along ``filter`` picks the focus.
    components : state indices, 0-based (the ``state`` coordinate)
        Panels are labelled X_{i + label_base}: ``label_base=1`` gives the paper's 1-based names
        (state index 0 is X_1). Each panel names d_x and the run.
    time : kept time (model units); None takes the only kept time.
    run : the run the particles come from (named in the panels).
    focus : the filter whose marginal (with the truth) is always inside each panel's x-range;
        default: the first constrained filter, else the first. The range also covers every other
        filter drawn as a density (0.5-99.5 % weighted quantiles and 3 bandwidths), so no density
        is cut off. A filter whose weights sit on one point (ESS < 2) is drawn as a marked
        vertical line; outside the range, as an arrow at the edge with its value.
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
    fi = _focus(kept, focus)
    n = len(components)
    cols = min(n, 2) if n > 1 else 1
    rows = int(np.ceil(n / cols))
    fig = _figure(4.4 * cols, 3.0 * rows + 1.2)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    filters = [str(f) for f in kept["filter"].values]
    which = f"one run: run {run}" if run is not None else "one run"
    for ax, c in zip(axes, components, strict=False):
        c = int(c)
        xs = kept["particles"].values[:, k, :, c]
        ws = np.exp(kept["log_weights"].values[:, k, :])
        truth = float(kept["truth"].values[k, c])
        lo, hi = _x_range(xs[fi], ws[fi], truth)
        for i in range(len(filters)):  # every drawn density whole, not only the focus's
            if i != fi and _spread(xs[i], ws[i]):
                lo_i, hi_i = _x_range(xs[i], ws[i], truth)
                lo, hi = min(lo, lo_i), max(hi, hi_i)
        grid = np.linspace(lo, hi, n_grid)
        masses = []
        for i, f in enumerate(filters):
            dens = _weighted_kde(xs[i], ws[i], grid)
            if dens is None:
                ok = np.isfinite(xs[i]) & np.isfinite(ws[i]) & (ws[i] > 0)
                if ok.any():
                    w = ws[i][ok] / ws[i][ok].sum()
                    masses.append((i, f, float(w @ xs[i][ok])))
            else:
                ax.plot(grid, dens, color=f"C{i}", label=f)
        ax.axvline(truth, color="k", ls="--", lw=1.2, label="true value")
        ax.set_xlim(lo, hi)
        top = ax.get_ylim()[1]
        for j, (i, f, v) in enumerate(masses):
            lab = f"{f} (point mass, ESS < 2)"
            if lo <= v <= hi:
                ax.axvline(v, color=f"C{i}", lw=2, label=lab)
                ax.plot([v], [top * (0.92 - 0.08 * j)], marker="v", color=f"C{i}", ms=7)
            else:  # outside the range: an arrow at the edge, with the value
                edge, ha, arrow = (hi, "right", "→") if v > hi else (lo, "left", "←")
                ax.axvline(edge, color=f"C{i}", lw=2, label=lab)
                ax.text(
                    edge,
                    top * (0.9 - 0.1 * j),
                    f"{f}: point mass at {v:.3g} {arrow}"
                    if v > hi
                    else f"{arrow} {f}: point mass at {v:.3g}",
                    color=f"C{i}",
                    ha=ha,
                    va="top",
                    fontsize=7,
                )
        ax.set_ylim(0, top)
        ax.set_title(f"X_{c + label_base}  (d_x = {d_x}, {which})", fontsize=9)
        ax.set_xlabel("value")
        ax.set_ylabel("density")
        ax.grid(alpha=0.3)
    for ax in axes[n:]:
        ax.set_visible(False)
    handles, labels = {}, []
    for ax in axes[:n]:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in handles:
                handles[lab] = h
                labels.append(lab)
    fig.legend(
        [handles[lab] for lab in labels],
        labels,
        loc="outside lower center",
        ncol=min(len(labels), 4),
        fontsize=8,
        frameon=False,
    )
    head = title or f"Marginal posteriors at t = {kts[k]:g} (weighted Gaussian KDE)"
    fig.suptitle("\n".join(textwrap.wrap(head, _wrap_width(fig, 11))), fontsize=11)
    if path is not None:
        save(fig, path)
    return fig
