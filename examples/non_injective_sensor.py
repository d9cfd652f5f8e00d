"""
A non-injective sensor: when not to use the CPF
===============================================

The barrier CPF and the bootstrap PF on a FitzHugh-Nagumo SDE read through y = log(1 + v^2)
(the sign of v is not observed) and through the injective y = tanh(v)
(docs/method.md#cpf-calibration).

.. code-block:: text

    python examples/non_injective_sensor.py [--runs 3] [--n-obs 40] [--N 200] [--quick]

The state (v, w) follows

    dv = (v - v^3 / 3 - w + I) dt + s dW_1,   dw = eps (v + a - b w) dt + s dW_2,

I = 0.5, a = 0.7, b = 0.8, eps = 0.08, s = 0.2, h = 0.01, observations every 0.5 with noise
variance 0.01, prior N((-1, 1), 0.5^2 I). With y = log(1 + v^2) the likelihood set C_n is two
disjoint pieces (v near +-sqrt(e^y - 1)), and the barrier pushes every particle into the nearer
one: a cloud on the wrong side is never corrected. Printed: the NMSE of both filters per run and
sensor; the figure (``non_injective_sensor.png``, or ``--out``) shows v against time in the first
run for each sensor: the truth, both filter means, and for log(1 + v^2) the two readings
+-sqrt(e^y - 1) that the sensor cannot tell apart. ``--quick`` (or ``CPFW_EXAMPLES_FAST=1``) is
the small setting of the tests; in the docs gallery the figure is left open and no file written.
"""

from __future__ import annotations

import argparse
import os
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import cpfw  # noqa: E402

#: the docs gallery and the tests run the fast mode
FAST = os.environ.get("CPFW_EXAMPLES_FAST") == "1"

I_EXT, A, B, EPS = 0.5, 0.7, 0.8, 0.08


def drift(x: np.ndarray, t: float) -> np.ndarray:
    """FitzHugh-Nagumo drift, (N, 2) -> (N, 2)."""
    v, w = x[:, 0], x[:, 1]
    return np.stack([v - v**3 / 3 - w + I_EXT, EPS * (v + A - B * w)], axis=1)


def log_sensor(x: np.ndarray) -> np.ndarray:
    """m(x) = log(1 + v^2), (N, 2) -> (N, 1): not injective in v."""
    return np.log1p(x[:, :1] ** 2)


def log_sensor_jacobian(x: np.ndarray) -> np.ndarray:
    J = np.zeros((x.shape[0], 1, 2))
    J[:, 0, 0] = 2 * x[:, 0] / (1 + x[:, 0] ** 2)
    return J


def tanh_sensor(x: np.ndarray) -> np.ndarray:
    """m(x) = tanh(v), (N, 2) -> (N, 1): injective."""
    return np.tanh(x[:, :1])


def tanh_sensor_jacobian(x: np.ndarray) -> np.ndarray:
    J = np.zeros((x.shape[0], 1, 2))
    J[:, 0, 0] = 1 - np.tanh(x[:, 0]) ** 2
    return J


SENSORS = {
    "log(1 + v^2)": (log_sensor, log_sensor_jacobian),
    "tanh(v)": (tanh_sensor, tanh_sensor_jacobian),
}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description="CPF and PF with a non-injective sensor")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--n-obs", type=int, default=40)
    ap.add_argument("--N", type=int, default=200)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None, help="figure path (default non_injective_sensor.png)")
    args = ap.parse_args(argv)
    if args.quick or FAST:
        args.runs, args.n_obs, args.N = 1, 40, 100
    res: dict = {}
    first: dict = {}  # sensor -> (time, truth v, y, {filter: mean v}) of run 0
    c0, w0 = time.process_time(), time.perf_counter()
    for sensor, (m, jm) in SENSORS.items():
        for run in range(args.runs):
            model = cpfw.make_model(
                "user_sde", drift=drift, diffusion=0.2, d_x=2, obs=m, obs_jacobian=jm,
                R=[[0.01]], x0=[-1.0, 1.0], prior_mean=[-1.0, 1.0], prior_std=0.5,
                dt_obs=0.5, n_obs=args.n_obs, h=0.01, rng=run,
            )  # fmt: skip
            data = cpfw.simulate(model, rng=100 + run)
            for name, kw in (
                ("bootstrap PF", {}),
                ("barrier CPF", {"constraint": cpfw.make_constraint("barrier", p=4.0)}),
            ):
                f = cpfw.make_filter("bootstrap", model, N=args.N, rng=7 + run, **kw)
                out = f.batch_filter(data["y"])
                res.setdefault(sensor, {}).setdefault(name, []).append(
                    float(cpfw.nmse(out["mean"], data["truth"]))
                )
                if run == 0:
                    t, v = data["time"].values, data["truth"].values[:, 0]
                    y = data["y"].values[1:, 0]
                    first.setdefault(sensor, (t, v, y, {}))[3][name] = out["mean"].values[:, 0]
    print(f"NMSE per run (N = {args.N}, M = {args.n_obs}, {args.runs} runs)")
    for sensor, by in res.items():
        for name, v in by.items():
            print(f"  y = {sensor:<13} {name:<13} {np.round(v, 3).tolist()}  mean {np.mean(v):.3f}")
    print(f"CPU {time.process_time() - c0:.1f} s, wall {time.perf_counter() - w0:.1f} s")
    path = args.out or (None if FAST else "non_injective_sensor.png")
    plot(first, res, path)
    if path:
        print(f"figure: {path}")
    return res


def plot(first: dict, res: dict, path: str | None) -> None:
    """v against time in run 0 per sensor; saved to ``path`` (None: left open for the gallery)."""
    fig, axes = plt.subplots(len(first), 1, figsize=(9, 3.0 * len(first)), sharex=True)
    for ax, (sensor, (t, v, y, means)) in zip(np.atleast_1d(axes), first.items(), strict=True):
        ax.plot(t, v, "k-", lw=2, label="truth v")
        for name, m in means.items():
            ax.plot(t[1:], m, lw=1.2, label=f"{name} (NMSE {np.mean(res[sensor][name]):.3f})")
        if sensor.startswith("log"):
            r = np.sqrt(np.expm1(np.maximum(y, 0.0)))  # |v| that the reading allows
            ax.plot(t[1:], r, "k.", ms=3, alpha=0.5, label="+-sqrt(e^y - 1)")
            ax.plot(t[1:], -r, "k.", ms=3, alpha=0.5)
        else:
            ax.plot(t[1:], np.arctanh(np.clip(y, -0.999, 0.999)), "k.", ms=3, alpha=0.5,
                    label="artanh(y)")  # fmt: skip
        ax.set_ylabel("v")
        ax.set_title(f"y = {sensor}", fontsize=10)
        ax.legend(loc="upper right", fontsize=7, ncol=2)
    np.atleast_1d(axes)[-1].set_xlabel("time")
    fig.suptitle("FitzHugh-Nagumo, run 0: the truth and the filter means of v, per sensor")
    fig.tight_layout()
    if path:
        fig.savefig(path, dpi=110)
        plt.close(fig)


if __name__ == "__main__":
    main()
