"""Property tests of the spec loader and ``cpfw run``: a mutated spec is either valid or refused
before the first cell with a SpecError naming a key of the spec (and the line, from a file); the
command line answers with exactly one stderr line and the documented exit status.
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cpfw.cli import main
from cpfw.harness import Spec, SpecError, validate
from cpfw.harness.spec import TOP_KEYS

PROP = dict(
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

GOOD = {
    "seed": 0,
    "n_runs": 1,
    "model": {"name": "lorenz96", "d_x": 8, "n_obs": 3, "spinup": 0.2},
    "filters": {
        "pf": {"filter": "bootstrap", "N": 6},
        "cpf": {
            "filter": "bootstrap",
            "N": 6,
            "constraint": "barrier",
            "constraint_params": {"p": 4.0},
        },
        "en": {"filter": "enkf", "N": 6},
    },
    "output": {"keep": "metrics"},
}

#: Every leaf and table of GOOD, plus keys that are not there (unknown keys, typos, presets).
PATHS = [
    ("seed",),
    ("n_runs",),
    ("title",),
    ("plugins",),
    ("model",),
    ("model", "name"),
    ("model", "d_x"),
    ("model", "n_obs"),
    ("model", "sigma_y"),
    ("model", "dt_obs"),
    ("model", "scheme"),
    ("model", "h"),
    ("model", "rng"),
    ("model", "typo"),
    ("filters",),
    ("filters", "pf"),
    ("filters", "pf", "filter"),
    ("filters", "pf", "N"),
    ("filters", "pf", "resampler"),
    ("filters", "pf", "kernel"),
    ("filters", "pf", "muu"),
    ("filters", "cpf", "constraint"),
    ("filters", "cpf", "constraint_params"),
    ("filters", "cpf", "constraint_params", "p"),
    ("filters", "cpf", "constraint_params", "as_proposal"),
    ("filters", "cpf", "constraint_params", "mu"),
    ("filters", "en", "filter"),
    ("filters", "en", "constraint"),
    ("filters", "en", "infl"),
    ("output",),
    ("output", "keep"),
    ("output", "particle_times"),
    ("plot",),
    ("extra",),
]

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 12),
    st.sampled_from([2**63, -(2**63)]),
    st.sampled_from([0.0, -1.0, 8.0, 1e300, 1e-300, 1e200, float("inf"), float("nan"), 0.5]),
    st.text(max_size=4),
    st.sampled_from(
        [
            "bootstrap",
            "constrained",
            "enkf",
            "letkf",
            "barrier",
            "truncate_likelihood",
            "rejection",
            "rk4",
            "eulr",
            "systematic",
            "particles",
            "estimates",
            "../../x",
        ]
    ),
)
values = st.one_of(
    scalars,
    st.lists(scalars, max_size=3),  # a sweep (possibly with duplicates such as [8, 8.0])
    st.sampled_from([[8, 8.0], [1, True], {"value": [0, 1]}, {"value": "x"}, {}, {"a": 1}]),
    st.sampled_from(
        [
            {"filter": "enkf", "constraint": "truncate_likelihood"},
            {"filter": "constrained", "muu": 1},
            {"as_proposal": True},
        ]
    ),
)
mutations = st.lists(
    st.tuples(st.sampled_from(["set", "delete"]), st.sampled_from(PATHS), values),
    min_size=1,
    max_size=3,
)


def mutate(spec: dict, ops) -> dict:
    d = copy.deepcopy(spec)
    for op, path, value in ops:
        table = d
        for key in path[:-1]:
            if not isinstance(table, dict):
                break
            table = table.setdefault(key, {})
        else:
            if not isinstance(table, dict):
                continue
            if op == "delete":
                table.pop(path[-1], None)
            else:
                table[path[-1]] = copy.deepcopy(value)
    return d


def has_path(d, dotted: str) -> bool:
    """The dotted key (or its enclosing table, for a required key that is missing) is in ``d``."""
    parts = dotted.split(".")

    def resolve(parts):
        node = d
        for p in parts:
            if not isinstance(node, dict) or p not in node:
                return False
            node = node[p]
        return True

    return resolve(parts) or resolve(parts[:-1])


def check_spec_error(err: SpecError, d) -> None:
    assert err.parameter == "spec" or has_path(d, err.parameter), (err.parameter, str(err))
    assert "\n" not in str(err)


@settings(max_examples=120, **PROP)
@given(ops=mutations)
def test_mutated_spec_dicts_are_valid_or_name_a_key(ops):
    d = mutate(GOOD, ops)
    try:
        spec = Spec.from_dict(d)
        validate(spec)
    except SpecError as err:
        check_spec_error(err, d)
        return
    # valid: every dim of the spec is a sweep given in it, and the spec round-trips
    assert Spec.from_dict(spec.to_dict()).hash == spec.hash


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v) if np.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(d: dict) -> str:
    """A small TOML writer (top-level scalars, then tables; None values are left out)."""
    lines, tables = [], []

    def emit(prefix, table):
        rows, subs = [], []
        for k, v in table.items():
            if v is None:
                continue
            if isinstance(v, dict) and v and all(isinstance(x, dict) for x in v.values()):
                subs.append((f"{prefix}.{k}" if prefix else k, v))
            elif isinstance(v, dict) and prefix == "" and k in TOP_KEYS:
                subs.append((k, v))
            else:
                rows.append(f"{k} = {toml_value(v)}")
        return rows, subs

    rows, subs = emit("", d)
    lines += rows
    while subs:
        name, table = subs.pop(0)
        rows, more = emit(name, table)
        tables.append(f"[{name}]")
        tables += rows
        subs = more + subs
    return "\n".join(lines + tables) + "\n"


@settings(max_examples=60, **PROP)
@given(ops=mutations)
def test_mutated_spec_files_name_the_key_and_the_line(ops):
    d = mutate(GOOD, ops)
    try:
        text = to_toml(d)
        parsed = tomllib.loads(text)
    except (TypeError, tomllib.TOMLDecodeError):
        return  # not expressible in TOML (None inside a list, an object): nothing to load
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "spec.toml"
        path.write_text(text)
        try:
            validate(Spec.from_toml(path))
        except SpecError as err:
            check_spec_error(err, parsed)
            assert "spec.toml" in str(err), str(err)
            if err.parameter != "spec":
                assert "line " in str(err) or "(" in str(err), str(err)


@settings(max_examples=40, **PROP)
@given(raw=st.binary(max_size=60) | st.text(max_size=60))
def test_arbitrary_spec_file_contents(raw):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "spec.toml"
        path.write_bytes(raw if isinstance(raw, bytes) else raw.encode("utf-8"))
        try:
            validate(Spec.from_toml(path))
        except SpecError as err:
            assert "\n" not in str(err)
        else:  # only a complete spec passes, and random bytes are none
            raise AssertionError(f"accepted {raw!r}")


@settings(max_examples=25, **PROP)
@given(ops=mutations)
def test_cpfw_run_on_mutated_specs_one_line_and_status(capsys, ops):
    d = mutate(GOOD, ops)
    try:
        text = to_toml(d)
        tomllib.loads(text)
    except (TypeError, tomllib.TOMLDecodeError):
        return
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "spec.toml"
        spec.write_text(text)
        status = main(
            ["run", str(spec), "--out", str(Path(tmp) / "out"), "--executor", "serial", "--quiet"]
        )
        err = capsys.readouterr().err.strip().splitlines()
        assert status in (0, 1, 2), status
        if status == 0:
            assert err == []
        else:
            assert len(err) == 1, err
            assert err[0].startswith("cpfw: ") and "Traceback" not in err[0]
        if status == 2:  # refused before the first cell: no cell file written
            out = Path(tmp) / "out"
            assert not out.exists() or not list(out.glob("**/*.nc"))


def test_real_cpfw_run_processes_refuse_bad_specs_with_one_line():
    with tempfile.TemporaryDirectory() as tmp:
        for ops, key in [
            ([("set", ("filters", "en", "constraint"), "truncate_likelihood")], "filters.en."),
            ([("set", ("model", "d_x"), [8, 8.0])], "model.d_x"),
        ]:
            spec = Path(tmp) / "spec.toml"
            spec.write_text(to_toml(mutate(GOOD, ops)))
            res = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "cpfw.cli",
                    "run",
                    str(spec),
                    "--out",
                    str(Path(tmp) / "out"),
                    "--executor",
                    "serial",
                    "--quiet",
                ],
                capture_output=True,
                text=True,
                timeout=120,
                env=dict(os.environ),
            )
            assert res.returncode == 2, res.stderr
            err = res.stderr.strip().splitlines()
            assert len(err) == 1 and key in err[0] and "line " in err[0], res.stderr
