import math

import pytest
from repo_scripts import load_script

import cpfw


def load(name):
    """The benchmark ``benchmarks/<name>.py`` as a module."""
    return load_script(f"benchmarks/{name}.py")


def test_bench_threads_runs_small_and_finds_the_same_numbers(capsys):
    rows = load("bench_threads").main(
        ["--threads", "2", "--cases", "12:130", "--cycles", "2", "--rounds", "1",
         "--filters", "bootstrap", "barrier", "etkf"]
    )  # fmt: skip
    assert [r["filter"] for r in rows] == ["bootstrap", "barrier", "etkf"]
    assert all(r["same"] and r["ms_1"] > 0 and r["ms_T"] > 0 for r in rows)
    out = capsys.readouterr().out
    assert "speed-up" in out and " NO" not in out


def test_bench_cpf_floor_runs_small(capsys):
    args = ["--dims", "12", "--cycles", "2", "--rounds", "1", "--peak-size", "128"]
    (row,) = load("bench_cpf_floor").main(args)
    assert row["floor_ms"] == row["products_ms"] + row["draws_ms"]
    assert row["ratio"] == row["cpf_ms"] / row["floor_ms"] > 0
    assert row["precision"] == "double"  # a small H takes the double kernel
    assert row["blas_ms"] == row["products_ms"] > 0  # whose products are BLAS's
    # the peak floor: the same flops at the large product's rate, plus the draws
    peak_ms = 1e3 * row["flops"] / row["peak_flops"]
    assert row["peak_floor_ms"] == peak_ms + row["draws_ms"]
    assert row["peak_ratio"] == row["cpf_ms"] / row["peak_floor_ms"] > 0
    assert row["of_peak"] == pytest.approx(peak_ms / row["products_ms"])
    assert row["flops"] == 4 * 100 * 12 * row["d_y"] * 100  # N d_x d_y flops x 2 products x 2
    # no step floor for the double kernel (it times the packed products)
    assert math.isnan(row["step_floor_ms"]) and math.isnan(row["clock_ratio"])
    assert math.isnan(row["clock_ratio_draws"])
    out = capsys.readouterr().out
    assert "CPF/floor" in out and "CPF/peak floor" in out and "CPU:" in out
    assert "CPF/step floor" in out and "clock ratio" in out


def test_bench_cpf_floor_step_loop_and_clock_probe():
    """The step floor's loop computes what it times: each step's two packed products and the
    step's draws from the particles' streams (the mixed kernel's (d, N) layout), with a positive
    probe time after every step's products and draws; the step floor of a small H (the double
    kernel) is not taken."""
    import numpy as np
    from cpfw_plugins.models._lorenz96_numba import _draws_minor
    from cpfw_plugins.models._sgemm_packed import pack_rows

    from cpfw.streams import particle_streams

    bench = load("bench_cpf_floor")
    small = cpfw.make_model("lorenz96", d_x=12, n_obs=1, spinup=0, x0=[0.0] * 12, rng=0)
    assert all(math.isnan(v) for v in bench.step_floor(small, 8, 5))
    if not bench.AVAILABLE:
        pytest.skip("the step floor times the packed products (AVX-512)")
    rng = np.random.default_rng(1)
    d, d_o, N, steps = 24, 16, 20, 3
    E = rng.standard_normal((d_o, d)).astype(np.float32)
    X = rng.standard_normal((d, N)).astype(np.float32)
    R = rng.standard_normal((d_o, N)).astype(np.float32)
    Q, U = np.zeros((d_o, N), np.float32), np.zeros((d, N), np.float32)
    states = particle_streams(rng, N)
    want_states, want_Z = states.copy(), np.empty((d, N))
    for _ in range(steps):
        _draws_minor(want_states, want_Z)
    ZT, ticks, sink = np.zeros((d, N)), np.zeros((steps, 4), np.int64), np.ones(1, np.int64)
    ops = (pack_rows(E), X, Q, pack_rows(np.ascontiguousarray(E.T)), R, U)
    bench._products_draws(*ops, states, ZT, steps, ticks, sink)
    np.testing.assert_allclose(Q, E.astype(float) @ X, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(U, E.T.astype(float) @ R, rtol=1e-5, atol=1e-4)
    np.testing.assert_array_equal(ZT, want_Z)  # the last step's draws, in the streams' order
    np.testing.assert_array_equal(states, want_states)
    assert np.all(ticks > 0)
    alone = np.zeros(4, np.int64)
    bench._probe_alone(alone, sink)
    assert np.all(alone > 0)
