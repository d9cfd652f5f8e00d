"""A base class for continuous-discrete models with a linear-Gaussian observation model.

Concrete models (plugins) subclass :class:`SDEModel` and supply the drift, diffusion, prior and
initial truth; this class owns observation times, the step count of a window and the observation
model (docs/method.md#continuous-discrete-model, docs/architecture.md#protocols).
"""

from __future__ import annotations

import math

import numpy as np

from .observation import LinearGaussianObservation
from .protocols import NoiseType
from .validation import check_increasing, check_int, check_positive

__all__ = ["SDEModel", "n_steps", "observation_times"]


def n_steps(t0: float, t1: float, h: float) -> int:
    """Steps J = ceil((t1 - t0) / h) of a window (rounded first, so 0.1 / 1e-3 gives 100)."""
    return max(1, math.ceil(round((t1 - t0) / h, 9)))


def observation_times(times=None, dt_obs=None, n_obs=None, t0: float = 0.0) -> np.ndarray:
    """t_0..t_M from explicit ``times`` or from ``dt_obs`` and ``n_obs`` (a uniform grid)."""
    if times is not None:
        return check_increasing("times", times)
    dt = check_positive("dt_obs", dt_obs)
    m = check_int("n_obs", n_obs, minimum=1)
    return t0 + dt * np.arange(m + 1, dtype=float)


class SDEModel:
    """Shared parts of a model: observation times, step h, observation model and geometry.

    Subclasses set ``name``, ``params``, ``d_x``, ``d_w``, ``noise_type``, ``additive``, ``scheme``,
    ``prior_mean``, ``prior_std`` and implement ``drift``, ``diffusion``, ``sample_prior`` and
    ``initial_truth``.
    """

    name: str = "model"
    noise_type: NoiseType = "general"
    additive: bool = True
    scheme: str = "euler_maruyama"
    #: Spatial layout of the state for localisation: None, or ("ring", d_x) for periodic models.
    geometry: tuple | None = None
    #: Positions of the observed components on the geometry (len d_y), when it has one.
    obs_positions: np.ndarray | None = None

    def __init__(self, *, times: np.ndarray, h: float, H, R, d_x: int):
        self.times = np.asarray(times, dtype=float)
        self.h = check_positive("h", h)
        self.obs = LinearGaussianObservation(H, R, d_x)

    # -- observation model ---------------------------------------------------------------------
    @property
    def H(self) -> np.ndarray:
        return self.obs.H

    @property
    def R(self) -> np.ndarray:
        return self.obs.R

    @property
    def d_y(self) -> int:
        return self.obs.d_y

    @property
    def n_obs(self) -> int:
        """M, the number of observation times after t_0."""
        return self.times.size - 1

    def obs_mean(self, x: np.ndarray) -> np.ndarray:
        return self.obs.obs_mean(x)

    def loglik(self, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        return self.obs.loglik(y, x)

    def sample_obs(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return self.obs.sample(x, rng)

    def n_steps(self, t0: float, t1: float) -> int:
        """Integration steps of the window [t0, t1]."""
        return n_steps(t0, t1, self.h)

    # -- kernels -----------------------------------------------------------------------------
    def fused_kernel(self, scheme: str, **params):
        """A model-specific fast path for ``scheme`` (a Kernel), or None. Default: none."""
        return None

    def __repr__(self) -> str:
        return (
            f"<{type(self).__name__} {self.name!r}: d_x={self.d_x}, d_y={self.d_y}, "
            f"M={self.n_obs}, h={self.h}>"
        )
