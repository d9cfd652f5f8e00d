"""The issue-23 benchmarks run in a small configuration and print their ratios."""

from repo_scripts import load_script


def load(name):
    """The benchmark ``benchmarks/<name>.py`` as a module."""
    return load_script(f"benchmarks/{name}.py")


def test_bench_user_drift_runs_small(capsys):
    res = load("bench_user_drift").main(
        ["--d-x", "8", "--N", "10", "--cycles", "1", "--rounds", "1", "--no-cpf"]
    )[8]
    assert res["built-in lorenz96"] == 1.0
    assert all(r > 0 for r in res.values()) and len(res) == 4
    assert "CPU / built-in" in capsys.readouterr().out


def test_bench_cells_runs_small(capsys):
    bench = load("bench_cells")
    res = bench.main(["--cells", "3", "--executors", "serial"])
    t = res["times"]["serial"]
    assert t["wall"] > 0 and t["parent"] > 0 and t["workers"] >= 0 and res["filtering_cpu"] > 0
    # the filters' own runs inside the cells: a part of the cells' CPU time
    assert 0 < t["in_cell_filtering"] < t["parent"]
    out = capsys.readouterr().out
    assert "the harness costs" in out and "load average" in out
    assert "the filter's own run inside each cell" in out
    figures = bench.figures(res)  # one round's figures, as --rounds tabulates them
    assert figures["in-cell filtering CPU ms/cell"] == 1e3 * t["in_cell_filtering"] / 3
    assert figures["serial harness / in-cell filtering"] > 0
