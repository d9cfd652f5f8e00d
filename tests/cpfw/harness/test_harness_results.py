"""The results Dataset and the cell files: dims, coords, CF attributes, the seeding rule, load()."""

import io
import json

import numpy as np
import pytest

import cpfw
from cpfw.harness import Spec, kept_particles, make_data, open_cell, read_dir_spec
from cpfw.harness.cells import data_streams
from cpfw.harness.progress import Progress

SPEC = {
    "title": "results test",
    "seed": 7,
    "n_runs": 3,
    "model": {"name": "lorenz96", "d_x": [8, 12], "n_obs": 12},
    "filters": {
        "pf": {"filter": "bootstrap", "N": 30},
        "sys": {"filter": "bootstrap", "N": 30, "resampler": "systematic"},
    },
    "output": {"keep": "particles", "particle_times": [5, 12]},
}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    return out, cpfw.compare(SPEC, out=out, executor="serial")


def test_dims_coords_and_attrs(run):
    out, res = run
    assert res["nmse"].dims == ("filter", "run", "d_x")
    for v in ("rmse", "ess"):
        assert res[v].dims == ("filter", "run", "d_x", "time")
    for v in ("runtime", "failed", "n_collapsed", "error"):
        assert res[v].dims == ("filter", "run", "d_x")
    assert list(res["filter"].values) == ["pf", "sys"]
    assert res["d_x"].values.tolist() == [8, 12] and res["run"].values.tolist() == [0, 1, 2]
    np.testing.assert_allclose(res["time"].values, 0.1 * np.arange(1, 13))
    assert res.attrs["Conventions"].startswith("CF-") and res.attrs["source"].startswith("cpfw ")
    assert res.attrs["title"] == "results test" and "cpfw.compare" in res.attrs["history"]
    assert Spec.from_dict(json.loads(res.attrs["spec"])).hash == res.attrs["spec_hash"]
    assert json.loads(res.attrs["config"])["model"]["d_x"] == [8, 12]
    assert res["nmse"].attrs["units"] == "1" and res["runtime"].attrs["units"] == "s"
    assert np.all(res["runtime"] > 0) and res["failed"].sum() == 0
    ess = res["ess"].values
    assert np.all((ess >= 1 - 1e-9) & (ess <= 30 + 1e-9))


def test_load_round_trips(run):
    out, res = run
    back = cpfw.load(out)
    assert back.equals(cpfw.load(out / "results.nc"))
    for v in ("nmse", "rmse", "ess", "runtime", "failed"):
        assert np.array_equal(back[v].values, res[v].values), v
    assert back.attrs["spec"] == res.attrs["spec"]
    assert list(read_dir_spec(out).filters) == ["pf", "sys"]


def test_cells_hold_estimates_and_match_metrics(run):
    out, res = run
    prev = None
    for run_ in range(3):
        truths = []
        for label in ("pf", "sys"):
            with open_cell(out, label, run=run_, d_x=12) as cell:
                assert cell["mean"].dims == ("time", "state") and cell.sizes["state"] == 12
                assert cell["particles"].shape == (2, 30, 12)  # kept_time, particle, state
                np.testing.assert_allclose(cell["kept_time"].values, [0.5, 1.2])
                nmse = cpfw.nmse(cell["mean"], cell["truth"])
                assert nmse == float(res["nmse"].sel(filter=label, run=run_, d_x=12))
                np.testing.assert_array_equal(
                    cpfw.rmse(cell["mean"], cell["truth"]),
                    res["rmse"].sel(filter=label, run=run_, d_x=12).values,
                )
                truths.append(cell["truth"].values)
        np.testing.assert_array_equal(truths[0], truths[1])  # every filter of a run: same data
        if prev is not None:
            assert not np.array_equal(truths[0], prev)  # data redrawn in every run
        prev = truths[0]


def test_data_follow_the_keyed_seed_rule(run):
    out, res = run
    spec = read_dir_spec(out)
    model, data = make_data(spec, (1,), 2)
    model_ss, sim_ss = data_streams(7, (1,), 2)
    again = cpfw.make_model("lorenz96", d_x=12, n_obs=12, rng=np.random.default_rng(model_ss))
    truth = cpfw.simulate(again, rng=np.random.default_rng(sim_ss))["truth"].values
    np.testing.assert_array_equal(data["truth"].values, truth)
    with open_cell(out, "pf", run=2, d_x=12) as cell:
        np.testing.assert_array_equal(cell["truth"].values, truth[1:])


def test_kept_particles_stack_filters(run):
    out, _ = run
    kept = kept_particles(out, run=1, d_x=8)
    assert kept["particles"].dims == ("filter", "kept_time", "particle", "state")
    assert kept["truth"].dims == ("kept_time", "state")
    w = np.exp(kept["log_weights"].values)
    np.testing.assert_allclose(w.sum(axis=-1), 1.0, rtol=1e-12)


def test_in_memory_run_equals_directory_run(run):
    _, res = run
    mem = cpfw.compare(SPEC, executor="serial")
    for v in ("nmse", "rmse", "ess"):
        assert np.array_equal(mem[v].values, res[v].values)


class FakeTTY(io.StringIO):
    def __init__(self, tty):
        super().__init__()
        self.tty = tty

    def isatty(self):
        return self.tty


def test_progress_bar_on_tty_only():
    tty = FakeTTY(True)
    p = Progress(5, stream=tty)
    p.skip(2)
    p.finish_cell(False)
    p.finish_cell(True)
    p.finish_cell(False)
    p.close()
    last = tty.getvalue().rstrip("\n").split("\r")[-1]
    assert "5/5 cells" in last and "done 3" in last and "skipped 2" in last and "failed 1" in last
    mid = Progress(4, stream=FakeTTY(True))
    mid.finish_cell(False)
    assert "ETA" in mid.line() and "1/4" in mid.line()
    quiet = FakeTTY(True)
    q = Progress(3, stream=quiet, quiet=True)
    q.finish_cell(False)
    q.close()
    assert quiet.getvalue() == ""


def test_progress_lines_in_a_log():
    # not a terminal (nohup, a CI log): whole lines, at most one per interval, and one at the end
    log = FakeTTY(False)
    p = Progress(4, stream=log, interval=3600.0)
    p.skip(1)
    p.finish_cell(False)
    assert log.getvalue() == ""  # the interval has not passed
    p.interval = 0.0
    p.finish_cell(True)
    p.finish_cell(False)
    p.close()
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert lines[0].startswith("[") and "3/4 cells" in lines[0] and "failed 1" in lines[0]
    assert "4/4 cells" in lines[-1] and "done 3" in lines[-1] and "skipped 1" in lines[-1]
    assert len(lines) == 2  # close() after the last cell's line adds no duplicate


def test_progress_in_a_log_from_a_real_run(tmp_path):
    # a run whose stderr is a pipe writes progress lines into it while it runs and at the end
    log = FakeTTY(False)
    spec = {**SPEC, "output": {"keep": "metrics"}}
    cpfw.compare(spec, out=tmp_path, executor="serial", progress_stream=log)
    lines = log.getvalue().splitlines()
    assert lines and "12/12 cells" in lines[-1] and "failed 0" in lines[-1]


def test_cli_run_and_plot(tmp_path, capsys):
    from cpfw.cli import main

    spec = tmp_path / "spec.toml"
    spec.write_text(
        'seed = 1\nn_runs = 2\n[model]\nname = "lorenz96"\nd_x = [8, 10]\nn_obs = 6\n'
        '[filters.pf]\nfilter = "bootstrap"\nN = 20\n'
        '[output]\nkeep = "particles"\nparticle_times = [6]\n'
        "[plot]\nkde = {run = 1, components = [1, 3], component_base = 1}\n"
    )
    out = tmp_path / "out"
    assert main(["run", str(spec), "--out", str(out), "--executor", "serial", "--quiet"]) == 0
    assert "4 cells: 4 computed, 0 skipped (resumed), 0 failed; wall " in capsys.readouterr().out
    assert main(["plot", str(out)]) == 0
    printed = capsys.readouterr().out
    for png in ("nmse.png", "rmse.png", "posteriors.png"):
        assert f"wrote {out / png}" in printed
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    # a bad spec is a one-line error with status 2
    spec.write_text(spec.read_text().replace("n_obs = 6", "n_obs = []"))
    assert main(["run", str(spec), "--out", str(tmp_path / "o2"), "--executor", "serial"]) == 2
    err = capsys.readouterr().err
    assert "model.n_obs" in err and "line 6" in err and "empty sweep" in err
