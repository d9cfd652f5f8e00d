"""A user's own drift against the built-in: Lorenz-96 as ``user_sde`` with an ``@njit`` drift.

    python benchmarks/bench_user_drift.py [--d-x 100 400] [--N 100] [--cycles 5] [--rounds 3] [--no-cpf]

Models of the same Lorenz-96 (docs/performance.md#user-drift): the built-in ``lorenz96``
(its fused kernel), ``user_sde`` with the drift as an ``@numba.njit`` function (fused into the
Euler-Maruyama window since issue 23), the same with the drift written through a halo-padded row
buffer as the built-in writes it, and ``user_sde`` with the first function run by the generic
numpy kernel (``kernel="euler_maruyama"`` with ``fused=False``: the per-step Python loop, what a
user drift cost before). Each runs the bootstrap PF (threads=1), the cases taking turns cycle by
cycle within a round (a new seed each round); printed are the median wall and the median and
least CPU (``time.process_time``) ms per cycle over all cycles, the ratios to the built-in, and the
load average (the machine's other work raises CPU time too when it shares a core).
Then the same for the barrier CPF: the built-in's fused barrier kernel, user_sde's (the user drift
fused into the barrier kernel with the built-in's products, dense H), and user_sde with the
generic barrier drift. Target (issue 23): the fused user drift within 1.2x of the built-in, for
the bootstrap PF and the CPF. Each state dimension of ``--d-x`` (default 100 and 400) in turn.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numba  # noqa: E402
import numpy as np  # noqa: E402

import cpfw  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from benchutil import cpu_name, load_average  # noqa: E402


@numba.njit
def l96_drift(x, t):
    """Lorenz-96 (F = 8) for a batch (N, d), as a user would write it."""
    n, d = x.shape
    out = np.empty_like(x)
    for i in range(n):
        for k in range(d):
            out[i, k] = (x[i, (k + 1) % d] - x[i, k - 2]) * x[i, k - 1] - x[i, k] + 8.0
    return out


@numba.njit
def l96_halo_drift(x, t):
    """The same drift through a halo-padded row buffer, as the built-in kernel writes it."""
    n, d = x.shape
    out = np.empty_like(x)
    buf = np.empty(d + 3)
    for i in range(n):
        buf[2 : d + 2] = x[i]
        buf[0], buf[1], buf[d + 2] = buf[d], buf[d + 1], buf[2]
        for k in range(d):
            out[i, k] = buf[k + 1] * (buf[k + 3] - buf[k]) - buf[k + 2] + 8.0
    return out


def interleaved_cycles(
    cases: dict[str, tuple], y, N: int, cycles: int, seed: int, constraint: bool = False
) -> dict[str, list[tuple[float, float]]]:
    """Wall and CPU seconds of each bootstrap (or CPF) cycle of every case, the cases taking
    turns cycle by cycle (one warm-up cycle each first), so that other work on a shared machine
    falls on all of them alike. ``cases``: name -> (model, kernel or constraint)."""
    filters = {}
    for name, (model, extra) in cases.items():
        kw = {"constraint": extra} if constraint else {"kernel": extra}
        f = cpfw.make_filter("bootstrap", model, N=N, rng=seed, threads=1, **kw)
        f.predict(y[0])  # the JIT warm-up
        f.update(y[0])
        filters[name] = f
    got: dict[str, list] = {name: [] for name in cases}
    for n in range(1, cycles + 1):
        for name, f in filters.items():
            w, c = time.perf_counter(), time.process_time()
            f.predict(y[n])
            f.update(y[n])
            got[name].append((time.perf_counter() - w, time.process_time() - c))
    return got


def report(title: str, got: dict[str, list], args) -> dict[str, float]:
    """Print each case's median wall and its median and least CPU ms per cycle over every cycle
    of every round, with the CPU ratios to the first case; the least is the figure least raised
    by other work on a shared machine. Returns the median ratios."""
    print(
        f"{title}, Lorenz-96 d_x = {args.d_x}, N = {args.N}, one thread, {cpu_name()}; "
        f"ms per cycle, {args.rounds} rounds x {args.cycles} cycles taking turns (load average "
        f"{load_average()})"
    )
    print(
        f"{'model':>30} {'wall':>8} {'CPU':>8} {'CPU min':>8} {'CPU / built-in':>15} "
        f"{'min / min':>10}"
    )
    first = next(iter(got.values()))
    base = float(np.median([c for _, c in first]))
    base_min = float(np.min([c for _, c in first]))
    out = {}
    for name, rows in got.items():
        wall = float(np.median([w for w, _ in rows]))
        cpu = float(np.median([c for _, c in rows]))
        least = float(np.min([c for _, c in rows]))
        out[name] = cpu / base
        print(
            f"{name:>30} {1e3 * wall:8.1f} {1e3 * cpu:8.1f} {1e3 * least:8.1f} "
            f"{cpu / base:15.2f} {least / base_min:10.2f}"
        )
    return out


def main(argv: list[str] | None = None) -> dict:
    """Run every case for each ``--d-x``; returns {d_x: {case: median CPU ratio to the built-in,
    and "cpf": the same for the CPF}}."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--d-x", type=int, nargs="+", default=[100, 400])
    ap.add_argument("--N", type=int, default=100)
    ap.add_argument("--cycles", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--no-cpf", dest="cpf", action="store_false", help="the bootstrap PF only")
    args = ap.parse_args(argv)
    out = {}
    for d_x in args.d_x:
        out[d_x] = run(argparse.Namespace(**{**vars(args), "d_x": d_x}))
    return out


def run(args) -> dict:
    """The cases at one state dimension ``args.d_x``."""
    ref = cpfw.make_model("lorenz96", d_x=args.d_x, n_obs=args.cycles + 1, rng=0)
    user = cpfw.make_model(
        "user_sde", drift=l96_drift, d_x=args.d_x, diffusion=ref.sigma_x, H=ref.H,
        sigma_y=ref.sigma_y, x0=ref.x0, prior_std=ref.sigma_x, n_obs=args.cycles + 1, rng=0,
    )  # fmt: skip
    halo = cpfw.make_model(
        "user_sde", drift=l96_halo_drift, d_x=args.d_x, diffusion=ref.sigma_x, H=ref.H,
        sigma_y=ref.sigma_y, x0=ref.x0, prior_std=ref.sigma_x, n_obs=args.cycles + 1, rng=0,
    )  # fmt: skip
    y = cpfw.simulate(ref, rng=1)["y"].values[1:]
    generic = cpfw.make_kernel("euler_maruyama", user, fused=False)
    cases = {"built-in lorenz96": (ref, None), "user_sde, fused @njit drift": (user, None)}
    cases["user_sde, fused halo drift"] = (halo, None)
    cases["user_sde, generic kernel"] = (user, generic)
    got: dict[str, list] = {name: [] for name in cases}
    for r in range(args.rounds):
        for name, rows in interleaved_cycles(cases, y, args.N, args.cycles, 2 + r).items():
            got[name] += rows
    out: dict = report("bootstrap PF", got, args)
    print("target: the fused user drift within 1.2x of the built-in (CPU)")
    drift_alone(ref, args)
    if args.cpf:
        out["cpf"] = cpf(ref, user, halo, y, args)
    return out


def drift_alone(ref, args, steps: int = 100) -> None:
    """The drift's own share of a cycle: each drift called as the fused kernels call it (inlined,
    d_x a compile-time constant, 8 rows at a time, ``steps`` times over the N particles, the rows
    moved by h times the drift, no draws); the built-in's drift function (its halo loop) beside
    the two user drifts. CPU ms per cycle, median of ``args.rounds``."""
    from cpfw_plugins.models._lorenz96_numba import l96_drift_numba
    from cpfw_plugins.models._user_sde_numba import inlined_drift

    D = args.d_x

    def calls_of(drift):
        @numba.njit
        def calls(x, steps, rows):
            s = 0.0
            block = np.empty((rows, D))  # made here: the inlined drift sees D as a constant
            for r0 in range(0, x.shape[0] - rows + 1, rows):
                block[:] = x[r0 : r0 + rows]
                for j in range(steps):
                    a = drift(block, j * 1e-3)
                    for i in range(rows):
                        for k in range(D):
                            block[i, k] += 1e-3 * a[i, k]
                s += block[0, 0]
            return s

        return calls

    builtin = numba.njit(lambda x, t: l96_drift_numba(x, 8.0))
    x = ref.sample_prior(args.N, np.random.default_rng(0))
    cases = {"built-in drift": builtin, "@njit drift": l96_drift, "halo drift": l96_halo_drift}
    cases = {name: calls_of(inlined_drift(fn)) for name, fn in cases.items()}
    times: dict[str, list] = {name: [] for name in cases}
    for fn in cases.values():
        fn(x, 1, 8)  # compile
    for _ in range(args.rounds):
        for name, fn in cases.items():
            c = time.process_time()
            fn(x, steps, 8)
            times[name].append(time.process_time() - c)
    line = ", ".join(f"{n} {1e3 * np.median(v):.1f} ms" for n, v in times.items())
    print(
        f"the drift alone (inlined, d_x a constant), {steps} steps x {args.N} particles "
        f"(8 rows a call), CPU: {line}"
    )


def cpf(ref, user, halo, y, args) -> dict[str, float]:
    """The barrier CPF (dense H, the barrier's default precision) on the built-in and the user
    Lorenz-96: the fused barrier kernels against the generic barrier drift (``fused=False``)."""
    from cpfw_plugins.constraints.barrier import Barrier

    cases = {
        "built-in lorenz96": (ref, Barrier()),
        "user_sde, fused @njit drift": (user, Barrier()),
        "user_sde, fused halo drift": (halo, Barrier()),
        "user_sde, generic barrier": (user, Barrier(fused=False)),
    }
    got: dict[str, list] = {name: [] for name in cases}
    for r in range(args.rounds):
        for name, rows in interleaved_cycles(cases, y, args.N, args.cycles, 2 + r, True).items():
            got[name] += rows
    out = report("barrier CPF", got, args)
    print("target: the fused user CPF within 1.2x of the built-in (CPU)")
    return out


if __name__ == "__main__":
    main()
