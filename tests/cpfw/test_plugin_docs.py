"""``cpfw plugins --long``: every plugin's parameters with defaults and one line each."""

from __future__ import annotations

from cpfw_plugins.models.gbm import GBM
from cpfw_plugins.models.user_sde import UserSDE

from cpfw.cli import main
from cpfw.plugin_docs import describe_parameters


def test_parameters_from_numpydoc_and_signature():
    docs = {d.name: d for d in describe_parameters(UserSDE)}
    assert docs["drift"].default == "required" and "vectorised" in docs["drift"].line
    assert docs["obs_noise"].default == "'gaussian'" and "density" in docs["obs_noise"].line
    assert docs["dt_obs"].default == "0.1" and "grid" in docs["dt_obs"].line  # "dt_obs, n_obs"
    assert "model" not in docs
    gbm = {d.name: d for d in describe_parameters(GBM)}
    assert gbm["mu"].default == "1.5" and gbm["h"].line == "float"  # from the annotation


def test_cli_plugins_long(capsys):
    assert main(["plugins", "--long"]) == 0
    out = capsys.readouterr().out
    assert "user_sde" in out and "milstein" in out and "sra1" in out
    lines = out.splitlines()
    i = next(k for k, line in enumerate(lines) if line.strip().startswith("barrier "))
    block = "\n".join(lines[i + 1 : i + 12])
    assert "mu = 50.0" in block and "Barrier strength" in block
    assert main(["plugins"]) == 0
    assert "mu = 50.0" not in capsys.readouterr().out
