"""
Comparing five filters in the harness
=====================================

An experiment spec (here a Python dict; a TOML file has the same structure) runs five filters on
identical data over a sweep of d_x: the bootstrap PF, the auxiliary PF, the barrier CPF, the
EnKF and the ETKF. ``cpfw.compare`` returns one xarray Dataset over filter x run x d_x x time,
which is then analysed with plain xarray: means and standard deviations over runs, selections,
a table, and the RMSE against time.

.. code-block:: text

    python examples/plot_compare_filters.py [--quick] [--out DIR]

``--quick`` (or ``CPFW_EXAMPLES_FAST=1``) runs d_x = 10, 20 with 2 runs and 30 observations in
this process; the default, d_x = 20, 40, 80 with 5 runs and M = 100, uses one worker process
per core and writes the cell files and results.nc to ``--out`` (default compare-results/), so a
rerun skips finished cells.
"""

from __future__ import annotations

import argparse
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import cpfw  # noqa: E402

#: the docs gallery and the tests run the fast mode
FAST = os.environ.get("CPFW_EXAMPLES_FAST") == "1"


def make_spec(quick: bool) -> dict:
    """The experiment: Lorenz-96 swept over d_x, five filters, every filter on the same data."""
    return {
        "title": "Five filters on Lorenz-96",
        "seed": 0,
        "n_runs": 2 if quick else 5,
        "model": {
            "name": "lorenz96",
            "d_x": [10, 20] if quick else [20, 40, 80],
            "n_obs": 30 if quick else 100,
        },
        "filters": {
            "PF": {"filter": "bootstrap", "N": 100},
            "APF": {"filter": "auxiliary", "N": 100},
            "CPF": {
                "filter": "bootstrap",
                "N": 100,
                "constraint": "barrier",
                "constraint_params": {"p": 4.0},
            },
            "EnKF": {"filter": "enkf", "N": 20, "infl": 1.05},
            "ETKF": {"filter": "etkf", "N": 20, "infl": 1.05},
        },
        "output": {"keep": "metrics"},
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description="Comparing five filters in the harness")
    ap.add_argument("--quick", action="store_true", help="d_x = 10, 20; 2 runs; in this process")
    ap.add_argument("--out", default=None, help="results directory (default compare-results/)")
    args = ap.parse_args(argv)
    quick = args.quick or FAST
    out = args.out or (None if FAST else "compare-results")
    res = cpfw.compare(make_spec(quick), out=out, executor="serial" if quick else "processes")

    # ``res`` is an xarray Dataset: nmse (filter, run, d_x), rmse and ess (..., time), runtime, failed
    print(res[["nmse", "runtime", "failed"]])
    assert int(res["failed"].sum()) == 0, "some cells failed (see res['error'])"

    # Means and spreads over the independent runs, as a table (filters x d_x).
    mean = res["nmse"].mean("run")
    std = res["nmse"].std("run")
    print("\nmean NMSE over runs:")
    print(mean.to_pandas().round(3))
    # Selections by label: the CPF against the PF at the largest d_x, run by run.
    big = res["d_x"].values[-1]
    ratio = res["nmse"].sel(filter="PF", d_x=big) / res["nmse"].sel(filter="CPF", d_x=big)
    print(f"\nNMSE of the PF / NMSE of the CPF at d_x = {big}, per run: {ratio.values.round(2)}")
    # Time per filter run, averaged over runs and d_x.
    print("\nmean runtime per filter run (s):")
    print(res["runtime"].mean(("run", "d_x")).to_pandas().round(3))

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4))
    for f in res["filter"].values:
        m, s = mean.sel(filter=f), std.sel(filter=f)
        ax0.errorbar(res["d_x"], m, yerr=s, marker="o", capsize=3, label=str(f))
        ax1.plot(res["time"], res["rmse"].sel(filter=f, d_x=big).mean("run"), label=str(f))
    ax0.set(xlabel="d_x", ylabel="NMSE (mean ± 1 std over runs)", yscale="log")
    ax1.set(xlabel="time", ylabel=f"RMSE at d_x = {big} (mean over runs)")
    ax0.legend(fontsize=8)
    fig.suptitle("Five filters on Lorenz-96, N = 100 particles / 20 ensemble members")
    fig.tight_layout()
    if out:
        fig.savefig(os.path.join(out, "compare.png"), dpi=110)
        plt.close(fig)
        print(f"wrote {out}/results.nc and {out}/compare.png")
    return res


if __name__ == "__main__":
    main()
