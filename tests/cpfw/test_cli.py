import subprocess
import sys

import xarray as xr

from cpfw.cli import main


def test_plugins_command_lists_kinds(capsys):
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    assert "models:" in out and "lorenz96" in out and "euler_maruyama" in out


def test_simulate_writes_netcdf(tmp_path):
    out = tmp_path / "data.nc"
    cmd = [
        sys.executable,
        "-m",
        "cpfw.cli",
        "simulate",
        "--model",
        "lorenz96",
        "--param",
        "d_x=20",
        "--param",
        "n_obs=5",
        "--seed",
        "0",
        "--out",
        str(out),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    with xr.open_dataset(out) as ds:
        assert ds["truth"].shape == (6, 20) and ds["y"].shape == (6, 12)


def test_argument_errors_exit_2_with_one_line(capsys):
    assert (
        main(
            [
                "simulate",
                "--model",
                "lorenz96",
                "--param",
                "d_x=4",
                "--param",
                "d_y=9",
                "--out",
                "x.nc",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "d_y" in err[0]
    assert main(["simulate", "--model", "lorenz96"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0]
    assert main(["simulate", "--model", "nope", "--out", "x.nc"]) == 2
    assert "lorenz96" in capsys.readouterr().err
    assert main(["frobnicate"]) == 2
    assert main([]) == 2
