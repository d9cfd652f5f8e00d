"""Euler-Maruyama for any model (docs/method.md#continuous-discrete-model), vectorised over particles.

    X_{j+1} = X_j + h [a(X_j, t_j) + u(X_j, t_j)] + sqrt(h) s(X_j, t_j) Z_j,   Z_j ~ N(0, I_{d_w})

with u an optional extra drift (the barrier's). A window [t0, t1] is cut into J = ceil((t1-t0)/h)
equal steps. A model may provide a fused fast path (``model.fused_kernel("euler_maruyama")``); the
factory uses it unless ``fused=False``. Like every scheme it only reads what the model's drift and
diffusion return (they may return their input, a read-only or an integer array): the arithmetic
goes to arrays the kernel allocated.

The draws Z_j come from one stream per particle (:mod:`cpfw.streams`), seeded from ``rng`` at the
start of the window: row i of Z_j is the next d_w normals of particle i's stream. A fused kernel
that draws particle i's Gaussians in the order step, component from the same streams (Lorenz-96's)
therefore follows the same paths as this kernel, to rounding.
"""

from __future__ import annotations

import numpy as np

from cpfw import hookimpl
from cpfw.errors import ParameterError
from cpfw.kernels import start_window
from cpfw.protocols import ExtraDrift, Model, PluginSpec
from cpfw.streams import fill_normals, particle_streams


def apply_diffusion(model: Model, s, z: np.ndarray) -> np.ndarray:
    """s(x, t) Z for a batch of draws ``z`` (N, d_w), by the model's noise type; returns (N, d_x)."""
    if model.noise_type in ("scalar", "diagonal"):
        return s * z
    s = np.asarray(s)
    if s.ndim == 2:  # (d_x, d_w), shared by every particle
        return z @ s.T
    return np.einsum("nij,nj->ni", s, z)


class EulerMaruyama:
    """The generic numpy Euler-Maruyama kernel of a model."""

    name = "euler_maruyama"
    fused = False
    #: every noise class (docs/method.md#sde-schemes): strong order 1/2, 1 for additive noise
    noise_types = ("additive", "diagonal", "general")

    def __init__(self, model: Model):
        self.model = model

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
        m = self.model
        out, t0, t1, J, dt = start_window(m, x, t0, t1)
        sq = np.sqrt(dt)
        z = np.empty((out.shape[0], m.d_w))
        inc = np.empty_like(out)  # the scheme's own buffer: the drift's return value is only read
        states = particle_streams(rng, out.shape[0]) if noise else None
        for j in range(J):
            t = t0 + j * dt
            a = m.drift(out, t)
            if extra_drift is not None:
                np.add(a, extra_drift(out, t), out=inc)
                inc *= dt
            else:
                np.multiply(a, dt, out=inc)
            if noise:
                fill_normals(states, z)
                inc += sq * apply_diffusion(m, m.diffusion(out, t), z)
            out += inc
        return out


def make_euler_maruyama(model: Model, *, fused: bool = True):
    """The model's fused Euler-Maruyama if it has one (and ``fused``), else the generic numpy one."""
    if not isinstance(fused, bool):
        raise ParameterError("fused", f"must be True or False, got {fused!r}")
    if fused:
        k = model.fused_kernel("euler_maruyama")
        if k is not None:
            return k
    return EulerMaruyama(model)


@hookimpl
def cpfw_schemes():
    return [
        PluginSpec(
            "euler_maruyama",
            make_euler_maruyama,
            "Euler-Maruyama, vectorised over particles; uses a model's fused path when it has one",
        )
    ]
