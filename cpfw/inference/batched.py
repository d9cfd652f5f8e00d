"""Models with one parameter value per particle, for iterated filtering (docs/inference.md#if2).

IF2 moves a cloud of particles (x^j, theta^j) in which every particle carries its own parameters.
A model factory builds a model at one parameter value, so the per-particle forms are written here,
vectorised over particles, for the model parameters that have one:

- ``ornstein_uhlenbeck`` built from scalars (theta I, sigma I): ``theta``, ``sigma``; the exact
  transition X' = mu + F (X - mu) + sqrt(Q) Z, F = exp(-theta dt), Q = sigma^2 (1 - F^2) / (2 theta);
- ``lorenz96``: ``F`` and ``sigma_x``, Euler-Maruyama at the model's step h.

Other parameters (and the observation model) stay those of the spec's model; another model or
parameter is refused with a ParameterError naming what is supported.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError

__all__ = ["BATCHED", "BatchedModel"]

#: model name -> the parameters with a per-particle form
BATCHED = {"ornstein_uhlenbeck": ("theta", "sigma"), "lorenz96": ("F", "sigma_x")}


class BatchedModel:
    """``model`` (built at the spec's values) with ``names`` given per particle.

    ``move(x, t0, t1, params, rng)``: x (J, d_x) to t1 with ``params[name]`` (J,) arrays.
    """

    def __init__(self, model, names: list[str]):
        supported = BATCHED.get(model.name)
        bad = [n for n in names if supported is None or n not in supported]
        if bad:
            listing = "; ".join(f"{m}: {', '.join(p)}" for m, p in BATCHED.items())
            raise ParameterError(
                "infer.params",
                f"IF2 needs a per-particle form of each parameter; {model.name!r} has none for "
                f"{', '.join(bad)} (supported: {listing})",
            )
        if model.name == "ornstein_uhlenbeck":
            d = model.d_x
            th, B = np.asarray(model.theta), np.asarray(model.B)
            if not (np.allclose(th, th[0, 0] * np.eye(d)) and np.allclose(B, B[0, 0] * np.eye(d))):
                raise ParameterError(
                    "model",
                    "IF2 on ornstein_uhlenbeck needs scalar theta and sigma (theta I, sigma I)",
                )
            self._base = {"theta": float(th[0, 0]), "sigma": float(B[0, 0])}
        else:
            self._base = {"F": float(model.F), "sigma_x": float(model.sigma_x)}
        self.model, self.names = model, list(names)

    def _get(self, params: dict[str, np.ndarray], name: str, n: int) -> np.ndarray:
        if name in params:
            return np.asarray(params[name], dtype=float)
        return np.full(n, self._base[name])

    def move(
        self,
        x: np.ndarray,
        t0: float,
        t1: float,
        params: dict[str, np.ndarray],
        rng: np.random.Generator,
    ) -> np.ndarray:
        m, n = self.model, x.shape[0]
        if m.name == "ornstein_uhlenbeck":
            th, sg = self._get(params, "theta", n), self._get(params, "sigma", n)
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                F = np.exp(-th * (t1 - t0))
                Q = np.where(th != 0, sg * sg * (1.0 - F * F) / (2.0 * th), sg * sg * (t1 - t0))
            mu = m.mu
            return (
                mu
                + F[:, None] * (x - mu)
                + np.sqrt(np.clip(Q, 0.0, None))[:, None] * rng.standard_normal(x.shape)
            )
        from cpfw_plugins.models.lorenz96 import l96_drift

        Fp, sx = (
            self._get(params, "F", n)[:, None],
            np.abs(self._get(params, "sigma_x", n))[:, None],
        )
        J = m.n_steps(t0, t1)
        h = (t1 - t0) / J
        sq = math.sqrt(h)
        out = np.array(x, dtype=float, copy=True)
        with np.errstate(over="ignore", invalid="ignore"):
            for _ in range(J):
                out = out + h * l96_drift(out, Fp) + sq * sx * rng.standard_normal(out.shape)
        return out
