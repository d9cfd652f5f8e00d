"""The protocols that plugins implement (docs/architecture.md#protocols).

Shapes: particles and ensembles are ``(N, d_x)`` float64 C-contiguous arrays; an observation is a
``(d_y,)`` float array in which NaN marks a missing component; log-weights are ``(N,)``. Time is in
the model's time units. Every random draw comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

NoiseType = Literal["scalar", "diagonal", "general"]

#: An extra drift term u(x, t): ``(N, d_x), float -> (N, d_x)``, added to a(x, t) by a kernel.
ExtraDrift = Callable[[np.ndarray, float], np.ndarray]


@runtime_checkable
class Model(Protocol):
    """A continuous-discrete state space model S = (pi_0, K, g) (docs/method.md#continuous-discrete-model).

    Attributes
    ----------
    name : str
        The registry name of the model plugin that made it.
    params : dict
        The parameters it was made with (JSON-serialisable), for results' provenance.
    d_x, d_w, d_y : int
        State, Wiener-process and observation dimensions.
    noise_type : {"scalar", "diagonal", "general"}
        Form of :meth:`diffusion`: a scalar, a ``(d_x,)`` diagonal, or a ``(d_x, d_w)`` matrix
        (each optionally with a leading particle axis when not additive).
    additive : bool
        True when the diffusion does not depend on the state.
    times : ndarray, shape (M + 1,)
        Observation times t_0 < t_1 < ... < t_M; there is no observation at t_0.
    h : float
        Integration step of the numerical scheme; a window is cut into ceil(dt / h) equal steps.
    scheme : str
        Name of the model's default scheme plugin (used by ``simulate`` and by filters given no kernel).
    H : ndarray, shape (d_y, d_x), or None
        The observation matrix when the observation mean is linear, m(x) = H x.
    R : ndarray, shape (d_y, d_y)
        Observation noise covariance.
    prior_mean, prior_std : ndarray, shape (d_x,)
        Centre and coordinate-wise standard deviation of pi_0 (the box C_0 is built from them).
    """

    name: str
    params: dict
    d_x: int
    d_w: int
    d_y: int
    noise_type: NoiseType
    additive: bool
    times: np.ndarray
    h: float
    scheme: str
    H: np.ndarray | None
    R: np.ndarray
    prior_mean: np.ndarray
    prior_std: np.ndarray

    def drift(self, x: np.ndarray, t: float) -> np.ndarray:
        """a(x, t) for a batch ``x`` of shape (N, d_x); returns (N, d_x)."""

    def diffusion(self, x: np.ndarray, t: float) -> np.ndarray | float:
        """s(x, t): a float, a (d_x,) / (N, d_x) diagonal, or a (d_x, d_w) / (N, d_x, d_w) matrix."""

    def sample_prior(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n draws from pi_0, shape (n, d_x)."""

    def initial_truth(self, rng: np.random.Generator) -> np.ndarray:
        """The true X(t_0), shape (d_x,) (a fixed spun-up state or a draw from pi_0)."""

    def obs_mean(self, x: np.ndarray) -> np.ndarray:
        """m(x) for a batch (N, d_x); returns (N, d_y)."""

    def loglik(self, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """log g(y | x) with the normalised Gaussian density, for a batch; returns (N,).

        NaN entries of ``y`` are missing and left out (the density of the observed components).
        """

    def sample_obs(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One observation per state in ``x`` (N, d_x); returns (N, d_y)."""


@runtime_checkable
class Kernel(Protocol):
    """K_n^h: a numerical scheme applied to a model's SDE, vectorised over particles.

    ``propagate(x, t0, t1, rng)`` returns the states at t1 of paths started at ``x`` (N, d_x) at t0,
    integrated in ceil((t1 - t0) / h) equal steps. ``x`` is not modified.
    """

    model: Model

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
        """Advance ``x`` (N, d_x) from t0 to t1; ``noise=False`` gives the noise-free path."""


@dataclass
class Window:
    """What a constrained kernel may read about the observation window [t0, t1] (index n).

    ``y_prev`` is y_{n-1} (None for n = 1 or no observation), ``y_next`` is y_n (None: no
    observation at t1, so the window is unconstrained). ``weights`` are the normalised weights
    (N,) of the states passed in (None: equal weights), e.g. for the barrier's starting centre.
    """

    n: int
    t0: float
    t1: float
    y_prev: np.ndarray | None
    y_next: np.ndarray | None
    weights: np.ndarray | None = None


@dataclass
class Propagation:
    """The result of a constrained kernel over one window.

    Attributes
    ----------
    x : ndarray, shape (N, d_x)
        The states at t1.
    log_weight : ndarray, shape (N,), or None
        A log-weight increment to add to log g_n (only a proposal needs one, e.g. a Girsanov
        correction); None for a kernel that defines the constrained model.
    diagnostics : dict[str, float]
        Per-window figures recorded in the filter's output (e.g. ``tries``, ``capped``).
    """

    x: np.ndarray
    log_weight: np.ndarray | None = None
    diagnostics: dict[str, float] = field(default_factory=dict)


@runtime_checkable
class ConstrainedKernel(Protocol):
    """K^_n: a kernel that realises a constraint over one observation window."""

    def propagate_window(
        self, x: np.ndarray, window: Window, rng: np.random.Generator
    ) -> Propagation:
        """Advance ``x`` (N, d_x) over ``window``."""


@runtime_checkable
class Constraint(Protocol):
    """A way to restrict the dynamics to sets C_n (docs/method.md#constrained-model).

    ``constrain`` turns a kernel into a :class:`ConstrainedKernel`; ``sample_prior`` draws from the
    constrained prior pi^_0 (or returns None to keep pi_0); ``log_weight_mask`` is the likelihood
    truncation of the earlier schemes (0 or -inf per state; None for constraints on the dynamics).
    """

    name: str

    def constrain(self, kernel: Kernel, model: Model) -> ConstrainedKernel: ...

    def sample_prior(self, model: Model, n: int, rng: np.random.Generator) -> np.ndarray | None: ...

    def log_weight_mask(self, y: np.ndarray, x: np.ndarray, model: Model) -> np.ndarray | None: ...


@runtime_checkable
class Resampler(Protocol):
    """A resampling scheme: normalised weights (N,) and a Generator in, ancestor indices (N,) out."""

    def __call__(self, weights: np.ndarray, rng: np.random.Generator) -> np.ndarray: ...


@runtime_checkable
class Filter(Protocol):
    """A filterpy-style filter (docs/architecture.md#protocols).

    ``predict(z_next=None)`` moves to the next observation time (look-ahead filters read
    ``z_next``); ``update(z)`` weights and, when due, resamples. ``x`` and ``P`` are the current
    mean (d_x,) and covariance (d_x, d_x); ``x_prior``/``P_prior`` after predict, ``x_post``/
    ``P_post`` after update; ``log_likelihood`` is this step's increment of the log marginal
    likelihood estimate. ``batch_filter(zs)`` runs every step and returns an ``xarray.Dataset``.
    """

    x: np.ndarray
    P: np.ndarray
    x_prior: np.ndarray
    x_post: np.ndarray
    log_likelihood: float

    def predict(self, z_next: np.ndarray | None = None) -> None: ...

    def update(self, z: np.ndarray | None) -> None: ...

    def batch_filter(self, zs: Any, **kwargs: Any) -> Any: ...


@runtime_checkable
class Smoother(Protocol):
    """A smoother built on a fresh filter (docs/method.md#smoothers).

    ``smooth(zs)`` runs the filter forward on the observations and a backward pass, and returns an
    ``xarray.Dataset`` with the smoothed ``mean`` and ``var`` (time, state), ``draws`` (draw,
    time, state), and the filter's ``filter_mean``, ``filter_var`` and ``log_likelihood``.
    """

    filter: Filter

    def smooth(self, zs: Any) -> Any: ...


@dataclass(frozen=True)
class PluginSpec:
    """What a hook returns for one plugin: its name, a factory and a one-line description."""

    name: str
    factory: Callable[..., Any]
    description: str = ""
    options: Mapping[str, Any] = field(default_factory=dict)
