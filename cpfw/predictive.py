"""One-step-ahead predictive scores of observations, for data without a truth.

docs/method.md#predictive-scores. At each t_n the filter's predictive of the state (after predict,
before y_n is used) is a weighted sample {(x^i, w^i)} (:meth:`cpfw.filtering.FilterBase.predictive_sample`)
or, for a Gaussian filter, N(x_prior, P_prior). Its predictive of the observation is the mixture
of p(y | x^i) with weights w^i. :class:`PredictiveCollector` scores each observed component
y_{n,o} against it:

- the CRPS of y_{n,o} under the predictive, from one draw y^i ~ p(y | x^i) per particle (the
  weighted-sample CRPS of :func:`cpfw.scores.crps`); for a Gaussian filter with a linear H the
  closed form of N(H x_prior, H P_prior H^T + R);
- the normalised innovation e_{n,o} = (y_{n,o} - mu_o) / sqrt(S_oo), mu = sum_i w^i m(x^i),
  S_oo = sum_i w^i (m_o(x^i) - mu_o)^2 + Var(U_o) (the observation noise's variance). When the
  model is right the e are about uncorrelated with mean 0 and variance 1;
- the central 90 % predictive interval of y_n (the bands of ``cpfw plot``).

The predictive log density log p^(y_n | y_1:n-1) is the filter's log-likelihood increment, a
proper estimate only when the filter's ``estimates_log_likelihood`` is True (read from
``batch_filter``'s output by the harness, not here).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import xarray as xr
from scipy.stats import norm

from .scores import WeightedSample, central_interval, crps, crps_gaussian

__all__ = ["BAND_LEVEL", "PredictiveCollector", "noise_variance"]

#: Nominal level of the predictive band recorded per time and component.
BAND_LEVEL = 0.9


def noise_variance(model: Any) -> np.ndarray:
    """Var(U_o) (d_y,) of the observation noise; inf where it has none (Student-t, nu <= 2)."""
    obs = getattr(model, "obs", None)
    moment = getattr(obs, "moment_R", None)
    try:
        R = moment() if callable(moment) else model.R
    except Exception:  # noqa: BLE001  (no finite second moment)
        return np.full(model.d_y, np.inf)
    return np.diag(np.asarray(R, dtype=float)).copy()


class PredictiveCollector:
    """Predictive scores of y_1..y_M, accumulated while a filter runs.

    Pass it as ``batch_filter(zs, predict_callback=collector)``.

    Parameters
    ----------
    model : the filter's model
    y : ndarray (M, d_y)
        The observations at t_1..t_M (NaN: missing).
    rng : numpy.random.Generator
        For the observation-noise draws of the CRPS (its own stream: no filter number moves).

    Attributes after the run: ``crps_time`` (M,) (mean over the observed components),
    ``crps_sum`` and ``n_crps``, ``innovation`` (M, d_y) (NaN where not observed or not
    computable), ``band_lo``, ``band_mid``, ``band_hi`` (M, d_y): the 5 %, 50 % and 95 %
    predictive quantiles of y_n; ``seconds``: the time spent scoring.
    """

    def __init__(self, model: Any, y: np.ndarray, rng: np.random.Generator):
        self.model = model
        self.y = np.asarray(y, dtype=float)
        self.rng = rng
        M, d_y = self.y.shape
        self.noise_var = noise_variance(model)
        self.crps_time = np.full(M, np.nan)
        self.innovation = np.full((M, d_y), np.nan)
        self.band_lo = np.full((M, d_y), np.nan)
        self.band_mid = np.full((M, d_y), np.nan)
        self.band_hi = np.full((M, d_y), np.nan)
        self.seconds = 0.0
        self._step = 0

    def __call__(self, filt: Any) -> None:
        t0 = time.perf_counter()
        try:
            n = self._step
            self._step += 1
            if n < self.y.shape[0]:
                self._score(filt, n)
        finally:
            self.seconds += time.perf_counter() - t0

    def _score(self, filt: Any, n: int) -> None:
        yn = self.y[n]
        obs = np.isfinite(yn)
        sample = filt.predictive_sample() if hasattr(filt, "predictive_sample") else None
        if sample is not None:
            self._from_sample(n, yn, obs, *sample)
        else:
            self._from_gaussian(filt, n, yn, obs)

    def _from_sample(self, n, yn, obs, x, w) -> None:
        with np.errstate(over="ignore", invalid="ignore"):
            m = self.model.obs_mean(x)
            draws = self.model.sample_obs(x, self.rng)
        if not (np.all(np.isfinite(m)) and np.all(np.isfinite(draws))):
            return
        s = WeightedSample(draws, w)
        lo, hi = central_interval(s, BAND_LEVEL)
        mid, _ = central_interval(s, 1e-9)
        self.band_lo[n], self.band_mid[n], self.band_hi[n] = lo, mid, hi
        mu = w @ m
        S = w @ (m - mu) ** 2 + self.noise_var
        self._innovations(n, yn, obs, mu, S)
        if obs.any():
            self.crps_time[n] = float(np.mean(crps(s, np.where(obs, yn, 0.0))[obs]))

    def _from_gaussian(self, filt, n, yn, obs) -> None:
        H = getattr(self.model, "H", None)
        xp, Pp = getattr(filt, "x_prior", None), getattr(filt, "P_prior", None)
        if H is None or xp is None or Pp is None or self.model.obs_noise != "gaussian":
            return  # no predictive to score (NaN)
        mu = H @ np.asarray(xp, dtype=float)
        S = np.einsum("oi,ij,oj->o", H, np.asarray(Pp, dtype=float), H) + self.noise_var
        if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(S)) and np.all(S > 0)):
            return
        sd = np.sqrt(S)
        z = norm.ppf(0.5 + 0.5 * BAND_LEVEL)
        self.band_lo[n], self.band_mid[n], self.band_hi[n] = mu - z * sd, mu, mu + z * sd
        self._innovations(n, yn, obs, mu, S)
        if obs.any():
            self.crps_time[n] = float(np.mean(crps_gaussian(mu[obs], sd[obs], yn[obs])))

    def _innovations(self, n, yn, obs, mu, S) -> None:
        with np.errstate(invalid="ignore", divide="ignore"):
            e = (yn - mu) / np.sqrt(S)
        self.innovation[n] = np.where(obs & np.isfinite(e), e, np.nan)

    def dataset(self) -> xr.Dataset:
        """``crps_obs`` (mean over scored (time, component) pairs, weighted by components),
        ``crps_obs_time`` (time), ``innovation`` (time, obs), ``innovation_mean``,
        ``innovation_var`` (ddof 1) and ``n_innovations``, ``pred_lo``, ``pred_mid``,
        ``pred_hi`` (time, obs); no coordinates (the caller's Dataset has them)."""
        n_obs = np.isfinite(self.y).sum(axis=1)
        scored = np.isfinite(self.crps_time)
        total = n_obs[scored].sum()
        crps_all = (
            float(np.sum(self.crps_time[scored] * n_obs[scored]) / total) if total else np.nan
        )
        e = self.innovation[np.isfinite(self.innovation)]
        return xr.Dataset(
            {
                "crps_obs": crps_all,
                "crps_obs_time": ("time", self.crps_time),
                "innovation": (("time", "obs"), self.innovation),
                "innovation_mean": float(e.mean()) if e.size else np.nan,
                "innovation_var": float(e.var(ddof=1)) if e.size > 1 else np.nan,
                "n_innovations": int(e.size),
                "pred_lo": (("time", "obs"), self.band_lo),
                "pred_mid": (("time", "obs"), self.band_mid),
                "pred_hi": (("time", "obs"), self.band_hi),
            }
        )
