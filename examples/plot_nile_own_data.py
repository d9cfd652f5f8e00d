"""
Filtering your own data: the flow of the Nile
=============================================

Observations read from a file, with no truth: the annual flow of the Nile at Aswan, 1871-1970
(10^8 m^3), the data set that statsmodels ships (``statsmodels.datasets.nile``; public domain,
first analysed by Cobb, 1978, Biometrika 65, 243-251; nothing is downloaded). The model is the
local level model of Durbin and Koopman (2012, Time Series Analysis by State Space Methods,
ch. 2) in continuous time: the level is a Brownian motion, dX = sigma_eta dW with sigma_eta^2 =
1469.1 per year, observed as y = X + U, U ~ N(0, 15099), their maximum-likelihood variances.

The whole path of a user with a data file: the data are written to a CSV file (a ``year``
column and a ``volume`` column), a spec's ``[data]`` table names it, and ``cpfw.compare`` (the
same as ``cpfw filter SPEC --data nile.csv --out DIR``) runs the Kalman filter (exact here), a
bootstrap PF and an EnKF on the same observations. Without a truth the scores are predictive:
the one-step-ahead log density of each observation (for the filters whose log-likelihood
estimates log p(y)), the CRPS of the observations under the predictive, and the normalised
innovations' mean and variance (0 and 1 when the model fits). The Kalman filter's log density
is checked against statsmodels' own Kalman filter on the same model.

.. code-block:: text

    python examples/plot_nile_own_data.py [--quick] [--out DIR]

``--quick`` (or ``CPFW_EXAMPLES_FAST=1``) runs the PF with N = 200 and one run in this process;
the default runs N = 2000 and 4 runs and writes the CSV, the cell files, results.nc,
predictive.png and innovations.png to ``--out`` (default nile-results/).
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import cpfw  # noqa: E402

#: the docs gallery and the tests run the fast mode
FAST = os.environ.get("CPFW_EXAMPLES_FAST") == "1"
#: Durbin and Koopman's maximum-likelihood variances of the local level model of the Nile
SIGMA2_ETA, SIGMA2_EPS = 1469.1, 15099.0
#: the prior of the level at t_0 = 1870, a year before the first observation
M0, P0 = 1120.0, 1.0e5


def write_csv(path: Path) -> Path:
    """The Nile data set of statsmodels as a CSV file: ``year,volume``, one row per year."""
    from statsmodels.datasets import nile

    frame = nile.load_pandas().data
    frame["year"] = frame["year"].astype(int)
    frame.to_csv(path, index=False)
    return path


def make_spec(csv: Path, quick: bool) -> dict:
    """Three filters of the local level model on the observations of ``csv``."""
    return {
        "title": "The Nile, 1871-1970: local level model",
        "seed": 0,
        "n_runs": 1 if quick else 4,
        "data": {"file": str(csv), "time": "year", "columns": ["volume"]},
        "model": {
            "name": "linear_gaussian",
            "A": {"value": [[0.0]]},
            "B": {"value": [[float(np.sqrt(SIGMA2_ETA))]]},
            "H": {"value": [[1.0]]},
            "R": {"value": [[SIGMA2_EPS]]},
            "m0": {"value": [M0]},
            "P0": {"value": [[P0]]},
            "times": {"value": [1870.0, 1970.0]},  # the window (t_0, t_M] the data lie in
            "h": 1.0,
        },
        "filters": {
            "KF": {"filter": "kalman"},
            "PF": {"filter": "bootstrap", "N": 200 if quick else 2000},
            "EnKF": {"filter": "enkf", "N": 50},
        },
    }


def statsmodels_loglik(csv: Path) -> float:
    """log p(y_1..y_M) of the same model from statsmodels' Kalman filter (an independent check):
    the level at 1871 is N(M0, P0 + sigma_eta^2), the prior propagated over one year."""
    import pandas as pd
    import statsmodels.api as sm

    y = pd.read_csv(csv)["volume"].to_numpy(dtype=float)
    # loglikelihood_burn=0: every observation's term (statsmodels leaves out the first by default)
    mod = sm.tsa.UnobservedComponents(y, "llevel", loglikelihood_burn=0)
    mod.initialize_known(np.array([M0]), np.array([[P0 + SIGMA2_ETA]]))
    return float(mod.loglike(np.array([SIGMA2_EPS, SIGMA2_ETA])))


def main(argv=None):
    ap = argparse.ArgumentParser(description="Filtering your own data: the flow of the Nile")
    ap.add_argument("--quick", action="store_true", help="N = 200, one run")
    ap.add_argument("--out", default=None, help="results directory (default nile-results/)")
    args = ap.parse_args(argv)
    quick = args.quick or FAST
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or (tmp if FAST else "nile-results"))
        out.mkdir(parents=True, exist_ok=True)
        csv = write_csv(out / "nile.csv")
        obs = cpfw.read_observations(csv, time="year")  # what the harness reads
        print(obs)
        res = cpfw.compare(
            make_spec(csv, quick), out=out / "run", executor="serial" if quick else "processes"
        )
        assert int(res["failed"].sum()) == 0, "some cells failed (see res['error'])"
        scores = ["pred_log_density", "crps_obs", "innovation_mean", "innovation_var"]
        table = res[scores].mean("run").to_dataframe()[scores]
        print("\npredictive scores (mean over runs):")
        print(table.round(3))
        exact = statsmodels_loglik(csv)
        kf = float(res["pred_log_density"].sel(filter="KF").mean())
        print(f"\nlog p(y): cpfw Kalman {kf:.6f}, statsmodels {exact:.6f}")

        from cpfw.harness.reproduce import plot_dir
        from cpfw.harness.store import open_cell
        from cpfw.predictive_plot import predictive_bands

        pngs = plot_dir(out / "run")  # what `cpfw plot DIR` draws
        cells = {f: open_cell(out / "run", f, 0).load() for f in res["filter"].values}
        fig = predictive_bands(cells, fig=plt.figure(figsize=(8, 3.6), layout="constrained"))
        if not FAST:
            print("wrote " + ", ".join(str(p) for p in pngs))
            plt.close(fig)
        return {"res": res, "kf": kf, "statsmodels": exact, "pngs": [p.name for p in pngs]}


if __name__ == "__main__":
    main()
