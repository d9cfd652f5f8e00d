"""Truth and observations from a model (docs/method.md#continuous-discrete-model, docs/architecture.md#results)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import xarray as xr

from .errors import NumericalError
from .kernels import resolve_kernel
from .protocols import Kernel, Model
from .results import cf_attrs
from .rng import RngLike, as_generator
from .validation import check_model

__all__ = ["simulate", "simulate_arrays", "time_coords"]


def time_coords(model: Model) -> dict[str, np.ndarray]:
    """Coordinates ``time``, ``state`` and ``obs`` of a model's Datasets."""
    obs = getattr(model, "observed", None)
    obs = np.arange(model.d_y) if obs is None else np.asarray(obs)
    return {"time": model.times, "state": np.arange(model.d_x), "obs": obs}


def simulate_arrays(
    model: Model, rng: RngLike, kernel: str | Kernel | None = None, *, until: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The arrays of :func:`simulate`: ``truth`` (M + 1, d_x) on t_0..t_M and ``y`` (M + 1, d_y)
    with the t_0 row NaN, the same numbers for the same ``rng``, without building a Dataset
    (the harness keeps a small cell's data as arrays, issue 23). Raises as :func:`simulate`.

    ``until``: simulate t_1..t_until only (the same first rows; the later ones stay NaN), e.g.
    the two observations of a JIT warm-up.
    """
    check_model("model", model)
    gen = as_generator(rng)
    k = resolve_kernel(model, kernel)
    t = model.times
    M = t.size - 1
    # a kernel's propagate without its input checks when it has one (the path made here is an
    # (1, d_x) float64 array and the times are the model's, as floats): the same numbers
    trusted = getattr(k, "trusted_propagate", None)
    step, times = (trusted, t.tolist()) if trusted is not None else (k.propagate, t)
    truth = np.empty((M + 1, model.d_x))
    y = np.full((M + 1, model.d_y), np.nan)
    x = np.asarray(model.initial_truth(gen), dtype=float).reshape(1, model.d_x)
    if not _all_finite(x):
        raise _diverged(model, "the initial truth", t, 0)
    truth[0] = x[0]
    with np.errstate(over="ignore", invalid="ignore"):
        for n in range(1, M + 1 if until is None else min(M, int(until)) + 1):
            x = step(x, times[n - 1], times[n], gen)
            if not _all_finite(x):
                raise _diverged(model, "the truth", t, n)
            truth[n] = x[0]
            y[n] = model.sample_obs(x, gen)[0]
            if not _all_finite(y[n]):
                raise _diverged(model, "the observation", t, n)
    return truth, y


def _all_finite(a: np.ndarray) -> bool:
    """Whether every entry of ``a`` is finite: a small array (one state, one observation) by
    Python's ``math.isfinite`` over its items, about 4x faster than numpy's ufunc and reduction
    there (issue 23); a bigger or non-float one by numpy."""
    if a.size <= 16 and a.dtype.kind == "f":
        return all(map(math.isfinite, a.ravel().tolist()))
    return bool(np.isfinite(a).all())


def simulate(model: Model, rng: RngLike, kernel: str | Kernel | None = None) -> xr.Dataset:
    """Simulate the truth X(t_0..t_M) and observations y_1..y_M.

    Returns
    -------
    xarray.Dataset
        ``truth`` (time, state) on t_0..t_M; ``y`` (time, obs) with the t_0 row all NaN (there is
        no observation at t_0), so ``y`` carries values from t_1 on. The ``obs`` coordinate is the
        observed state index where the model has one. The truth is integrated with the model's
        default scheme (``kernel=None``) at step ``model.h``.

    Raises
    ------
    cpfw.NumericalError
        When the truth or an observation stops being finite (a diverging SDE or an unstable step
        ``h``): the message names the model, its parameters and the first time t_n at which it
        happened. No NaN data are ever returned (docs/architecture.md#failures).
    """
    truth, y = simulate_arrays(model, rng, kernel)
    coords = time_coords(model)
    ds = xr.Dataset(
        {
            "truth": (("time", "state"), truth, {"long_name": "true state X(t_n)"}),
            "y": (("time", "obs"), y, {"long_name": "observation y_n (NaN at t_0)"}),
        },
        coords=coords,
        attrs=cf_attrs(
            f"simulation of {model.name}",
            f"cpfw.simulate(model={model.name!r}, rng={rng if isinstance(rng, int) else 'Generator'})",
            {
                "model": model.name,
                "params": model.params,
                "rng": rng if isinstance(rng, int) else None,
            },
        ),
    )
    ds["time"].attrs.update(long_name="time", units="model time units")
    if model.H is not None:
        ds["H"] = (("obs", "state"), np.asarray(model.H), {"long_name": "observation matrix"})
    return ds


def _diverged(model: Model, what: str, t: np.ndarray, n: int) -> NumericalError:
    """The error of a simulation whose ``what`` is not finite at t_n."""
    params = ", ".join(f"{k}={_short(v)}" for k, v in getattr(model, "params", {}).items())
    return NumericalError(
        f"simulate: {what} of model {getattr(model, 'name', model)!r} became non-finite at "
        f"t = {t[n]:g} (observation time {n} of {t.size - 1}) with parameters {params or '(none)'}; "
        f"the SDE diverges or the scheme is unstable at h = {getattr(model, 'h', '?')}: reduce "
        "h or change these parameters"
    )


def _short(value: Any, limit: int = 40) -> str:
    """A parameter value for a message: long lists and matrices shortened."""
    text = repr(value)
    if len(text) > limit:
        shape = np.shape(value) if isinstance(value, list | tuple | np.ndarray) else ()
        text = f"<{'x'.join(map(str, shape))} values>" if shape else text[: limit - 3] + "..."
    return text
