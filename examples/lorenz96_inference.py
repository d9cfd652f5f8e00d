"""
Inferring F and sigma_x of a 40-dimensional Lorenz-96
=====================================================

PMMH (posterior) and IF2 (maximum likelihood) for the forcing F and the process-noise scale
sigma_x of the stochastic Lorenz-96 model at d_x = 40, every component observed with noise sd 1,
from data simulated at F = 8, sigma_x = 0.2 (docs/inference.md#lorenz96-example).

.. code-block:: text

    python examples/lorenz96_inference.py [--fast] [--out DIR] [--workers 2]

The likelihood is the bootstrap PF's (N = 500): at d_x = 40 its estimate degenerates over long
records (the weights' variance grows with the dimension), so the record is short: 10
observations 0.1 apart, the initial state known to sd 0.05. Its log-likelihood sd at the truth
is 2 to 3 at N = 500 (docs/inference.md#lorenz96-example). Priors: F ~ U(4, 12),
sigma_x ~ U(0.02, 1). Outputs in DIR: pmmh/ (posterior.nc, summary.csv, trace.png, pair.png),
if2/ (if2.nc, if2.png) and lorenz96_inference.png (posterior draws with the truth and the IF2
estimates). ``--fast`` (or ``CPFW_EXAMPLES_FAST=1``) is the tests' small setting.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import cpfw  # noqa: E402

TRUTH = {"F": 8.0, "sigma_x": 0.2}


def make_spec(fast: bool, method: str) -> dict:
    """The spec: Lorenz-96 at d_x = 40, fully observed, and the [infer] table of ``method``."""
    x0 = cpfw.make_model("lorenz96", d_x=40, rng=0).x0  # a state on the attractor (spun up)
    n_obs, N = (5, 200) if fast else (10, 500)
    params = {
        "F": {"dist": "uniform", "loc": 4.0, "scale": 8.0, "rw_sd": 0.1},
        "sigma_x": {"dist": "uniform", "loc": 0.02, "scale": 0.98, "rw_sd": 0.05},
    }
    if method == "pmmh":
        infer = {"method": "pmmh", "estimator": "filter", "chains": 2, "params": params,
                 "draws": 20 if fast else 400, "adapt": 10 if fast else 100,
                 "checkpoint_every": 10 if fast else 50}  # fmt: skip
    else:
        infer = {"method": "if2", "chains": 2, "params": params,
                 "if2": {"iterations": 5 if fast else 20, "particles": N, "cooling": 0.9}}  # fmt: skip
    return {
        "seed": 7,
        "model": {"name": "lorenz96", "d_x": 40, "d_y": 40, **TRUTH, "sigma_y": 1.0,
                  "h": 0.01, "dt_obs": 0.1, "n_obs": n_obs, "spinup": 0,
                  "x0": {"value": x0.tolist()}, "prior_std": 0.05},
        "filters": {"PF": {"filter": "bootstrap", "N": N}},
        "infer": infer,
    }  # fmt: skip


def figure(idata, runs, path: Path | None) -> Path | None:
    """PMMH draws and IF2 estimates; saved to ``path`` (None: left open for the docs gallery)."""
    import matplotlib.pyplot as plt

    F = idata.posterior["F"].values.ravel()
    s = idata.posterior["sigma_x"].values.ravel()
    fig = plt.figure(figsize=(11, 3.6))
    a, b, c = fig.subplots(1, 3)
    a.plot(F, s, ".", ms=2, alpha=0.4, label="PMMH draws")
    a.plot(TRUTH["F"], TRUTH["sigma_x"], "k*", ms=12, label="truth")
    for i, ds in enumerate(runs):
        a.plot(ds.attrs["estimate_F"], ds.attrs["estimate_sigma_x"], "rx", ms=9,
               label="IF2 estimates" if i == 0 else None)  # fmt: skip
    a.set_xlabel("F")
    a.set_ylabel("sigma_x")
    a.legend(frameon=False, fontsize=8)
    for ax, v, p in ((b, F, "F"), (c, s, "sigma_x")):
        ax.hist(v, bins=30, density=True, color="C0", alpha=0.7)
        ax.axvline(TRUTH[p], color="k", ls="--", label="truth")
        for ds in runs:
            ax.axvline(ds.attrs[f"estimate_{p}"], color="r", lw=1)
        ax.set_xlabel(p)
        ax.set_yticks([])
        ax.legend(frameon=False, fontsize=8)
    fig.suptitle("Lorenz-96, d_x = 40: PMMH posterior (bootstrap PF likelihood), IF2 MLEs (red)")
    fig.tight_layout()
    if path is None:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None) -> dict:
    doc = (__doc__ or "").split("\n\n")  # sphinx-gallery runs the code without the docstring
    p = argparse.ArgumentParser(description=doc[1] if len(doc) > 1 else None)
    p.add_argument("--fast", action="store_true", help="the tests' small setting")
    p.add_argument("--out", default=None, help="output directory (default lorenz96_inference)")
    p.add_argument("--workers", type=int, default=2, help="processes for the chains")
    args = p.parse_args(argv)
    gallery = os.environ.get("CPFW_EXAMPLES_FAST") == "1" and args.out is None
    fast = args.fast or os.environ.get("CPFW_EXAMPLES_FAST") == "1"
    # the docs gallery: the chains' files in a scratch folder, the figure left open
    out = Path(tempfile.mkdtemp() if gallery else (args.out or "lorenz96_inference"))
    t, w = time.process_time(), time.time()
    executor = "serial" if fast else "processes"
    idata = cpfw.infer(
        make_spec(fast, "pmmh"), out / "pmmh", executor=executor, workers=args.workers
    )
    runs = cpfw.infer(make_spec(fast, "if2"), out / "if2", executor=executor, workers=args.workers)
    png = figure(idata, runs, None if gallery else out / "lorenz96_inference.png")
    from cpfw.inference.output import summary

    table = summary(idata)
    print(table[["mean", "sd", "hdi_3%", "hdi_97%", "ess_bulk", "r_hat", "truth", "acceptance"]])
    est = {p: [ds.attrs[f"estimate_{p}"] for ds in runs] for p in TRUTH}
    for p, v in est.items():
        print(f"IF2 {p}: {', '.join(f'{e:.3f}' for e in v)} (truth {TRUTH[p]})")
    print(
        f"CPU {time.process_time() - t:.1f} s in this process, wall {time.time() - w:.1f} s; {png}"
    )
    return {"summary": table, "if2": est, "idata": idata, "figure": png}


if __name__ == "__main__":
    main()
