"""
Smoothing: where the state was
==============================

A damped rotation dX = A X dt + B dW observed at irregular times through its first component
only. The Kalman filter gives X(t_n) given y_1..y_n; the RTS smoother gives X(t_n) given all the
observations, with a narrower band, and so do FFBS and the fixed-lag smoother on a bootstrap PF
(docs/method.md#smoothers). The unobserved component is where smoothing helps most.

.. code-block:: text

    python examples/plot_smoothing.py [--quick] [--out smoothing.png]

``--quick`` (or ``CPFW_EXAMPLES_FAST=1``) uses 40 observations and N = 200; the default is 150
observations and N = 1000.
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


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description="Smoothing: where the state was")
    ap.add_argument("--quick", action="store_true", help="40 observations, N = 200")
    ap.add_argument("--out", default=None, help="figure path (default smoothing.png)")
    args = ap.parse_args(argv)
    quick = args.quick or FAST
    n_obs, N, K = (40, 200, 100) if quick else (150, 1000, 200)

    times = np.r_[0.0, np.cumsum(np.random.default_rng(0).uniform(0.05, 0.3, n_obs))]
    model = cpfw.make_model(
        "linear_gaussian", A=[[-0.3, 1.0], [-1.0, -0.3]], B=[[0.5, 0.0], [0.0, 0.5]],
        H=[[1.0, 0.0]], R=[[0.05]], times=times,
    )  # fmt: skip
    data = cpfw.simulate(model, rng=1)
    truth = data["truth"].sel(time=model.times[1:], method="nearest")

    rts = cpfw.make_smoother("rts", cpfw.make_filter("kalman", model), n_draws=K, rng=2)
    rts = rts.smooth(data["y"])
    pf = cpfw.make_filter("bootstrap", model, N=N, rng=3)
    ffbs = cpfw.make_smoother("ffbs", pf, n_draws=K, rng=4).smooth(data["y"])
    pf = cpfw.make_filter("bootstrap", model, N=N, rng=3)
    lag = cpfw.make_smoother("fixed_lag", pf, lag=5, rng=4).smooth(data["y"])
    rmse = {
        "Kalman filter": float(cpfw.rmse(rts["filter_mean"], data["truth"]).mean()),
        "RTS smoother": float(cpfw.rmse(rts["mean"], data["truth"]).mean()),
        "FFBS": float(cpfw.rmse(ffbs["mean"], data["truth"]).mean()),
        "fixed-lag (L = 5)": float(cpfw.rmse(lag["mean"], data["truth"]).mean()),
    }
    for label, value in rmse.items():
        print(f"{label:18s} RMSE = {value:.3f}")

    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    t = rts["time"].values
    for j, ax in enumerate(axes):
        ax.plot(data["time"], data["truth"][:, j], "k-", lw=1.5, label="truth")
        if j == 0:
            ax.plot(t, data["y"].values[1:, 0], "k.", ms=4, alpha=0.5, label="observations")
        for key, label, colour in (("filter", "Kalman filter", "C0"), ("", "RTS smoother", "C3")):
            m = rts[f"{key}_mean" if key else "mean"][:, j]
            s = np.sqrt(rts[f"{key}_var" if key else "var"][:, j])
            ax.plot(t, m, color=colour, lw=1.2, label=f"{label} (90 % band)")
            ax.fill_between(t, m - 1.645 * s, m + 1.645 * s, color=colour, alpha=0.15, lw=0)
        ax.plot(t, ffbs["mean"][:, j], "C2--", lw=1, label=f"FFBS (bootstrap PF, N = {N})")
        ax.set(ylabel=f"X_{j + 1}" + (" (observed)" if j == 0 else " (not observed)"))
    axes[0].legend(loc="upper right", fontsize=7, ncol=2)
    axes[1].set(xlabel="time")
    axes[0].set_title(f"smoothing a damped rotation, M = {n_obs} irregular times")
    fig.tight_layout()
    path = args.out or (None if FAST else "smoothing.png")
    if path:
        fig.savefig(path, dpi=110)
        plt.close(fig)
        print(f"wrote {path}")
    return {"rmse": rmse, "rts": rts, "ffbs": ffbs, "truth": truth, "N": N, "K": K}


if __name__ == "__main__":
    main()
