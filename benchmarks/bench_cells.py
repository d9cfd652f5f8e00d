"""Per-cell overhead of the harness: many small cells, serial against processes against dask.

    python benchmarks/bench_cells.py [--cells 400] [--workers 2] [--executors serial processes dask]
                                     [--rounds 1]

The spec has ``--cells`` small cells (the default ``linear_gaussian`` model, d_x = 2, n_obs = 5,
the bootstrap PF with N = 50), each written to its own netCDF file in a fresh output folder. Every
executor runs the same spec: ``serial`` in this process, ``processes`` on ``--workers`` local
worker processes, ``dask`` on a LocalCluster of a scheduler and ``--workers`` single-threaded
workers on 127.0.0.1 (started before the clock starts, as a user's cluster would be). Printed:
wall seconds, seconds per cell, the CPU time of this process (``time.process_time``) and of the
workers (a pool's by ``resource.getrusage`` of the ended children, dask's by their own
``process_time``), the load average before and after, the wall speed-up against serial and the
one CPU time bounds on an idle machine, and beside them the filtering alone (the same filter on
the same data in this process, CPU time per cell), so that the harness's own cost per cell shows
(docs/performance.md#per-cell-overhead). On a shared machine the wall ratio is biased by the
other load; the CPU times are not. Two CPU bounds are printed for a parallel run: against
serial (serial CPU over the busiest of the parent and the workers spread over the cores) and of
the run's own work (its parent and worker CPU over that busiest share). ``--rounds R`` runs R
rounds, each in a fresh Python process (as a ``cpfw run`` starts), one after the other, and
prints every figure's min and median over them. Targets (issue 23): processes >= 1.6x faster
than serial on 2 cores, dask within 1.3x of processes, harness overhead per cell below the
filtering time.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import cpfw  # noqa: E402
from cpfw.harness.executors import start_method  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import benchutil  # noqa: E402


def spec(cells: int, seed: int = 0) -> dict:
    """A spec of ``cells`` runs of one small filter."""
    return {
        "seed": seed,
        "n_runs": cells,
        "model": {"name": "linear_gaussian", "n_obs": 5},
        "filters": {"PF": {"filter": "bootstrap", "N": 50}},
    }


def filtering_cpu(n: int = 200) -> float:
    """CPU seconds per cell of the filtering alone, as a cell runs it (``batch_records``: the
    filter's numbers without the Dataset of ``batch_filter``); model, data and filter built
    beforehand."""
    model = cpfw.make_model("linear_gaussian", n_obs=5, rng=0)
    data = [cpfw.simulate(model, rng=r)["y"].values for r in range(n)]
    cpfw.make_filter("bootstrap", model, N=50, rng=0).batch_records(data[0])
    filters = [cpfw.make_filter("bootstrap", model, N=50, rng=r) for r in range(n)]
    c = time.process_time()
    for f, y in zip(filters, data, strict=True):
        f.batch_records(y)
    return (time.process_time() - c) / n


class InCell:
    """CPU seconds of the filters' own runs inside the cells of this process: their
    ``batch_records`` less the calibration scores read at each step (``ScoreCollector``)."""

    def __enter__(self) -> InCell:
        from cpfw.filtering import FilterBase
        from cpfw.scores import ScoreCollector

        self.filtering = self.scoring = 0.0
        self._saved = [(FilterBase, "batch_records"), (ScoreCollector, "__call__")]
        self._saved = [(c, n, getattr(c, n)) for c, n in self._saved]
        for cls, name, real in self._saved:
            setattr(
                cls, name, self._timed(real, "filtering" if name == "batch_records" else "scoring")
            )
        return self

    def _timed(self, real, slot: str):
        def timed(*args, **kwargs):
            t0 = time.process_time()
            try:
                return real(*args, **kwargs)
            finally:
                setattr(self, slot, getattr(self, slot) + time.process_time() - t0)

        return timed

    def __exit__(self, *exc) -> None:
        for cls, name, real in self._saved:
            setattr(cls, name, real)
        self.filtering -= self.scoring  # the scores run inside batch_records' step callback


def run(executor: str, cells: int, workers: int, root: Path, client=None) -> dict[str, float]:
    """Seconds of one compare() into a fresh folder: ``wall``, ``parent`` CPU, ``workers`` CPU
    (pool workers: their rusage once the pool is shut down; dask workers: their process_time,
    asked before and after)."""
    out = root / f"{executor}-{time.monotonic_ns()}"
    before = client.run(time.process_time) if client is not None else None
    with benchutil.Clock() as clock, InCell() as in_cell:
        cpfw.compare(
            spec(cells),
            out=out,
            executor=client if client is not None else executor,
            max_workers=workers,
            quiet=True,
        )
    each = None
    if client is not None:
        after = client.run(time.process_time)
        each = sorted(after[w] - before[w] for w in after)
        worker_cpu = sum(each)
    else:
        worker_cpu = clock.children
    times = {"wall": clock.wall, "parent": clock.cpu, "workers": worker_cpu}
    if each is not None:
        times["each_worker"] = each
    if executor == "serial":
        times["in_cell_filtering"] = in_cell.filtering
    return times


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=400)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--executors", nargs="+", default=["serial", "processes", "dask"],
        choices=["serial", "processes", "dask"],
    )  # fmt: skip
    ap.add_argument("--rounds", type=int, default=1, help="rounds, each in a fresh process")
    ap.add_argument("--json", help=argparse.SUPPRESS)  # a round's figures, for --rounds
    args = ap.parse_args(argv)
    if args.rounds > 1:
        return rounds(args)
    got: dict[str, dict[str, float]] = {}
    load_before = benchutil.load_average()
    # processes first: a process in which a filter already ran (numba's threading layer up)
    # spawns its workers instead of forking them (cpfw.harness.executors.start_method); a
    # ``cpfw run`` starts fresh as this process does
    order = [e for e in ("processes", "serial", "dask") if e in args.executors]
    method = start_method()
    with tempfile.TemporaryDirectory(prefix="cpfw-bench-cells-") as tmp:
        root = Path(tmp)
        for name in order:
            if name == "dask":
                from distributed import Client

                from cpfw.harness.executors import local_cluster

                with local_cluster(args.workers) as cluster, Client(cluster) as client:
                    run("dask", 2 * args.workers, args.workers, root, client)  # warm workers
                    got[name] = run("dask", args.cells, args.workers, root, client)
            else:
                if name == "processes":  # a pool's start-up alone: as many cells as workers
                    startup = run(name, args.workers, args.workers, root)  # imports, JIT
                if name == "serial":  # imports and JIT loading outside the clock
                    cpfw.compare(spec(4), out=root / "warm", executor="serial", quiet=True)
                got[name] = run(name, args.cells, args.workers, root)
    load_after = benchutil.load_average()
    filt = filtering_cpu()
    n = args.cells
    print(
        f"{n} small cells (linear_gaussian d_x = 2, n_obs = 5, bootstrap N = 50), "
        f"{args.workers} workers, {os.cpu_count()} cores ({benchutil.cpu_name()})"
    )
    print(f"load average (1, 5, 15 min) before: {load_before}; after: {load_after}")
    print(f"{'executor':>10} {'wall s':>8} {'wall ms/cell':>13} {'parent CPU ms/cell':>19} "
          f"{'worker CPU ms/cell':>19} {'wall vs serial':>15} {'CPU bound':>10}")  # fmt: skip
    serial = got.get("serial")
    for name, t in got.items():
        # the speed-up an idle machine would give if CPU were the only limit: serial CPU over
        # the busiest of the parent and the workers (spread over --workers cores)
        busiest = max(t["parent"], t["workers"] / args.workers) if name != "serial" else t["parent"]
        bound = serial["parent"] / busiest if serial else np.nan
        print(
            f"{name:>10} {t['wall']:8.2f} {1e3 * t['wall'] / n:13.2f} "
            f"{1e3 * t['parent'] / n:19.2f} {1e3 * t['workers'] / n:19.2f} "
            f"{(serial['wall'] / t['wall'] if serial else np.nan):15.2f} {bound:10.2f}"
        )
    for name, t in got.items():
        per_cell = (t["parent"] + t["workers"]) / n
        print(
            f"{name}: {1e3 * per_cell:.2f} ms CPU a cell in all (parent and workers), "
            f"{1e3 * filt:.2f} ms of it filtering, so the harness costs "
            f"{1e3 * (per_cell - filt):.2f} ms a cell"
        )
    if "serial" in got:
        own = got["serial"]["in_cell_filtering"] / n
        per_cell = got["serial"]["parent"] / n
        print(
            f"serial, the filter's own run inside each cell (batch_records less the scores): "
            f"{1e3 * own:.2f} ms CPU a cell, so the harness costs {1e3 * (per_cell - own):.2f} "
            f"ms a cell besides it ({(per_cell - own) / own:.2f}x)"
        )
    if "processes" in got:
        steady = (got["processes"]["workers"] - startup["workers"]) / (n - args.workers)
        print(
            f"processes ({method}ed workers): a pool's start-up ({args.workers} workers, one "
            f"cell each, the first compare() of this process) took "
            f"{startup['wall']:.2f} s wall, {startup['parent']:.2f} s of CPU here and "
            f"{startup['workers']:.2f} s of worker CPU; past it "
            f"a cell costs {1e3 * steady:.2f} ms of worker CPU"
        )
    if "dask" in got:
        each = ", ".join(f"{1e3 * c / n:.2f}" for c in got["dask"]["each_worker"])
        print(f"dask: each worker's CPU, ms a cell of the run: {each}")
    if "processes" in got and "dask" in got:
        busy = {
            e: max(got[e]["parent"], got[e]["workers"] / args.workers)
            for e in ("dask", "processes")
        }
        print(
            f"dask / processes (wall): {got['dask']['wall'] / got['processes']['wall']:.2f}; by "
            f"CPU (the busiest of the parent and the workers spread over the cores): "
            f"{busy['dask'] / busy['processes']:.2f}"
        )
    print(
        "targets: processes >= 1.6x serial on 2 cores; dask / processes <= 1.3; harness "
        "overhead a cell < filtering"
    )
    res = {
        "times": got,
        "filtering_cpu": filt,
        "load": (load_before, load_after),
        "cells": n,
        "workers": args.workers,
        "startup": startup if "processes" in got else None,
        "method": method,
    }
    if args.json:
        Path(args.json).write_text(json.dumps(res))
    return res


def figures(res: dict) -> dict[str, float]:
    """One round's figures by name: per cell (ms) wall and CPU, bounds and ratios."""
    n, w, t = res["cells"], res["workers"], res["times"]
    out: dict[str, float] = {"filtering CPU ms/cell": 1e3 * res["filtering_cpu"]}
    serial = t.get("serial")
    for name, x in t.items():
        out[f"{name} wall s"] = x["wall"]
        out[f"{name} parent CPU ms/cell"] = 1e3 * x["parent"] / n
        if name != "serial":
            out[f"{name} worker CPU ms/cell"] = 1e3 * x["workers"] / n
            busiest = max(x["parent"], x["workers"] / w)
            out[f"{name} CPU bound, own work"] = (x["parent"] + x["workers"]) / busiest
            if serial:
                out[f"{name} CPU bound vs serial"] = serial["parent"] / busiest
                out[f"{name} wall vs serial"] = serial["wall"] / x["wall"]
    if serial:
        harness = 1e3 * serial["parent"] / n - out["filtering CPU ms/cell"]
        out["serial harness CPU ms/cell"] = harness
        out["serial harness / filtering"] = harness / out["filtering CPU ms/cell"]
        own = 1e3 * serial["in_cell_filtering"] / n
        out["in-cell filtering CPU ms/cell"] = own
        out["serial harness / in-cell filtering"] = (1e3 * serial["parent"] / n - own) / own
    if "processes" in t and "dask" in t:
        p, d = t["processes"], t["dask"]
        out["dask / processes, wall"] = d["wall"] / p["wall"]
        out["dask / processes, CPU"] = max(d["parent"], d["workers"] / w) / max(
            p["parent"], p["workers"] / w
        )
    return out


def rounds(args) -> dict:
    """``args.rounds`` rounds of this benchmark, each in a fresh process, one after the other;
    prints the min and median of every figure."""
    import tempfile

    results = []
    with tempfile.TemporaryDirectory(prefix="cpfw-bench-cells-rounds-") as tmp:
        for r in range(args.rounds):
            path = Path(tmp) / f"round{r}.json"
            cmd = [sys.executable, __file__, "--cells", str(args.cells), "--workers",
                   str(args.workers), "--executors", *args.executors, "--json", str(path)]  # fmt: skip
            print(f"--- round {r + 1} of {args.rounds}", flush=True)
            subprocess.run(cmd, check=True)
            results.append(json.loads(path.read_text()))
    table = [figures(res) for res in results]
    print(f"=== {args.rounds} rounds, each in a fresh process ({benchutil.cpu_name()}); load "
          "average (1, 5, 15 min) before -> after each: "
          + "; ".join(f"{a} -> {b}" for a, b in (res["load"] for res in results)))  # fmt: skip
    print(f"{'figure':>40} {'min':>8} {'median':>8}")
    for name in table[0]:
        vals = [f[name] for f in table if name in f]
        print(f"{name:>40} {min(vals):8.2f} {float(np.median(vals)):8.2f}")
    return {"rounds": results, "figures": table}


if __name__ == "__main__":
    main()
