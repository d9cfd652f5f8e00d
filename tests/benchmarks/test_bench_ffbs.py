"""benchmarks/bench_ffbs.py runs in its quick mode and reports what it measures."""

from __future__ import annotations

import importlib.util
from pathlib import Path

BENCH = Path(__file__).parents[2] / "benchmarks" / "bench_ffbs.py"


def test_bench_ffbs_quick(capsys):
    spec = importlib.util.spec_from_file_location("bench_ffbs", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rows = mod.main(["--quick"])
    assert [r["N"] for r in rows] == [50, 200]
    for r in rows:
        assert r["direct_cpu"] >= 0 and r["rejection_cpu"] >= 0
        assert r["proposals"] >= 1.0  # at least one proposal per draw and step
    assert "CPU:" in capsys.readouterr().out
