"""
Quick start: simulate, filter, plot
===================================

Make the paper's stochastic Lorenz-96 model, simulate a truth and its observations, run the
bootstrap PF and the constrained PF (the same filter with the barrier constraint) on the same
data, and plot truth, observations and the two filter means of one observed component.

.. code-block:: text

    python examples/plot_quick_start.py [--quick] [--out quick_start.png]

``--quick`` (or ``CPFW_EXAMPLES_FAST=1``) uses d_x = 20 and 30 observations; the default is
d_x = 50 and 100 observations (M = 100, T = 10), where the bootstrap PF with N = 100 has lost
track and the CPF has not (docs/method.md#lorenz96).
"""

from __future__ import annotations

import argparse
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import cpfw  # noqa: E402

#: the docs gallery and the tests run the fast mode
FAST = os.environ.get("CPFW_EXAMPLES_FAST") == "1"


def main(argv=None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description="Quick start: simulate, filter, plot")
    ap.add_argument("--quick", action="store_true", help="d_x = 20, 30 observations")
    ap.add_argument("--out", default=None, help="figure path (default quick_start.png)")
    args = ap.parse_args(argv)
    quick = args.quick or FAST
    d_x, n_obs = (20, 30) if quick else (50, 100)

    # The model: its random parts (H, the observed indices, the spun-up truth) come from rng.
    model = cpfw.make_model("lorenz96", d_x=d_x, n_obs=n_obs, rng=0)
    data = cpfw.simulate(model, rng=1)  # truth (time, state) from t_0; y (time, obs)
    print(model)

    # The same filter without and with the barrier constraint; the same seed for both.
    filters = {
        "bootstrap PF": cpfw.make_filter("bootstrap", model, N=100, rng=2),
        "barrier CPF": cpfw.make_filter("bootstrap", model, N=100, rng=2, constraint="barrier"),
    }
    outs = {label: f.batch_filter(data["y"]) for label, f in filters.items()}
    nmse = {label: cpfw.nmse(out["mean"], data["truth"]) for label, out in outs.items()}
    for label, value in nmse.items():
        print(f"{label:13s} NMSE = {value:.3f}")

    # One observed component: truth, its observations and the two filter means.
    i = int(model.observed[0])
    j = 0  # its row in y
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(data["time"], data["truth"][:, i], "k-", lw=2, label="truth")
    ax.plot(data["time"][1:], data["y"][1:, j], "k.", ms=4, alpha=0.5, label="observations")
    for label, out in outs.items():
        ax.plot(out["time"], out["mean"][:, i], lw=1.2, label=f"{label} (NMSE {nmse[label]:.2f})")
    ax.set(xlabel="time", ylabel=f"X_{i + 1}", title=f"Lorenz-96, d_x = {d_x}, N = 100")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = args.out or (None if FAST else "quick_start.png")
    if path:
        fig.savefig(path, dpi=110)
        plt.close(fig)
        print(f"wrote {path}")
    return nmse


if __name__ == "__main__":
    main()
