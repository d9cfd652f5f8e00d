"""``cpfw new plugin NAME``: the skeleton installs, its own tests pass, the harness uses it."""

from __future__ import annotations

import keyword

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from plugin_venv import PluginVenv

from cpfw.cli import main
from cpfw.errors import ParameterError
from cpfw.scaffold import TEMPLATES, render_plugin, write_plugin


def test_cli_writes_every_file(tmp_path, capsys):
    assert main(["new", "plugin", "mylab", "--out", str(tmp_path)]) == 0
    root = tmp_path / "mylab"
    written = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    assert written == sorted(d.format(package="mylab") for d in TEMPLATES.values())
    text = (root / "pyproject.toml").read_text()
    assert "[project.entry-points.cpfw]" in text and 'mylab_model = "mylab.model"' in text
    for p in root.rglob("*"):  # every placeholder was filled
        assert p.is_dir() or "{{" not in p.read_text()
    assert "mylab_ou" in capsys.readouterr().out


def test_bad_names_and_existing_directories_are_refused(tmp_path, capsys):
    for bad in ("1lab", "My-Lab", "class", "cpfw"):
        with pytest.raises(ParameterError, match="name"):
            write_plugin(bad, tmp_path)
    write_plugin("mylab", tmp_path)
    with pytest.raises(ParameterError, match="out"):
        write_plugin("mylab", tmp_path)
    assert main(["new", "plugin", "Bad-Name", "--out", str(tmp_path)]) == 2
    assert "lower-case Python identifier" in capsys.readouterr().err
    assert main(["new"]) == 2


def test_render_substitutes_names():
    files = render_plugin("labx", prefix="lx", dist="labx-cpfw")
    assert 'name = "labx-cpfw"' in files["pyproject.toml"]
    assert '"lx_heun"' in files["labx/scheme.py"]
    assert 'name = "lx_ou"' in files["labx/spec.toml"]


def test_generated_package_installs_and_its_tests_pass(tmp_path):
    root = write_plugin("mylab", tmp_path / "src")
    env = PluginVenv(tmp_path)
    env.install(root)
    listing = env.cpfw("plugins")
    for name in ("mylab_ou", "mylab_heun", "mylab_box"):
        assert f"{name} " in listing and "[mylab (entry point" in listing
    out = env.run(str(env.python), "-m", "pytest", "-v", "-p", "no:cacheprovider", cwd=root)
    assert "5 passed" in out
    # the last one runs the package's spec, which uses the three plugins by name, in the harness
    assert "test_the_spec_runs_in_the_harness PASSED" in out


def _taken_names() -> list[str]:
    import importlib.metadata
    import re
    import sys

    ok = re.compile(r"^[a-z][a-z0-9_]*$")
    names = set(sys.stdlib_module_names) | set(importlib.metadata.packages_distributions())
    names |= {"numpy", "os", "sys", "json", "xarray", "pytest", "setuptools", "pip"}
    return sorted(n for n in names if ok.match(n) and not keyword.iskeyword(n))


@settings(max_examples=40, deadline=None)
@given(name=st.sampled_from(_taken_names()))
def test_names_of_importable_modules_and_distributions_are_refused(tmp_path_factory, name):
    """Property (issue 25, item 2): `cpfw new plugin numpy` (or os, pytest, pip, ...) is refused
    before any file is written; `pip install -e pytest` would replace the user's pytest."""
    out = tmp_path_factory.mktemp("new")
    with pytest.raises(ParameterError, match="is taken: it is"):
        write_plugin(name, out)
    assert not any(out.iterdir())


@pytest.mark.parametrize(
    "name", ["numpy", "os", "sys", "json", "xarray", "pytest", "setuptools", "pip"]
)
def test_the_issue_names_are_refused_by_the_cli(tmp_path, capsys, name):
    assert main(["new", "plugin", name, "--out", str(tmp_path)]) == 2
    assert "is taken" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


@settings(max_examples=10, deadline=None)
@given(suffix=st.text("abcdefghijklmnopqrstuvwxyz0123456789", min_size=6, max_size=10))
def test_fresh_names_are_accepted(tmp_path_factory, suffix):
    name = f"zq{suffix}"
    write_plugin(name, tmp_path_factory.mktemp("new"))
