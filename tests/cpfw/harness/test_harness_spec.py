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
