from repo_scripts import load_script


def load(name):
    """The benchmark ``benchmarks/<name>.py`` as a module."""
    return load_script(f"benchmarks/{name}.py")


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
