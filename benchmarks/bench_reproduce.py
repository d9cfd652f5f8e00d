"""Wall time of `cpfw reproduce erdogan2026` (Fig. 1) on this machine, and parallel efficiency.

Default (a *measured projection*, about two minutes):

1. single-cell cost: one cell per (filter, d_x) of the full Fig. 1 spec, run serially (run 0), timed
   as whole cells (data simulation + filter) in CPU seconds of this process (``time.process_time``,
   robust to other work on a shared machine; wall seconds are printed too); the projection of the
   serial total is n_runs x sum over (filter, d_x) of the cell cost;
2. parallel efficiency: a batch of cells at one d_x, run serially and with the processes executor
   (one worker per core, pool start-up included); efficiency = T_serial / (workers x T_parallel);
3. projected Fig. 1 wall time on this machine = serial total / (workers x efficiency).

``--full`` runs the real thing (`reproduce("erdogan2026")`, Fig. 1 and Fig. 2) into a temporary
directory and prints the measured wall time instead of a projection.

    python benchmarks/bench_reproduce.py [--full] [--workers N] [--batch-dx 200] [--batch-runs 4]

Target (issue 5): the full Fig. 1 experiment in <= 15 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

# The serial timings run in this process: give it the thread limits of a harness worker before
# numpy is imported (with two BLAS threads the barrier's matrix products oversubscribe the cores).
for _k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

TARGET_MIN = 15.0


def _one_point(spec_dict: dict, d_x: int, n_runs: int) -> dict:
    d = {k: v for k, v in spec_dict.items()}
    d["model"] = {**spec_dict["model"], "d_x": d_x}
    d["n_runs"] = n_runs
    d["plot"] = {}
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="run the full reproduce and time it")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    ap.add_argument("--batch-dx", type=int, default=200, help="d_x of the efficiency batch")
    ap.add_argument("--batch-runs", type=int, default=4, help="runs in the efficiency batch")
    args = ap.parse_args()

    import cpfw
    from cpfw.harness import Spec, cell_keys
    from cpfw.harness.executors import _default_workers
    from cpfw.harness.reproduce import reproduce, spec_path

    workers = args.workers or _default_workers()
    spec = Spec.from_toml(spec_path("erdogan2026_fig1"))
    base = spec.to_dict()
    n_cells = len(cell_keys(spec))
    print(
        f"Fig. 1 spec: {n_cells} cells ({spec.n_runs} runs x {len(spec.sweeps['d_x'].values)} d_x x {len(spec.filters)} filters), {workers} workers"
    )

    if args.full:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            res = reproduce("erdogan2026", out=Path(tmp) / "r", max_workers=workers, quiet=True)
            wall = time.perf_counter() - t0
            busy = float(res["fig1"]["runtime"].sum())
        print(f"full reproduce (Fig. 1 + Fig. 2), measured wall time: {wall / 60:.2f} min")
        print(f"  sum of filter runtimes of Fig. 1 cells: {busy / 60:.2f} min")
        print(f"  cells per second: {n_cells / wall:.3f}")
        print(f"  target {TARGET_MIN:.0f} min: {'met' if wall / 60 <= TARGET_MIN else 'MISSED'}")
        return

    # warm-up: numba caches, imports
    warm = _one_point(base, 50, 1)
    warm["model"]["n_obs"] = 2
    cpfw.compare(warm, executor="serial")

    print(
        f"load average before: {os.getloadavg()[0]:.2f} (other work on the machine inflates wall times)"
    )
    print("\n1. single-cell cost (serial, whole cell incl. data), CPU seconds")
    per_dx = {}
    for d_x in spec.sweeps["d_x"].values:
        costs, walls = {}, {}
        for label in spec.filters:
            one = _one_point(base, d_x, 1)
            one["filters"] = {label: base["filters"][label]}
            t0, c0 = time.perf_counter(), time.process_time()
            cpfw.compare(one, executor="serial")
            costs[label] = time.process_time() - c0
            walls[label] = time.perf_counter() - t0
        per_dx[d_x] = costs
        print(
            f"  d_x={d_x:4d}  "
            + "  ".join(f"{k}={v:6.2f} (wall {walls[k]:6.2f})" for k, v in costs.items())
        )
    serial_total = spec.n_runs * sum(sum(c.values()) for c in per_dx.values())
    per_filter = {f: spec.n_runs * sum(c[f] for c in per_dx.values()) for f in spec.filters}
    print(
        f"  projected serial total: {serial_total / 60:.2f} min ("
        + ", ".join(f"{f} {v / 60:.2f}" for f, v in per_filter.items())
        + ")"
    )

    print(
        f"\n2. parallel efficiency: {args.batch_runs} runs x {len(spec.filters)} filters at d_x = {args.batch_dx}"
    )
    batch = _one_point(base, args.batch_dx, args.batch_runs)
    nb = args.batch_runs * len(spec.filters)
    t0 = time.perf_counter()
    cpfw.compare(batch, executor="serial")
    t_ser = time.perf_counter() - t0
    t0 = time.perf_counter()
    cpfw.compare(batch, executor="processes", max_workers=workers)
    t_par = time.perf_counter() - t0
    eff = t_ser / (workers * t_par)
    tiny = _one_point(base, 8, workers)
    tiny["model"]["n_obs"] = 1
    t0 = time.perf_counter()
    cpfw.compare(tiny, executor="processes", max_workers=workers)
    t_start = (
        time.perf_counter() - t0
    )  # pool start-up (spawn, imports, numba cache) + trivial cells
    eff_steady = t_ser / (workers * max(t_par - t_start, 1e-9))
    print(f"  serial: {t_ser:6.2f} s  ({nb / t_ser:.3f} cells/s)")
    print(
        f"  processes x{workers}: {t_par:6.2f} s  ({nb / t_par:.3f} cells/s, pool start-up included)"
    )
    print(f"  speed-up {t_ser / t_par:.2f}x, parallel efficiency {eff:.2f} (start-up included)")
    print(
        f"  pool start-up {t_start:.2f} s; without it: efficiency {eff_steady:.2f} "
        "(what a 720-cell run sees)"
    )

    print(f"  load average now: {os.getloadavg()[0]:.2f}")
    eff = min(eff_steady, 1.0)  # > 1 only when the serial timing was slowed by other work
    wall = serial_total / (workers * eff) + t_start
    print(
        f"\n3. projected Fig. 1 wall time on {workers} cores: {wall / 60:.2f} min "
        f"(serial {serial_total / 60:.2f} min / ({workers} x {eff:.2f}) + start-up); "
        f"{n_cells / wall:.3f} cells/s"
    )
    print(
        f"   target {TARGET_MIN:.0f} min: {'met' if wall / 60 <= TARGET_MIN else 'MISSED'} "
        f"(ratio {wall / 60 / TARGET_MIN:.2f} of the target)"
    )


if __name__ == "__main__":
    main()
