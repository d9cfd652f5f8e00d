"""
A third-party plugin package
============================

``examples/cpfw_example_plugin/`` is a complete plugin package, exactly what
``cpfw new plugin`` writes: a model (``example_ou``, an Ornstein-Uhlenbeck process), a scheme
(``example_heun``, stochastic Heun) and a constraint (``example_box``, a box enforced exactly by
rejection), each a module declared in the ``cpfw`` entry-point group of its pyproject.toml.
Installed, cpfw finds them by name:

.. code-block:: text

    pip install -e examples/cpfw_example_plugin
    cpfw plugins                       # lists example_ou, example_heun, example_box
    cpfw run examples/cpfw_example_plugin/cpfw_example_plugin/spec.toml --out results/

This script runs the package's spec (four filters: the PF with the model's default scheme, the PF
with ``kernel = "euler_maruyama"``, the box-constrained PF and the built-in barrier CPF on the
plugin's scheme) and plots the RMSE against time. When the package is not installed it registers
the three modules at run time with ``cpfw.register`` (then only the in-process ``serial``
executor sees them).

.. code-block:: text

    python examples/plot_third_party_plugin.py [--quick] [--out third_party_plugin.png]
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import cpfw  # noqa: E402

#: the docs gallery and the tests run the fast mode
FAST = os.environ.get("CPFW_EXAMPLES_FAST") == "1"
# sphinx-gallery runs the script without __file__, from the examples/ folder
HERE = Path(__file__).resolve().parent if "__file__" in globals() else Path.cwd()
PACKAGE_DIR = HERE / "cpfw_example_plugin"
MODULES = ("model", "scheme", "constraint")


def use_example_plugin() -> list:
    """Make the three plugins available; returns the modules registered at run time (if any)."""
    if "example_ou" in {p.name for p in cpfw.plugins()["models"]}:
        return []  # installed: found through the entry points
    # not installed: import it from the source tree (not the project folder beside this script)
    if str(PACKAGE_DIR) not in sys.path:
        sys.path.insert(0, str(PACKAGE_DIR))
    cached = sys.modules.get("cpfw_example_plugin")
    if cached is not None and getattr(cached, "__file__", None) is None:  # a namespace package
        del sys.modules["cpfw_example_plugin"]
    mods = [importlib.import_module(f"cpfw_example_plugin.{m}") for m in MODULES]
    for mod in mods:
        cpfw.register(mod)
    return mods


def main(argv=None):
    ap = argparse.ArgumentParser(description="A third-party plugin package")
    ap.add_argument("--quick", action="store_true", help="one run (the spec has two)")
    ap.add_argument("--out", default=None, help="figure path (default third_party_plugin.png)")
    args = ap.parse_args(argv)
    quick = args.quick or FAST
    registered = use_example_plugin()
    try:
        for kind in ("models", "schemes", "constraints"):
            for p in cpfw.plugins()[kind]:
                if p.name.startswith("example_"):
                    print(f"{kind[:-1]:10s} {p.name:13s} {p.description}  [{p.provider}]")
        from cpfw.harness.spec import Spec

        spec = Spec.from_toml(PACKAGE_DIR / "cpfw_example_plugin" / "spec.toml").to_dict()
        if quick:
            spec["n_runs"] = 1
        res = cpfw.compare(spec, executor="serial", quiet=True)
    finally:
        for mod in registered:
            cpfw.unregister(mod)
    rmse = res["rmse"].mean("run")
    print(res["nmse"].mean("run").to_pandas().round(3))
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for f in res["filter"].values:
        ax.plot(res["time"], rmse.sel(filter=f), label=str(f))
    ax.axhline(0.3, color="k", ls=":", label="raw observations (sigma_y)")
    ax.set(xlabel="time", ylabel="RMSE", title="example_ou, filtered with the plugin's scheme")
    ax.set_ylim(0, max(0.45, 1.3 * float(rmse.max())))  # room for the legend
    ax.legend(fontsize=8, ncol=3, loc="upper right")
    fig.tight_layout()
    path = args.out or (None if FAST else "third_party_plugin.png")
    if path:
        fig.savefig(path, dpi=110)
        plt.close(fig)
        print(f"wrote {path}")
    return res


if __name__ == "__main__":
    main()
