import numpy as np
from repo_scripts import load_script


def load(name):
    """The benchmark ``benchmarks/<name>.py`` as a module."""
    return load_script(f"benchmarks/{name}.py")


def test_bench_truncated_prior_runs_small(capsys):
    n = 3000
    row = load("bench_truncated_prior").main(["--d-x", "6", "--N", str(n), "--rounds", "1"])
    assert row["draws"] == 6 * n
    assert row["inside_streams"] and row["inside_scipy"]  # every draw strictly in the box
    # both samplers draw the truncated law: KS distance below its 1 % critical value (fixed seeds)
    assert row["ks_streams"] < 1.63 / np.sqrt(n) and row["ks_scipy"] < 1.63 / np.sqrt(n)
    # O(1) memory a draw: the streams' transient peak is their states, not the draws
    assert row["peak_streams"] < 100 * n < row["peak_scipy"]
    assert row["cpu_streams"] > 0 and row["cpu_scipy"] > 0
    out = capsys.readouterr().out
    assert "CPU:" in out and "scipy / streams" in out and "ns/draw" in out
