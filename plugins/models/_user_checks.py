"""Checks of user functions on the probe batch (plugin ``user_sde``; docs/user-guide.md#user-functions).

A user function is called once at model creation on a probe batch of 3 states, and refused with a
:class:`~cpfw.errors.ParameterError` naming the parameter when it

- raises, or returns another shape than the contract's (:func:`probe`);
- returns something that is not a real number array (complex, object, bool, str: a complex m(x)
  would lose its imaginary part silently, an object array fails later inside a scheme);
- writes into its input (a drift that does ``x += ...`` would move the scheme's own state; cpfw
  passes its arrays without a copy, so it detects the mutation here instead);
- or, for a derivative (``obs_jacobian``, ``diffusion_dx``), disagrees with a central finite
  difference of the function it differentiates (:func:`check_derivative`), with the measured error.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from cpfw.errors import ParameterError

__all__ = ["probe", "check_derivative", "central_dx"]

#: The array kinds accepted from a user function: signed and unsigned integers and floats.
_REAL_KINDS = "iuf"

#: Relative tolerance of a derivative against its central finite difference (the difference's
#: own error is O(eps^(2/3)) ~ 4e-11 relative for smooth functions; a wrong sign, factor or
#: transpose is an O(1) error).
DERIVATIVE_RTOL = 1e-4


def _shape_error(name: str, expected: tuple | str, got: Any) -> ParameterError:
    shape = getattr(got, "shape", None)
    got_txt = f"shape {tuple(shape)}" if shape is not None else f"{type(got).__name__} {got!r}"
    return ParameterError(
        name, f"on a probe batch of 3 states returned {got_txt}; expected shape {expected}"
    )


def probe(
    name: str, fn: Callable, args: tuple, expected: tuple | Callable[[tuple], bool], shown=None
) -> np.ndarray:
    """Call ``fn(*args)`` on copies of the probe arrays and return its result as an array.

    ``expected`` is the shape, or a predicate of the shape (then ``shown`` is the shape as the
    error message writes it). Refused: an exception, another shape, a dtype that is not a real
    number, and a write into any of the arguments.
    """
    if not callable(fn):
        raise ParameterError(name, f"must be a callable, got {fn!r}")
    copies = tuple(np.array(a, copy=True) if isinstance(a, np.ndarray) else a for a in args)
    try:
        out = fn(*copies)
    except Exception as exc:
        raise ParameterError(
            name, f"failed on a probe batch of shape {args[0].shape}: {type(exc).__name__}: {exc}"
        ) from exc
    for i, (a, c) in enumerate(zip(args, copies, strict=True)):
        if isinstance(a, np.ndarray) and not np.array_equal(a, c, equal_nan=True):
            what = "its input x" if i == 0 else f"its argument {i + 1}"
            raise ParameterError(
                name,
                f"writes into {what} (on the probe batch); a user function must not change its "
                "input: compute into a new array (e.g. y = x * 2, not x *= 2)",
            )
    arr = np.asarray(out) if hasattr(out, "shape") else None
    ok = arr is not None and (expected(arr.shape) if callable(expected) else arr.shape == expected)
    if not ok:
        raise _shape_error(name, shown if shown is not None else expected, out)
    if arr.dtype.kind not in _REAL_KINDS:
        raise ParameterError(
            name,
            f"on a probe batch of 3 states returned an array of dtype {arr.dtype}; expected real "
            "numbers (float or integer)",
        )
    return arr


def central_dx(fn: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> np.ndarray:
    """d fn_i / d x_i (N, d_x) at ``x`` (N, d_x) by central differences, one component at a time
    (step eps^(1/3) max(1, |x_i|)); the d_x perturbed batches run as stacked states in chunks of
    about 2e6 floats."""
    x = np.asarray(x, dtype=float)
    N, d = x.shape
    step = np.cbrt(np.finfo(float).eps) * np.maximum(1.0, np.abs(x))
    out = np.empty((N, d))
    chunk = max(1, int(2e6 // max(1, N * d)))
    for j0 in range(0, d, chunk):
        js = np.arange(j0, min(d, j0 + chunk))
        B = js.size
        xp = np.repeat(x[None], B, axis=0)  # (B, N, d)
        xm = xp.copy()
        hj = step[:, js].T  # (B, N)
        xp[np.arange(B), :, js] += hj
        xm[np.arange(B), :, js] -= hj
        fp = np.asarray(fn(xp.reshape(B * N, d)), dtype=float).reshape(B, N, d)
        fm = np.asarray(fn(xm.reshape(B * N, d)), dtype=float).reshape(B, N, d)
        out[:, js] = ((fp[np.arange(B), :, js] - fm[np.arange(B), :, js]) / (2.0 * hj)).T
    return out


def check_derivative(
    name: str, got: np.ndarray, ref: np.ndarray, scale: float, of: str, layout: str = ""
) -> None:
    """Refuse a user derivative ``got`` that differs from its finite difference ``ref`` by more
    than DERIVATIVE_RTOL (1 + max|ref| + ``scale``) where ``ref`` is finite; ``scale`` is the
    size of the function's values (the difference's rounding error grows with it), ``of`` names
    that function."""
    live = np.isfinite(ref)  # where the function itself is finite on the probe and around it
    diff = np.abs(np.asarray(got, dtype=float)[live] - ref[live])
    err = float(np.max(diff, initial=0.0))
    tol = DERIVATIVE_RTOL * (1.0 + float(np.max(np.abs(ref[live]), initial=0.0)) + scale)
    if not err <= tol:  # also NaN
        raise ParameterError(
            name,
            f"disagrees with a central finite difference of {of} on the probe batch: max "
            f"difference {err:.3g} (tolerance {tol:.3g}); check its sign, scale and layout"
            + (f" ({layout})" if layout else ""),
        )
