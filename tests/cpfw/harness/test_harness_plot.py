"""``cpfw plot`` on experiment directories: a figure for every spec shape, titles that say where.

A spec without a sweep gets its NMSE per filter (every run); several sweep dims and no
``[plot] nmse_vs`` are said on stderr rather than passed over in silence; the RMSE title names a
fixed d_x and the number of runs in the singular or plural as it is.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import cpfw  # noqa: E402
from cpfw.cli import main  # noqa: E402
from cpfw.harness.reproduce import plot_dir  # noqa: E402


def spec(model: dict, n_runs: int = 2, filters: dict | None = None) -> dict:
    return {
        "seed": 3,
        "n_runs": n_runs,
        "model": {"name": "lorenz96", "n_obs": 5, **model},
        "filters": filters or {"PF": {"filter": "bootstrap", "N": 20}},
        "output": {"keep": "metrics"},
    }


def test_no_sweep_draws_nmse_per_filter(tmp_path, capsys):
    out = tmp_path / "one"
    cpfw.compare(spec({"d_x": 8}, n_runs=1), out=out, executor="serial", quiet=True)
    assert main(["plot", str(out)]) == 0
    printed = capsys.readouterr()
    assert (out / "nmse.png").read_bytes()[:4] == b"\x89PNG"
    assert f"wrote {out / 'nmse.png'}" in printed.out
    assert printed.err == ""


def test_several_sweeps_without_nmse_vs_are_said(tmp_path, capsys):
    out = tmp_path / "two"
    s = spec({"d_x": [8, 10]}, filters={"PF": {"filter": "bootstrap", "N": [10, 20]}})
    cpfw.compare(s, out=out, executor="serial", quiet=True)
    assert main(["plot", str(out)]) == 0
    err = capsys.readouterr().err
    assert not (out / "nmse.png").exists()
    assert "no nmse.png: the spec sweeps d_x, N; set [plot] nmse_vs" in err


def test_rmse_title_names_a_fixed_d_x_and_one_run(tmp_path, monkeypatch):
    out = tmp_path / "fixed"
    cpfw.compare(spec({"d_x": 8}, n_runs=1), out=out, executor="serial", quiet=True)
    seen = {}
    real = cpfw.plot.rmse_vs_time

    def spy(ds, **kw):
        fig = real(ds, **kw)
        seen["title"] = fig.axes[0].get_title()
        seen["legend"] = [t.get_text() for t in fig.legends[0].get_texts()]
        return fig

    monkeypatch.setattr(cpfw.plot, "rmse_vs_time", spy)
    plot_dir(out)
    assert "d_x = 8" in seen["title"] and "1 run)" in seen["title"]
    assert not any("1 runs" in t for t in seen["legend"])
