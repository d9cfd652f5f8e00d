"""Checks of user input, run before any work is done.

Each check raises :class:`cpfw.errors.ParameterError` naming the parameter and the accepted values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .errors import ParameterError, UnknownNameError

__all__ = [
    "as_float_array",
    "check_float",
    "check_observation",
    "check_positive",
    "check_nonnegative",
    "check_std",
    "check_int",
    "check_bool",
    "check_choice",
    "check_matrix",
    "check_vector",
    "check_spd",
    "check_psd",
    "check_increasing",
    "check_unit_interval",
    "check_model",
    "check_states",
    "check_window",
    "check_plugin_name",
    "check_broadcast",
    "check_obs_matrix",
    "std_to_cov",
    "memory_limit",
    "check_memory",
    "check_dimension",
    "format_bytes",
    "check_particles_memory",
]

#: Smallest and largest standard deviation whose square (a variance) and its inverse are normal
#: float64 numbers: beyond them R = sigma^2 I underflows to 0 or overflows to inf.
STD_MIN = float(np.sqrt(np.finfo(np.float64).tiny)) * 2.0
STD_MAX = 1.0 / STD_MIN


def _type_name(value) -> str:
    return type(value).__name__


def short_repr(value, limit: int = 60) -> str:
    """A one-line repr of ``value``, cut to ``limit`` characters (arrays by shape and dtype)."""
    if isinstance(value, np.ndarray) and value.size > 4:
        return f"<array of shape {value.shape}, dtype {value.dtype}>"
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


#: Integers must fit an int64; floats given for integers must be exact (|v| <= 2**53).
_INT64_MAX = 2**63 - 1
_EXACT_FLOAT_INT = 2**53


#: Share of the machine's physical memory one estimate may claim before it is refused.
MEMORY_FRACTION = 0.5


_PHYSICAL_MEMORY: list[int] = []  # read once per process


def memory_limit() -> int:
    """Bytes a single allocation plan may use: MEMORY_FRACTION of physical memory (else 8 GiB)."""
    if not _PHYSICAL_MEMORY:
        import os

        try:
            phys = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        except (AttributeError, ValueError, OSError):
            phys = 16 * 2**30
        _PHYSICAL_MEMORY.append(int(phys))
    return int(MEMORY_FRACTION * _PHYSICAL_MEMORY[0])


def format_bytes(n: float) -> str:
    """``n`` bytes as "1.5 GiB" (B, KiB, MiB, GiB, TiB, PiB; beyond: EiB)."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024:
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} EiB"


def check_memory(name: str, n_bytes: float, what: str) -> None:
    """Refuse, naming ``name``, a plan whose estimated memory ``n_bytes`` exceeds memory_limit()."""
    limit = memory_limit()
    if not n_bytes <= limit:
        raise ParameterError(
            name,
            f"{what} needs about {format_bytes(n_bytes)} of memory, more than the "
            f"{format_bytes(limit)} allowed ({MEMORY_FRACTION:.0%} of this machine's memory)",
        )


def check_dimension(name: str, value: int, *, minimum: int = 1) -> int:
    """A state or observation dimension: an int >= ``minimum`` whose dense d x d float64 matrices
    (a few are built: H, R, covariances) fit in memory."""
    d = check_int(name, value, minimum=minimum)
    check_memory(name, 4 * 8 * float(d) ** 2, f"{name} = {d} (dense {d} x {d} matrices)")
    return d


def check_particles_memory(N: int, model) -> None:
    """Refuse, naming N, N particles of ``model`` whose working arrays (about 8 float64 copies
    of the (N, d_x) particle set) would not fit in memory."""
    d_x = int(getattr(model, "d_x", 1))
    check_memory("N", 8 * 8 * float(N) * d_x, f"N = {N} particles of dimension d_x = {d_x}")


def check_float(name: str, value: float, *, finite: bool = True) -> float:
    """Return ``value`` as a Python float: a real number, not a bool, a string or None.

    ``finite=False`` lets +-inf through (NaN never). A 0-d real array counts as a number.
    """
    if type(value) is float or type(value) is np.float64:  # the common case, in a few calls
        v = float(value)
        if math.isfinite(v) or (not finite and not math.isnan(v)):
            return v
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
        value = value.item()
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.number):
        raise ParameterError(
            name, f"expected a real number, got {_type_name(value)} {short_repr(value)}"
        )
    if isinstance(value, complex | np.complexfloating):
        raise ParameterError(name, f"expected a real number, got the complex {value!r}")
    try:
        v = float(value)
    except OverflowError:  # an int too large for a float
        raise ParameterError(name, f"is too large for a float64, got {short_repr(value)}") from None
    if math.isnan(v) or (finite and not math.isfinite(v)):
        raise ParameterError(name, f"must be a finite number, got {short_repr(value)}")
    return v


def check_positive(name: str, value: float) -> float:
    """Return ``float(value)`` if it is a finite real number > 0."""
    v = check_float(name, value)
    if v <= 0:
        raise ParameterError(name, f"must be a finite number > 0, got {short_repr(value)}")
    return v


def check_nonnegative(name: str, value: float) -> float:
    """Return ``float(value)`` if it is a finite real number >= 0."""
    v = check_float(name, value)
    if v < 0:
        raise ParameterError(name, f"must be a finite number >= 0, got {short_repr(value)}")
    return v


def check_std(name: str, value: float, *, allow_zero: bool = False) -> float:
    """Return a standard deviation whose variance ``value**2`` and its inverse are finite.

    Accepted: STD_MIN <= value <= STD_MAX (about 3e-154 .. 3e153), or 0 with ``allow_zero``. A
    value outside would make a covariance such as R = sigma^2 I underflow to 0 or overflow.
    """
    v = check_nonnegative(name, value) if allow_zero else check_positive(name, value)
    if v == 0:
        return v
    if not STD_MIN <= v <= STD_MAX:
        raise ParameterError(
            name,
            f"must lie in [{STD_MIN:.3g}, {STD_MAX:.3g}] (its square, a variance, must be a "
            f"normal float64), got {short_repr(value)}",
        )
    return v


def check_unit_interval(name: str, value: float, *, open_left: bool = True) -> float:
    """Return ``float(value)`` if it lies in (0, 1] (or [0, 1] with ``open_left=False``)."""
    rng = "(0, 1]" if open_left else "[0, 1]"
    try:
        v = check_float(name, value)
    except ParameterError:
        raise ParameterError(name, f"expected a number in {rng}, got {short_repr(value)}") from None
    lo_ok = v > 0 if open_left else v >= 0
    if not (lo_ok and v <= 1):
        raise ParameterError(name, f"must lie in {rng}, got {short_repr(value)}")
    return v


def check_int(name: str, value: int, *, minimum: int | None = None) -> int:
    """Return ``int(value)`` if it is an integer (not a bool; 8.0 is 8) and >= ``minimum``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        if (
            isinstance(value, float | np.floating)
            and float(value).is_integer()
            and abs(value) <= _EXACT_FLOAT_INT
        ):
            value = int(value)
        else:
            raise ParameterError(
                name, f"expected an integer, got {_type_name(value)} {short_repr(value)}"
            )
    v = int(value)
    if abs(v) > _INT64_MAX:
        raise ParameterError(name, f"is too large for an int64, got {v}")
    if minimum is not None and v < minimum:
        raise ParameterError(name, f"must be an integer >= {minimum}, got {v}")
    return v


def check_bool(name: str, value: bool) -> bool:
    """Return ``value`` if it is True or False."""
    if not isinstance(value, bool | np.bool_):
        raise ParameterError(name, f"must be True or False, got {short_repr(value)}")
    return bool(value)


def check_choice(name: str, value: str, choices: Sequence[str]) -> str:
    """Return ``value`` if it is one of ``choices``."""
    if not isinstance(value, str) or value not in choices:
        raise ParameterError(
            name, f"must be one of {', '.join(map(repr, choices))}; got {short_repr(value)}"
        )
    return value


def as_float_array(name: str, value, *, finite: bool = True) -> np.ndarray:
    """``value`` as a float64 array: real numbers only (no strings, bools, None, complex, ragged).

    NaN is refused with ``finite=True``; with ``finite=False`` NaN and +-inf pass (missing
    observations). Raises ParameterError naming ``name`` otherwise.
    """
    if value is None or isinstance(value, str | bytes):
        raise ParameterError(name, f"expected an array of real numbers, got {short_repr(value)}")
    try:
        raw = np.asarray(value)
    except (ValueError, TypeError):  # ragged nested lists
        raw = None
    if raw is None or raw.dtype == object:
        raise ParameterError(
            name, "expected a rectangular array of real numbers (rows of equal length)"
        )
    kind = raw.dtype.kind
    if kind == "c":
        raise ParameterError(name, "expected real numbers, got complex ones (no silent cast)")
    if kind in "bUSVMmO" or kind not in "iuf":
        what = {"b": "booleans", "U": "strings", "S": "bytes"}.get(kind, f"dtype {raw.dtype}")
        raise ParameterError(name, f"expected an array of real numbers, got {what}")
    with np.errstate(over="ignore"):
        a = raw.astype(np.float64, copy=False)
    if finite and not np.all(np.isfinite(a)):
        raise ParameterError(name, "must contain only finite numbers")
    return a


def check_broadcast(name: str, value, size: int) -> np.ndarray:
    """``value`` as a finite float64 (size,) vector: a real number (repeated) or ``size`` of them.

    Strings, bools, None, complex numbers and other shapes are a ParameterError naming ``name``.
    """
    a = as_float_array(name, value)
    if a.ndim == 0:
        return np.full(size, float(a))
    if a.shape != (size,):
        raise ParameterError(
            name, f"expected a number or a vector of length {size}, got shape {a.shape}"
        )
    return a.copy()


def check_obs_matrix(name: str, value, d_x: int) -> np.ndarray:
    """An observation matrix: a finite (d_y, d_x) float64 array with d_y >= 1 (a vector: one row)."""
    return check_matrix(name, value, (None, d_x))


def std_to_cov(name: str, std, d: int) -> np.ndarray:
    """R = std^2 I_d for a noise standard deviation ``std`` (checked by :func:`check_std`)."""
    return check_std(name, std) ** 2 * np.eye(d)


def check_matrix(name: str, value, shape: tuple[int | None, int | None]) -> np.ndarray:
    """Return ``value`` as a finite float64 2-D array of ``shape`` (None: any size on that axis).

    A scalar or a vector is read as a 1 x n matrix; a matrix with no rows or no columns is refused.
    """
    a = as_float_array(name, value)
    if a.ndim < 2:
        a = a.reshape(1, -1) if a.ndim == 1 else a.reshape(1, 1)
    if a.ndim != 2:
        raise ParameterError(name, f"expected a 2-D matrix, got an array with {a.ndim} dimensions")
    if 0 in a.shape:
        raise ParameterError(
            name, f"expected a matrix with at least one row and one column, got shape {a.shape}"
        )
    for axis, want in enumerate(shape):
        if want is not None and a.shape[axis] != want:
            want_s = "x".join("*" if s is None else str(s) for s in shape)
            raise ParameterError(name, f"expected shape {want_s}, got {a.shape[0]}x{a.shape[1]}")
    return np.ascontiguousarray(a)


def check_vector(name: str, value, size: int | None = None) -> np.ndarray:
    """Return ``value`` as a finite, non-empty float64 1-D array (of length ``size`` if given)."""
    a = np.atleast_1d(as_float_array(name, value))
    if a.ndim != 1:
        raise ParameterError(name, f"expected a vector, got an array of shape {a.shape}")
    if size is not None and a.shape[0] != size:
        raise ParameterError(name, f"expected length {size}, got {a.shape[0]}")
    if a.size == 0:
        raise ParameterError(name, "expected a non-empty vector")
    return a


def _symmetric(name: str, a: np.ndarray) -> None:
    if a.shape[0] != a.shape[1]:
        raise ParameterError(name, f"must be square, got shape {a.shape[0]}x{a.shape[1]}")
    # np.allclose(a, a.T, rtol=1e-10, atol=1e-12) for a finite ``a`` (check_matrix), without its
    # inf handling: allclose was a quarter of building a small model (issue 23)
    if not np.all(np.abs(a - a.T) <= 1e-12 + 1e-10 * np.abs(a.T)):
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


_MODEL_ATTRS = ("times", "d_x", "d_y", "h", "scheme", "sample_prior", "drift")


def check_model(name: str, model) -> object:
    """Return ``model`` if it looks like a :class:`cpfw.protocols.Model` (times, d_x, d_y, h,
    scheme, drift, sample_prior), e.g. what :func:`cpfw.make_model` returns; else ParameterError."""
    missing = [a for a in _MODEL_ATTRS if not hasattr(model, a)]
    if missing:
        hint = " (build one with cpfw.make_model(name, ...))" if isinstance(model, str) else ""
        raise ParameterError(
            name,
            f"expected a model (cpfw.make_model), got {_type_name(model)} {short_repr(model)}{hint}; "
            f"it lacks {', '.join(missing)}",
        )
    return model


def check_observation(name: str, y, d_y: int) -> np.ndarray:
    """``y`` as a float (d_y,) observation (NaN entries allowed: missing components); a wrong
    shape is a ParameterError naming ``name``."""
    y = np.asarray(y, dtype=float)
    if y.ndim != 1 or y.shape[0] != d_y:
        raise ParameterError(name, f"expected an observation of shape ({d_y},), got {y.shape}")
    return y


def check_states(name: str, x, d_x: int) -> np.ndarray:
    """``x`` as an (N, d_x) real float array (N >= 0), the shape of a particle set or ensemble.

    Non-finite entries are let through (a diverged filter is reported by the filter, not here).
    """
    if isinstance(x, np.ndarray) and x.dtype == np.float64:
        a = x
    else:
        a = as_float_array(name, x, finite=False)
    if a.ndim != 2 or a.shape[1] != d_x:
        raise ParameterError(
            name, f"expected an (N, {d_x}) array of states for this model, got shape {a.shape}"
        )
    return a


def check_window(t0: float, t1: float) -> tuple[float, float]:
    """(t0, t1) as finite floats with t1 >= t0 (a window of a kernel)."""
    a = check_float("t0", t0)
    b = check_float("t1", t1)
    if b < a:
        raise ParameterError("t1", f"must be >= t0 = {a}, got {b}")
    return a, b


def check_plugin_name(name: str, value, kind: str) -> str:
    """Return ``value`` if it names a registered plugin of ``kind`` ("schemes", "resamplers", ...)."""
    from .registry import get_registry

    entries = get_registry().catalogue().get(kind, {})
    if not isinstance(value, str) or value not in entries:
        known = ", ".join(sorted(entries)) or "(none)"
        raise UnknownNameError(
            name, f"unknown {kind[:-1]} {short_repr(value)}; registered: {known}"
        )
    return value
