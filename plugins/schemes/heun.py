"""The stochastic Heun scheme (improved Euler) for additive noise (plugin ``heun``).

docs/method.md#sde-schemes. With f = a + u (u an optional extra drift) and dW ~ N(0, dt I):

    X~      = X_j + dt f(X_j, t_j) + s dW
    X_{j+1} = X_j + dt [f(X_j, t_j) + f(X~, t_j + dt)] / 2 + s dW

For additive noise it has strong order 1, like Euler-Maruyama there, with a second-order treatment
of the drift (Kloeden & Platen 1992); with multiplicative noise it would converge to the Stratonovich solution, so it is refused there.
"""

from __future__ import annotations

import numpy as np

from cpfw import hookimpl
from cpfw.protocols import ExtraDrift, Model, PluginSpec

from ._noise import check_noise
from ._onestep import OneStepScheme
from .euler_maruyama import apply_diffusion

__all__ = ["Heun"]


class Heun(OneStepScheme):
    """Stochastic Heun kernel (additive noise); see the module docstring."""

    name = "heun"
    fused = False
    noise_types = ("additive",)

    def __init__(self, model: Model):
        check_noise(self.name, self.noise_types, model)
        self.model = model

    def _f(self, x, t, extra_drift):
        a = self.model.drift(x, t)
        return a if extra_drift is None else a + extra_drift(x, t)

    def step(
        self,
        x: np.ndarray,
        t: float,
        dt: float,
        dW: np.ndarray | None,
        extra_drift: ExtraDrift | None = None,
    ) -> np.ndarray:
        """One step from ``x`` (N, d_x) with increments dW (N, d_w) (None: no noise)."""
        m = self.model
        f1 = self._f(x, t, extra_drift)
        noise = 0.0 if dW is None else apply_diffusion(m, m.diffusion(x, t), dW)
        pred = x + dt * f1 + noise
        return x + 0.5 * dt * (f1 + self._f(pred, t + dt, extra_drift)) + noise


@hookimpl
def cpfw_schemes():
    return [PluginSpec("heun", Heun, "Stochastic Heun (improved Euler), additive noise")]
