"""Iterated filtering (IF2; Ionides, Nguyen, Atchadé, Stoev & King 2015) for maximum likelihood.

docs/inference.md#if2. Each of ``iterations`` passes runs a bootstrap PF over the data on
particles (x^j, theta^j), j = 1..J, whose parameters take a random walk::

    pass m:  sd_m = cooling^(m-1) rw_sd
             theta_0^j = Theta^j,  x_0^j ~ p(x_0)
             for n = 1..M:  theta_n^j = theta_{n-1}^j + (sd_m / sqrt(M)) Z
                            x_n^j ~ f(. | x_{n-1}^j; theta_n^j),  w^j ∝ g(y_n | x_n^j)
                            resample (x^j, theta^j) jointly (systematic)
             Theta^j = theta_M^j

The random walk of one pass thus has sd sd_m. As sd_m -> 0 the cloud Theta concentrates at the maximum likelihood estimate. The estimate is the
mean of Theta after the last pass. A parameter whose prior support is (0, inf) walks on the log
scale (rw_sd is then relative). The first Theta are drawn from the priors. The perturbed
parameters enter the dynamics only (:mod:`cpfw.inference.batched`).
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from ..rng import keyed_seed_sequence
from .batched import BatchedModel
from .likelihood import Problem
from .spec import InferSpec

__all__ = ["run_if2"]


def _systematic(w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    n = w.size
    c = np.cumsum(w)
    c /= c[-1]
    idx = np.searchsorted(c, (rng.random() + np.arange(n)) / n, side="right")
    return np.minimum(idx, n - 1)


def run_if2(ispec: InferSpec, replicate: int = 0, problem: Problem | None = None) -> xr.Dataset:
    """One IF2 run (``replicate`` keys its random numbers); a Dataset over ``iteration``.

    Variables: each parameter's mean of Theta after every pass (iteration), ``sd`` (the
    perturbation scale of the pass, relative on the log scale), ``log_likelihood`` (the PF's
    estimate along the pass, at the perturbed parameters); attrs ``estimate_<name>``.
    """
    problem = problem or Problem(ispec)
    names = ispec.names
    priors = [ispec.priors[p] for p in names]
    bm = BatchedModel(problem.model_true, names)
    model, ys = problem.model_true, problem.ys
    J, M = ispec.particles, ys.shape[0]
    rng = np.random.default_rng(keyed_seed_sequence(ispec.seed, "if2", replicate))
    log_scale = np.array([p.support[0] == 0.0 and np.isinf(p.support[1]) for p in priors])
    rw = np.array([p.rw_sd for p in priors])
    rw = np.where(log_scale, rw / np.array([abs(p.init) for p in priors]), rw)
    # Theta in the walk's coordinates (log for positive parameters)
    Theta = np.column_stack([p.dist.rvs(size=J, random_state=rng) for p in priors])
    Theta = np.where(log_scale, np.log(np.abs(Theta)), Theta)
    means = np.empty((ispec.iterations, len(names)))
    lls = np.empty(ispec.iterations)
    sds = np.empty(ispec.iterations)
    t = model.times
    for m in range(ispec.iterations):
        sd = rw * ispec.cooling**m / np.sqrt(M)  # per observation step: sd_m over the pass
        th = Theta.copy()
        x = np.asarray(model.sample_prior(J, rng), dtype=float)
        total = 0.0
        for n in range(M):
            th = th + sd * rng.standard_normal(th.shape)
            nat = np.where(log_scale, np.exp(th), th)
            params = {p: nat[:, i] for i, p in enumerate(names)}
            x = bm.move(x, float(t[n]), float(t[n + 1]), params, rng)
            y = ys[n]
            if np.all(np.isnan(y)):
                continue
            with np.errstate(over="ignore", invalid="ignore"):
                logg = np.asarray(model.loglik(y, x), dtype=float)
            logg = np.where(np.isfinite(logg) & np.isfinite(x).all(axis=1), logg, -np.inf)
            top = logg.max()
            if not np.isfinite(top):  # every particle lost: restart the pass's weights
                total = -np.inf
                continue
            w = np.exp(logg - top)
            total += top + np.log(w.mean())
            idx = _systematic(w, rng)
            x, th = x[idx], th[idx]
        Theta = th
        nat = np.where(log_scale, np.exp(Theta), Theta)
        means[m] = nat.mean(axis=0)
        lls[m] = total
        sds[m] = float(ispec.cooling**m)
    ds = xr.Dataset(
        {p: ("iteration", means[:, i]) for i, p in enumerate(names)}
        | {"sd_factor": ("iteration", sds), "log_likelihood": ("iteration", lls)},
        coords={"iteration": np.arange(1, ispec.iterations + 1)},
    )
    for i, p in enumerate(names):
        ds.attrs[f"estimate_{p}"] = float(means[-1, i])
        ds.attrs[f"truth_{p}"] = float(problem.truth[p])
        ds[p].attrs["long_name"] = f"mean of the IF2 particles' {p} after the pass"
    ds["log_likelihood"].attrs["long_name"] = (
        "PF log-likelihood estimate along the pass (perturbed)"
    )
    ds["sd_factor"].attrs["long_name"] = "the pass's perturbation sd relative to rw_sd"
    ds.attrs.update(method="if2", particles=J, cooling=ispec.cooling, replicate=replicate)
    return ds
