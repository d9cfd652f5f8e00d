"""The exact transition of a linear-Gaussian SDE: X(t1) = F X(t0) + w, w ~ N(0, Q) (Van Loan).

Needs a model with ``transition(t0, t1) -> (F, Q)`` (``linear_gaussian`` has one); a model with an
affine drift adds ``transition_offset(t0, t1)`` (d_x,) to F X (``ornstein_uhlenbeck``).
"""

from __future__ import annotations

import numpy as np

from cpfw import hookimpl
from cpfw.errors import ParameterError
from cpfw.protocols import ExtraDrift, Model, PluginSpec
from cpfw.validation import check_states, check_window

#: L with L L^T = Q by Q: the same Q in every model of a harness sweep point (issue 23).
_FACTORS: dict[tuple, np.ndarray] = {}


def noise_factor(Q: np.ndarray) -> np.ndarray:
    """L = V sqrt(max(w, 0)) from the eigendecomposition Q = V diag(w) V^T (Q may be singular,
    B of low rank), kept per Q for the process (read-only)."""
    Q = np.ascontiguousarray(Q, dtype=float)
    key = (Q.shape, Q.tobytes())
    L = _FACTORS.get(key)
    if L is None:
        w, V = np.linalg.eigh(Q)
        L = V * np.sqrt(np.clip(w, 0.0, None))
        L.setflags(write=False)
        if len(_FACTORS) >= 256:
            _FACTORS.clear()
        _FACTORS[key] = L
    return L


class ExactLinear:
    name = "exact_linear"
    fused = False

    def __init__(self, model: Model):
        if not callable(getattr(model, "transition", None)):
            raise ParameterError(
                "model",
                f"exact_linear needs a linear model with transition(t0, t1); {model.name!r} has none",
            )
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
        if extra_drift is not None:
            raise ParameterError(
                "extra_drift", "the exact linear transition cannot add a drift; use euler_maruyama"
            )
        m = self.model
        x = check_states("x", x, m.d_x)
        t0, t1 = check_window(t0, t1)
        return self._move(x, t0, t1, rng, noise)

    def trusted_propagate(
        self, x: np.ndarray, t0: float, t1: float, rng: np.random.Generator
    ) -> np.ndarray:
        """``propagate(x, t0, t1, rng)`` without its input checks, for a caller that made
        ``x`` itself, an (N, d_x) float64 array, and passes floats t0 <= t1 (``simulate``'s one
        path, issue 23): the same numbers."""
        return self._move(x, t0, t1, rng, True)

    def _move(self, x, t0: float, t1: float, rng, noise: bool) -> np.ndarray:
        m = self.model
        F, Q = m.transition(t0, t1)
        out = x @ F.T
        offset = getattr(self.model, "transition_offset", None)
        if offset is not None:  # an affine drift (Ornstein-Uhlenbeck with a mean)
            out += offset(t0, t1)
        if noise:
            out += rng.standard_normal(out.shape) @ noise_factor(Q).T
        return np.ascontiguousarray(out)


@hookimpl
def cpfw_schemes():
    return [
        PluginSpec(
            "exact_linear",
            ExactLinear,
            "Exact Gaussian transition of a linear SDE (F, Q by Van Loan's method)",
        )
    ]
