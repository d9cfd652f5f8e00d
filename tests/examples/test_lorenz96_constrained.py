import importlib.util
from pathlib import Path

import cpfw

EXAMPLE = Path(__file__).parents[2] / "examples" / "lorenz96_constrained.py"


def test_lorenz96_constrained_example_quick(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("lorenz96_constrained", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    png = tmp_path / "l96.png"
    res = mod.main(["--quick", "--out", str(png)])
    assert png.stat().st_size > 20_000
    has_apf = "auxiliary" in {p.name for p in cpfw.plugins()["filters"]}
    assert ("APF" in res) == has_apf
    assert set(res) >= {"bootstrap PF", "barrier CPF p=8", "barrier CPF p=4"}
    # d_x = 20, M = 30: every filter is finite and the CPF tracks closely
    assert res["barrier CPF p=8"] < 0.1 and res["barrier CPF p=4"] < 0.1
    assert all(v == v for v in res.values())
    assert "NMSE" in capsys.readouterr().out
