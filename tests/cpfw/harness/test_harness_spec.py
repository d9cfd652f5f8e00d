"""The experiment spec: TOML and dict forms, sweeps, and errors naming the key and the line."""

import textwrap

import pytest

from cpfw.harness import Spec, SpecError, compare, validate

GOOD = """\
title = "test"
seed = 3
n_runs = 2

[model]
name = "lorenz96"
d_x = [8, 12]
n_obs = 5

[filters.pf]
filter = "bootstrap"
N = 20

[filters.cpf]
filter = "bootstrap"
N = [20, 30]
constraint = "barrier"
constraint_params = {p = [2.0, 4.0]}
"""


def write(tmp_path, text, name="spec.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def error_of(tmp_path, text) -> SpecError:
    p = write(tmp_path, text)
    with pytest.raises(SpecError) as info:
        spec = Spec.from_toml(p)
        validate(spec)
    return info.value


def line_of(text, needle):
    return next(i for i, ln in enumerate(text.splitlines(), 1) if needle in ln)


def test_good_spec_sweeps_and_points(tmp_path):
    spec = Spec.from_toml(write(tmp_path, GOOD))
    validate(spec)
    assert spec.dims == ["d_x", "N", "p"]
    assert spec.model_dims == ["d_x"]
    assert spec.filter_dims("pf") == [] and spec.filter_dims("cpf") == ["N", "p"]
    assert spec.model_points() == [(0,), (1,)]
    assert len(spec.filter_points("cpf")) == 4
    name, params = spec.model_params((1,))
    assert name == "lorenz96" and params == {"d_x": 12, "n_obs": 5}
    assert spec.filter_params("cpf", (1, 0)) == {
        "filter": "bootstrap",
        "N": 30,
        "constraint": "barrier",
        "constraint_params": {"p": 2.0},
    }
    # the dict form is the same spec, with the same hash; the title does not enter the hash
    d = spec.to_dict()
    d["title"] = "another title"
    assert Spec.from_dict(d).hash == spec.hash
    d["seed"] = 4
    assert Spec.from_dict(d).hash != spec.hash


def test_literal_list_is_not_a_sweep():
    spec = Spec(
        model={"name": "lorenz96", "d_x": 8, "n_obs": 3, "observed": {"value": [0, 2, 4]}},
        filters={"pf": {"filter": "bootstrap", "N": 10}},
    )
    assert spec.dims == []
    assert spec.model_params(())[1]["observed"] == [0, 2, 4]
    validate(spec)


@pytest.mark.parametrize(
    "old,new,key,needle",
    [
        ("seed = 3", "sed = 3", "sed", "sed = 3"),
        ("n_runs = 2", 'n_runs = "2"', "n_runs", "n_runs ="),
        ("n_obs = 5", "n_obz = 5", "model.n_obz", "n_obz"),
        ("d_x = [8, 12]", 'd_x = "eight"', "model.d_x", "d_x ="),
        ("d_x = [8, 12]", "d_x = []", "model.d_x", "d_x ="),
        ("N = 20", "N = []", "filters.pf.N", "N = []"),
        ("N = 20", "Nparticles = 20", "filters.pf.Nparticles", "Nparticles"),
        ("N = 20", "N = 0", "filters.pf.N", "N = 0"),
        ("{p = [2.0, 4.0]}", "{q = 4.0}", "filters.cpf.constraint_params.q", "q = 4.0"),
        (
            'filter = "bootstrap"\nN = 20',
            'filter = "no_such"\nN = 20',
            "filters.pf.filter",
            "no_such",
        ),
        ("n_runs = 2", 'n_runs = 2\n[output]\nkeep = "all"', "output.keep", 'keep = "all"'),
    ],
)
def test_bad_specs_name_key_and_line(tmp_path, old, new, key, needle):
    assert old in GOOD
    text = GOOD.replace(old, new, 1)
    err = error_of(tmp_path, text)
    assert err.parameter == key
    assert f"line {line_of(text, needle)}" in str(err), str(err)
    assert "spec.toml" in str(err)


def test_conflicting_sweeps_name_both_places(tmp_path):
    text = GOOD.replace("N = 20", "N = [20, 40]", 1)
    err = error_of(tmp_path, text)
    assert err.parameter == "filters.cpf.N"
    assert f"line {line_of(text, 'N = [20, 30]')}" in str(err)
    assert "filters.pf.N" in str(err) and f"line {line_of(text, 'N = [20, 40]')}" in str(err)


def test_dict_spec_errors_name_the_key():
    with pytest.raises(SpecError) as info:
        Spec(model={"name": "lorenz96", "d_x": []}, filters={"pf": {"filter": "bootstrap"}})
    assert info.value.parameter == "model.d_x" and "empty sweep" in str(info.value)
    with pytest.raises(SpecError) as info:
        compare({"model": {"name": "lorenz96"}, "filters": {}, "runs": 3}, executor="serial")
    assert info.value.parameter == "runs"


def test_invalid_toml_is_a_spec_error(tmp_path):
    with pytest.raises(SpecError, match="not valid TOML"):
        Spec.from_toml(write(tmp_path, "seed = = 3\n"))


# -- refused before the first cell (the spec validator knows without running a filter) ----------
@pytest.mark.parametrize(
    "old,new,key,needle",
    [
        # an ensemble Kalman filter has no weights: no likelihood truncation, no proposal weights
        (
            'filter = "bootstrap"\nN = 20',
            'filter = "enkf"\nN = 20\nconstraint = "truncate_likelihood"',
            "filters.pf.constraint",
            "truncate_likelihood",
        ),
        (
            'filter = "bootstrap"\nN = 20',
            'filter = "etkf"\nN = 20\nconstraint = "barrier"\n'
            "constraint_params = {as_proposal = true}",
            "filters.pf.constraint",
            'constraint = "barrier"',
        ),
        # unknown keys on a preset that forwards **params
        (
            'filter = "bootstrap"\nN = 20',
            'filter = "constrained"\nN = 20\nmuu = 3',
            "filters.pf.muu",
            "muu",
        ),
        # sweeps with the same value twice (8 and 8.0 are one value)
        ("d_x = [8, 12]", "d_x = [8, 8.0]", "model.d_x", "d_x ="),
        ("N = [20, 30]", "N = [20, 20]", "filters.cpf.N", "N = [20, 20]"),
        # unknown scheme and resampler names, also inside a sweep
        ("n_obs = 5", 'n_obs = 5\nscheme = "eulr"', "model.scheme", "eulr"),
        ("n_obs = 5", 'n_obs = 5\nscheme = ["rk4", "nope"]', "model.scheme", "nope"),
        ("N = 20", 'N = 20\nresampler = "sytematic"', "filters.pf.resampler", "sytematic"),
        ("N = 20", 'N = 20\nkernel = "rk5"', "filters.pf.kernel", "rk5"),
        # particle_times beyond n_obs
        (
            "n_runs = 2",
            'n_runs = 2\n[output]\nkeep = "particles"\nparticle_times = [2, 9]',
            "output.particle_times",
            "particle_times",
        ),
        # values that overflow where they are squared or integrated
        ("n_obs = 5", "n_obs = 5\nsigma_y = 1e200", "model.sigma_y", "sigma_y"),
        ("n_obs = 5", "n_obs = 5\nsigma_y = 1e-300", "model.sigma_y", "sigma_y"),
        ("n_obs = 5", "n_obs = 5\ndt_obs = 1e300", "model.dt_obs", "dt_obs"),
        # an unknown plugins module
        ("seed = 3", 'seed = 3\nplugins = ["no_such_module_xyz"]', "plugins", "plugins"),
    ],
)
def test_refused_before_the_first_cell(tmp_path, old, new, key, needle):
    assert old in GOOD
    text = GOOD.replace(old, new, 1)
    err = error_of(tmp_path, text)
    assert err.parameter == key, str(err)
    assert f"line {line_of(text, needle)}" in str(err), str(err)
    assert "spec.toml" in str(err)


def test_refused_specs_write_nothing(tmp_path):
    text = GOOD.replace("N = [20, 30]", "N = [20, 20.0]", 1)
    out = tmp_path / "out"
    with pytest.raises(SpecError):
        compare(write(tmp_path, text), out=out, executor="serial", quiet=True)
    assert not out.exists() or not any(out.iterdir())


def test_distinct_sweep_values_of_different_types_are_kept():
    # a bool is not the number 1, and 8 and 9 differ: no false duplicate
    spec = Spec(
        model={"name": "lorenz96", "d_x": [8, 9], "n_obs": 3},
        filters={"pf": {"filter": "bootstrap", "N": 10}},
    )
    assert spec.sweeps["d_x"].values == (8, 9)
    Spec(
        model={"name": "lorenz96", "d_x": 8, "n_obs": 3},
        filters={"pf": {"filter": "bootstrap", "N": 10, "rot": [True, 1]}},
    )


@pytest.mark.parametrize(
    "make,needle",
    [
        (lambda p: p, "no such file"),
        (lambda p: (p.mkdir(), p)[1], "is a directory"),
        (lambda p: (p.write_bytes(b'title = "\xff"\n'), p)[1], "not UTF-8"),
    ],
)
def test_unreadable_spec_files_are_spec_errors(tmp_path, make, needle):
    path = make(tmp_path / "s.toml")
    with pytest.raises(SpecError, match=needle) as info:
        Spec.from_toml(path)
    assert info.value.parameter == "spec" and str(path) in str(info.value)


def test_unreadable_spec_permission_is_a_spec_error(tmp_path, monkeypatch):
    path = write(tmp_path, GOOD)

    def denied(self):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(type(path), "read_bytes", denied)
    with pytest.raises(SpecError, match="permission denied"):
        Spec.from_toml(path)
