"""Per-cell overhead of the harness: many small cells, serial against processes against dask.

    python benchmarks/bench_cells.py [--cells 400] [--workers 2] [--executors serial processes dask]

The spec has ``--cells`` small cells (the default ``linear_gaussian`` model, d_x = 2, n_obs = 5,
the bootstrap PF with N = 50), each written to its own netCDF file in a fresh output folder. Every
executor runs the same spec: ``serial`` in this process, ``processes`` on ``--workers`` local
worker processes, ``dask`` on a LocalCluster of a scheduler and ``--workers`` single-threaded
workers on 127.0.0.1 (started before the clock starts, as a user's cluster would be). Printed:
wall seconds, seconds per cell, the CPU time of this process (``time.process_time``) and the
speed-up against serial, and beside them the filtering alone (the same filter on the same data in
this process, CPU time per cell), so that the harness's own cost per cell shows
(docs/performance.md#per-cell-overhead). Targets (issue 23): processes >= 1.6x faster than serial
on 2 cores, dask within 1.3x of processes, harness overhead per cell below the filtering time.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import cpfw  # noqa: E402


def spec(cells: int, seed: int = 0) -> dict:
    """A spec of ``cells`` runs of one small filter."""
    return {
        "seed": seed,
        "n_runs": cells,
        "model": {"name": "linear_gaussian", "n_obs": 5},
        "filters": {"PF": {"filter": "bootstrap", "N": 50}},
    }


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def filtering_cpu(n: int = 50) -> float:
    """CPU seconds per cell of the filtering alone: model, data and filter built beforehand."""
    model = cpfw.make_model("linear_gaussian", n_obs=5, rng=0)
    data = [cpfw.simulate(model, rng=r)["y"] for r in range(n)]
    cpfw.make_filter("bootstrap", model, N=50, rng=0).batch_filter(data[0])
    filters = [cpfw.make_filter("bootstrap", model, N=50, rng=r) for r in range(n)]
    c = time.process_time()
    for f, y in zip(filters, data, strict=True):
        f.batch_filter(y)
    return (time.process_time() - c) / n


def run(executor: str, cells: int, workers: int, root: Path, client=None) -> tuple[float, float]:
    """(wall seconds, CPU seconds of this process) of one compare() into a fresh folder."""
    out = root / f"{executor}-{time.monotonic_ns()}"
    w, c = time.perf_counter(), time.process_time()
    cpfw.compare(
        spec(cells),
        out=out,
        executor=client if client is not None else executor,
        max_workers=workers,
        quiet=True,
    )
    return time.perf_counter() - w, time.process_time() - c


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=400)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--executors", nargs="+", default=["serial", "processes", "dask"],
        choices=["serial", "processes", "dask"],
    )  # fmt: skip
    args = ap.parse_args(argv)
    got: dict[str, tuple[float, float]] = {}
    with tempfile.TemporaryDirectory(prefix="cpfw-bench-cells-") as tmp:
        root = Path(tmp)
        cpfw.compare(spec(4), executor="serial", quiet=True)  # imports and JIT, not timed
        for name in args.executors:
            if name == "dask":
                from distributed import Client

                from cpfw.harness.executors import local_cluster

                with local_cluster(args.workers) as cluster, Client(cluster) as client:
                    run("dask", 2 * args.workers, args.workers, root, client)  # warm workers
                    got[name] = run("dask", args.cells, args.workers, root, client)
            else:
                got[name] = run(name, args.cells, args.workers, root)
    filt = filtering_cpu()
    print(
        f"{args.cells} small cells (linear_gaussian d_x = 2, n_obs = 5, bootstrap N = 50), "
        f"{args.workers} workers, {os.cpu_count()} cores ({cpu_name()})"
    )
    print(f"{'executor':>10} {'wall s':>8} {'ms / cell':>10} {'parent CPU s':>13} "
          f"{'vs serial':>10}")  # fmt: skip
    base = got.get("serial", (np.nan, np.nan))[0]
    for name, (wall, cpu) in got.items():
        print(
            f"{name:>10} {wall:8.2f} {1e3 * wall / args.cells:10.2f} {cpu:13.2f} "
            f"{base / wall:10.2f}"
        )
    if "serial" in got:
        per_cell = got["serial"][1] / args.cells
        print(
            f"serial: {1e3 * per_cell:.2f} ms CPU a cell in all, {1e3 * filt:.2f} ms of it "
            f"filtering, so the harness costs {1e3 * (per_cell - filt):.2f} ms a cell"
        )
    if "processes" in got and "dask" in got:
        print(f"dask / processes (wall): {got['dask'][0] / got['processes'][0]:.2f}")
    print(
        "targets: processes >= 1.6x serial on 2 cores; dask / processes <= 1.3; harness "
        "overhead a cell < filtering"
    )
    return {"times": got, "filtering_cpu": filt}


if __name__ == "__main__":
    main()
