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
bootstrap PF and of the barrier CPF per run. ``--quick`` (or ``CPFW_EXAMPLES_FAST=1``) is the small
setting of the tests.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from cpfw_plugins.models.lorenz96 import l96_drift

import cpfw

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
    args = ap.parse_args(argv)
    if args.quick or os.environ.get("CPFW_EXAMPLES_FAST") == "1":  # the docs gallery
        args.d_x, args.n_obs, args.runs = 20, 30, 2
    res: dict[str, list[float]] = {"bootstrap PF": [], "barrier CPF": []}
    print(
        f"Lorenz-96 d_x = {args.d_x}, gauge a tanh(x / a) on 60 %, N = {args.N}, M = {args.n_obs}"
    )
    for r in range(args.runs):
        model, data = make_run(args.d_x, args.n_obs, args.seed + r)
        for label, kw in (
            ("bootstrap PF", {}),
            ("barrier CPF", {"constraint": cpfw.make_constraint("barrier", p=args.p)}),
        ):
            t0 = time.perf_counter()
            f = cpfw.make_filter("bootstrap", model, N=args.N, rng=10_000 + r, **kw)
            out = f.batch_filter(data["y"])
            e = float(cpfw.nmse(out["mean"], data["truth"]))
            res[label].append(e)
            print(f"  run {r}: {label:<13} NMSE = {e:.4f}  ({time.perf_counter() - t0:.1f} s)")
    for label, v in res.items():
        print(f"{label:<13} NMSE per run: " + ", ".join(f"{x:.4f}" for x in v))
    return res


if __name__ == "__main__":
    main()
