"""A clean install in the README's order: ``pip install .``, a run that JIT-compiles, then
``pip install -e .`` leaves a working editable install (docs/architecture.md#storage).

numba's ``cache=True`` used to write ``*.nbi``/``*.nbc`` files into the installed package; pip left
that folder behind when it swapped the install, Python took it for a namespace package and the
built-in models vanished (``cpfw plugins`` printed ``models: (none)`` and exited 0).

The fresh virtualenv sees the dependencies of the interpreter running the tests (numpy, numba, pip,
setuptools, wheel, ...) through symbolic links in one folder named by a ``.pth`` file, with every
cpfw file left out, so only the installs made here provide cpfw. No network: ``--no-index
--no-deps --no-build-isolation``.
"""

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

PROPAGATE = """
import numpy as np
import cpfw
model = cpfw.make_model("lorenz96", d_x=8, n_obs=2, rng=0)
kernel = cpfw.make_kernel("euler_maruyama", model)
x = kernel.propagate(np.ones((4, 8)), 0.0, 0.05, np.random.default_rng(0))
assert x.shape == (4, 8) and np.isfinite(x).all()
import cpfw_plugins.models._lorenz96_numba as k
print(k.__file__)
"""

BUILD = """
import cpfw, cpfw_plugins.models
model = cpfw.make_model("lorenz96", d_x=8, n_obs=2, rng=0)
assert model.d_x == 8
print(cpfw_plugins.models.__file__)
"""

_SKIP = ("cpfw", "cpfw_plugins", "__pycache__", "__editable__")


def _declares_cpfw_plugins(item: Path) -> bool:
    """Whether ``item`` is the dist-info of a distribution with ``cpfw`` entry points: a
    third-party plugin (``cpfw new plugin tamed && pip install -e tamed``). Its editable ``.pth``
    is not linked, so in the fresh venv its entry point would name a module that does not import
    (a PluginLoadWarning, an error under ``-W error``); the fresh venv must see cpfw alone."""
    if not item.name.endswith(".dist-info"):
        return False
    try:
        text = (item / "entry_points.txt").read_text(encoding="utf-8")
    except OSError:
        return False
    return any(line.strip() == "[cpfw]" for line in text.splitlines())


def _dependency_dir(root: Path) -> Path:
    """A folder of links to everything importable from this interpreter's site folders, less cpfw."""
    deps = root / "deps"
    deps.mkdir()
    for entry in sys.path:
        p = Path(entry)
        if not (p.is_dir() and p.name in ("site-packages", "dist-packages")):
            continue
        for item in p.iterdir():
            name = item.name
            if (
                name.endswith(".pth")
                or name.split("-")[0].split(".")[0] in _SKIP
                or name.startswith(_SKIP)
                or (deps / name).exists()
                or _declares_cpfw_plugins(item)
            ):
                continue
            (deps / name).symlink_to(item)
    return deps


def _venv(root: Path) -> Path:
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    purelib = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    Path(purelib, "_cpfw_test_deps.pth").write_text(f"{_dependency_dir(root)}\n")
    return py


def _run(cmd, env, **kw):
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600, **kw)
    assert res.returncode == 0, f"{cmd}\n{res.stdout}\n{res.stderr}"
    return res


@pytest.mark.skipif(sysconfig.get_platform().startswith("win"), reason="POSIX venv layout")
def test_pip_install_then_jit_then_editable_keeps_the_plugins(tmp_path):
    src = tmp_path / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "*.nbi", "*.nbc")
    for name in ("cpfw", "plugins"):
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    py = _venv(tmp_path)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "PYTHON", "PIP_"))}
    env.update(XDG_CACHE_HOME=str(tmp_path / "user-cache"), PIP_DISABLE_PIP_VERSION_CHECK="1")
    pip = [str(py), "-m", "pip", "install", "-q", "--no-index", "--no-deps", "--no-build-isolation"]

    _run([*pip, str(src)], env, cwd=tmp_path)
    out = _run([str(py), "-c", PROPAGATE], env, cwd=tmp_path).stdout
    installed = Path(out.strip().splitlines()[-1]).parents[1]  # site-packages/cpfw_plugins
    assert "site-packages" in str(installed) and src not in installed.parents
    site = installed.parent
    stray = [p for p in site.rglob("*") if p.suffix in (".nbi", ".nbc")]
    assert not stray, f"numba wrote into the installed package: {stray}"
    assert list((tmp_path / "user-cache" / "cpfw" / "numba").rglob("*.nbi"))

    _run([*pip, "-e", str(src)], env, cwd=tmp_path)
    assert not (site / "cpfw_plugins").exists()  # nothing of the old install is left
    out = _run([str(py), "-W", "error", "-c", BUILD], env, cwd=tmp_path).stdout
    assert Path(out.strip()).parent == src / "plugins" / "models"  # the editable checkout
    res = _run([str(py), "-W", "error", "-m", "cpfw.cli", "plugins"], env, cwd=tmp_path)
    models = res.stdout.split("models:")[1].split("schemes:")[0]
    assert "lorenz96" in models and "linear_gaussian" in models and "(none)" not in models
