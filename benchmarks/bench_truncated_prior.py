"""The CPF's truncated prior: the per-particle stream sampler against scipy's (issue 23, item 5).

    python benchmarks/bench_truncated_prior.py [--d-x 400] [--N 6400] [--side 3] [--rounds 3]

The barrier and rejection constraints draw the initial particles from the prior restricted to the
box of side ``--side`` prior standard deviations around its mean (docs/method.md#truncated-prior):
``N x d_x`` truncated normals. cpfw draws them in per-row xoshiro256++ streams by exact rejection
(:mod:`cpfw.truncnorm`, O(1) memory a draw); until issue 23 they came from
``scipy.stats.truncnorm.rvs`` over the whole ``(N, d_x)`` array. In alternating rounds in one
process, on the Lorenz-96 model's prior, this prints for each sampler the median CPU time
(``time.process_time``) beside the wall time, ns a draw, the transient peak of Python's heap
while it draws (``tracemalloc``, numpy's buffers included; the output array itself excluded) and
the ratios, scipy / streams. A Kolmogorov-Smirnov distance of each sampler's first coordinate to
the exact truncated law is printed too, so a fast wrong sampler would show. Target: O(1) memory a
draw (the peak about 32 bytes a row for the streams' states), and faster than scipy.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from benchutil import cpu_name, load_average  # noqa: E402

import cpfw  # noqa: E402


def _box(model, side: float):
    from cpfw_plugins.constraints.sets import Box

    return Box.around(model.prior_mean, model.prior_std, side)


def draw_streams(box, mean, std, n: int, rng: np.random.Generator) -> np.ndarray:
    """cpfw's sampler (what ``Constraint.sample_prior`` calls)."""
    return box.sample_truncnorm(mean, std, n, rng)


def draw_scipy(box, mean, std, n: int, rng: np.random.Generator) -> np.ndarray:
    """The draw before issue 23: ``scipy.stats.truncnorm.rvs`` over the (n, d_x) array."""
    from scipy import stats

    a = (box.lower - mean) / std
    b = (box.upper - mean) / std
    return stats.truncnorm.rvs(a, b, loc=mean, scale=std, size=(n, mean.size), random_state=rng)


SAMPLERS = {"streams": draw_streams, "scipy": draw_scipy}


def measure(fn, box, mean, std, n: int, seed: int) -> dict:
    """One timed draw (CPU and wall), then the same draw again under tracemalloc for its peak."""
    rng = np.random.default_rng(seed)
    c0, w0 = time.process_time(), time.perf_counter()
    x = fn(box, mean, std, n, rng)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    del x
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    x = fn(box, mean, std, n, np.random.default_rng(seed))
    peak = tracemalloc.get_traced_memory()[1] - base - x.nbytes
    tracemalloc.stop()
    return {"cpu": cpu, "wall": wall, "peak": max(peak, 0), "x": x}


def ks_distance(sample: np.ndarray, lo: float, hi: float, m: float, s: float) -> float:
    """Kolmogorov-Smirnov distance of ``sample`` to N(m, s^2) restricted to (lo, hi)."""
    from scipy import stats

    law = stats.truncnorm((lo - m) / s, (hi - m) / s, loc=m, scale=s)
    return float(stats.kstest(sample, law.cdf).statistic)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--d-x", type=int, default=400)
    ap.add_argument("--N", type=int, default=6400)
    ap.add_argument("--side", type=float, default=3.0)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)

    model = cpfw.make_model("lorenz96", d_x=args.d_x, rng=0)
    mean = np.asarray(model.prior_mean, dtype=float)
    std = np.asarray(model.prior_std, dtype=float)
    box = _box(model, args.side)
    for fn in SAMPLERS.values():  # the kernel compiled or loaded, scipy.stats imported
        fn(box, mean, std, 2, np.random.default_rng(0))

    runs: dict[str, list[dict]] = {k: [] for k in SAMPLERS}
    load0 = load_average()
    for r in range(args.rounds):
        order = list(SAMPLERS) if r % 2 == 0 else list(reversed(SAMPLERS))
        for name in order:
            runs[name].append(measure(SAMPLERS[name], box, mean, std, args.N, seed=100 + r))
    draws = args.N * args.d_x
    print(f"CPU: {cpu_name()}; load average {load0} -> {load_average()}")
    print(
        f"the truncated prior: d_x = {args.d_x}, N = {args.N} ({draws:,} draws), box of side "
        f"{args.side} std; medians of {args.rounds} alternating rounds, one process"
    )
    print(
        f"{'sampler':>8} {'CPU s':>8} {'wall s':>8} {'ns/draw':>8} {'peak MiB':>9} {'B/draw':>7} {'KS':>7}"
    )
    rows = {}
    for name, rs in runs.items():
        cpu = float(np.median([x["cpu"] for x in rs]))
        wall = float(np.median([x["wall"] for x in rs]))
        peak = float(np.median([x["peak"] for x in rs]))
        x0 = rs[-1]["x"][:, 0]
        ks = ks_distance(x0, box.lower[0], box.upper[0], mean[0], std[0])
        inside = bool(np.all((rs[-1]["x"] > box.lower) & (rs[-1]["x"] < box.upper)))
        rows[name] = {"cpu": cpu, "wall": wall, "peak": peak, "ks": ks, "inside": inside}
        print(
            f"{name:>8} {cpu:8.3f} {wall:8.3f} {1e9 * cpu / draws:8.1f} {peak / 2**20:9.2f} "
            f"{peak / draws:7.2f} {ks:7.4f}"
        )
    s, t = rows["scipy"], rows["streams"]
    print(
        f"scipy / streams: CPU {s['cpu'] / t['cpu']:.1f}x, wall {s['wall'] / t['wall']:.1f}x, "
        f"peak memory {s['peak'] / max(t['peak'], 1.0):.0f}x; the streams' peak "
        f"{t['peak'] / args.N:.1f} B a row; KS bound at 1 %: {1.63 / np.sqrt(args.N):.4f}"
    )
    return {**{f"{k}_{n}": v for n, r in rows.items() for k, v in r.items()}, "draws": draws}


if __name__ == "__main__":
    main()
