import importlib.util
from pathlib import Path

BENCH = Path(__file__).parents[2] / "benchmarks" / "bench_nonlinear_barrier.py"


def test_bench_nonlinear_barrier_runs_small(capsys):
    spec = importlib.util.spec_from_file_location("bench_nonlinear_barrier", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod.main(["--d-x", "12", "--cycles", "1", "--repeat", "1"])
    assert set(res) == {
        "fused linear H",
        "generic linear H",
        "generic nonlinear, Jacobian",
        "generic nonlinear, vjp",
    }
    assert all(t > 0 for t in res.values())
    assert "ratio" in capsys.readouterr().out
