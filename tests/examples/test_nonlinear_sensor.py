import importlib.util
from pathlib import Path

EXAMPLE = Path(__file__).parents[2] / "examples" / "nonlinear_sensor.py"


def test_nonlinear_sensor_example_quick(capsys):
    """d_x = 20, M = 30, two runs: in every run the barrier CPF tracks (NMSE < 0.15) and the
    bootstrap PF does at least twice as badly."""
    spec = importlib.util.spec_from_file_location("nonlinear_sensor", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod.main(["--quick"])
    assert len(res["barrier CPF"]) == len(res["bootstrap PF"]) == 2
    for pf, cpf in zip(res["bootstrap PF"], res["barrier CPF"], strict=True):
        assert cpf < 0.15
        assert pf > 2 * cpf
    assert "NMSE per run" in capsys.readouterr().out
