"""`cpfw reproduce erdogan2026 --quick` with no configuration: both figures and the Datasets."""

import json
import subprocess
import sys

import numpy as np

import cpfw
from cpfw.harness import Spec
from cpfw.harness.reproduce import spec_path

PNG = b"\x89PNG\r\n\x1a\n"


def test_shipped_specs_are_valid_and_match_the_paper():
    fig1 = Spec.from_toml(spec_path("erdogan2026_fig1"))
    assert list(fig1.sweeps["d_x"].values) == list(range(50, 401, 50))
    assert fig1.n_runs == 30 and fig1.model["n_obs"] == 100
    assert {k: v["filter"] for k, v in fig1.filters.items()} == {
        "PF": "bootstrap",
        "APF": "auxiliary",
        "CPF": "bootstrap",
    }
    assert fig1.filters["CPF"]["constraint"] == "barrier"
    assert all(f["N"] == 100 for f in fig1.filters.values())
    fig2 = Spec.from_toml(spec_path("erdogan2026_fig2"))
    assert fig2.model["d_x"] == 400 and fig2.output["particle_times"] == [75]
    assert fig2.plot["kde"]["components"] == [1, 10, 50, 60]  # the paper's 1-based names
    assert fig2.plot["kde"]["component_base"] == 1
    names = (
        "erdogan2026_fig1",
        "erdogan2026_fig2",
        "erdogan2026_fig1_quick",
        "erdogan2026_fig2_quick",
    )
    for name in names:  # plugin and parameter names, and a dry build of every model and filter
        cpfw.harness.validate(Spec.from_toml(spec_path(name)))


def test_reproduce_quick_cli(tmp_path):
    out = tmp_path / "repro"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "cpfw.cli",
            "reproduce",
            "erdogan2026",
            "--quick",
            "--out",
            str(out),
            "--check",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    # not a TTY: no bar redrawn with \r, but whole progress lines, the last of each experiment
    # at its end (fig1: 96 cells, fig2: 3), and one summary line over both on stdout
    lines = res.stderr.splitlines()
    assert "\r" not in res.stderr and lines, res.stderr
    assert all(ln.startswith("[") and " cells  done " in ln for ln in lines), res.stderr
    assert any("96/96 cells" in ln for ln in lines) and "3/3 cells" in lines[-1]
    assert f"{out}: 99 cells: 99 computed, 0 skipped (resumed), 0 failed; wall " in res.stdout
    for png in ("fig1_nmse.png", "fig1_rmse.png", "fig2_posteriors.png"):
        data = (out / png).read_bytes()
        assert data[:8] == PNG and len(data) > 10_000, png
    fig1 = cpfw.load(out / "fig1")
    assert fig1["nmse"].dims == ("filter", "run", "d_x")
    assert fig1["rmse"].dims == ("filter", "run", "d_x", "time")
    assert dict(fig1.sizes) == {
        "filter": 3,
        "run": 8,
        "d_x": 4,
        "time": 50,
        "level": 2,  # coverage of the central 50 % and 90 % intervals
        "pit_bin": 10,  # the rank histogram
    }
    assert list(fig1["filter"].values) == ["PF", "APF", "CPF"]
    assert fig1["failed"].sum() == 0
    # the paper's qualitative claim at the largest quick d_x: the barrier CPF tracks, the PF does not
    mean = fig1["nmse"].mean("run").sel(d_x=80)
    assert float(mean.sel(filter="CPF")) < 0.5 * float(mean.sel(filter="PF"))
    fig2 = cpfw.load(out / "fig2")
    assert fig2["nmse"].dims == ("filter", "run") and fig2.sizes["run"] == 1
    kept = cpfw.harness.kept_particles(out / "fig2", run=0)
    assert kept["particles"].shape == (3, 1, 100, 80)
    np.testing.assert_allclose(kept["kept_time"].values, [7.5])
    assert "mean NMSE" in res.stdout and "CPF" in res.stdout
    # --check: the shipped quick spec's [expected] rows all hold (an unperturbed run passes)
    assert "check: 12 rows ok" in res.stdout, res.stdout
    stored = json.loads(fig1.attrs["expected_check"])
    assert stored["status"] == "ok" and len(stored["rows"]) == 12
