"""cpfw tune: a known optimum found, a real Lorenz-96 tuning on identical data, resume after
kill -9, a shared RDB study, and one-line errors for a bad [tune] table or a missing Optuna."""

import math
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
import tomllib
import warnings
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import cpfw
from cpfw.cli import main
from cpfw.harness import Spec, SpecError
from cpfw.harness.cells import make_data
from cpfw.tuning.spec import TuneSpec, tuning_spec_path
from cpfw.tuning.study import TuningError

optuna = pytest.importorskip("optuna")  # the tune extra; CI installs it (.ci/run)
import tuning_test_plugin as plugin  # noqa: E402  (tests/support)

PNG = b"\x89PNG\r\n\x1a\n"
SUPPORT = str(Path(__file__).resolve().parents[2] / "support")


def known_spec(trials=40, delay=0.0, **tune):
    """The known-optimum filter on a model that observes both components almost exactly."""
    return {
        "seed": 5,
        "n_runs": 2,
        "plugins": ["tuning_test_plugin"],
        "model": {
            "name": "linear_gaussian",
            "A": {"value": [[-1.0, 0.0], [0.0, -1.0]]},
            "H": {"value": [[1.0, 0.0], [0.0, 1.0]]},
            "R": {"value": [[1e-12, 0.0], [0.0, 1e-12]]},
            "n_obs": 3,
        },
        "filters": {"KO": {"filter": "known_optimum", "a": -3.0, "delay": delay}},
        "tune": {
            "objective": "nmse",
            "trials": trials,
            "seed": 1,
            "params": {
                "a": {"low": -5.0, "high": 5.0},
                "b": {"low": 0.1, "high": 1000.0, "log": True},
                "c": {"choices": ["off", "on"]},
                "n": {"low": 0, "high": 10},
            },
            **tune,
        },
    }


def f_of(row) -> float:
    return plugin.f(float(row["a"]), float(row["b"]), str(row["c"].values), int(row["n"]))


def test_known_optimum_is_found(tmp_path):
    ds = cpfw.tune(known_spec(), out=tmp_path, executor="serial", quiet=True)
    assert ds.sizes["trial"] == 40 and set(ds["state"].values) <= {"COMPLETE", "PRUNED"}
    assert ds["a"].attrs["key"] == "a" and ds["n"].dtype == float
    # trial 0 is the spec's own a = -3 (the baseline), the rest sampled
    assert float(ds["a"][0]) == -3.0
    best = ds.sel(trial=ds.attrs["best_trial"])
    # the plumbing: the objective is the exact f of the parameters the trial reports (y = X
    # up to R = 1e-12, so NMSE = f to ~1e-6)
    done = ds.where(ds["state"] == "COMPLETE", drop=True)
    for i in range(done.sizes["trial"]):
        row = done.isel(trial=i)
        assert float(row["objective"]) == pytest.approx(f_of(row), rel=1e-4, abs=1e-5)
    # the minimum f = 0 at (2, 10, "on", 4) is approached: f < 0.05 means |a - 2| and
    # |log10 b - 1| < 0.23, the right category and |n - 4| <= 2
    assert str(best["c"].values) == "on"
    assert f_of(best) < 0.05
    assert abs(float(best["a"]) - 2) < 0.23 and abs(math.log10(float(best["b"])) - 1) < 0.23
    # pruning happened (the median pruner stops hopeless trials after their first run)
    pruned = ds["state"].values == "PRUNED"
    assert pruned.any() and np.all(ds["n_runs_done"].values[pruned] == 1)
    # outputs: the Dataset on disk, the spec fragment, the figures
    with xr.open_dataset(tmp_path / "tuning.nc") as disk:
        assert disk.sizes["trial"] == 40 and disk.attrs["best_trial"] == ds.attrs["best_trial"]
    # the best trial's lead, paired over runs: 0 against itself, >= 0 for every other trial
    diff = ds["diff_vs_best"].values
    assert diff[ds["trial"].values == best["trial"].values] == 0.0
    assert np.all(diff[ds["state"].values == "COMPLETE"] >= 0.0)
    assert ds.attrs["baseline_trial"] == 0
    text = (tmp_path / "best.toml").read_text()
    assert "# against the baseline (trial 0, the spec's values): nmse " in text
    assert "# against the runner-up (trial " in text
    table = tomllib.loads(text)["filters"]["KO"]
    assert table["filter"] == "known_optimum" and table["delay"] == 0.0
    assert table["a"] == float(best["a"]) and table["c"] == "on" and table["n"] == int(best["n"])
    for name in ("history.png", "params.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG


def test_rerun_with_more_trials_continues_the_study(tmp_path):
    cpfw.tune(known_spec(trials=4), out=tmp_path, executor="serial", quiet=True, plot=False)
    first = xr.open_dataset(tmp_path / "tuning.nc").load()
    again = cpfw.tune(known_spec(trials=4), out=tmp_path, executor="serial", quiet=True, plot=False)
    assert again.sizes["trial"] == 4  # already there: no trial run
    more = cpfw.tune(known_spec(trials=6), out=tmp_path, executor="serial", quiet=True, plot=False)
    assert more.sizes["trial"] == 6
    xr.testing.assert_equal(more["a"].isel(trial=slice(0, 4)), first["a"])
    # another tuning in the same directory is refused, naming what changed
    changed = known_spec(trials=6)
    changed["tune"]["params"]["a"] = {"low": -4.0, "high": 5.0}
    with pytest.raises(cpfw.harness.SpecMismatchError, match="tune|params"):
        cpfw.tune(changed, out=tmp_path, executor="serial", quiet=True, plot=False)


LORENZ = """
seed = 3
n_runs = 2

[model]
name = "lorenz96"
d_x = 40
n_obs = 20
dt_obs = 0.1
h = 0.001
F = 8.0
sigma_x = 0.7071067811865476
sigma_y = 0.7071067811865476
sigma_v = 0.0005

[filters.CPF]
filter = "bootstrap"
N = 50
constraint = "barrier"
constraint_params = {mu = 0.5, k = 5.0, p = 4.0}   # a poor start: the barrier barely acts

[tune]
filter = "CPF"
objective = "nmse"
trials = 8
startup_trials = 4
seed = 0

[tune.params]
"constraint_params.mu" = { low = 0.5, high = 150, log = true }
"constraint_params.k" = { low = 5.0, high = 100.0, log = true }
"""


def test_lorenz96_tuning_beats_a_poor_mu_on_the_same_data(tmp_path):
    path = tmp_path / "l96.toml"
    path.write_text(LORENZ)
    out = tmp_path / "tuned"
    ds = cpfw.tune(path, out=out, executor="processes", max_workers=2, quiet=True, plot=False)
    assert float(ds["mu"][0]) == 0.5 and float(ds["k"][0]) == 5.0  # trial 0: the spec's values
    base = ds["run_objective"].isel(trial=0).values
    best = ds.sel(trial=ds.attrs["best_trial"])
    # well below the start, and in every run: the runs share data and filter random numbers
    assert float(best["objective"]) < 0.5 * float(ds["objective"][0])
    assert np.all(best["run_objective"].values < base)
    # common random numbers: a trial's data do not depend on its parameters ...
    tspec = TuneSpec.from_spec(path)
    for run in range(2):
        _, d0 = make_data(tspec.trial_spec({"constraint_params.mu": 0.5}), (), run)
        _, d1 = make_data(tspec.trial_spec({"constraint_params.mu": 90.0}), (), run)
        assert np.array_equal(d0["truth"].values, d1["truth"].values)
        assert np.array_equal(d0["y"].values, d1["y"].values, equal_nan=True)
    # ... and the spec with best.toml's table reproduces the best trial's NMSE exactly
    table = tomllib.loads((out / "best.toml").read_text())["filters"]["CPF"]
    d = Spec.from_toml(path).to_dict()
    d.pop("tune")
    d["filters"]["CPF"] = table
    again = cpfw.compare(d, executor="serial")
    assert np.array_equal(again["nmse"].sel(filter="CPF").values, best["run_objective"].values)


def _finished_trials(db: Path):
    storage = optuna.storages.RDBStorage(f"sqlite:///{db}")
    (summary,) = optuna.get_all_study_summaries(storage)
    study = optuna.load_study(study_name=summary.study_name, storage=storage)
    return study.get_trials(deepcopy=False)


def _trial_states(db: Path) -> list[str]:
    """The trials' states, read without writing: Optuna's RDBStorage creates the tables it does
    not find, so polling with it while `cpfw tune` creates the study raced it ("table
    version_info already exists" in the tune process). [] while the study is being created."""
    try:
        with closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1.0)) as con:
            return [row[0] for row in con.execute("SELECT state FROM trials")]
    except sqlite3.Error:
        return []


def test_resume_after_kill_9_continues_the_same_study(tmp_path):
    spec_path = tmp_path / "ko.toml"
    spec_path.write_text(
        textwrap.dedent(
            """
            seed = 5
            n_runs = 2
            plugins = ["tuning_test_plugin"]
            [model]
            name = "linear_gaussian"
            A = {value = [[-1.0, 0.0], [0.0, -1.0]]}
            H = {value = [[1.0, 0.0], [0.0, 1.0]]}
            R = {value = [[1e-12, 0.0], [0.0, 1e-12]]}
            n_obs = 3
            [filters.KO]
            filter = "known_optimum"
            a = -3.0
            delay = 0.25
            [tune]
            trials = 10
            seed = 1
            pruner = "none"
            [tune.params]
            a = {low = -5.0, high = 5.0}
            b = {low = 0.1, high = 1000.0, log = true}
            c = {choices = ["off", "on"]}
            n = {low = 0, high = 10}
            """
        )
    )
    out = tmp_path / "study"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([SUPPORT, os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, "-m", "cpfw.cli", "tune", str(spec_path), "--out", str(out)]
    proc = subprocess.Popen(
        cmd + ["--executor", "serial", "--quiet"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    db = out / "study.db"
    before = []
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            if db.exists():
                states = _trial_states(db)
                if states.count("COMPLETE") >= 3 and "RUNNING" in states:
                    os.kill(proc.pid, signal.SIGKILL)
                    break
        proc.wait(timeout=60)
        assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stderr.close()
    before = _finished_trials(db)
    done_before = {t.number: (t.params, t.value) for t in before if t.state.name == "COMPLETE"}
    killed = [t for t in before if t.state.name == "RUNNING"]
    assert 3 <= len(done_before) < 10 and len(killed) == 1
    # resume: the same command, in this process
    assert main(cmd[3:] + ["--executor", "serial", "--quiet"]) == 0
    after = _finished_trials(db)
    by_number = {t.number: t for t in after}
    for number, (params, value) in done_before.items():  # no finished trial lost or changed
        assert by_number[number].state.name == "COMPLETE"
        assert by_number[number].params == params and by_number[number].value == value
    complete = [t for t in after if t.state.name == "COMPLETE"]
    assert len(complete) == 10 > len(done_before)
    # the killed trial is recorded FAIL and rerun once with its parameters (a kill while they
    # were being drawn leaves some of them: the rerun draws the same ones, and the rest)
    k = by_number[killed[0].number]
    assert k.state.name == "FAIL"
    (rerun,) = [t for t in after if t.user_attrs.get("cpfw_retry_of") == k.number]
    assert rerun.state.name == "COMPLETE" and k.params.items() <= rerun.params.items()
    assert set(rerun.params) == {"a", "b", "c", "n"}
    # and the resumed study proposed what an uninterrupted one does (sampler reseeded from
    # the number of finished trials)
    fresh = cpfw.tune(
        known_spec(trials=10, pruner="none"), out=tmp_path / "fresh", executor="serial", quiet=True
    )
    assert [t.params for t in complete] == [
        {
            "a": float(fresh["a"][i]),
            "b": float(fresh["b"][i]),
            "c": str(fresh["c"].values[i]),
            "n": int(fresh["n"][i]),
        }
        for i in range(10)
    ]


def test_shared_storage_url_is_one_study_for_several_processes(tmp_path):
    url = f"sqlite:///{tmp_path / 'shared.db'}"
    first = cpfw.tune(
        known_spec(trials=3),
        out=tmp_path / "m1",
        storage=url,
        executor="serial",
        quiet=True,
        plot=False,
    )
    second = cpfw.tune(
        known_spec(trials=5),
        out=tmp_path / "m2",
        storage=url,
        executor="serial",
        quiet=True,
        plot=False,
    )
    assert first.sizes["trial"] == 3 and second.sizes["trial"] == 5
    xr.testing.assert_equal(second["a"].isel(trial=slice(0, 3)), first["a"])
    assert not (tmp_path / "m2" / "study.db").exists()
    assert second.attrs["storage"] == url


BAD = [
    ('[tune]\nfilter = "CPF"\nobjectiv = "nmse"\n', "tune.objectiv", "unknown key"),
    ('[tune]\nfilter = "XX"\n[tune.params]\nN = {low = 10, high = 20}\n', "tune.filter", "label"),
    (
        '[tune]\nfilter = "CPF"\n[tune.params]\n"constraint_params.muu" = {low = 1.0, high = 2.0}\n',
        "tune.params.constraint_params.muu",
        "not a parameter of constraint 'barrier'",
    ),
    (
        '[tune]\nfilter = "CPF"\n[tune.params]\nNN = {low = 10, high = 20}\n',
        "tune.params.NN",
        "not a parameter of filter 'bootstrap'",
    ),
    (
        '[tune]\nfilter = "CPF"\n[tune.params]\n"constraint_params.mu" = {low = 5.0, high = 1.0}\n',
        "tune.params.constraint_params.mu.high",
        "must be > low",
    ),
    (
        '[tune]\nfilter = "CPF"\n[tune.params]\nconstraint_params.k = {low = 0.0, high = 9.0, log = true}\n',
        "tune.params.constraint_params.k.low",
        "log scale needs low > 0",
    ),
    (
        '[tune]\nfilter = "CPF"\ndirection = "down"\n[tune.params]\nN = {low = 10, high = 20}\n',
        "tune.direction",
        "minimize",
    ),
    ('[tune]\nfilter = "CPF"\n[tune.params]\nN = {choices = []}\n', "tune.params.N.choices", ""),
    ('[tune]\nfilter = "CPF"\n[tune.params]\nN = 5\n', "tune.params.N", "expected a table"),
    (
        '[tune]\nfilter = "CPF"\n[tune.params]\nN = {low = 0, high = 10}\n',
        "tune.params.N.low",
        "N = 0 is refused",
    ),
    (
        '[tune]\nfilter = "CPF"\ntrials = 0\n[tune.params]\nN = {low = 1, high = 2}\n',
        "tune.trials",
        ">= 1",
    ),
    (  # the CPF's number is the evidence of a data-dependent model (docs/tuning.md)
        '[tune]\nfilter = "CPF"\nobjective = "log_evidence_constrained"\n'
        "[tune.params]\nN = {low = 10, high = 20}\n",
        "tune.objective",
        "not comparable across parameter values",
    ),
    (
        '[tune]\nfilter = "CPF"\nobjective = "log_likelihood"\n'
        "[tune.params]\nN = {low = 10, high = 20}\n",
        "tune.objective",
        "records no log_likelihood",
    ),
]
BASE = """seed = 0
[model]
name = "lorenz96"
d_x = 8
n_obs = 5
[filters.CPF]
filter = "bootstrap"
N = 20
constraint = "barrier"
"""


@pytest.mark.parametrize("table,key,words", BAD)
def test_bad_tune_table_names_the_key_and_line(tmp_path, table, key, words):
    path = tmp_path / "bad.toml"
    text = BASE + table
    path.write_text(text)
    with pytest.raises(SpecError) as info:
        cpfw.tune(path, out=tmp_path / "never", executor="serial")
    assert info.value.parameter == key
    assert not (tmp_path / "never").exists()  # raised before any work
    msg = str(info.value)
    assert words in msg and "\n" not in msg
    leaf = key.split(".")[2] if key.startswith("tune.params.") else key.split(".")[-1]
    lines = text.splitlines()
    start = lines.index("[tune]")  # the key's line within the [tune] tables
    line = next(i for i, ln in enumerate(lines, 1) if i > start and ln.lstrip('"').startswith(leaf))
    assert f"{path}, line {line})" in msg


@pytest.mark.parametrize("filt, warns", [("etkf", True), ("bootstrap", False)])
def test_log_likelihood_objective_warns_for_an_approximation(tmp_path, filt, warns):
    """An ensemble filter's Gaussian likelihood is no estimate of log p(y): a loud warning
    before any trial; the bootstrap PF's is one, so none (docs/tuning.md#comparable-objectives)."""
    text = BASE.replace('filter = "bootstrap"', f'filter = "{filt}"').replace(
        'constraint = "barrier"\n', ""
    )
    path = tmp_path / "ll.toml"
    path.write_text(
        text + '[tune]\nfilter = "CPF"\nobjective = "log_likelihood"\ndirection = "maximize"\n'
        "[tune.params]\nN = {low = 10, high = 20}\n"
    )
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        cpfw.tune(path, out=tmp_path / "o", trials=0, executor="serial", quiet=True, plot=False)
    loud = [w for w in seen if "not an estimate of log p(y)" in str(w.message)]
    assert bool(loud) is warns, [str(w.message) for w in seen]
    if warns:
        assert "Gaussian approximation" in str(loud[0].message)


def test_cli_bad_table_is_one_line_naming_the_key(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(BASE + BAD[2][0])
    assert main(["tune", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "tune.params.constraint_params.muu" in err and "line 13)" in err


def test_objective_not_in_the_cells_is_named_after_the_first_cell(tmp_path):
    spec = known_spec(trials=2, objective="crpss")
    with pytest.raises(SpecError, match="tune.objective.*'crpss'.*present: .*nmse.*rmse"):
        cpfw.tune(spec, out=tmp_path, executor="serial", quiet=True, plot=False)


def test_without_optuna_cpfw_tune_says_so_in_one_line(tmp_path, capsys, monkeypatch):
    path = tmp_path / "s.toml"
    path.write_text(BASE + "[tune]\n[tune.params]\nN = {low = 10, high = 20}\n")
    monkeypatch.setitem(sys.modules, "optuna", None)  # import optuna raises ImportError
    assert main(["tune", str(path), "--out", str(tmp_path / "o")]) != 0
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and 'pip install "cpfw[tune]"' in err and "Optuna" in err


def test_shipped_barrier_tuning_specs():
    for quick in (False, True):
        t = TuneSpec.from_spec(tuning_spec_path("erdogan2026-barrier", quick=quick))
        assert t.spec.model["d_x"] == 400 and t.label == "CPF" and t.objective == "nmse"
        mu, k = t.params
        assert (mu.key, mu.low, mu.high, mu.log) == ("constraint_params.mu", 0.5, 150.0, True)
        assert (k.key, k.low, k.high, k.log) == ("constraint_params.k", 5.0, 100.0, True)
        cpfw.harness.validate(t.trial_spec(t.baseline_values()))
    with pytest.raises(cpfw.ParameterError, match="erdogan2026-barrier"):
        tuning_spec_path("nope")


def test_tune_table_is_not_in_the_spec_hash():
    spec = known_spec()
    plain = {k: v for k, v in spec.items() if k != "tune"}
    assert Spec.from_dict(spec).hash == Spec.from_dict(plain).hash
    assert Spec.from_dict(spec).to_dict()["tune"]["trials"] == 40
    with pytest.raises(SpecError) as info:
        Spec.from_dict({**plain, "tune": 3})
    assert info.value.parameter == "tune"


def test_params_figure_places_numeric_choices(tmp_path):
    from cpfw.tuning.plot import objective_vs_params

    ds = xr.Dataset(
        {
            "p": (
                "trial",
                [1.0, 2.0, 2.0],
                {"search_space": '{"kind": "categorical", "choices": [1, 2]}'},
            ),
            "objective": ("trial", [0.5, 0.2, 0.3]),
            "state": ("trial", np.array(["COMPLETE"] * 3, dtype=object)),
        },
        coords={"trial": [0, 1, 2]},
        attrs={"best_trial": 1, "objective": "nmse"},
    )
    fig = objective_vs_params(ds, tmp_path / "p.png")
    offsets = fig.axes[0].collections[0].get_offsets()
    assert offsets[:, 0].tolist() == [0.0, 1.0, 1.0]  # choice positions, not NaN


def test_failed_cells_fail_their_trial_and_the_tuning_goes_on(tmp_path):
    spec = known_spec(trials=8)
    spec["filters"]["KO"]["fail_above"] = 0.0  # every a > 0 raises in batch_filter
    ds = cpfw.tune(spec, out=tmp_path, executor="serial", quiet=True, plot=False)
    failed = ds["state"].values == "FAIL"
    assert np.array_equal(failed, ds["a"].values > 0) and failed.any() and not failed.all()
    assert all("a is above fail_above" in e for e in ds["error"].values[failed])
    assert np.all(np.isnan(ds["objective"].values[failed]))
    assert ds.sizes["trial"] == 8  # failed trials count as finished: the study ends


def test_a_tuning_whose_first_trials_all_fail_stops(tmp_path):
    spec = known_spec(trials=20, baseline=False)
    spec["filters"]["KO"]["fail_above"] = -10.0  # every trial fails
    with pytest.raises(TuningError, match="first 3 trials failed.*fail_above"):
        cpfw.tune(spec, out=tmp_path, executor="serial", quiet=True, plot=False)
    with xr.open_dataset(tmp_path / "tuning.nc") as ds:
        assert ds.sizes["trial"] == 3 and set(ds["state"].values) == {"FAIL"}


def test_shipped_quick_tuning_runs_from_the_cli(tmp_path, capsys):
    # one trial (the paper's mu = 50, k = 100 at d_x = 400, 2 runs of M = 30): the whole
    # --quick tuning is 10 such trials, about 1.5 min on 2 cores
    out = tmp_path / "barrier"
    argv = ["tune", "erdogan2026-barrier", "--quick", "--trials", "1", "--out", str(out)]
    assert main(argv + ["--workers", "2", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "best: trial 0, nmse = " in printed and "[filters.CPF]" in printed
    table = tomllib.loads((out / "best.toml").read_text())["filters"]["CPF"]
    assert table["constraint_params"] == {"mu": 50.0, "k": 100.0, "p": 4.0}
    with xr.open_dataset(out / "tuning.nc") as ds:
        nmse = ds["run_objective"].values[0]
    assert np.all((0 < nmse) & (nmse < 0.5))  # the CPF tracks at d_x = 400 (PF: NMSE ~ 1)


def test_recover_reruns_a_trial_killed_while_drawing_its_parameters_with_none_fixed():
    from cpfw.tuning.study import _recover

    study = optuna.create_study(storage=optuna.storages.InMemoryStorage())
    whole = study.ask()  # killed after drawing both parameters
    whole.suggest_float("a", 0.0, 1.0)
    whole.suggest_int("n", 0, 10)
    part = study.ask()  # killed after drawing "a" only
    part.suggest_float("a", 0.0, 1.0)
    assert _recover(study, optuna, {"a", "n"}) == [whole.number, part.number]
    waiting = study.get_trials(states=(optuna.trial.TrialState.WAITING,))
    fixed = {t.user_attrs["cpfw_retry_of"]: t.system_attrs["fixed_params"] for t in waiting}
    assert fixed == {whole.number: whole.params, part.number: {}}
    assert all(t.state.name == "FAIL" for t in study.get_trials() if t.number <= part.number)


def test_tune_pool_batches_small_cells_with_the_serial_numbers(tmp_path, monkeypatch):
    """cpfw tune's process pool gets the small cells of a trial in batches, as compare's does
    (cell_batches: 16 cells on one worker, 2 to a task), and every trial's per-run objectives
    are the serial tuning's, bit for bit (issue 23, item 3)."""
    from cpfw.harness import executors

    spec = known_spec(trials=2)
    spec["n_runs"] = 16
    tasks = []
    make_pool = executors.process_pool

    def counted_pool(*args, **kw):
        pool = make_pool(*args, **kw)
        submit = pool.submit

        def counted(fn, *a, **k):
            if fn is executors.run_cells_stored:
                tasks.append(len(a[1]))  # the keys of the task
            return submit(fn, *a, **k)

        pool.submit = counted
        return pool

    monkeypatch.setattr(executors, "process_pool", counted_pool)
    pooled = cpfw.tune(
        spec, out=tmp_path / "p", executor="processes", max_workers=1, quiet=True, plot=False
    )
    serial = cpfw.tune(spec, out=tmp_path / "s", executor="serial", quiet=True, plot=False)
    assert sum(tasks) == 2 * 16 and max(tasks) == 2 and len(tasks) == 2 * 8
    assert list(pooled["state"].values) == list(serial["state"].values) == ["COMPLETE"] * 2
    np.testing.assert_array_equal(pooled["run_objective"].values, serial["run_objective"].values)
    assert np.unique(serial["run_objective"].values).size > 2  # the runs differ
