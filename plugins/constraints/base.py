"""What the constraint plugins share: the sets C_0 and C_n of a model, and the constrained prior.

C_0 is the hypercube of side ``prior_side`` prior standard deviations around the prior's centre
(docs/method.md#constraint-sets: side 3 sigma_x), or an explicit :class:`~.sets.Box` (``prior_box``);
pi^_0 = 1_{C_0} pi_0 / pi_0(C_0) is sampled coordinate-wise with truncated normals (exact for a
product-Gaussian prior such as Lorenz-96's N(x_0, sigma_x^2 I)). C_n is the likelihood superlevel
set {x : log g_n(x) > -p} of :class:`~.sets.LikelihoodFamily`, or a fixed ``region`` (any
:class:`~.sets.ConstraintSet` made for the model's d_x).

p: the seed text says p = 8 (the default here); the authors' public code uses p = 4.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cpfw.errors import ParameterError
from cpfw.protocols import Model
from cpfw.validation import check_positive

from .level import ObservationFamily, family_for_model
from .sets import Box, ConstraintSet, LikelihoodFamily

__all__ = ["ConstraintBase"]


class ConstraintBase:
    """Parameters and sets common to the constraint plugins.

    Parameters
    ----------
    p : float > 0
        Level of the likelihood superlevel set C_n = {x : log g_n(x) > -p} (default 8).
    prior_side : float > 0 or None
        Side of the hypercube C_0 in prior standard deviations (default 3); None keeps pi_0.
    prior_box : Box or (lower, upper) or None
        An explicit C_0 (overrides ``prior_side``); must have the model's d_x.
    region : ConstraintSet or None
        A fixed set used as C_n at every observation time instead of the likelihood set.
    """

    name = "constraint"
    #: True when the constraint changes the particle weights (proposal log-weights or a likelihood
    #: mask): then it needs a weighted filter, and an ensemble Kalman filter refuses it up front.
    needs_weights: bool = False
    #: True when the constrained kernel is only a proposal whose weights keep the unconstrained
    #: target pi_n (the guided barrier): a particle filter then still estimates log p(y_1:n) of
    #: the model. False: the filter targets the constrained model pi^_n, and its log-likelihood
    #: is that model's evidence (docs/method.md#what-the-log-likelihood-estimates).
    keeps_target: bool = False

    def __init__(
        self,
        *,
        p: float = 8.0,
        prior_side: float | None = 3.0,
        prior_box: Any = None,
        region: ConstraintSet | None = None,
    ):
        self.p = check_positive("p", p)
        self.prior_side = None if prior_side is None else check_positive("prior_side", prior_side)
        if prior_box is not None and not isinstance(prior_box, Box):
            try:
                if isinstance(prior_box, str | bytes):
                    raise TypeError
                lower, upper = prior_box
                prior_box = Box(lower, upper)
            except (TypeError, ValueError) as exc:  # ParameterError of Box names lower/upper
                why = f" ({exc})" if isinstance(exc, ParameterError) else ""
                raise ParameterError(
                    "prior_box", f"expected a Box or a pair (lower, upper) of (d_x,) arrays{why}"
                ) from None
        self.prior_box = prior_box
        if region is not None and not isinstance(region, ConstraintSet):
            raise ParameterError("region", f"expected None or a ConstraintSet, got {region!r}")
        self.region = region
        self.params: dict[str, Any] = {
            "p": self.p,
            "prior_side": self.prior_side,
            "prior_box": None
            if prior_box is None
            else [prior_box.lower.tolist(), prior_box.upper.tolist()],
            "region": None if region is None else type(region).__name__,
        }

    # -- checks ----------------------------------------------------------------------------------
    def check_model(self, model: Model) -> None:
        """Check that the sets fit the model (ParameterError naming the parameter)."""
        if self.prior_box is not None:
            self.prior_box.check_dim(model.d_x, "prior_box")
        if self.region is not None:
            self.region.check_dim(model.d_x, "region")
        elif getattr(model, "H", None) is None and getattr(model, "obs", None) is None:
            raise ParameterError(
                "model",
                f"the likelihood set C_n needs an observation model (H, or obs with a level "
                f"function); {model.name!r} has none (give region= instead)",
            )

    def family(self, model: Model) -> LikelihoodFamily | ObservationFamily | None:
        """The likelihood sets of ``model`` (docs/method.md#nonlinear-observations), None with a region."""
        return None if self.region is not None else family_for_model(model, self.p)

    # -- C_0 and the constrained prior -------------------------------------------------------------
    def prior_set(self, model: Model) -> Box | None:
        """C_0 for ``model``, or None when pi_0 is kept."""
        if self.prior_box is not None:
            return self.prior_box
        if self.prior_side is None:
            return None
        return Box.around(model.prior_mean, model.prior_std, self.prior_side)

    def sample_prior(self, model: Model, n: int, rng: np.random.Generator) -> np.ndarray | None:
        """n draws from pi^_0 (coordinate-wise truncated normals on C_0), or None to keep pi_0."""
        box = self.prior_set(model)
        if box is None:
            return None
        box.check_dim(model.d_x, "prior_box")
        P0 = getattr(model, "P0", None)
        if P0 is not None and np.any(np.asarray(P0) != np.diag(np.diag(P0))):
            raise ParameterError(
                "prior_side",
                "the coordinate-wise truncated prior needs a prior with independent coordinates "
                "(diagonal P0); use prior_side=None to keep pi_0",
            )
        return box.sample_truncnorm(model.prior_mean, model.prior_std, n, rng)

    def log_weight_mask(self, y: np.ndarray, x: np.ndarray, model: Model) -> np.ndarray | None:
        """None: these constraints act on the dynamics; the weights stay g_n."""
        return None
