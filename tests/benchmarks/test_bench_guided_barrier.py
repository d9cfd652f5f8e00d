import importlib.util
from pathlib import Path

BENCH = Path(__file__).parents[2] / "benchmarks" / "bench_guided_barrier.py"


def test_bench_guided_barrier_runs_small(capsys):
    spec = importlib.util.spec_from_file_location("bench_guided_barrier", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod.main(["--reps", "2", "--ns", "20", "--defensive", "0.2"])
    assert len(res) == 2 * 2  # two cases, bootstrap and one guided filter
    assert all(r[4] > 0 and r[3] > 0 for r in res.values())
    assert "max|z|" in capsys.readouterr().out
