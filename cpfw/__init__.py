"""cpfw: constrained particle filters for continuous-discrete state space models.

The public API (docs/architecture.md#public-api)::

    import cpfw
    cpfw.plugins()
    model = cpfw.make_model("lorenz96", d_x=100, rng=0)
    data = cpfw.simulate(model, rng=1)
    pf = cpfw.make_filter("bootstrap", model, N=100, rng=2, constraint="barrier")
    out = pf.batch_filter(data["y"])
    cpfw.nmse(out["mean"], data["truth"])
"""

from __future__ import annotations

from typing import Any

from . import threads  # noqa: F401  (first: OpenMP's wait policy before numba's first parallel call)
from ._version import __version__
from .errors import (
    CpfwError,
    DuplicatePluginError,
    LockedError,
    MissingDependencyError,
    NumericalError,
    ParameterError,
    PluginError,
    PluginLoadWarning,
    StorageError,
    StorageWarning,
    UnknownNameError,
    UnknownPluginError,
)
from .hookspecs import hookimpl, hookspec
from .kernels import make_kernel
from .metrics import nmse, rmse
from .observations_io import observations_for, read_observations
from .protocols import (
    ConstrainedKernel,
    Constraint,
    Filter,
    Kernel,
    Model,
    PluginSpec,
    Propagation,
    Resampler,
    Smoother,
    Window,
)
from .registry import get_registry, plugins, register, unregister
from .rng import RngLike
from .simulate import simulate

__all__ = [
    "__version__",
    "CpfwError",
    "MissingDependencyError",
    "ConstrainedKernel",
    "Constraint",
    "DuplicatePluginError",
    "LockedError",
    "NumericalError",
    "Filter",
    "Kernel",
    "Model",
    "ParameterError",
    "PluginError",
    "PluginLoadWarning",
    "PluginSpec",
    "Propagation",
    "Resampler",
    "Smoother",
    "StorageError",
    "StorageWarning",
    "UnknownNameError",
    "UnknownPluginError",
    "Window",
    "compare",
    "hookimpl",
    "hookspec",
    "infer",
    "load",
    "load_estimates",
    "make_constraint",
    "make_filter",
    "make_kernel",
    "make_model",
    "make_resampler",
    "make_smoother",
    "nmse",
    "observations_for",
    "read_observations",
    "plugins",
    "register",
    "rmse",
    "simulate",
    "tune",
    "unregister",
]


def make_model(name: str, *, rng: RngLike = 0, **params: Any) -> Model:
    """The model plugin ``name`` built with ``params``; its random parts come from ``rng``."""
    return get_registry().make("models", name, rng=rng, **params)


def make_filter(name: str, model: Model, **params: Any) -> Filter:
    """The filter plugin ``name`` for ``model`` (N, rng, kernel, constraint, resampler, ...)."""
    from .validation import check_model

    check_model("model", model)
    return get_registry().make("filters", name, model, **params)


def make_constraint(name: str, **params: Any) -> Constraint:
    """The constraint plugin ``name`` (e.g. "barrier", "rejection") built with ``params``."""
    return get_registry().make("constraints", name, **params)


def make_resampler(name: str, **params: Any) -> Resampler:
    """The resampler plugin ``name``: a callable ``(weights, rng) -> ancestor indices``."""
    return get_registry().make("resamplers", name, **params)


def make_smoother(name: str, filter: Filter, **params: Any) -> Smoother:
    """The smoother plugin ``name`` ("rts", "ffbs", "fixed_lag") on a fresh ``filter``;
    ``.smooth(zs)`` returns the smoothed means, variances and draws (docs/method.md#smoothers)."""
    return get_registry().make("smoothers", name, filter, **params)


def __getattr__(name: str) -> Any:
    # The harness pulls in more (multiprocessing, optional dask): import it on first use.
    if name in ("compare", "load", "load_estimates"):
        from . import harness

        return getattr(harness, name)
    if name == "tune":
        from . import tuning

        return tuning.tune
    if name == "infer":
        from . import inference

        return inference.infer
    raise AttributeError(f"module 'cpfw' has no attribute {name!r}")
