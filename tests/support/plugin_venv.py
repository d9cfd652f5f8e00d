"""A throw-away virtual environment that sees the running one, for installing plugin packages.

``PluginVenv(tmp_path)`` creates ``tmp_path/venv`` with a ``.pth`` file that adds every
site-packages directory of the running interpreter (so cpfw, numpy, pip and setuptools are
importable, editable installs included) and installs packages with ``pip install --no-deps
--no-build-isolation -e`` into the new environment only. Removing ``tmp_path`` removes them.
"""

from __future__ import annotations

import os
import site
import subprocess
import sys
import venv
from pathlib import Path


class PluginVenv:
    def __init__(self, root: Path):
        self.root = Path(root) / "venv"
        venv.EnvBuilder(with_pip=False, symlinks=os.name != "nt").create(self.root)
        self.python = self.root / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
        purelib = self.run_python("import sysconfig; print(sysconfig.get_paths()['purelib'])")
        parents = [
            p for p in [*site.getsitepackages(), site.getusersitepackages()] if Path(p).is_dir()
        ]
        lines = [f"import site; site.addsitedir({p!r})" for p in parents]
        (Path(purelib.strip()) / "_parent_env.pth").write_text("\n".join(lines) + "\n")

    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        env.pop("PYTHONPATH", None)
        env.update(MPLBACKEND="Agg", OPENBLAS_NUM_THREADS="1", PYTHONNOUSERSITE="")
        env["PATH"] = str(self.python.parent) + os.pathsep + env.get("PATH", "")
        return env

    def run(self, *args: str, cwd: Path | None = None, timeout: float = 600) -> str:
        """Run a command in the environment; returns stdout, raises with the output on failure."""
        proc = subprocess.run(
            [str(a) for a in args],
            cwd=cwd,
            env=self.env(),
            capture_output=True,
            text=True,
            timeout=timeout,
        )
        if proc.returncode != 0:
            raise AssertionError(
                f"{' '.join(map(str, args))} exited {proc.returncode}\n"
                f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
            )
        return proc.stdout

    def run_python(self, code: str, cwd: Path | None = None) -> str:
        return self.run(str(self.python), "-c", code, cwd=cwd)

    def install(self, package_dir: Path) -> str:
        return self.run(
            str(self.python),
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "-e",
            str(package_dir),
        )

    def cpfw(self, *args: str, cwd: Path | None = None) -> str:
        """``python -m cpfw.cli ARGS`` in the environment."""
        return self.run(str(self.python), "-m", "cpfw.cli", *args, cwd=cwd)


def running_sys_executable() -> str:
    return sys.executable
