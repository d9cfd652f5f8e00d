"""The barrier-CPF cycle against its floor, measured in the same run (docs/performance.md#speed).

    python benchmarks/bench_cpf_floor.py [--dims 400 1600] [--cycles 10] [--rounds 5] [--peak-size 2000]

The fused barrier kernel needs, per Euler step and particle, H x and H^T r (two matrix products
over the particles) and d_x Gaussian draws; everything else (residuals, J, the switch, the drift,
the update) is O(N (d_x + d_y)) per step. The *floor* of a window is what cannot be avoided: the
two products per step at the kernel's precision (float32 for the E part of H = D + E, as the
default ``precision="auto"`` takes at d_x = 400; double below its threshold), timed here as the
same calls the kernel makes over the same tile (float32 ``E X^T`` and ``E^T R^T`` in the mixed
kernel's particle-minor layout: the packed micro-kernel where the CPU has AVX-512, else BLAS;
the same products through BLAS are printed beside them), plus the N d_x draws per step from the
same per-particle streams. A second floor counts the same flops at the rate of one large product (a 2000^3 sgemm,
or dgemm for the double kernel, measured here): the *peak floor*; the products' share of that
rate is the fraction of peak the kernel's products reach. The benchmark prints the CPF cycle
(predict + update of the bootstrap PF with the default barrier, one thread), both floors and the
ratios. Every time is CPU time (``time.process_time``, one thread) beside the CPF's wall time;
rounds alternate the measurements so that a busy machine slows all of them alike; the medians are
printed.

A window cannot run its draws at their own speed: the products (AVX-512 fused multiply-adds)
lower the core's clock, which takes most of a millisecond to come back, and a step's scalar work
follows its products within that time (docs/performance.md#cpf-round-7). So the benchmark also
times the *step floor*: per Euler step the two products, then the step's draws into a
particle-minor buffer as the mixed kernel makes them, one window of such steps (split into its
products and draws by the cycle counter in a second, probed run); and the *clock ratio*: a
register-bound scalar chain (no memory) timed with the cycle counter (which counts at a constant
rate) right after each step's products in that loop (and again after its draws), against the
same chain after scalar work alone. A clock ratio of 1.3 means that scalar code there runs at
1 / 1.3 of the clock it has alone.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from cpfw_plugins.models._lorenz96_numba import _draws_minor, draw_normals  # noqa: E402
from cpfw_plugins.models._sgemm_packed import (  # noqa: E402
    AVAILABLE,
    gemm_packed,
    pack_rows,
    padded_rows,
)
from cpfw_plugins.models.lorenz96 import resolve_precision, split_dominant  # noqa: E402
from llvmlite import ir  # noqa: E402
from numba import njit, types  # noqa: E402
from numba.core import cgutils  # noqa: E402
from numba.extending import intrinsic  # noqa: E402

import cpfw  # noqa: E402
from cpfw.streams import particle_streams  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import benchutil  # noqa: E402
from benchutil import cycle_times  # noqa: E402


@njit(cache=False)
def _products(A, B, C, A2, B2, C2, n_steps):
    """The two products of every step of one window: C = A B and C2 = A2 B2."""
    for _ in range(n_steps):
        np.dot(A, B, C)
        np.dot(A2, B2, C2)


@njit(cache=False)
def _products_packed(Ap, B, C, Ap2, B2, C2, n_steps):
    """The same with A and A2 packed (the mixed kernel's products where the CPU has AVX-512)."""
    for _ in range(n_steps):
        gemm_packed(Ap, B, C)
        gemm_packed(Ap2, B2, C2)


@intrinsic
def _ticks(typingctx):
    """The cycle counter (``llvm.readcyclecounter``: the TSC on x86, a constant rate)."""

    def codegen(context, builder, signature, args):
        fn = ir.FunctionType(ir.IntType(64), [])
        return builder.call(
            cgutils.get_or_insert_function(builder.module, fn, "llvm.readcyclecounter"), []
        )

    return types.int64(), codegen


#: Iterations of the clock probe's scalar chain (about 10 microseconds here).
PROBE = 5000


@njit(cache=False)
def _chain(q, n):
    """n steps of a 64-bit LCG with an xor-shift: a chain of dependent integer operations in
    registers, its time proportional to the core's clock period."""
    for _ in range(n):
        q = (q * 6364136223846793005 + 1442695040888963407) ^ (q >> 29)
    return q


@njit(cache=False)
def _products_draws(Ap, B, C, Ap2, B2, C2, states, ZT, n_steps, ticks, sink):
    """One window's steps as the mixed kernel orders them: the two products, then the step's
    draws (``_draws_minor`` into ZT (d, N)); with ``ticks`` (n_steps, 4) the cycle-counter
    ticks of each step's products, of a clock probe right after them (:data:`PROBE` chain
    steps), of the draws, and of a probe after the draws."""
    probe = ticks.size > 0
    for j in range(n_steps):
        t = _ticks() if probe else 0
        gemm_packed(Ap, B, C)
        gemm_packed(Ap2, B2, C2)
        if probe:
            t1 = _ticks()
            sink[0] = _chain(sink[0], PROBE)
            t2 = _ticks()
            ticks[j, 0], ticks[j, 1] = t1 - t, t2 - t1
        _draws_minor(states, ZT)
        if probe:
            t3 = _ticks()
            sink[0] = _chain(sink[0], PROBE)
            ticks[j, 2], ticks[j, 3] = t3 - t2, _ticks() - t3


@njit(cache=False)
def _probe_alone(ticks, sink):
    """The clock probe after scalar work alone: 2e6 chain steps (a few ms), then one probe per
    entry of ``ticks``."""
    sink[0] = _chain(sink[0], 2_000_000)
    for j in range(ticks.size):
        t = _ticks()
        sink[0] = _chain(sink[0], PROBE)
        ticks[j] = _ticks() - t


def step_floor(model, N: int, n_steps: int) -> tuple[float, ...]:
    """CPU seconds of one window of steps "two products, then the step's draws" (the packed
    products; NaN without them), of the same draws alone in the same layout, the draws' share
    of that window's ticks (a probed run), and the clock ratios right after the products and
    after the draws (median probe ticks there over those after scalar work alone)."""
    nan = float("nan")
    H = model.H
    if resolve_precision("auto", H) != "mixed" or not AVAILABLE:
        return nan, nan, nan, nan, nan
    E = np.ascontiguousarray(split_dominant(H)[2], np.float32)
    d_o, d = H.shape
    rng = np.random.default_rng(0)
    XT = rng.standard_normal((d, N)).astype(np.float32)
    RT = rng.standard_normal((d_o, N)).astype(np.float32)
    ops = (
        pack_rows(E), XT, np.empty((padded_rows(d_o), N), np.float32),
        pack_rows(np.ascontiguousarray(E.T)), RT, np.empty((padded_rows(d), N), np.float32),
    )  # fmt: skip
    states = particle_streams(rng, N)
    ZT = np.empty((d, N))
    sink = np.ones(1, dtype=np.int64)
    none = np.zeros((0, 4), dtype=np.int64)
    _products_draws(*ops, states, ZT, 1, none, sink)
    t = time.process_time()
    _products_draws(*ops, states, ZT, n_steps, none, sink)
    t_step = time.process_time() - t
    t = time.process_time()
    for _ in range(n_steps):
        _draws_minor(states, ZT)
    t_minor = time.process_time() - t
    window, alone = np.zeros((n_steps, 4), np.int64), np.zeros(n_steps, np.int64)
    _products_draws(*ops, states, ZT, n_steps, window, sink)
    _probe_alone(alone, sink)
    share = window[:, 2].sum() / (window[:, 0].sum() + window[:, 2].sum())
    after = np.median(window[:, [1, 3]], axis=0) / np.median(alone)
    return t_step, t_minor, float(share), float(after[0]), float(after[1])


def _cpu(f, *args) -> float:
    f(*args[:-1], 1)
    t = time.process_time()
    f(*args)
    return time.process_time() - t


def large_gemm_rate(dtype, n: int = 2000) -> float:
    """FLOP per CPU second of one n^3 matrix product in ``dtype`` (best of three)."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, n)).astype(dtype)
    b = rng.standard_normal((n, n)).astype(dtype)
    c = a @ b
    best = np.inf
    for _ in range(3):
        t = time.process_time()
        np.matmul(a, b, out=c)
        best = min(best, time.process_time() - t)
    return 2.0 * n**3 / best


def floor_parts(model, N: int, n_steps: int) -> tuple[float, float, str, float, float]:
    """CPU seconds of one window's products (as the kernel computes them) and of its draws, the
    precision the kernel takes, the products' flops, and the CPU seconds of the same products
    through BLAS."""
    H = model.H
    prec = resolve_precision("auto", H)
    dtype = np.float32 if prec == "mixed" else np.float64
    E = split_dominant(H)[2] if prec == "mixed" else H
    d_o, d = H.shape
    rng = np.random.default_rng(0)
    Ed, ETd = np.ascontiguousarray(E, dtype), np.ascontiguousarray(E.T, dtype)
    if prec == "mixed":  # particle-minor: QT = E X^T (d_o, N), UT = E^T R^T (d, N)
        XT = rng.standard_normal((d, N)).astype(dtype)
        RT = rng.standard_normal((d_o, N)).astype(dtype)
        ops = (Ed, XT, np.empty((d_o, N), dtype), ETd, RT, np.empty((d, N), dtype))
    else:  # the double kernel's Q = X H^T, U = R H
        X = rng.standard_normal((N, d)).astype(dtype)
        R = rng.standard_normal((N, d_o)).astype(dtype)
        ops = (X, ETd, np.empty((N, d_o), dtype), R, Ed, np.empty((N, d), dtype))
    t_blas = _cpu(_products, *ops, n_steps)
    t_prod = t_blas
    if prec == "mixed" and AVAILABLE:
        packed = (
            pack_rows(Ed), XT, np.empty((padded_rows(d_o), N), dtype),
            pack_rows(ETd), RT, np.empty((padded_rows(d), N), dtype),
        )  # fmt: skip
        t_prod = _cpu(_products_packed, *packed, n_steps)
    states = particle_streams(rng, N)
    draw_normals(states, 10)
    t = time.process_time()
    draw_normals(states, n_steps * d)
    t_draw = time.process_time() - t
    return t_prod, t_draw, prec, 4.0 * N * d * d_o * n_steps, t_blas


def cpf_cycle(model, y, N: int, cycles: int, seed: int, threads: int = 1) -> tuple[float, float]:
    """Median wall and CPU seconds of one predict + update of the barrier CPF over ``cycles``."""
    pf = cpfw.make_filter("bootstrap", model, N=N, rng=seed, constraint="barrier", threads=threads)
    return cycle_times(pf, y, cycles)


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dims", type=int, nargs="+", default=[400, 1600])
    ap.add_argument("--N", type=int, default=100)
    ap.add_argument("--cycles", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--peak-size", type=int, default=2000, help="size n of the n^3 peak product")
    args = ap.parse_args(argv)
    print(f"CPU: {benchutil.cpu_name()}; load average {benchutil.load_average()}")
    n = args.peak_size
    peak = {"mixed": large_gemm_rate(np.float32, n), "double": large_gemm_rate(np.float64, n)}
    print(
        f"one large product ({n}^3), CPU time: sgemm {peak['mixed'] / 1e9:.1f} GFLOP/s, "
        f"dgemm {peak['double'] / 1e9:.1f} GFLOP/s"
    )
    print(
        f"barrier CPF against its floor: Lorenz-96, N = {args.N}, one thread, CPU ms (the CPF's "
        f"wall beside it), medians of {args.rounds} rounds "
        f"(OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']})"
    )
    print(
        f"{'d_x':>5} {'d_y':>4} {'precision':>9} {'CPF':>8} {'(wall)':>8} {'products':>9} "
        f"{'GFLOP/s':>8} {'of peak':>8} {'(BLAS)':>7} {'draws':>7} {'floor':>8} {'CPF/floor':>9} "
        f"{'peak floor':>10} {'CPF/peak floor':>14} {'step floor':>10} {'CPF/step floor':>14} "
        f"{'products*':>9} {'draws*':>9} {'draws (d,N)':>11} {'clock ratio':>11} "
        f"{'(after draws)':>13}"
    )
    rows = []
    for d in args.dims:
        model = cpfw.make_model("lorenz96", d_x=d, n_obs=args.cycles + 1, rng=0)
        y = cpfw.simulate(model, rng=1)["y"].values[1:]
        n_steps = model.n_steps(0.0, float(model.times[1] - model.times[0]))
        cpf, wall, prod, draw, blas, step, minor, share, clock, clock2 = ([] for _ in range(10))
        for r in range(args.rounds):
            w, c = cpf_cycle(model, y, args.N, args.cycles, seed=2 + r)
            cpf.append(c)
            wall.append(w)
            p, dr, prec, flops, bl = floor_parts(model, args.N, n_steps)
            prod.append(p)
            draw.append(dr)
            blas.append(bl)
            st, mi, sh, ck, ck2 = step_floor(model, args.N, n_steps)
            step.append(st)
            minor.append(mi)
            share.append(sh)
            clock.append(ck)
            clock2.append(ck2)
        row = {
            "d_x": d,
            "d_y": model.d_y,
            "precision": prec,
            "cpf_ms": 1e3 * float(np.median(cpf)),
            "cpf_wall_ms": 1e3 * float(np.median(wall)),
            "products_ms": 1e3 * float(np.median(prod)),
            "draws_ms": 1e3 * float(np.median(draw)),
            "blas_ms": 1e3 * float(np.median(blas)),
            "flops": flops,
            "peak_flops": peak[prec],
            "step_floor_ms": 1e3 * float(np.median(step)),
            "draws_minor_ms": 1e3 * float(np.median(minor)),
            "clock_ratio": float(np.median(clock)),
            "clock_ratio_draws": float(np.median(clock2)),
        }
        row["gflops"] = flops / row["products_ms"] / 1e6
        row["of_peak"] = flops / row["products_ms"] / 1e-3 / peak[prec]
        row["blas_of_peak"] = flops / row["blas_ms"] / 1e-3 / peak[prec]
        row["floor_ms"] = row["products_ms"] + row["draws_ms"]
        row["ratio"] = row["cpf_ms"] / row["floor_ms"]
        row["peak_floor_ms"] = 1e3 * flops / peak[prec] + row["draws_ms"]
        row["peak_ratio"] = row["cpf_ms"] / row["peak_floor_ms"]
        row["step_ratio"] = row["cpf_ms"] / row["step_floor_ms"]
        # the step floor's time split by the cycle counter (a probed run): draws and products
        row["draws_in_steps_ms"] = row["step_floor_ms"] * float(np.median(share))
        row["products_in_steps_ms"] = row["step_floor_ms"] - row["draws_in_steps_ms"]
        rows.append(row)
        print(
            f"{d:5d} {row['d_y']:4d} {prec:>9} {row['cpf_ms']:8.1f} {row['cpf_wall_ms']:8.1f} "
            f"{row['products_ms']:9.1f} {row['gflops']:8.1f} {row['of_peak']:8.0%} "
            f"{row['blas_of_peak']:7.0%} "
            f"{row['draws_ms']:7.1f} {row['floor_ms']:8.1f} {row['ratio']:9.2f} "
            f"{row['peak_floor_ms']:10.1f} {row['peak_ratio']:14.2f} "
            f"{row['step_floor_ms']:10.1f} {row['step_ratio']:14.2f} "
            f"{row['products_in_steps_ms']:9.1f} {row['draws_in_steps_ms']:9.1f} "
            f"{row['draws_minor_ms']:11.1f} "
            f"{row['clock_ratio']:11.2f} {row['clock_ratio_draws']:13.2f}"
        )
    print(
        "floor: the kernel's own products over the tile + the draws ((BLAS): the same products "
        "through BLAS, fraction of peak); peak floor: the same flops "
        "at the large product's rate + the draws (issue target: CPF / peak floor <= 1.2 at d_x = 400)"
    )
    print(
        "step floor: per step the packed products then the step's draws in the kernel's (d, N) "
        "layout (products*, draws*: its time split by the cycle counter; draws (d,N): the same "
        "draws alone); clock ratio: a scalar chain's cycle-counter time right after each step's "
        "products (and after its draws) over its time after scalar work alone (> 1: the "
        "products' AVX-512 instructions lower the clock of what follows them)"
    )
    print(f"load average {benchutil.load_average()}")
    return rows


if __name__ == "__main__":
    main()
