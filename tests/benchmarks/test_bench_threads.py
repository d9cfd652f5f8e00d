import importlib.util
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).parents[2] / "benchmarks"


def load(name):
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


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
    out = capsys.readouterr().out
    assert "CPF/floor" in out and "CPF/peak floor" in out and "CPU:" in out
