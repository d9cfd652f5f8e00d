"""The indicator constraint realised exactly by rejection (plugin ``rejection``): K^_n itself.

docs/method.md#rejection. For each particle, the whole path from x_{n-1}^i over [t_{n-1}, t_n] is
redrawn through the kernel until its end point lies in C_n, so the accepted end point has law

    K^_n(x', dx) = 1_{C_n}(x) K_n(x', dx) / K_n(x', C_n).

All not-yet-accepted particles are redrawn together, one kernel call per round. The weights stay
g_n (the acceptance rate is never multiplied in). After ``max_tries`` draws a particle is *capped*:
``on_cap="keep"`` keeps its last draw (outside C_n), ``on_cap="barrier"`` replaces it by a barrier
path (plugin ``barrier`` with ``mu``, ``k``). Each window reports ``tries`` (mean draws per
particle), ``tries_max`` and ``capped`` (number of capped particles), recorded per time by the
filter. The constrained prior is the coordinate-wise truncated normal on C_0 (see ``base``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cpfw import hookimpl
from cpfw.protocols import Kernel, Model, PluginSpec, Propagation, Window
from cpfw.validation import check_choice, check_int

from .barrier import Barrier, BarrierKernel
from .base import ConstraintBase
from .sets import ConstraintSet

__all__ = ["Rejection", "RejectionKernel"]


class Rejection(ConstraintBase):
    """The exact constrained kernel by rejection of whole paths.

    Parameters
    ----------
    p : float > 0
        Level of C_n = {log g_n > -p} (default 8; the authors' code uses 4).
    max_tries : int >= 1
        Draws per particle and window before it is capped (default 1000).
    on_cap : {"keep", "barrier"}
        What a capped particle gets: its last draw, or a barrier path (default "keep").
    mu, k : float
        Barrier strength and sharpness for ``on_cap="barrier"`` (defaults 50, 100).
    tame : bool
        The barrier fallback's stable step at large h (default True; docs/method.md#barrier-step).
    prior_side, prior_box, region
        See :class:`~.base.ConstraintBase`.
    """

    name = "rejection"

    def __init__(
        self,
        *,
        p: float = 8.0,
        max_tries: int = 1000,
        on_cap: str = "keep",
        mu: float = 50.0,
        k: float = 100.0,
        prior_side: float | None = 3.0,
        prior_box: Any = None,
        region: ConstraintSet | None = None,
        tame: bool = True,
    ):
        self.max_tries = check_int("max_tries", max_tries, minimum=1)
        self.on_cap = check_choice("on_cap", on_cap, ("keep", "barrier"))
        super().__init__(p=p, prior_side=prior_side, prior_box=prior_box, region=region)
        # the fallback (validates mu and k even when on_cap="keep")
        self.fallback = Barrier(mu=mu, k=k, p=p, prior_side=None, region=region, tame=tame)
        self.params.update(max_tries=self.max_tries, on_cap=self.on_cap, mu=mu, k=k, tame=tame)

    def constrain(self, kernel: Kernel, model: Model) -> RejectionKernel:
        self.check_model(model)
        fallback = self.fallback.constrain(kernel, model) if self.on_cap == "barrier" else None
        return RejectionKernel(self, kernel, model, fallback)


class RejectionKernel:
    """K^_n by rejection; see :class:`Rejection`."""

    def __init__(
        self, rejection: Rejection, kernel: Kernel, model: Model, fallback: BarrierKernel | None
    ):
        self.rejection = rejection
        self.kernel = kernel
        self.model = model
        self.family = rejection.family(model)
        self.fallback = fallback

    def window_set(self, window: Window) -> ConstraintSet | None:
        if self.rejection.region is not None:
            return self.rejection.region
        if window.y_next is None:
            return None
        return self.family.at(window.y_next)

    def propagate_window(
        self, x: np.ndarray, window: Window, rng: np.random.Generator
    ) -> Propagation:
        t0, t1 = window.t0, window.t1
        out = self.kernel.propagate(x, t0, t1, rng)
        cset = self.window_set(window)
        if cset is None:
            return Propagation(out, None, {"tries": 1.0, "tries_max": 1.0, "capped": 0.0})
        n = x.shape[0]
        tries = np.ones(n, dtype=np.int64)
        # a particle that is already non-finite (a diverged path, weight 0) is not redrawn
        pending = np.flatnonzero(~cset.contains(out) & np.isfinite(x).all(axis=1))
        for _ in range(self.rejection.max_tries - 1):
            if pending.size == 0:
                break
            new = self.kernel.propagate(x[pending], t0, t1, rng)
            tries[pending] += 1
            ok = cset.contains(new)
            out[pending[ok]] = new[ok]
            out[pending[~ok]] = new[~ok]  # the last draw, kept if capped
            pending = pending[~ok]
        if pending.size and self.fallback is not None:
            c_start = None
            if hasattr(cset, "idx"):  # the moving centre from all particles, not the capped ones
                c_start = BarrierKernel.start_centre(cset, x, window.y_prev, window.weights)
            out[pending] = self.fallback.move(x[pending], window, rng, cset, c_start)
        diagnostics = {
            "tries": float(tries.mean()),
            "tries_max": float(tries.max()),
            "capped": float(pending.size),
        }
        return Propagation(out, None, diagnostics)


@hookimpl
def cpfw_constraints():
    return [
        PluginSpec(
            "rejection",
            Rejection,
            "Exact constrained kernel: redraw each path until its end point is in C_n (capped)",
        )
    ]
