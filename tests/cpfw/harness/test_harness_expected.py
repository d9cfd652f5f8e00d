"""Expected scores of a spec: the [expected] table, --check (ok / DRIFT, exit 1) and --update-expected."""

import json
import textwrap
import tomllib

import numpy as np
import pytest
import xarray as xr

import cpfw
from cpfw.cli import main
from cpfw.harness import Spec, SpecError
from cpfw.harness.expected import (
    NEW_BLOCK_COMMENT,
    Row,
    check,
    expected_table,
    render_block,
    replace_block,
)
from cpfw.harness.reproduce import spec_path

BASE = """\
# a comment that must survive a rewrite
seed = 3
n_runs = 3

[model]
name = "lorenz96"
d_x = [8, 12]   # swept
n_obs = 5

[filters.pf]
filter = "bootstrap"
N = 20

[filters.cpf]
filter = "bootstrap"
N = 20
constraint = "barrier"
"""

EXPECTED = """\
[expected]
cpfw = "0.1.0"
date = "2026-12-14"
runs = 3
k_se = 4.0
floor = 0.05
d_x = [8, 12]
nmse.pf = [1.0, 1.1]
nmse.cpf = [0.1, 0.2]
tol.pf = [0.2, 0.2]
tol.cpf = [0.05, 0.05]
"""


def spec_of(tmp_path, text) -> Spec:
    p = tmp_path / "spec.toml"
    p.write_text(textwrap.dedent(text))
    return Spec.from_toml(p)


def line_of(text, needle):
    return next(i for i, ln in enumerate(text.splitlines(), 1) if needle in ln)


def test_expected_table_is_read_and_does_not_enter_the_hash(tmp_path):
    with_exp = spec_of(tmp_path, BASE + "\n" + EXPECTED)
    without = spec_of(tmp_path, BASE)
    assert with_exp.expected["nmse"] == {"pf": [1.0, 1.1], "cpf": [0.1, 0.2]}
    assert with_exp.expected["d_x"] == [8, 12] and with_exp.expected["k_se"] == 4.0
    assert without.expected == {}
    assert (
        with_exp.hash == without.hash
    )  # the numbers do not depend on what they are expected to be
    # the experiment's record (spec.json, the results' spec attribute) does not carry the table
    assert with_exp.to_dict() == without.to_dict()


@pytest.mark.parametrize(
    "old,new,key,needle",
    [
        ("nmse.cpf = [0.1, 0.2]", "nmse.cpg = [0.1, 0.2]", "expected.nmse.cpg", "nmse.cpg"),
        ("d_x = [8, 12]\nnmse", "d_x = [8, 99]\nnmse", "expected.d_x", "d_x = [8, 99]"),
        ("d_x = [8, 12]\nnmse", "N = [8, 12]\nnmse", "expected.N", "N = [8, 12]"),
        ("nmse.pf = [1.0, 1.1]", "nmse.pf = [1.0]", "expected.nmse.pf", "nmse.pf"),
        ("tol.cpf = [0.05, 0.05]", "tol.cpf = [0.05, -1.0]", "expected.tol.cpf", "tol.cpf"),
        ("tol.cpf = [0.05, 0.05]\n", "", "expected.tol", "[expected]"),
        ("k_se = 4.0\n", "", "expected.k_se", "[expected]"),
        ('date = "2026-12-14"', 'date = "14 Dec"', "expected.date", "date ="),
        ("floor = 0.05", "floor = 0.05\nfoo = 1", "expected.foo", "foo = 1"),
        ("d_x = [8, 12]\n", "", "expected", "[expected]"),
    ],
)
def test_bad_expected_tables_name_key_and_line(tmp_path, old, new, key, needle):
    exp = EXPECTED.replace(old, new, 1)
    assert exp != EXPECTED
    text = BASE + "\n" + exp
    with pytest.raises(SpecError) as info:
        spec_of(tmp_path, text)
    assert info.value.parameter == key, str(info.value)
    assert f"line {line_of(text, needle)}" in str(info.value), str(info.value)


def fake_results(nmse_by_filter: dict, d_x=(8, 12)) -> xr.Dataset:
    """A results-shaped Dataset: nmse (filter, run, d_x) from per-run numbers."""
    labels = list(nmse_by_filter)
    nmse = np.stack([np.asarray(nmse_by_filter[k], dtype=float) for k in labels])
    return xr.Dataset(
        {
            "nmse": (("filter", "run", "d_x"), nmse),
            "failed": (("filter", "run", "d_x"), np.zeros(nmse.shape, dtype=np.int8)),
        },
        coords={"filter": labels, "run": np.arange(nmse.shape[1]), "d_x": list(d_x)},
    )


def test_table_tolerance_is_k_standard_errors_with_a_floor(tmp_path):
    spec = spec_of(tmp_path, BASE)
    pf = [[1.0, 1.1], [1.2, 1.1], [1.4, 1.1]]  # d_x = 8: SE = 0.2 / sqrt(3); d_x = 12: SE = 0
    cpf = [[0.1, 0.2], [0.1, 0.2], [0.1, 0.2]]
    ds = fake_results({"pf": pf, "cpf": cpf})
    table = expected_table(spec, ds, on="2026-01-02", version="9.9")
    assert table["cpfw"] == "9.9" and table["date"] == "2026-01-02" and table["d_x"] == [8, 12]
    np.testing.assert_allclose(table["nmse"]["pf"], [1.2, 1.1])
    se = 0.2 / np.sqrt(3)
    assert table["tol"]["pf"][0] == pytest.approx(4 * se, rel=1e-2)
    assert table["tol"]["pf"][0] >= 4 * se  # rounded up, never down
    assert table["tol"]["pf"][1] == pytest.approx(0.05 * 1.1)  # no spread: the floor
    assert table["tol"]["cpf"] == pytest.approx([0.005, 0.01])
    # a run measured again: the same numbers pass, a moved one drifts on its row only
    spec = Spec.from_dict({**spec.to_dict(), "expected": table})
    assert all(r.ok for r in check(spec, ds))
    cpf_moved = [[0.1, 0.3], [0.1, 0.3], [0.1, 0.3]]
    rows = check(spec, fake_results({"pf": pf, "cpf": cpf_moved}))
    assert [(r.label, r.value) for r in rows if not r.ok] == [("cpf", 12)]
    # a failed run (NaN) is a drift, and no table is measured from it
    assert not Row("pf", 8, float("nan"), 1.0, 0.1).ok
    bad = fake_results({"pf": pf, "cpf": cpf})
    bad["failed"][:] = 1
    with pytest.raises(cpfw.ParameterError, match="failed"):
        expected_table(spec, bad)


def test_replace_block_keeps_the_rest_of_the_file():
    tail = '\n# about the plot\n[plot]\nnmse_vs = "d_x"  # keep me\n'
    text = BASE + "\n# why these numbers\n" + EXPECTED + tail
    new = EXPECTED.replace("nmse.pf = [1.0, 1.1]", "nmse.pf = [2.0, 2.1]")
    out = replace_block(text, new)
    assert out == BASE + "\n# why these numbers\n" + new + tail
    assert replace_block(out, EXPECTED) == text
    # no table yet: appended after a comment, nothing else changes
    appended = replace_block(BASE, EXPECTED)
    assert appended == BASE + "\n" + NEW_BLOCK_COMMENT + EXPECTED
    assert tomllib.loads(appended)["expected"]["nmse"]["cpf"] == [0.1, 0.2]
    # the rendered block reads back as the table it was rendered from
    table = tomllib.loads(EXPECTED)["expected"]
    assert tomllib.loads(render_block(table))["expected"] == table


# -- the mechanism end to end, on a reduced copy of the shipped quick spec -----------------------
def reduced_quick_text(mu: float = 50.0) -> str:
    """The shipped quick spec at d_x = 40 only, n_obs = 30, 3 runs, without its [expected] table."""
    text = spec_path("erdogan2026_fig1_quick").read_text(encoding="utf-8")
    text = text.split(NEW_BLOCK_COMMENT)[0].rstrip("\n") + "\n"
    for old, new in [
        ("d_x = [20, 40, 60, 80]", "d_x = [40]"),
        ("n_obs = 50", "n_obs = 30"),
        ("n_runs = 8", "n_runs = 3"),
        ("mu = 50.0", f"mu = {mu!r}"),
    ]:
        assert old in text
        text = text.replace(old, new)
    assert "[expected]" not in text
    return text


def cli(*args) -> list[str]:
    return ["run", *map(str, args), "--executor", "serial", "--quiet"]


@pytest.fixture(scope="module")
def reduced(tmp_path_factory):
    """A reduced spec with an [expected] table written by --update-expected from a first run."""
    root = tmp_path_factory.mktemp("expected")
    path = root / "quick_reduced.toml"
    text = reduced_quick_text()
    path.write_text(text, encoding="utf-8")
    return root, path, text


def test_update_expected_writes_only_the_table(reduced, capsys):
    root, path, text = reduced
    assert main(cli(path, "--out", root / "first", "--update-expected")) == 0
    diff = capsys.readouterr().out
    assert "+[expected]" in diff and "+nmse.CPF = [" in diff
    new = path.read_text(encoding="utf-8")
    assert new.startswith(text)  # comments and layout above the table are untouched
    exp = Spec.from_toml(path).expected
    assert set(exp["nmse"]) == {"PF", "APF", "CPF"} and exp["d_x"] == [40]
    assert exp["cpfw"] == cpfw.__version__
    # rewriting from the same run changes nothing but could (the date is today's either way)
    assert main(cli(path, "--out", root / "first", "--update-expected")) == 0
    assert "unchanged" in capsys.readouterr().out
    assert path.read_text(encoding="utf-8") == new


def test_check_passes_on_a_rerun_and_fails_only_on_the_perturbed_row(reduced, capsys):
    root, path, _ = reduced
    if "[expected]" not in path.read_text(encoding="utf-8"):
        assert main(cli(path, "--out", root / "first", "--update-expected")) == 0
    capsys.readouterr()
    # a fresh, unperturbed run: every row ok, exit 0, the comparison in results.nc's attrs
    assert main(cli(path, "--out", root / "again", "--check")) == 0
    out = capsys.readouterr().out
    assert "check: 3 rows ok" in out
    stored = json.loads(cpfw.load(root / "again").attrs["expected_check"])
    assert stored["status"] == "ok" and len(stored["rows"]) == 3
    # the barrier's mu = 1: the CPF row drifts, PF and APF (same data, own streams) stay ok
    perturbed = root / "mu1.toml"
    perturbed.write_text(path.read_text().replace("mu = 50.0", "mu = 1.0"), encoding="utf-8")
    assert main(cli(perturbed, "--out", root / "mu1", "--check")) == 1
    captured = capsys.readouterr()
    rows = [ln.split() for ln in captured.out.splitlines()]
    status = {r[0]: r[-1] for r in rows if r and r[0] in ("PF", "APF", "CPF")}
    assert status == {"PF": "ok", "APF": "ok", "CPF": "DRIFT"}, captured.out
    assert "DRIFT in 1 of 3 rows" in captured.err and "CPF 40" in captured.err
    stored = json.loads(cpfw.load(root / "mu1").attrs["expected_check"])
    assert stored["status"] == "drift"
    assert [r["filter"] for r in stored["rows"] if r["status"] == "DRIFT"] == ["CPF"]


def test_check_without_expected_is_a_usage_error(tmp_path, capsys):
    p = tmp_path / "spec.toml"
    p.write_text(BASE)
    assert main(cli(p, "--out", tmp_path / "out", "--check")) == 2
    err = capsys.readouterr().err
    assert "no [expected] table" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()  # refused before any work


def test_shipped_fig1_specs_expect_every_filter_and_d_x():
    for name in ("erdogan2026_fig1", "erdogan2026_fig1_quick"):
        spec = Spec.from_toml(spec_path(name))
        exp = spec.expected
        assert exp, f"{name} has no [expected] table"
        assert exp["d_x"] == list(spec.sweeps["d_x"].values)
        assert list(exp["nmse"]) == list(spec.filters) == list(exp["tol"])
        assert exp["k_se"] == 4.0


def test_reproduce_checks_and_updates_the_fig1_specs_only():
    from argparse import Namespace

    from cpfw.harness.cli import _expected_specs

    for quick in (True, False):
        for checking, update in ((True, False), (False, True)):
            args = Namespace(
                experiment="erdogan2026", quick=quick, check=checking, update_expected=update
            )
            found = _expected_specs(args)
            assert list(found) == ["fig1"]  # Fig. 2 is one run: no spread, no table
            path, spec = found["fig1"]
            assert path == spec_path("erdogan2026_fig1" + ("_quick" if quick else ""))
            assert spec.n_runs >= 2


def test_table_from_the_finished_runs_of_a_directory_read_only(reduced, tmp_path):
    import shutil

    from cpfw.harness.expected import finished_results, update_spec_file

    root, path, _ = reduced
    if not (root / "first" / "results.nc").exists():
        assert main(cli(path, "--out", root / "first")) == 0
    spec = Spec.from_toml(path)
    partial = tmp_path / "partial"
    shutil.copytree(root / "first", partial)
    for cell in (partial / "cells").glob("CPF__run0002__*.nc"):  # run 2 not finished
        cell.unlink()
    before = {p: p.stat().st_mtime_ns for p in partial.rglob("*")}
    ds, complete = finished_results(partial, spec)
    assert complete == 2
    assert {p: p.stat().st_mtime_ns for p in partial.rglob("*")} == before  # nothing written
    copy = tmp_path / "spec.toml"
    copy.write_text(path.read_text(encoding="utf-8"), encoding="utf-8")
    update_spec_file(copy, spec, ds, runs=complete)
    two = Spec.from_toml(copy)
    assert two.expected["runs"] == 2
    # a complete run is compared on the same runs 0..1: on this machine, exactly
    full = cpfw.load(root / "first")
    rows = check(two, full)
    assert all(r.ok for r in rows)
    assert [round(r.measured, 4) for r in rows] == [
        round(float(full["nmse"].sel(filter=r.label).isel(run=slice(0, 2)).mean()), 4) for r in rows
    ]
    with pytest.raises(cpfw.ParameterError, match="runs"):
        update_spec_file(copy, spec, ds, runs=1)


def test_the_quick_check_sees_a_weak_barrier_on_every_cpf_row(tmp_path):
    # The shipped quick table (CI's `reproduce --quick --check`) must see a CPF regression: the
    # barrier at mu = 1 instead of 50, on the same data and the same filter streams (label CPF),
    # drifts on every d_x row; the unperturbed rows pass in CI's own run of the check.
    text = spec_path("erdogan2026_fig1_quick").read_text(encoding="utf-8")
    keep = []
    skip = False
    for line in text.splitlines():
        if line.startswith("[filters.PF]") or line.startswith("[filters.APF]"):
            skip = True
        elif line.startswith("["):
            skip = False
        if skip or line.startswith(("nmse.PF", "nmse.APF", "tol.PF", "tol.APF")):
            continue
        keep.append(line)
    perturbed = "\n".join(keep).replace("mu = 50.0", "mu = 1.0")
    assert "mu = 1.0" in perturbed and "[filters.PF]" not in perturbed
    spec = spec_of(tmp_path, perturbed)
    assert list(spec.filters) == ["CPF"]
    res = cpfw.compare(spec, executor="serial", quiet=True)
    rows = check(spec, res)
    assert len(rows) == 4 and all(r.label == "CPF" for r in rows)
    assert all(not r.ok for r in rows), rows
    # the table: every CPF tolerance is below 0.7 of its NMSE (the 4-run table's were 0.56-0.97,
    # about the value itself); mu = 1 lands more than 4 tolerances above every row
    assert all(r.tol < 0.7 * r.expected for r in rows), rows
    assert all(r.measured > r.expected + 4 * r.tol for r in rows), rows
