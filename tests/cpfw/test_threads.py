"""Threads for one filter: the thread count is checked, scoped, and never changes a number."""

from __future__ import annotations

import numba
import numpy as np
import pytest

import cpfw
from cpfw.errors import ParameterError
from cpfw.threads import check_threads, default_threads, max_threads, resolve_threads, thread_limit

TWO = 2  # the CI machine has two cores, so numba may use two threads


@pytest.mark.parametrize("bad", [0, -1, 1.5, "2", True, 10**6])
def test_bad_thread_counts_name_the_parameter(bad):
    with pytest.raises(ParameterError, match="threads"):
        check_threads(bad)
    model = cpfw.make_model("lorenz96", d_x=8, n_obs=2, rng=0)
    with pytest.raises(ParameterError, match="threads"):
        cpfw.make_filter("bootstrap", model, N=5, rng=0, threads=bad)


def test_thread_limit_is_scoped_and_default_threads_is_the_fallback():
    before = numba.get_num_threads()
    with thread_limit(1) as n:
        assert n == 1 and numba.get_num_threads() == 1
    assert numba.get_num_threads() == before
    assert resolve_threads(None) == max_threads()
    with default_threads(1):
        assert resolve_threads(None) == 1
        assert resolve_threads(TWO) == TWO
        with thread_limit(None):
            assert numba.get_num_threads() == 1
    assert resolve_threads(None) == max_threads()


FILTERS = [
    ("bootstrap", {}),
    ("bootstrap", {"constraint": "barrier"}),  # dense H, double kernel (two tiles of 65)
    ("bootstrap", {"constraint": cpfw.make_constraint("barrier", h_drop=0.01)}),  # CSR kernel
    ("bootstrap", {"constraint": cpfw.make_constraint("barrier", as_proposal=True)}),
    ("auxiliary", {}),
    ("etkf", {}),
    ("enkf", {}),
    ("letkf", {}),
    ("etkf", {"constraint": "barrier"}),  # the ensemble forecast through the barrier
]


@pytest.fixture(scope="module")
def case():
    model = cpfw.make_model("lorenz96", d_x=40, n_obs=4, rng=3)
    return model, cpfw.simulate(model, rng=4)


@pytest.mark.parametrize("name,kw", FILTERS, ids=lambda v: str(v)[:40])
def test_one_seed_same_numbers_for_one_and_two_threads(case, name, kw):
    model, data = case
    runs = []
    for threads in (1, TWO):
        f = cpfw.make_filter(name, model, N=130, rng=7, threads=threads, **kw)
        runs.append(f.batch_filter(data["y"]))
    a, b = runs
    np.testing.assert_array_equal(a["mean"].values, b["mean"].values)
    np.testing.assert_array_equal(a["var"].values, b["var"].values)
    total = f"{a.attrs['log_likelihood_name']}_total"  # log_evidence_constrained_total: the CPF
    assert a.attrs[total] == b.attrs[total]
    assert np.isfinite(a["mean"].values).all()


@pytest.mark.parametrize("N", [100, 130])  # one tile (one thread), two tiles
@pytest.mark.parametrize("as_proposal", [False, True])
def test_mixed_precision_barrier_same_numbers_for_one_and_two_threads(N, as_proposal):
    """H of 300 x 180 entries with the float32 products; the guided barrier too."""
    model = cpfw.make_model("lorenz96", d_x=300, n_obs=2, rng=1)
    data = cpfw.simulate(model, rng=2)
    guided = {"as_proposal": True, "defensive": 0.0} if as_proposal else {}  # the fused kernel
    bar = cpfw.make_constraint("barrier", precision="mixed", **guided)
    means = [
        cpfw.make_filter("bootstrap", model, N=N, rng=3, threads=t, constraint=bar)
        .batch_filter(data["y"])["mean"]
        .values
        for t in (1, TWO)
    ]
    np.testing.assert_array_equal(*means)
    assert np.isfinite(means[0]).all()


def test_the_filter_runs_its_moves_on_its_threads(case):
    model, data = case
    seen = []

    class Probe:
        name = "probe"

        def __init__(self, kernel):
            self.kernel, self.model = kernel, kernel.model

        def propagate(self, x, t0, t1, rng, **kw):
            seen.append(numba.get_num_threads())
            return self.kernel.propagate(x, t0, t1, rng, **kw)

    for threads, want in ((1, 1), (TWO, TWO), (None, max_threads())):
        seen.clear()
        f = cpfw.make_filter("bootstrap", model, N=10, rng=0, threads=threads)
        f.kernel = Probe(f.kernel)
        f.batch_filter(data["y"])
        assert seen and set(seen) == {want}
    seen.clear()
    with default_threads(1):  # what a harness cell does
        f = cpfw.make_filter("bootstrap", model, N=10, rng=0)
        f.kernel = Probe(f.kernel)
        f.batch_filter(data["y"])
    assert set(seen) == {1}


def test_small_regions_run_on_one_thread():
    from cpfw.threads import MIN_PARALLEL_WORK, region_threads

    with thread_limit(TWO):
        with region_threads(MIN_PARALLEL_WORK - 1) as n:
            assert n == 1 and numba.get_num_threads() == 1
        assert numba.get_num_threads() == TWO
        with region_threads(MIN_PARALLEL_WORK) as n:
            assert n == TWO and numba.get_num_threads() == TWO


def test_lorenz96_windows_open_threads_only_for_enough_work(monkeypatch):
    """One particle (simulate's windows) and one barrier tile run on the calling thread, in the
    kernels' serial twins (no parallel region at all); big windows on all threads."""
    from cpfw_plugins.models import lorenz96 as l96

    seen = []

    def probe(original, serial):
        def call(*args):
            seen.append("serial" if serial else numba.get_num_threads())
            return original(*args)

        return call

    model = cpfw.make_model("lorenz96", d_x=300, n_obs=2, rng=1)
    for name in ("l96_em_window", "l96_barrier_window", "l96_barrier_window_mixed"):
        monkeypatch.setattr(l96, name, probe(getattr(l96, name), False))
        monkeypatch.setattr(l96, name + "_serial", probe(getattr(l96, name + "_serial"), True))
    rng = np.random.default_rng(0)
    kernel = l96.Lorenz96EulerMaruyama(model)
    H, w = model.H, np.ones(model.d_y)
    c = H @ model.x0
    with thread_limit(TWO):
        kernel.propagate(model.x0[None], 0.0, 0.1, rng)  # 1 x 300 x 100 < MIN_PARALLEL_WORK
        kernel.propagate(np.tile(model.x0, (20, 1)), 0.0, 0.1, rng)
        for prec in ("double", "mixed"):
            for n in (100, 130):  # one tile, two tiles
                x = np.tile(model.x0, (n, 1))
                kernel.propagate_barrier(
                    x, 0.0, 0.1, rng, H=H, w=w, c_start=c, c_end=c, mu=1.0, k=1.0, p=1.0,
                    precision=prec,
                )  # fmt: skip
        cpfw.simulate(model, rng=0)
    with thread_limit(1):  # one thread anyway (a harness cell): the serial twin
        kernel.propagate(np.tile(model.x0, (20, 1)), 0.0, 0.1, rng)
    assert seen[:2] == ["serial", TWO]
    assert seen[2:6] == ["serial", TWO, "serial", TWO]
    assert set(seen[6:]) == {"serial"}  # simulate: one particle a window; then one thread


def test_openmp_threads_sleep_when_idle_unless_the_user_says_otherwise():
    import os
    import subprocess
    import sys

    code = "import os, cpfw; print(os.environ['OMP_WAIT_POLICY'])"
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    got = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert got.stdout.strip() == "PASSIVE"
    env["OMP_WAIT_POLICY"] = "ACTIVE"
    got = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert got.stdout.strip() == "ACTIVE"
