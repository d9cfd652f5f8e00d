"""The Milstein scheme for diagonal noise (strong order 1), vectorised over particles.

docs/method.md#sde-schemes. For diagonal noise, component i driven by W_i alone with
s_i = s_i(x_i, t) (the condition under which no Levy areas are needed), step dt from t_j:

    X_{j+1,i} = X_{j,i} + dt [a_i + u_i](X_j, t_j) + s_i dW_i + 1/2 s_i (ds_i/dx_i) (dW_i^2 - dt),

dW ~ N(0, dt I) (Kloeden & Platen 1992, section 10.3). The derivative ds_i/dx_i is the model's
``diffusion_dx(x, t)`` (N, d_x) when it has one; otherwise a central finite difference of s_i in
x_i (step eps^(1/3) max(1, abs(x_i))), announced by a :class:`MilsteinFiniteDifferenceWarning` when
the kernel is made. For additive noise the correction vanishes and the scheme is Euler-Maruyama
(strong order 1 for additive noise). General (non-diagonal) multiplicative noise is refused.
"""

from __future__ import annotations

import warnings

import numpy as np

from cpfw import hookimpl
from cpfw.protocols import ExtraDrift, Model, PluginSpec

from ._noise import check_noise
from ._onestep import OneStepScheme

__all__ = ["Milstein", "MilsteinFiniteDifferenceWarning"]


class MilsteinFiniteDifferenceWarning(UserWarning):
    """The model gives no diffusion_dx: Milstein uses a finite difference of s_i in x_i."""


def _analytic_dx(model: Model):
    fn = getattr(model, "diffusion_dx", None)
    if not callable(fn) or not getattr(model, "has_diffusion_dx", True):
        return None
    return fn


class Milstein(OneStepScheme):
    """Milstein kernel; see the module docstring. ``noise_types``: additive, diagonal."""

    name = "milstein"
    fused = False
    noise_types = ("additive", "diagonal")

    def __init__(self, model: Model):
        self.noise = check_noise(self.name, self.noise_types, model)
        self.model = model
        self._dx = None
        if self.noise == "diagonal":
            self._dx = _analytic_dx(model)
            if self._dx is None:
                warnings.warn(
                    f"milstein: model {model.name!r} gives no diffusion_dx; ds_i/dx_i is a "
                    "central finite difference",
                    MilsteinFiniteDifferenceWarning,
                    stacklevel=2,
                )
        self.finite_difference = self.noise == "diagonal" and self._dx is None

    def diffusion_dx(self, x: np.ndarray, t: float) -> np.ndarray:
        """ds_i/dx_i (N, d_x): the model's, or a central difference (all components at once,
        exact for s_i = s_i(x_i))."""
        if self._dx is not None:
            return np.asarray(self._dx(x, t))
        d = np.cbrt(np.finfo(float).eps) * np.maximum(1.0, np.abs(x))
        m = self.model
        return (np.asarray(m.diffusion(x + d, t)) - np.asarray(m.diffusion(x - d, t))) / (2 * d)

    def step(
        self,
        x: np.ndarray,
        t: float,
        dt: float,
        dW: np.ndarray | None,
        extra_drift: ExtraDrift | None = None,
    ) -> np.ndarray:
        """One step from ``x`` (N, d_x) at t with increments dW (N, d_w) (None: no noise)."""
        m = self.model
        inc = m.drift(x, t)
        if extra_drift is not None:
            inc = inc + extra_drift(x, t)
        out = x + dt * inc
        if dW is None:
            return out
        s = m.diffusion(x, t)
        if self.noise == "additive":
            from .euler_maruyama import apply_diffusion

            return out + apply_diffusion(m, s, dW)
        out += s * dW + 0.5 * s * self.diffusion_dx(x, t) * (dW * dW - dt)
        return out


@hookimpl
def cpfw_schemes():
    return [
        PluginSpec(
            "milstein",
            Milstein,
            "Milstein, strong order 1 for diagonal noise (model's diffusion_dx or a finite difference)",
        )
    ]
