"""Likelihood truncation (plugin ``truncate_likelihood``): the earlier scheme the CPF is contrasted with.

The kernel is unchanged (K_n) and the weights become g_n 1_{C_n}: log_weight_mask returns 0 for a
particle in C_n and -inf outside (docs/method.md#truncated-likelihood). This is a different filter from the CPF,
which constrains the dynamics and keeps the weights g_n; it is named distinctly in outputs. When
no particle is in C_n the filter records a weight collapse (``failed``). The prior is pi_0 unless
``prior_side`` or ``prior_box`` is given.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cpfw import hookimpl
from cpfw.protocols import Kernel, Model, PluginSpec, Propagation, Window

from .base import ConstraintBase
from .sets import ConstraintSet

__all__ = ["TruncateLikelihood"]


class TruncateLikelihood(ConstraintBase):
    """Weights g_n 1_{C_n}, kernel K_n unchanged.

    Parameters
    ----------
    p : float > 0
        Level of C_n = {log g_n > -p} (default 8; the authors' code uses 4).
    prior_side, prior_box : see :class:`~.base.ConstraintBase` (default: keep pi_0).
    region : ConstraintSet or None
        A fixed C_n instead of the likelihood set.
    """

    name = "truncate_likelihood"
    needs_weights = True  # the mask 1_{C_n} multiplies the weights

    def __init__(
        self,
        *,
        p: float = 8.0,
        prior_side: float | None = None,
        prior_box: Any = None,
        region: ConstraintSet | None = None,
    ):
        super().__init__(p=p, prior_side=prior_side, prior_box=prior_box, region=region)
        self._families: dict[int, Any] = {}

    def constrain(self, kernel: Kernel, model: Model) -> _Unchanged:
        self.check_model(model)
        return _Unchanged(kernel)

    def log_weight_mask(self, y: np.ndarray, x: np.ndarray, model: Model) -> np.ndarray:
        """0 where x^i is in C_n, -inf elsewhere; (N,)."""
        if self.region is not None:
            cset = self.region
        else:
            fam = self._families.get(id(model))
            if fam is None or fam[0] is not model:
                fam = (model, self.family(model))
                self._families[id(model)] = fam
            cset = fam[1].at(y)
        return np.where(cset.contains(x), 0.0, -np.inf)


class _Unchanged:
    """K_n as a ConstrainedKernel: the kernel's own path, no log-weight."""

    def __init__(self, kernel: Kernel):
        self.kernel = kernel

    def propagate_window(
        self, x: np.ndarray, window: Window, rng: np.random.Generator
    ) -> Propagation:
        return Propagation(self.kernel.propagate(x, window.t0, window.t1, rng))


@hookimpl
def cpfw_constraints():
    return [
        PluginSpec(
            "truncate_likelihood",
            TruncateLikelihood,
            "Earlier scheme: weights g_n 1_{C_n} with the kernel unchanged (not the CPF)",
        )
    ]
