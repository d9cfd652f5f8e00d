import importlib.util
from pathlib import Path

import cpfw

EXAMPLE = Path(__file__).parents[2] / "examples" / "custom_model_plugin.py"


def test_custom_model_example_runs_and_filters(tmp_path):
    spec = importlib.util.spec_from_file_location("custom_model_plugin", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    png = tmp_path / "dw.png"
    err = mod.main(["--quick", "--out", str(png)])
    assert png.stat().st_size > 10_000
    # the filter beats the raw observations' error (sigma_y = 0.4) on this model
    assert err < 0.4
    assert "double_well" not in {p.name for p in cpfw.plugins()["models"]}
