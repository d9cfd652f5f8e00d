"""
A user-defined SDE
==================

A model written by the user: a stochastic double well, dX = (X - X^3) dt + sigma dW, observed
through y = X + U, filtered with the built-in bootstrap PF.

.. code-block:: text

    python examples/custom_model_plugin.py [--quick] [--out double_well.png]

The model subclasses :class:`cpfw.model.SDEModel` (observation times, the step h and the Gaussian
observation model come from there) and supplies the drift, the diffusion, the prior and the
initial truth. It is registered with ``cpfw.register`` exactly as a third-party module would be
through the ``cpfw`` entry-point group (see the plugin author's guide), and then used by name.
``--quick`` (or ``CPFW_EXAMPLES_FAST=1``) runs 20 observations with 200 particles.
"""

from __future__ import annotations

import argparse
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import cpfw  # noqa: E402
from cpfw.model import SDEModel, observation_times  # noqa: E402
from cpfw.validation import check_positive  # noqa: E402

#: the docs gallery and the tests run the fast mode
FAST = os.environ.get("CPFW_EXAMPLES_FAST") == "1"


class DoubleWell(SDEModel):
    name = "double_well"
    noise_type = "scalar"
    additive = True

    def __init__(
        self,
        *,
        sigma: float = 0.7,
        sigma_y: float = 0.4,
        dt_obs: float = 0.5,
        n_obs: int = 60,
        h: float = 0.01,
        scheme: str = "euler_maruyama",
        rng=0,
    ):
        self.sigma = check_positive("sigma", sigma)
        check_positive("sigma_y", sigma_y)
        super().__init__(
            times=observation_times(None, dt_obs, n_obs), h=h, H=[[1.0]], R=[[sigma_y**2]], d_x=1
        )
        self.d_x = self.d_w = 1
        self.scheme = scheme
        self.prior_mean, self.prior_std = np.array([-1.0]), np.array([0.3])
        self.params = {"sigma": sigma, "sigma_y": sigma_y, "dt_obs": dt_obs, "n_obs": n_obs, "h": h}

    def drift(self, x, t):
        return x - x**3

    def diffusion(self, x, t):
        return self.sigma

    def sample_prior(self, n, rng):
        return self.prior_mean + self.prior_std * rng.standard_normal((n, 1))

    def initial_truth(self, rng):
        return self.sample_prior(1, rng)[0]


class DoubleWellPlugin:
    @cpfw.hookimpl
    def cpfw_models(self):
        return [cpfw.PluginSpec("double_well", DoubleWell, "stochastic double-well potential")]


def main(argv=None) -> float:
    ap = argparse.ArgumentParser(description="custom model plugin example")
    ap.add_argument("--quick", action="store_true", help="a short run (used by the tests)")
    ap.add_argument("--out", default=None, help="figure path (default double_well.png)")
    args = ap.parse_args(argv)
    quick = args.quick or FAST
    plugin = DoubleWellPlugin()
    cpfw.register(plugin)
    try:
        model = cpfw.make_model("double_well", n_obs=20 if quick else 100, rng=0)
        data = cpfw.simulate(model, rng=1)
        pf = cpfw.make_filter("bootstrap", model, N=200 if quick else 1000, rng=2)
        out = pf.batch_filter(data["y"])
    finally:
        cpfw.unregister(plugin)
    err = cpfw.rmse(out["mean"], data["truth"])
    obs_err = np.sqrt(np.nanmean((data["y"].values[1:, 0] - data["truth"].values[1:, 0]) ** 2))
    print(f"double well: filter RMSE {err.mean():.3f}, raw observation RMSE {obs_err:.3f}")
    fig, ax = plt.subplots(figsize=(8, 3.5))
    t = data["time"].values
    ax.plot(t, data["truth"][:, 0], "k-", lw=1.5, label="truth")
    ax.plot(t[1:], data["y"][1:, 0], "k.", ms=4, alpha=0.5, label="observations")
    m, s = out["mean"][:, 0], np.sqrt(out["var"][:, 0])
    ax.plot(out["time"], m, "C0-", label="bootstrap PF mean")
    ax.fill_between(out["time"], m - 2 * s, m + 2 * s, color="C0", alpha=0.25, label="±2 sd")
    ax.set(
        xlabel="time", ylabel="X", title="Double-well SDE, a model plugin registered at run time"
    )
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path = args.out or (None if FAST else "double_well.png")
    if path:
        fig.savefig(path, dpi=110)
        plt.close(fig)
        print(f"wrote {path}")
    return float(err.mean())


if __name__ == "__main__":
    main()
