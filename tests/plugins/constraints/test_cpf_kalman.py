"""Constrained filters against the Kalman filter on the 1-D linear-Gaussian model.

- As p grows, the CPF (rejection and barrier) approaches the exact filter (seed paper Thm. 2/3:
  the bias is c (1 - eps) / eps with eps the kernel mass kept in C_n -> 1 as p -> infinity).
- The guided barrier (as_proposal=True, Girsanov weight) is consistent for pi_n: it matches the
  Kalman filter within Monte Carlo error where the barrier CPF at the same settings does not.

Error of a run: mean over n of (m_n - m_n^KF)^2. Its Monte Carlo level is taken from the run's
own output, mean_n var_n / ESS_n (the variance of a weighted mean); the log-likelihood's
standard error is sqrt(sum_n 1 / ESS_n) (delta method).
"""

from __future__ import annotations

import numpy as np
from cpfw_plugins.constraints.barrier import Barrier
from cpfw_plugins.constraints.rejection import Rejection

import cpfw

N = 1000
P_VALUES = (0.125, 0.5, 2.0, 8.0, 32.0)


def _run(model, data, kf, constraint, kernel, seed=1, n=N):
    pf = cpfw.make_filter("bootstrap", model, N=n, rng=seed, kernel=kernel, constraint=constraint)
    out = pf.batch_filter(data["y"])
    err = float(np.mean((out["mean"].values - kf["mean"]) ** 2))
    mc = float(np.mean(out["var"].values[:, 0] / out["ess"].values))
    dll = float(out[pf.log_likelihood_name].values.sum() - kf["loglik"])
    ll_se = float(np.sqrt(np.sum(1.0 / out["ess"].values)))
    return err, mc, dll, ll_se


def _check_approach(errs, mcs):
    errs, mcs = np.array(errs), np.array(mcs)
    for i in range(len(errs) - 1):  # falls monotonically, within Monte Carlo error
        assert errs[i + 1] < errs[i] + 3 * mcs[i + 1], (errs, mcs)
    assert errs[0] > 30 * errs[-1], errs  # a real approach, not noise
    assert errs[-1] < 3 * mcs[-1], (errs, mcs)  # at large p: the exact filter up to MC error


def test_rejection_cpf_approaches_kalman_as_p_grows(lg1d, lg1d_exact):
    model, data = lg1d[0], lg1d[1]
    res = [
        _run(model, data, lg1d_exact, Rejection(p=p, prior_side=None), "exact_linear")
        for p in P_VALUES
    ]
    _check_approach([r[0] for r in res], [r[1] for r in res])


def test_barrier_cpf_approaches_kalman_as_p_grows(lg1d):
    model, data, _, kf = lg1d
    res = [_run(model, data, kf, Barrier(p=p, prior_side=None), "euler_maruyama") for p in P_VALUES]
    _check_approach([r[0] for r in res], [r[1] for r in res])


def test_guided_barrier_matches_kalman(lg1d):
    """mu = 1, p = 0.125: the barrier is active (the CPF is visibly biased), the proposal is fair.

    (A strong barrier, mu = 50, is a poor proposal: its Girsanov weights degenerate, ESS ~ 10.)
    """
    model, data, _, kf = lg1d
    g = Barrier(mu=1.0, p=0.125, as_proposal=True)
    err, mc, dll, ll_se = _run(model, data, kf, g, None, n=4000)
    assert err < 3 * mc, (err, mc)
    assert abs(dll) < 4 * ll_se, (dll, ll_se)
    # the same barrier as the constrained model targets pi^_n, not pi_n: far outside MC error
    c = Barrier(mu=1.0, p=0.125, prior_side=None)
    err_c, mc_c, dll_c, ll_se_c = _run(model, data, kf, c, None, n=4000)
    assert err_c > 3 * err and err_c > 5 * mc_c
    assert abs(dll_c) > 8 * ll_se_c
