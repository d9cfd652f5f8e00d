"""The likelihood sets C_n of any observation model with a gradient (docs/method.md#nonlinear-observations).

For an observation model with mean m(x), Jacobian Jm(x) and a level function J of the residual
(:class:`cpfw.obs_models.Observation`), over the components o observed in y_n,

    C_n = {x : J(c - m_o(x)) < p},   c = y_n,o,
    grad_x J = -Jm_o(x)^T phi(c - m_o(x))

(Gaussian noise: J = 1/2 ||c - m_o(x)||^2_{R_oo^{-1}}, phi = R_oo^{-1} (c - m_o(x)); Student-t:
see cpfw.obs_models). ``rejection`` and ``truncate_likelihood`` use :meth:`ObservationLevelSet.contains`,
the ``barrier`` its gradient, and the barrier's moving centre c(t) lives in observation space.

The linear-Gaussian model keeps :class:`~.sets.LikelihoodFamily` (and the barrier's fused
kernels): :func:`family_for_model` chooses.
"""

from __future__ import annotations

import numpy as np

from cpfw.errors import ParameterError
from cpfw.observation import LinearGaussianObservation
from cpfw.validation import check_positive

from .sets import ConstraintSet, LikelihoodFamily, finite_weighted_mean, observed_components

__all__ = ["ObservationFamily", "ObservationLevelSet", "family_for_model"]


class ObservationFamily:
    """The sets C_n = {x : J(y_n,o - m_o(x)) < p} of one observation model, for any y_n."""

    def __init__(self, obs, p: float = 8.0):
        for attr in ("obs_mean", "vjp", "level"):
            if not callable(getattr(obs, attr, None)):
                raise ParameterError(
                    "model", f"the likelihood set needs an observation model with {attr}()"
                )
        self.obs = obs
        self.d_y, self.d_x = obs.d_y, obs.d_x
        self.p = check_positive("p", p)

    def at(self, y) -> ObservationLevelSet:
        """C_n for the observation ``y`` (d_y,); NaN components are left out."""
        y, mask = observed_components(y, self.d_y)
        idx = np.flatnonzero(mask)
        return ObservationLevelSet(self.obs, idx, y[idx].copy(), self.p, self.d_x)


class ObservationLevelSet(ConstraintSet):
    """C = {x : J(c - m_o(x)) < p} over the observed components ``idx``; centre c (d_o,)."""

    smooth = True

    def __init__(self, obs, idx: np.ndarray, centre: np.ndarray, p: float, d_x: int):
        self.obs = obs
        self.idx = idx
        self.centre = np.asarray(centre, dtype=float)
        self.bound = float(p)
        self.d_x = int(d_x)
        self.w_diag = None  # no fused (linear-Gaussian) path

    @property
    def p(self) -> float:
        return self.bound

    def recentred(self, centre: np.ndarray) -> ObservationLevelSet:
        """The same set around another centre (d_o,) in observation space (the barrier's c(t))."""
        return ObservationLevelSet(self.obs, self.idx, centre, self.bound, self.d_x)

    def mean_obs(self, x: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
        """The particles' mean predicted observation mean_i m_o(x^i) (d_o,) (the barrier's c_0),
        weighted by ``w`` (N,) when given, over the particles whose m_o is finite."""
        with np.errstate(all="ignore"):
            m = self.obs.obs_mean(x)[:, self.idx]
        return finite_weighted_mean(m, w)

    def residual(self, x: np.ndarray) -> np.ndarray:
        """c - m_o(x) for a batch (N, d_x); returns (N, d_o)."""
        return self.centre - self.obs.obs_mean(x)[:, self.idx]

    def level(self, x: np.ndarray) -> np.ndarray:
        return self.obs.level(self.residual(x), self.idx)[0]

    def level_grad(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        J, phi = self.obs.level(self.residual(x), self.idx)
        return J, -self.obs.vjp(x, phi, self.idx)


def family_for_model(model, p: float):
    """The likelihood-set family of ``model``: the linear-Gaussian one (fused paths) or the general one."""
    obs = getattr(model, "obs", None)
    if obs is None or isinstance(obs, LinearGaussianObservation):
        return LikelihoodFamily.from_model(model, p)
    return ObservationFamily(obs, p)
