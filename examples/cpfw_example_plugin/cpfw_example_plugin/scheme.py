"""Scheme plugin ``example_heun``: the stochastic Heun (predictor-corrector) scheme.

For additive noise, step h from t_j, f = a + u (u an optional extra drift, e.g. the barrier's)::

    W_j     = sqrt(h) s Z_j,                      Z_j ~ N(0, I_{d_w})
    X~      = X_j + h f(X_j, t_j) + W_j           (Euler-Maruyama predictor)
    X_{j+1} = X_j + h/2 [f(X_j, t_j) + f(X~, t_j + h)] + W_j

The factory receives the model and the scheme's own parameters; ``propagate`` is vectorised over
particles, takes ``extra_drift`` (so the ``barrier`` constraint can use this kernel) and
``noise=False`` (the noise-free path the auxiliary PF needs).
"""

from __future__ import annotations

import numpy as np

import cpfw
from cpfw.errors import ParameterError
from cpfw.protocols import ExtraDrift, Model


class Heun:
    """Stochastic Heun kernel K^h of an additive-noise model with scalar or diagonal noise."""

    name = "example_heun"

    def __init__(self, model: Model):
        if not model.additive or model.noise_type not in ("scalar", "diagonal"):
            raise ParameterError(
                "model",
                f"{self.name} needs additive scalar or diagonal noise; {model.name!r} has "
                f"{model.noise_type} noise (additive={model.additive})",
            )
        self.model = model

    def _f(self, x: np.ndarray, t: float, extra_drift: ExtraDrift | None) -> np.ndarray:
        a = self.model.drift(x, t)
        return a if extra_drift is None else a + extra_drift(x, t)

    def propagate(
        self,
        x: np.ndarray,
        t0: float,
        t1: float,
        rng: np.random.Generator,
        *,
        extra_drift: ExtraDrift | None = None,
        noise: bool = True,
    ) -> np.ndarray:
        """Advance ``x`` (N, d_x) from t0 to t1 in ceil((t1 - t0) / h) steps; returns (N, d_x)."""
        m = self.model
        J = m.n_steps(t0, t1)
        h = (t1 - t0) / J
        out = np.array(x, dtype=np.float64, order="C", copy=True)
        w = np.zeros_like(out)
        for j in range(J):
            t = t0 + j * h
            if noise:
                rng.standard_normal(out=w)
                w *= np.sqrt(h) * np.asarray(m.diffusion(out, t))
            f0 = self._f(out, t, extra_drift)
            pred = out + h * f0 + w
            out += 0.5 * h * (f0 + self._f(pred, t + h, extra_drift)) + w
        return out


@cpfw.hookimpl
def cpfw_schemes():
    return [cpfw.PluginSpec("example_heun", Heun, "stochastic Heun, additive noise")]
