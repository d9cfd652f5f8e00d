"""Noise classes of models and the ones each scheme integrates (docs/method.md#sde-schemes).

A model's noise is *additive* (the diffusion does not depend on the state: ``model.additive``),
*diagonal* multiplicative (s(x, t) is (N, d_x): component i is driven by W_i alone) or *general*
multiplicative (s(x, t) is (N, d_x, d_w)). A scheme declares the classes it integrates; asking it
for another is a ParameterError naming the scheme and the model.
"""

from __future__ import annotations

from collections.abc import Sequence

from cpfw.errors import ParameterError
from cpfw.protocols import Model

__all__ = ["NOISE_CLASSES", "check_noise", "noise_class"]

NOISE_CLASSES = ("additive", "diagonal", "general")


def noise_class(model: Model) -> str:
    """The class "additive", "diagonal" (multiplicative) or "general" (multiplicative) for ``model``."""
    if getattr(model, "additive", False):
        return "additive"
    return "diagonal" if model.noise_type in ("scalar", "diagonal") else "general"


def check_noise(scheme: str, supported: Sequence[str], model: Model) -> str:
    """The model's noise class if ``scheme`` integrates it, else a ParameterError naming both."""
    cls = noise_class(model)
    if cls not in supported:
        what = "additive" if cls == "additive" else f"{cls} multiplicative"
        raise ParameterError(
            "scheme",
            f"scheme {scheme!r} integrates {' or '.join(supported)} noise; model "
            f"{getattr(model, 'name', model)!r} has {what} noise "
            f"(noise_type={model.noise_type!r}, additive={bool(getattr(model, 'additive', False))})",
        )
    return cls
