"""Constraint plugin ``example_box``: C_n = the box {lower < x < upper} at every time, exactly.

The constrained kernel K^_n(x', dx) = 1_C(x) K_n(x', dx) / K_n(x', C) is realised by rejection:
the paths of the particles whose end point is outside the box are redrawn, all together, until
every end point is inside or ``max_tries`` rounds are used (a capped particle keeps its last draw).
The constrained prior pi^_0 = 1_C pi_0 / pi_0(C) is sampled the same way. The weights stay g_n
(``log_weight_mask`` returns None), so this is a constraint on the dynamics, as in the CPF.

The factory receives the parameters of ``constraint_params`` (or of ``cpfw.make_constraint``);
the filter then calls ``constrain(kernel, model)`` once and ``sample_prior(model, n, rng)``.
"""

from __future__ import annotations

import numpy as np

import cpfw
from cpfw.errors import ParameterError
from cpfw.protocols import Kernel, Model, Propagation, Window
from cpfw.validation import check_int


class BoxConstraint:
    """Keep every component in (lower, upper); see the module docstring.

    Parameters
    ----------
    lower, upper : float
        The bounds of every component, lower < upper.
    max_tries : int >= 1
        Rejection rounds per window before the remaining particles are capped (default 100).
    """

    name = "example_box"

    def __init__(self, *, lower: float = -1.0, upper: float = 1.0, max_tries: int = 100):
        try:
            lower, upper = float(lower), float(upper)
        except (TypeError, ValueError):
            raise ParameterError("lower", f"expected numbers, got {lower!r}, {upper!r}") from None
        if not lower < upper:
            raise ParameterError("upper", f"must be > lower = {lower}, got {upper}")
        self.lower, self.upper = lower, upper
        self.max_tries = check_int("max_tries", max_tries, minimum=1)
        self.params = {"lower": lower, "upper": upper, "max_tries": self.max_tries}

    def contains(self, x: np.ndarray) -> np.ndarray:
        """Membership of each row of ``x`` (N, d_x); returns (N,) bool."""
        return np.all((x > self.lower) & (x < self.upper), axis=1)

    def constrain(self, kernel: Kernel, model: Model) -> BoxKernel:
        """The constrained kernel K^_n built from the filter's kernel."""
        return BoxKernel(self, kernel)

    def sample_prior(self, model: Model, n: int, rng: np.random.Generator) -> np.ndarray:
        """n draws from pi^_0 by rejection of the rows of pi_0 outside the box; (n, d_x)."""
        x = model.sample_prior(n, rng)
        for _ in range(self.max_tries):
            out = ~self.contains(x)
            if not out.any():
                break
            x[out] = model.sample_prior(int(out.sum()), rng)
        return x

    def log_weight_mask(self, y: np.ndarray, x: np.ndarray, model: Model) -> None:
        """None: the constraint acts on the dynamics; the weights stay g_n."""
        return None


class BoxKernel:
    """K^_n of :class:`BoxConstraint` by rejection of whole paths."""

    def __init__(self, box: BoxConstraint, kernel: Kernel):
        self.box = box
        self.kernel = kernel

    def propagate_window(
        self, x: np.ndarray, window: Window, rng: np.random.Generator
    ) -> Propagation:
        """Advance ``x`` (N, d_x) over ``window``; diagnostics: mean tries and capped count."""
        out = self.kernel.propagate(x, window.t0, window.t1, rng)
        tries = np.ones(x.shape[0])
        todo = ~self.box.contains(out)
        for _ in range(self.box.max_tries - 1):
            if not todo.any():
                break
            out[todo] = self.kernel.propagate(x[todo], window.t0, window.t1, rng)
            tries[todo] += 1
            todo[todo] = ~self.box.contains(out[todo])
        return Propagation(out, None, {"tries": float(tries.mean()), "capped": float(todo.sum())})


@cpfw.hookimpl
def cpfw_constraints():
    return [cpfw.PluginSpec("example_box", BoxConstraint, "box C_n by exact rejection")]
