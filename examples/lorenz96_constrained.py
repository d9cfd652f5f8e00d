"""
The constrained PF on Lorenz-96
===============================

The CPF paper's Lorenz-96 experiment at one dimension: the bootstrap PF, the auxiliary PF and the
barrier CPF on the same data.

.. code-block:: text

    python examples/lorenz96_constrained.py [--d-x 50] [--N 100] [--runs 3] [--quick]
                                            [--p 8 4] [--out lorenz96_constrained.png]

Each run draws a new model (H, observed indices, spun-up truth) and new data; every filter of a
run sees the same data (docs/method.md#lorenz96: sigma_x^2 = sigma_y^2 = 1/2, h = 1e-3,
observations every 0.1, d_y = 3 d_x / 5, T = 10). Printed: the NMSE of each filter per run, and
how often the true state lies in C_n = {||y_n - H x||^2 / (2 sigma_y^2) < p} (for d_y = 30 it
almost never does: P(chi^2_30 < 2p) = 0.017 at p = 8). The barrier CPF is run for every p given
(default 8, the seed text, and 4, the authors' code). The figure shows truth and filter means of
run 0 for four state components (two observed, two not). ``--quick`` (or
``CPFW_EXAMPLES_FAST=1``) is a small fast setting: d_x = 20, 30 observations, one run.
"""

from __future__ import annotations

import argparse
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import cpfw  # noqa: E402

#: the docs gallery and the tests run the fast mode
FAST = os.environ.get("CPFW_EXAMPLES_FAST") == "1"


def filters(p_values) -> dict[str, tuple[str, dict]]:
    """Label -> (filter plugin name, parameters); the APF only when its plugin is registered."""
    names = {s.name for s in cpfw.plugins()["filters"]}
    out = {"bootstrap PF": ("bootstrap", {})}
    if "auxiliary" in names:
        out["APF"] = ("auxiliary", {})
    for p in p_values:
        out[f"barrier CPF p={p:g}"] = ("constrained", {"p": float(p)})
    return out


def main(argv=None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description="The constrained PF on Lorenz-96")
    ap.add_argument("--d-x", type=int, default=50)
    ap.add_argument("--N", type=int, default=100)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--n-obs", type=int, default=100)
    ap.add_argument("--p", type=float, nargs="+", default=[8.0, 4.0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="d_x = 20, 30 observations, 1 run")
    ap.add_argument("--out", default=None, help="figure path (default lorenz96_constrained.png)")
    args = ap.parse_args(argv)
    if args.quick or FAST:
        args.d_x, args.n_obs, args.runs = 20, 30, 1
    specs = filters(args.p)
    if "APF" not in specs:
        print("(the auxiliary PF plugin is not registered: APF skipped)")
    nmse: dict[str, list[float]] = {k: [] for k in specs}
    first = None
    print(f"Lorenz-96, d_x = {args.d_x}, N = {args.N}, M = {args.n_obs}, {args.runs} run(s)")
    for run in range(args.runs):
        ss = np.random.SeedSequence([args.seed, run])
        s_model, s_data, s_filter = ss.spawn(3)
        model = cpfw.make_model(
            "lorenz96", d_x=args.d_x, n_obs=args.n_obs, rng=np.random.default_rng(s_model)
        )
        data = cpfw.simulate(model, rng=np.random.default_rng(s_data))
        truth, y = data["truth"].values[1:], data["y"].values[1:]
        J = np.sum((y - truth @ model.H.T) ** 2, axis=1) / (2 * model.sigma_y**2)
        inside = ", ".join(f"p={p:g}: {np.mean(J < p):.2f}" for p in args.p)
        means = {}
        for label, (name, params) in specs.items():
            rng = np.random.default_rng(s_filter)  # the same filter seed for every filter
            pf = cpfw.make_filter(name, model, N=args.N, rng=rng, **params)
            out = pf.batch_filter(data["y"])
            nmse[label].append(cpfw.nmse(out["mean"], data["truth"]))
            means[label] = out["mean"].values
        row = "  ".join(f"{k}: {v[-1]:.3f}" for k, v in nmse.items())
        print(f"run {run}: {row}   (truth in C_n: {inside})")
        if first is None:
            first = (model, data, means)
    print("mean NMSE over runs:")
    for k, v in nmse.items():
        print(f"  {k:22s} {np.mean(v):.3f} +- {np.std(v):.3f}")
    out = args.out or (None if FAST else "lorenz96_constrained.png")
    plot(*first, out)
    if out:
        print(f"figure: {out}")
    return {k: float(np.mean(v)) for k, v in nmse.items()}


def plot(model, data, means, path: str | None) -> None:
    """Truth and filter means of four components; saved to ``path`` (None: left open)."""
    obs = list(model.observed)
    unobs = [i for i in range(model.d_x) if i not in set(obs)]
    comps = [obs[0], obs[len(obs) // 2], unobs[0], unobs[len(unobs) // 2]]
    t = data["time"].values
    fig, axes = plt.subplots(len(comps), 1, figsize=(9, 2.2 * len(comps)), sharex=True)
    for ax, i in zip(axes, comps, strict=True):
        ax.plot(t, data["truth"].values[:, i], "k-", lw=2, label="truth")
        for label, m in means.items():
            ax.plot(t[1:], m[:, i], lw=1.1, label=label)
        if i in obs:
            j = obs.index(i)
            ax.plot(t[1:], data["y"].values[1:, j], "k.", ms=3, alpha=0.5, label="y (obs.)")
        ax.set_ylabel(f"X_{i + 1}" + (" (obs.)" if i in obs else ""))
    axes[0].legend(loc="upper right", fontsize=7, ncol=3)
    axes[-1].set_xlabel("time")
    fig.suptitle(f"Lorenz-96, d_x = {model.d_x}: truth and filter means (run 0)")
    fig.tight_layout()
    if path:
        fig.savefig(path, dpi=110)
        plt.close(fig)


if __name__ == "__main__":
    main()
