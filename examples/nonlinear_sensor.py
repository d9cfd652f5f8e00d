"""
A saturating sensor on Lorenz-96
================================

The barrier CPF with a nonlinear observation mean m(x).

.. code-block:: text

    python examples/nonlinear_sensor.py [--d-x 40] [--N 100] [--n-obs 100] [--runs 3] [--quick]

The state is the stochastic Lorenz-96 (F = 8, sigma_x^2 = 1/2, h = 1e-3, observations every 0.1),
written as a ``user_sde`` with the drift in numpy; 60 % of the components j (drawn per run) are read
through a saturating gauge

    m_j(x) = a tanh(x_j / a),   a = 4,   y_n = m(X(t_n)) + U_n,  U_n ~ N(0, sigma_y^2 I), sigma_y^2 = 1/2,

with its analytic Jacobian diag(1 - tanh^2(x_j / a)) on the observed rows. The likelihood set is
C_n = {x : ||y_n - m(x)||^2 / (2 sigma_y^2) < p} and the barrier drift -mu sigma_x^2 zeta grad J
with grad J = -Jm(x)^T R^{-1} (c(t) - m(x)) (docs/method.md#nonlinear-observations). Each run
draws a new truth (spun up) and new data; both filters see the same data. Printed: the NMSE of the
bootstrap PF and of the barrier CPF per run; the figure (``nonlinear_sensor.png``, or ``--out``)
shows, for the first run, the truth, both filter means and the gauge readings mapped back through
m^{-1} on two observed components, and the filter means on two unobserved ones. ``--quick`` (or
``CPFW_EXAMPLES_FAST=1``) is the small setting of the tests; in the docs gallery the figure is left
open for the gallery to capture, and no file is written.
"""

from __future__ import annotations

import argparse
import os
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from cpfw_plugins.models.lorenz96 import l96_drift  # noqa: E402

import cpfw  # noqa: E402

#: the docs gallery and the tests run the fast mode
FAST = os.environ.get("CPFW_EXAMPLES_FAST") == "1"

A = 4.0
F = 8.0


def drift(x: np.ndarray, t: float) -> np.ndarray:
    """Lorenz-96 drift, (N, d_x) -> (N, d_x)."""
    return l96_drift(x, F)


class Gauge:
    """m(x) = a tanh(x_obs / a) and its Jacobian, for the observed indices ``obs``."""

    def __init__(self, obs: np.ndarray, d_x: int, a: float = A):
        self.obs, self.d_x, self.a = obs, d_x, a
        self._rows = np.arange(obs.size)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.a * np.tanh(x[:, self.obs] / self.a)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        J = np.zeros((x.shape[0], self.obs.size, self.d_x))
        J[:, self._rows, self.obs] = 1.0 - np.tanh(x[:, self.obs] / self.a) ** 2
        return J


def make_run(d_x: int, n_obs: int, seed: int):
    """(model, data) of one run: a spun-up Lorenz-96 truth, 60 % of components gauged."""
    ref = cpfw.make_model("lorenz96", d_x=d_x, n_obs=n_obs, rng=seed)  # spun-up x0, observed set
    gauge = Gauge(ref.observed, d_x)
    model = cpfw.make_model(
        "user_sde",
        drift=drift,
        diffusion=0.5**0.5,
        d_x=d_x,
        obs=gauge,
        obs_jacobian=gauge.jacobian,
        R=0.5 * np.eye(ref.observed.size),
        x0=ref.x0,
        prior_std=0.5**0.5,
        times=ref.times,
        h=1e-3,
        geometry="ring",
        obs_positions=ref.observed.astype(float),
    )
    model.gauge = gauge  # kept for the figure
    return model, cpfw.simulate(model, rng=seed + 1000)


def main(argv=None) -> dict[str, list[float]]:
    ap = argparse.ArgumentParser(
        description="A saturating sensor on Lorenz-96 (barrier CPF vs bootstrap PF)"
    )
    ap.add_argument("--d-x", type=int, default=40)
    ap.add_argument("--N", type=int, default=100)
    ap.add_argument("--n-obs", type=int, default=100)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--p", type=float, default=8.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="d_x = 20, 30 observations, 2 runs")
    ap.add_argument("--out", default=None, help="figure path (default nonlinear_sensor.png)")
    args = ap.parse_args(argv)
    if args.quick or FAST:  # the docs gallery
        args.d_x, args.n_obs, args.runs = 20, 30, 2
    res: dict[str, list[float]] = {"bootstrap PF": [], "barrier CPF": []}
    print(
        f"Lorenz-96 d_x = {args.d_x}, gauge a tanh(x / a) on 60 %, N = {args.N}, M = {args.n_obs}"
    )
    first = None
    for r in range(args.runs):
        model, data = make_run(args.d_x, args.n_obs, args.seed + r)
        means = {}
        for label, kw in (
            ("bootstrap PF", {}),
            ("barrier CPF", {"constraint": cpfw.make_constraint("barrier", p=args.p)}),
        ):
            t0 = time.perf_counter()
            f = cpfw.make_filter("bootstrap", model, N=args.N, rng=10_000 + r, **kw)
            out = f.batch_filter(data["y"])
            e = float(cpfw.nmse(out["mean"], data["truth"]))
            res[label].append(e)
            means[label] = out["mean"].values
            print(f"  run {r}: {label:<13} NMSE = {e:.4f}  ({time.perf_counter() - t0:.1f} s)")
        if first is None:
            first = (model, data, means)
    for label, v in res.items():
        print(f"{label:<13} NMSE per run: " + ", ".join(f"{x:.4f}" for x in v))
    out = args.out or (None if FAST else "nonlinear_sensor.png")
    plot(*first, res, out)
    if out:
        print(f"figure: {out}")
    return res


def plot(model, data, means, res, path: str | None) -> None:
    """Truth, filter means and inverted gauge readings of four components of run 0.

    Saved to ``path``; None leaves the figure open (the docs gallery captures it).
    """
    gauge = model.gauge
    obs = [int(i) for i in gauge.obs]
    unobs = [i for i in range(model.d_x) if i not in set(obs)]
    comps = [obs[0], obs[len(obs) // 2], unobs[0], unobs[len(unobs) // 2]]
    t = data["time"].values
    y = data["y"].values[1:]
    # the readings mapped back through m^{-1}(y) = a artanh(y / a); near and past the gauge's
    # saturation (|y| > 0.98 a) the inverse says little, and those readings are not drawn
    u = y / gauge.a
    y_inv = np.where(np.abs(u) < 0.98, gauge.a * np.arctanh(np.clip(u, -0.98, 0.98)), np.nan)
    fig, axes = plt.subplots(len(comps), 1, figsize=(9, 2.2 * len(comps)), sharex=True)
    for ax, i in zip(axes, comps, strict=True):
        ax.plot(t, data["truth"].values[:, i], "k-", lw=2, label="truth")
        for label, m in means.items():
            ax.plot(t[1:], m[:, i], lw=1.1, label=f"{label} (NMSE {np.mean(res[label]):.3f})")
        if i in obs:
            ax.plot(t[1:], y_inv[:, obs.index(i)], "k.", ms=3, alpha=0.5, label="m^-1(y)")
        ax.set_ylabel(f"X_{i + 1}" + (" (gauged)" if i in obs else ""))
    axes[0].legend(loc="upper right", fontsize=7, ncol=2)
    axes[-1].set_xlabel("time")
    fig.suptitle(
        f"Lorenz-96, d_x = {model.d_x}, gauge a tanh(x / a), a = {gauge.a:g}: "
        f"truth and filter means (run 0; NMSE mean over {len(res['barrier CPF'])} runs)"
    )
    fig.tight_layout()
    if path:
        fig.savefig(path, dpi=110)
        plt.close(fig)


if __name__ == "__main__":
    main()
