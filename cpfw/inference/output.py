"""The samplers' outputs: an ArviZ InferenceData, its summary, trace and pair plots (PNG).

docs/inference.md#outputs. ``posterior`` holds the kept draws over (chain, draw);
``warmup_posterior`` the adaptation iterations; ``sample_stats`` (and ``warmup_sample_stats``)
``log_likelihood_estimate`` (the estimate log p^(y | theta, u) at the chain's state), ``lp`` (log prior) and ``accepted``. The
attributes name the method, estimator, rho, the spec's hash and the true parameter values.
R-hat, bulk and tail ESS and the Monte Carlo standard errors are ArviZ's (``arviz.summary``).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["arviz", "inference_data", "summary", "plot_chains", "plot_if2"]


def arviz():
    """``import arviz`` (its FutureWarning about the 1.x refactor silenced), with its numba paths
    off: ArviZ 0.23's numba ``mcse(method="sd")`` fails on a 0-d array; numpy gives the same."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import arviz as az
    az.Numba.disable_numba()
    return az


def inference_data(chains: list[dict[str, np.ndarray]], names: list[str], adapt: int, attrs: dict):
    """An ``arviz.InferenceData`` of :func:`cpfw.inference.pmmh.run_chain` results."""
    az = arviz()

    def stack(key, sl):
        return np.stack([c[key][sl] for c in chains])

    keep, warm = slice(adapt, None), slice(0, adapt)
    post = {p: stack("theta", keep)[..., i] for i, p in enumerate(names)}
    stats = {
        "log_likelihood_estimate": stack("log_likelihood", keep),
        "lp": stack("log_prior", keep),
        "accepted": stack("accepted", keep),
    }
    kw: dict[str, Any] = {}
    if adapt:
        kw["warmup_posterior"] = {p: stack("theta", warm)[..., i] for i, p in enumerate(names)}
        kw["warmup_sample_stats"] = {
            "log_likelihood_estimate": stack("log_likelihood", warm),
            "lp": stack("log_prior", warm),
            "accepted": stack("accepted", warm),
        }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "more chains than draws" on tiny runs
        idata = az.from_dict(posterior=post, sample_stats=stats, save_warmup=bool(adapt), **kw)
    for group in idata.groups():
        idata[group].attrs.update({k: v for k, v in attrs.items() if v is not None})
    return idata


def summary(idata):
    """``arviz.summary`` (mean, sd, HDI, MCSE, ESS bulk/tail, R-hat) as a pandas DataFrame, with
    the acceptance rate and, from the attributes, the true values (``truth``)."""
    az = arviz()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        df = az.summary(idata)
    df["truth"] = [idata.posterior.attrs.get(f"truth_{p}", np.nan) for p in df.index]
    df["acceptance"] = float(idata.sample_stats["accepted"].mean())
    return df


def plot_chains(idata, out: str | Path) -> list[Path]:
    """``trace.png`` (arviz.plot_trace) and ``pair.png`` (arviz.plot_pair with two or more
    parameters, else the marginal posterior) in ``out``; the true values are marked."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    az = arviz()
    out = Path(out)
    names = list(idata.posterior.data_vars)
    truth = {p: idata.posterior.attrs.get(f"truth_{p}") for p in names}
    truth = {p: v if v is not None and np.isfinite(v) else None for p, v in truth.items()}
    lines = [(p, {}, [truth[p]]) for p in names if truth[p] is not None]
    paths = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        axes = az.plot_trace(idata, lines=lines, compact=False, show=False)
        fig = np.ravel(axes)[0].figure
        fig.suptitle("PMMH traces (lines: the true values)")
        fig.tight_layout()
        paths.append(out / "trace.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
        if len(names) >= 2:
            ref = {p: truth[p] for p in names if truth[p] is not None}
            axes = az.plot_pair(
                idata, kind="scatter", marginals=True, reference_values=ref or None, show=False
            )
        else:
            axes = az.plot_posterior(idata, ref_val=truth[names[0]], show=False)
        fig = np.ravel(axes)[0].figure
        fig.suptitle("posterior draws (reference: the true values)")
        paths.append(out / "pair.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def plot_if2(runs, out: str | Path) -> Path:
    """``if2.png``: each parameter's IF2 mean over passes, one line per replicate, truth dashed."""
    from matplotlib.figure import Figure

    from ..plot import save

    names = [v for v in runs[0].data_vars if v not in ("sd_factor", "log_likelihood")]
    fig = Figure(figsize=(4.2 * (len(names) + 1), 3.4))
    axes = fig.subplots(1, len(names) + 1)
    for ax, p in zip(axes, names, strict=False):
        for ds in runs:
            ax.plot(ds["iteration"], ds[p], lw=1)
        ax.axhline(runs[0].attrs[f"truth_{p}"], color="k", ls="--", lw=1, label="truth")
        ax.set_xlabel("IF2 pass")
        ax.set_ylabel(p)
        ax.legend(frameon=False)
    ax = axes[-1]
    for ds in runs:
        ax.plot(ds["iteration"], ds["log_likelihood"], lw=1)
    ax.set_xlabel("IF2 pass")
    ax.set_ylabel("log-likelihood (perturbed PF)")
    fig.suptitle("IF2: parameter means over passes (one line per replicate)")
    fig.tight_layout()
    return save(fig, Path(out) / "if2.png")
