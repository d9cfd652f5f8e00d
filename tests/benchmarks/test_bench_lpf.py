import importlib.util
from pathlib import Path

BENCHMARKS = Path(__file__).parents[2] / "benchmarks"


def load(name):
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_bench_lpf_runs_small(capsys):
    out = load("bench_lpf").main(
        ["--d-x", "12", "--cycles", "1", "--rounds", "1", "--filters", "LPF"]
    )
    rows = out["cycles"]
    assert list(rows) == ["bootstrap", "LPF"]
    assert rows["bootstrap"]["cpu_ratio"] == 1.0
    assert rows["LPF"]["cpu_ms"] > 0 and rows["LPF"]["wall_ms"] > 0
    text = capsys.readouterr().out
    assert "CPU:" in text and "LPF cycle / bootstrap cycle (CPU)" in text
