"""numba's disk cache goes to NUMBA_CACHE_DIR or the per-user cache folder, never into the
installed package (docs/architecture.md#storage)."""

import os
import subprocess
import sys
from pathlib import Path

import cpfw_plugins.models as models_pkg

from cpfw._jitcache import cache_dir

RUN_KERNEL = """
import numpy as np
from cpfw_plugins.models._lorenz96_numba import l96_drift_numba
print(l96_drift_numba(np.ones((2, 8)), 8.0).sum())
"""


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    env.update(extra)
    return env


def _cache_files(root):
    return sorted(p for p in Path(root).rglob("*") if p.suffix in (".nbi", ".nbc"))


def test_cache_dir_rules(monkeypatch, tmp_path):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    assert cache_dir() == tmp_path / "mine"
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "cpfw" / "numba"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/ignored")  # the XDG spec: absolute only
    assert cache_dir() == Path.home() / ".cache" / "cpfw" / "numba"


def test_default_cache_is_the_user_cache_not_the_package(tmp_path):
    pkg = Path(models_pkg.__file__).parent
    before = _cache_files(pkg)
    res = subprocess.run(
        [sys.executable, "-c", RUN_KERNEL],
        env=_env(XDG_CACHE_HOME=str(tmp_path)),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    assert float(res.stdout) == 2 * 8 * (8.0 - 1)  # at x = 1: x_{k-1}(x_{k+1} - x_{k-2}) - x_k + F
    assert _cache_files(tmp_path / "cpfw" / "numba"), "numba wrote no cache in the user cache"
    assert _cache_files(pkg) == before


def test_numba_cache_dir_is_honoured(tmp_path):
    res = subprocess.run(
        [sys.executable, "-c", RUN_KERNEL],
        env=_env(NUMBA_CACHE_DIR=str(tmp_path / "nb"), XDG_CACHE_HOME=str(tmp_path / "xdg")),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    assert _cache_files(tmp_path / "nb") and not (tmp_path / "xdg").exists()


def test_other_numba_users_keep_their_setting():
    import cpfw_plugins.models._lorenz96_numba  # noqa: F401  (decorated at import)
    from numba.core import config

    assert config.CACHE_DIR == os.environ.get("NUMBA_CACHE_DIR", "")
