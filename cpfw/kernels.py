"""Building kernels by name and resolving a filter's ``kernel=`` argument."""

from __future__ import annotations

from typing import Any

from .errors import ParameterError
from .protocols import Kernel, Model
from .registry import get_registry
from .validation import check_model, check_plugin_name

__all__ = ["make_kernel", "resolve_kernel"]


def make_kernel(name: str, model: Model, **params: Any) -> Kernel:
    """The kernel K^h of scheme plugin ``name`` for ``model``; ``propagate(x, t0, t1, rng)``."""
    check_model("model", model)
    return get_registry().make("schemes", name, model, **params)


def resolve_kernel(model: Model, kernel: str | Kernel | None) -> Kernel:
    """None: the model's default scheme; a str: that scheme plugin; else a Kernel, used as given."""
    check_model("model", model)
    if kernel is None:
        check_plugin_name("scheme", model.scheme, "schemes")
        return make_kernel(model.scheme, model)
    if isinstance(kernel, str):
        check_plugin_name("kernel", kernel, "schemes")
        return make_kernel(kernel, model)
    if not callable(getattr(kernel, "propagate", None)):
        raise ParameterError(
            "kernel", f"expected None, a scheme name or an object with propagate(), got {kernel!r}"
        )
    return kernel
