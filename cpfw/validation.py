"""Checks of user input, run before any work is done.

Each check raises :class:`cpfw.errors.ParameterError` naming the parameter and the accepted values.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import ParameterError

__all__ = [
    "check_positive",
    "check_nonnegative",
    "check_int",
    "check_choice",
    "check_matrix",
    "check_vector",
    "check_spd",
    "check_psd",
    "check_increasing",
    "check_unit_interval",
]


def check_positive(name: str, value: float) -> float:
    """Return ``float(value)`` if it is finite and > 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, f"expected a positive number, got {value!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise ParameterError(name, f"must be a finite number > 0, got {value!r}")
    return v


def check_nonnegative(name: str, value: float) -> float:
    """Return ``float(value)`` if it is finite and >= 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, f"expected a number >= 0, got {value!r}") from None
    if not np.isfinite(v) or v < 0:
        raise ParameterError(name, f"must be a finite number >= 0, got {value!r}")
    return v


def check_unit_interval(name: str, value: float, *, open_left: bool = True) -> float:
    """Return ``float(value)`` if it lies in (0, 1] (or [0, 1] with ``open_left=False``)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, f"expected a number in (0, 1], got {value!r}") from None
    lo_ok = v > 0 if open_left else v >= 0
    if not (lo_ok and v <= 1):
        rng = "(0, 1]" if open_left else "[0, 1]"
        raise ParameterError(name, f"must lie in {rng}, got {value!r}")
    return v


def check_int(name: str, value: int, *, minimum: int | None = None) -> int:
    """Return ``int(value)`` if it is an integer (not a bool) and >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise ParameterError(name, f"expected an integer, got {value!r}")
    v = int(value)
    if minimum is not None and v < minimum:
        raise ParameterError(name, f"must be an integer >= {minimum}, got {v}")
    return v


def check_choice(name: str, value: str, choices: Sequence[str]) -> str:
    """Return ``value`` if it is one of ``choices``."""
    if value not in choices:
        raise ParameterError(name, f"must be one of {', '.join(map(repr, choices))}; got {value!r}")
    return value


def check_matrix(name: str, value, shape: tuple[int | None, int | None]) -> np.ndarray:
    """Return ``value`` as a finite float64 2-D array of ``shape`` (None: any size on that axis)."""
    a = (
        np.array(value, dtype=float, ndmin=2)
        if np.ndim(value) < 2
        else np.array(value, dtype=float)
    )
    if a.ndim != 2:
        raise ParameterError(name, f"expected a 2-D matrix, got an array with {a.ndim} dimensions")
    for axis, want in enumerate(shape):
        if want is not None and a.shape[axis] != want:
            want_s = "x".join("*" if s is None else str(s) for s in shape)
            raise ParameterError(name, f"expected shape {want_s}, got {a.shape[0]}x{a.shape[1]}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(name, "must contain only finite numbers")
    return np.ascontiguousarray(a)


def check_vector(name: str, value, size: int | None = None) -> np.ndarray:
    """Return ``value`` as a finite float64 1-D array (of length ``size`` if given)."""
    a = np.atleast_1d(np.asarray(value, dtype=float))
    if a.ndim != 1:
        raise ParameterError(name, f"expected a vector, got an array of shape {a.shape}")
    if size is not None and a.shape[0] != size:
        raise ParameterError(name, f"expected length {size}, got {a.shape[0]}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(name, "must contain only finite numbers")
    return a


def _symmetric(name: str, a: np.ndarray) -> None:
    if a.shape[0] != a.shape[1]:
        raise ParameterError(name, f"must be square, got shape {a.shape[0]}x{a.shape[1]}")
    if not np.allclose(a, a.T, rtol=1e-10, atol=1e-12):
        raise ParameterError(name, "must be symmetric")


def check_spd(name: str, value, size: int | None = None) -> np.ndarray:
    """Return ``value`` as a symmetric positive-definite matrix (Cholesky must succeed)."""
    a = check_matrix(name, value, (size, size))
    _symmetric(name, a)
    try:
        np.linalg.cholesky(a)
    except np.linalg.LinAlgError:
        raise ParameterError(name, "must be positive definite") from None
    return a


def check_psd(name: str, value, size: int | None = None) -> np.ndarray:
    """Return ``value`` as a symmetric positive-semidefinite matrix."""
    a = check_matrix(name, value, (size, size))
    _symmetric(name, a)
    if np.linalg.eigvalsh(a).min() < -1e-10 * max(1.0, np.abs(a).max()):
        raise ParameterError(name, "must be positive semidefinite")
    return a


def check_increasing(name: str, value) -> np.ndarray:
    """Return ``value`` as a strictly increasing finite 1-D float array with at least 2 entries."""
    t = check_vector(name, value)
    if t.size < 2:
        raise ParameterError(name, "needs at least two times (t_0 and one observation time)")
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0))
        raise ParameterError(
            name, f"must be strictly increasing; entry {i + 1} ({t[i + 1]}) <= {t[i]}"
        )
    return t
