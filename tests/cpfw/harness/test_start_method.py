"""How the ``processes`` executor starts its workers (issue 23, item 3): forked on Linux when that
is safe (numba's threading layer down, no other thread), else spawned; the numbers are the same
bit for bit either way.

The rule depends on what the process has done (a filter that ran a parallel kernel, a thread),
so it is checked in a fresh interpreter, as a ``cpfw run`` starts, and not in the test process.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from cpfw.harness.executors import START_METHOD_ENV, start_method

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="workers are forked only on Linux"
)

SCRIPT = textwrap.dedent(
    """
    import os, sys, threading, time
    import numpy as np
    import cpfw
    from cpfw.harness import executors
    from cpfw.harness.executors import fork_refusal, process_pool, run_cells, start_method
    from cpfw.harness import cell_keys, load_spec

    SPEC = {
        "seed": 5,
        "n_runs": 16,
        "model": {"name": "linear_gaussian", "n_obs": 4},
        "filters": {"PF": {"filter": "bootstrap", "N": 30}, "EnKF": {"filter": "enkf", "N": 20}},
    }
    NUMBERS = ("nmse", "rmse", "ess", "crps", "coverage", "log_likelihood", "failed")

    # a fresh process (numpy's BLAS on one thread): fork
    assert fork_refusal() == "" and start_method() == "fork", fork_refusal()

    # another Python thread: spawn
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, name="other")
    t.start()
    assert start_method() == "spawn" and "other" in fork_refusal(), fork_refusal()
    stop.set(); t.join()
    assert start_method() == "fork"

    # the environment says spawn, or something else (refused)
    os.environ["CPFW_START_METHOD"] = "spawn"
    assert start_method() == "spawn"
    os.environ["CPFW_START_METHOD"] = "vfork"
    try:
        start_method()
    except cpfw.ParameterError as exc:
        assert "CPFW_START_METHOD" in str(exc)
    else:
        raise AssertionError("CPFW_START_METHOD=vfork accepted")
    os.environ["CPFW_START_METHOD"] = "auto"

    # a compare() on workers: the parent's JIT warm-up leaves numba's threading layer down
    # (these filters run no parallel kernel), so its workers were forked (and given the small
    # cells two at a time); same numbers as serial
    assert max(map(len, executors.cell_batches(load_spec(SPEC).to_json(),
                                               cell_keys(load_spec(SPEC)), 2))) == 2
    forked = cpfw.compare(SPEC, executor="processes", max_workers=2, quiet=True)
    assert fork_refusal() == "", fork_refusal()
    serial = cpfw.compare(SPEC, executor="serial", quiet=True)

    # the same cells on a forked and on a spawned pool, cell by cell, bit for bit
    spec = load_spec(SPEC)
    keys = cell_keys(spec)
    got = {}
    for method in ("fork", "spawn"):
        pool = process_pool(1, method=method)
        assert pool._mp_context.get_start_method() == method
        try:
            got[method] = dict(run_cells(spec.to_json(), keys, pool))
        finally:
            pool.shutdown()
    for k in keys:
        a, b = got["fork"][k], got["spawn"][k]
        for v in NUMBERS:
            assert np.array_equal(np.asarray(a[v]), np.asarray(b[v]), equal_nan=True), (k, v)
    for v in NUMBERS:
        assert np.array_equal(forked[v].values, serial[v].values, equal_nan=True), v
    assert float(serial["nmse"].std()) > 0  # the runs differ: the comparison is not trivial

    # once numba's threading layer is up here, workers are spawned
    import numba
    numba.get_num_threads()
    assert start_method() == "spawn" and "threading layer" in fork_refusal(), fork_refusal()

    # a forked worker does not hold its parent's output lock (which stays held)
    import tempfile
    from cpfw.errors import LockedError
    from cpfw.harness.lock import DirLock
    d = tempfile.mkdtemp()
    lock = DirLock(d).acquire()
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.write(w, b"1")  # os.fork has returned here: the fork handlers have run
        time.sleep(3)
        os._exit(0)
    assert os.read(r, 1) == b"1"
    try:
        DirLock(d).acquire()
    except LockedError:
        pass
    else:
        raise AssertionError("the lock was not held")
    lock.release()
    DirLock(d).acquire().release()  # free at once, although the child still runs
    os.kill(pid, 9)
    os.waitpid(pid, 0)
    print("ok")
    """
)


def _run(script: str, **env) -> subprocess.CompletedProcess:
    environ = {k: v for k, v in os.environ.items() if k != START_METHOD_ENV}
    environ.update({"OPENBLAS_NUM_THREADS": "1", **env})
    return subprocess.run(
        [sys.executable, "-c", script], env=environ, capture_output=True, text=True, timeout=300
    )


def test_fork_when_safe_spawn_otherwise_same_numbers_and_no_lock_in_the_child():
    res = _run(SCRIPT)
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr


LORENZ96_SCRIPT = textwrap.dedent(
    """
    from pathlib import Path
    import numpy as np
    import cpfw
    from cpfw.harness import cell_keys, executors, load_spec, validate
    from cpfw.harness.executors import fork_refusal, start_method
    from cpfw.harness.warmup import warm_before_workers

    # what compare() does in the calling process before its pool starts, for the paper's quick
    # Fig. 1 spec and the Lorenz-96 benchmark's (its local PF): validate it (every model, with
    # its spin-up) and warm the filters up
    for name in ("erdogan2026_fig1_quick", "lorenz96_benchmark_gaussian_quick"):
        quick = load_spec(Path(executors.__file__).parent / "specs" / f"{name}.toml")
        validate(quick)
        warm_before_workers(quick, cell_keys(quick), 1)
        assert start_method() == "fork", (name, fork_refusal())

    SPEC = {
        "seed": 3,
        "n_runs": 4,
        "model": {"name": "lorenz96", "d_x": 8, "n_obs": 3, "spinup": 1.0},
        "filters": {
            "PF": {"filter": "bootstrap", "N": 20},
            "CPF": {"filter": "bootstrap", "N": 20, "constraint": "barrier"},
        },
    }
    methods = []
    pool_of = executors.process_pool

    def recorded(*args, **kw):
        pool = pool_of(*args, **kw)
        methods.append(pool._mp_context.get_start_method())
        return pool

    executors.process_pool = recorded
    forked = cpfw.compare(SPEC, executor="processes", max_workers=2, quiet=True)
    assert methods == ["fork"], methods
    serial = cpfw.compare(SPEC, executor="serial", quiet=True)
    for v in ("nmse", "rmse", "ess", "crps", "coverage", "log_likelihood", "failed"):
        assert np.array_equal(forked[v].values, serial[v].values, equal_nan=True), v
    assert float(serial["nmse"].std()) > 0
    print("ok")
    """
)


def test_lorenz96_specs_fork_and_give_the_serial_numbers():
    """Preparing a Lorenz-96 spec (the spin-ups, the warm-up, the local PF's analysis) runs the
    kernels' serial twins and leaves numba's threading layer down, so its workers are forked;
    same numbers as serial."""
    res = _run(LORENZ96_SCRIPT)
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr


def test_a_multithreaded_blas_means_spawn():
    """OpenBLAS on two threads has a second OS thread from numpy's import: not fork-safe."""
    script = "from cpfw.harness.executors import fork_refusal as f; print(repr(f()))"
    res = _run(script, OPENBLAS_NUM_THREADS="2")
    assert res.returncode == 0, res.stderr
    assert "native thread" in res.stdout, res.stdout


def test_bad_start_method_is_refused(monkeypatch):
    import cpfw

    monkeypatch.setenv(START_METHOD_ENV, "threads")
    with pytest.raises(cpfw.ParameterError, match=START_METHOD_ENV):
        start_method()


def test_small_cells_go_to_workers_in_batches_and_big_ones_alone():
    from cpfw.harness import cell_keys, load_spec
    from cpfw.harness.cells import cell_cost
    from cpfw.harness.executors import BATCH_CELLS, SMALL_CELL_COST, cell_batches

    spec = load_spec(
        {
            "seed": 0,
            "n_runs": 60,
            "model": {"name": "linear_gaussian", "n_obs": 5},
            "filters": {
                "small": {"filter": "bootstrap", "N": 50},
                "big": {"filter": "bootstrap", "N": 5000},
            },
        }
    )
    keys = sorted(cell_keys(spec), key=lambda k: -cell_cost(spec, k))
    assert cell_cost(spec, keys[0]) > SMALL_CELL_COST >= cell_cost(spec, keys[-1])
    for workers, size in ((2, 7), (1, min(15, BATCH_CELLS)), (8, 1)):  # 120 // (8 workers)
        batches = cell_batches(spec.to_json(), keys, workers)
        assert [k for b in batches for k in b] == keys  # every cell once, in its order
        assert all(len(b) == 1 for b in batches if b[0].label == "big")
        assert max(len(b) for b in batches if b[0].label == "small") == size
        assert all(b[0].label == b[-1].label for b in batches)


def test_the_last_batches_get_smaller_so_the_workers_end_together():
    """Guided scheduling (docs/performance.md#per-cell-round-6-pool): full tasks while many
    small cells are left, then tasks of a 2 workers-th of those left, down to an eighth of the
    full size; every cell once, in its order. Taken greedily by two equal workers, the two end
    within the last task's cells of each other."""
    from cpfw.harness import cell_keys, load_spec
    from cpfw.harness.executors import cell_batches

    spec = load_spec({"seed": 0, "n_runs": 400, "model": {"name": "linear_gaussian", "n_obs": 5},
                      "filters": {"PF": {"filter": "bootstrap", "N": 50}}})  # fmt: skip
    keys = cell_keys(spec)
    batches = cell_batches(spec.to_json(), keys, 2)
    sizes = [len(b) for b in batches]
    assert [k for b in batches for k in b] == keys
    assert sizes[0] == 25 and sizes == sorted(sizes, reverse=True)  # 400 // (8 tasks x 2)
    assert min(sizes) == 3 and sizes.count(25) == 13  # full until fewer than 100 are left
    ends = [0, 0]  # each task to the worker that is free first, a cell a unit of time
    for n in sizes:
        ends[ends.index(min(ends))] += n
    assert abs(ends[0] - ends[1]) <= sizes[-1] < 25


PROBE = textwrap.dedent(
    """
    import os


    def compile_here():
        import numba

        numba.get_num_threads()  # the threading layer is up, as after any parallel kernel
        double = numba.njit(lambda x: 2 * x)  # a kernel no cache holds: compiled in this worker
        return (
            int(double(21)),
            int(numba.config.NUMBA_NUM_THREADS),
            numba.get_num_threads(),
            os.environ.get("NUMBA_NUM_THREADS"),
        )
    """
)

COMPILE_SCRIPT = textwrap.dedent(
    """
    import os
    os.environ.pop("NUMBA_NUM_THREADS", None)  # numba's pool: every core, as in a user's shell
    import numba
    import cpfw
    from cpfw.harness.executors import process_pool, start_method, worker_env
    from cpfw.threads import threads_launched
    import probe

    cores = int(numba.config.NUMBA_NUM_THREADS)
    assert start_method() == "fork"
    for method in ("fork", "spawn"):
        for threads in (1, 2):
            pool = process_pool(1, threads=threads, method=method)
            try:
                with worker_env(threads):
                    got = pool.submit(probe.compile_here).result(timeout=120)
            finally:
                pool.shutdown()
            assert got == (42, threads, threads, str(threads)), (method, threads, got)

    # the calling process: a kernel compiled inside worker_env, numba's layer down, does not
    # leave numba configured with the workers' thread count
    with worker_env(1):
        numba.njit(lambda x: x + 1)(1)
    assert not threads_launched() and int(numba.config.NUMBA_NUM_THREADS) == cores
    print("ok")
    """
)


def test_workers_compile_kernels_of_their_own(tmp_path):
    """A worker can compile a kernel itself after its threading layer is up, forked or spawned,
    with 1 or 2 numba threads. A forked worker had its parent's numba, configured for every core,
    and the worker's NUMBA_NUM_THREADS=1 in its environment: numba refused every compilation
    there ("Cannot set NUMBA_NUM_THREADS to a different value once the threads have been
    launched"), which failed every barrier-CPF cell of the paper's full Fig. 1 on a fresh
    install (the workers compiled the mixed kernel that the warm-up's small cell does not use)."""
    (tmp_path / "probe.py").write_text(PROBE)
    res = _run(COMPILE_SCRIPT, PYTHONPATH=str(tmp_path))
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr


COLD_CACHE_SCRIPT = textwrap.dedent(
    """
    import numpy as np
    import cpfw

    # the warm-up compiles the cheapest cell's kernels (d_x = 8: the double barrier kernel); the
    # workers, forked, compile the mixed kernel of d_x = 100 themselves from an empty cache
    SPEC = {
        "seed": 3,
        "n_runs": 2,
        "model": {"name": "lorenz96", "d_x": [8, 100], "n_obs": 2, "spinup": 1.0},
        "filters": {"CPF": {"filter": "bootstrap", "N": 20, "constraint": "barrier"}},
    }
    res = cpfw.compare(SPEC, executor="processes", max_workers=2, quiet=True)
    assert int(res["failed"].sum()) == 0, str(res["error"].values.ravel())[-2000:]
    assert np.all(np.isfinite(res["nmse"].values))
    print("ok")
    """
)


def test_a_cold_cache_run_compiles_in_forked_workers(tmp_path):
    """The class of the defect above end to end: a compare() on forked workers whose cells need
    kernels the calling process never compiled, with numba's cache empty (a fresh install)."""
    res = _run(COLD_CACHE_SCRIPT, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr[-3000:]
