"""Your own SDE in a few lines (plugin ``user_sde``; docs/method.md#nonlinear-observations).

    dX = f(X, t) dt + s(X, t) dW,   y_n = m(X(t_n)) + U_n,   X(t_0) ~ pi_0 = N(prior_mean, diag(prior_std^2))

Example::

    model = cpfw.make_model(
        "user_sde",
        drift=f,              # f(x, t): (N, d_x), float -> (N, d_x), vectorised over states
        diffusion=0.7,        # float, (d_x,) diagonal, (d_x, d_w) matrix, or a callable (x, t)
        d_x=40,
        obs=m,                # m(x): (N, d_x) -> (N, d_y); or H=(d_y, d_x) for a linear one
        obs_jacobian=jm,      # optional: (N, d_x) -> (N, d_y, d_x)
        R=0.5 * np.eye(24),   # observation noise covariance (or sigma_y: R = sigma_y^2 I)
        x0=x0,                # the true X(t_0) for simulate
        prior_mean=x0, prior_std=0.7,
        dt_obs=0.1, n_obs=100, h=1e-3,   # or times=[t_0, ..., t_M] (irregular)
        rng=0,
    )

The contract (checked on a probe batch of 3 states at creation; a wrong shape is a ParameterError
naming the parameter with the expected and the received shape):

- ``drift(x, t)`` returns (N, d_x).
- ``diffusion``: a float s (noise type "scalar", s I), a (d_x,) vector (diagonal), a (d_x, d_w)
  matrix (general): all additive; or a callable ``(x, t)`` returning (N, d_x) (diagonal
  multiplicative) or (N, d_x, d_w) (general multiplicative).
- ``diffusion_dx(x, t)`` (optional, diagonal multiplicative noise): the derivatives ds_i/dx_i,
  (N, d_x), used by the ``milstein`` scheme (else a finite difference).
- ``obs(x)`` returns (N, d_y); ``obs_jacobian(x)`` returns (N, d_y, d_x). Without a Jacobian a
  central finite difference is used (warned once) where one is needed (the barrier's gradient).
  ``obs_vjp(x, v)`` (optional) returns Jm(x)^T v, (N, d_x) for v (N, d_y): the only product the
  barrier needs, O(N d_y) for a component-wise sensor instead of the (N, d_y, d_x) Jacobian; it is
  checked against the Jacobian (or a finite difference) on the probe batch.
- ``obs_noise``: "gaussian" (R the covariance) or "student_t" (independent components, R the
  diagonal of squared scales, ``nu`` degrees of freedom).

The model's ``params`` are JSON: the callables by their qualified names ("module.name").
In a TOML spec every callable parameter (``drift``, a callable ``diffusion``, ``diffusion_dx``,
``obs``, ``obs_jacobian``, ``obs_vjp``) is written as a ``"module:attribute"`` reference
(``drift = "fhn:drift"``), resolved by :mod:`cpfw.references` in every worker.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from cpfw import hookimpl
from cpfw.errors import ParameterError
from cpfw.model import SDEModel, observation_times
from cpfw.obs_models import NOISE_KINDS, finite_difference_jacobian, make_observation
from cpfw.protocols import PluginSpec
from cpfw.rng import RngLike, as_generator
from cpfw.validation import (
    as_float_array,
    check_broadcast,
    check_choice,
    check_dimension,
    check_nonnegative,
    check_obs_matrix,
    check_positive,
    check_vector,
    std_to_cov,
)

from ._user_checks import _shape_error, central_dx, check_derivative, probe

__all__ = ["UserSDE", "qualified_name"]


def qualified_name(fn: Any) -> str:
    """The "module.qualname" of a callable (how a user function is written in results' params)."""
    mod = getattr(fn, "__module__", None) or "?"
    qual = getattr(fn, "__qualname__", None) or type(fn).__qualname__
    return f"{mod}.{qual}"


def _probe(name: str, fn: Callable, args: tuple, expected: tuple) -> np.ndarray:
    """Call a user function on the probe batch; check its shape, dtype and that it leaves its
    input alone (:func:`._user_checks.probe`)."""
    return probe(name, fn, args, expected)


class UserSDE(SDEModel):
    """A model from user functions; see the module docstring for the contract.

    Parameters
    ----------
    drift : callable
        f(x, t): (N, d_x), float -> (N, d_x), vectorised over states.
    d_x : int
        State dimension.
    diffusion : float, (d_x,), (d_x, d_w) or callable
        Additive s (scalar, diagonal, matrix), or s(x, t) -> (N, d_x) / (N, d_x, d_w) (multiplicative).
    obs : callable or None
        m(x): (N, d_x) -> (N, d_y), the observation mean (or give H).
    H : (d_y, d_x) or None
        A linear observation matrix instead of obs.
    obs_jacobian : callable or None
        Jm(x): (N, d_x) -> (N, d_y, d_x); None: central finite differences (warned once).
    obs_vjp : callable or None
        (x, v) -> Jm(x)^T v: (N, d_x), (N, d_y) -> (N, d_x), the barrier's product without the Jacobian.
    R : (d_y, d_y) or None
        Observation noise covariance (Student-t: the diagonal of squared scales).
    sigma_y : float or None
        R = sigma_y^2 I instead of R.
    obs_noise : {"gaussian", "student_t"}
        The observation density.
    nu : float
        Student-t degrees of freedom.
    x0 : (d_x,) or None
        The true X(t_0) for simulate (None: a draw from pi_0).
    prior_mean : (d_x,) or None
        Centre of pi_0 (default x0).
    prior_std : float or (d_x,)
        Coordinate-wise standard deviation of pi_0.
    dt_obs, n_obs : float, int
        A uniform observation grid t_n = t_0 + n dt_obs, n = 0..n_obs.
    h : float
        Integration step of the scheme.
    times : (M + 1,) or None
        Irregular observation times t_0 < ... < t_M instead of dt_obs, n_obs.
    diffusion_dx : callable or None
        ds_i/dx_i (N, d_x) of a diagonal multiplicative diffusion, for milstein.
    scheme : str
        Default scheme plugin (euler_maruyama).
    geometry : None or "ring"
        Layout of the state for localisation (letkf).
    obs_positions : (d_y,) or None
        Positions of the observations on the ring (with geometry).
    rng : int, SeedSequence or Generator
        Accepted for uniformity (the model has no random parts).
    """

    name = "user_sde"

    def __init__(
        self,
        *,
        drift: Callable,
        d_x: int,
        diffusion: float | np.ndarray | Callable = 1.0,
        obs: Callable | None = None,
        H=None,
        obs_jacobian: Callable | None = None,
        obs_vjp: Callable | None = None,
        R=None,
        sigma_y: float | None = None,
        obs_noise: str = "gaussian",
        nu: float = 4.0,
        x0=None,
        prior_mean=None,
        prior_std: Any = 1.0,
        dt_obs: float = 0.1,
        n_obs: int = 100,
        h: float = 1e-3,
        times=None,
        diffusion_dx: Callable | None = None,
        scheme: str = "euler_maruyama",
        geometry: str | None = None,
        obs_positions=None,
        rng: RngLike = 0,
    ):
        d_x = check_dimension("d_x", d_x, minimum=1)
        if x0 is not None:
            x0 = check_vector("x0", x0, d_x)
        if prior_mean is None:
            if x0 is None:
                raise ParameterError("prior_mean", "give prior_mean or x0 (the centre of pi_0)")
            prior_mean = x0
        prior_mean = check_vector("prior_mean", prior_mean, d_x)
        ps = check_broadcast("prior_std", prior_std, d_x)
        if np.any(ps < 0):
            raise ParameterError("prior_std", "must be >= 0 in every component")
        t = observation_times(times, dt_obs, n_obs)
        h = check_positive("h", h)
        check_choice("obs_noise", obs_noise, NOISE_KINDS)
        check_positive("nu", nu)
        if not isinstance(scheme, str):
            raise ParameterError("scheme", f"must be a scheme name, got {scheme!r}")

        # the probe batch: the prior centre and two points around it (no random draw)
        spread = np.where(ps > 0, ps, 1.0)
        xp = np.stack([prior_mean, prior_mean + 0.5 * spread, prior_mean - 0.3 * spread])
        t0 = float(t[0])
        _probe("drift", drift, (xp, t0), (3, d_x))
        self._drift = drift

        # -- diffusion and the noise type --
        self._diffusion_dx = None
        if callable(diffusion):
            s = probe(
                "diffusion",
                diffusion,
                (xp, t0),
                lambda shape: shape == (3, d_x) or (len(shape) == 3 and shape[:2] == (3, d_x)),
                f"(3, {d_x}) or (3, {d_x}, d_w)",
            )
            if s.shape == (3, d_x):
                noise_type, d_w = "diagonal", d_x
            else:
                noise_type, d_w = "general", s.shape[2]
            additive = False
            self._sigma = diffusion
            if diffusion_dx is not None:
                if noise_type != "diagonal":
                    raise ParameterError(
                        "diffusion_dx", "is for diagonal multiplicative noise (s(x, t) of (N, d_x))"
                    )
                dsdx = _probe("diffusion_dx", diffusion_dx, (xp, t0), (3, d_x))
                with np.errstate(all="ignore"):
                    ref = central_dx(lambda z: diffusion(z, t0), xp)
                scale = float(np.max(np.abs(s[np.isfinite(s)]), initial=0.0))
                check_derivative("diffusion_dx", dsdx, ref, scale, "the diffusion s_i in x_i")
                self._diffusion_dx = diffusion_dx
            diff_desc: Any = qualified_name(diffusion)
        else:
            s = as_float_array("diffusion", diffusion)
            if s.ndim == 0:
                noise_type, d_w = "scalar", d_x
                self._sigma = check_nonnegative("diffusion", float(s))
            elif s.ndim == 1:
                if s.shape != (d_x,):
                    raise _shape_error("diffusion", f"({d_x},)", s)
                noise_type, d_w = "diagonal", d_x
                self._sigma = s.copy()
            elif s.ndim == 2 and s.shape[0] == d_x:
                noise_type, d_w = "general", s.shape[1]
                self._sigma = s.copy()
            else:
                raise _shape_error("diffusion", f"a float, ({d_x},) or ({d_x}, d_w)", s)
            if not np.all(np.isfinite(s)):
                raise ParameterError("diffusion", "must be finite")
            if diffusion_dx is not None:
                raise ParameterError("diffusion_dx", "is only used with a callable diffusion")
            additive = True
            diff_desc = s.tolist()

        # -- the observation model --
        if (obs is None) == (H is None):
            raise ParameterError(
                "obs", "give exactly one of obs (a function m(x)) and H (a matrix)"
            )
        if obs is not None:
            if not callable(obs):
                raise ParameterError("obs", f"must be a callable m(x), got {obs!r}")
            m = probe(
                "obs", obs, (xp,), lambda shape: len(shape) == 2 and shape[0] == 3, "(3, d_y)"
            )
            d_y = m.shape[1]
            with np.errstate(all="ignore"):
                jac = finite_difference_jacobian(obs, xp, d_y)
            if obs_jacobian is not None:
                got = _probe("obs_jacobian", obs_jacobian, (xp,), (3, d_y, d_x))
                scale = float(np.max(np.abs(m[np.isfinite(m)]), initial=0.0))
                check_derivative(
                    "obs_jacobian", got, jac, scale, "obs", "element [n, i, j] is d m_i / d x_j"
                )
                jac = got
            if obs_vjp is not None:
                v = np.linspace(-1.0, 1.0, 3 * d_y).reshape(3, d_y)
                got = _probe("obs_vjp", obs_vjp, (xp, v), (3, d_x))
                ref = np.einsum("no,nox->nx", v, jac)
                tol = 1e-6 * (1.0 + np.abs(ref).max())
                if np.abs(got - ref).max() > tol:
                    raise ParameterError(
                        "obs_vjp",
                        "disagrees with Jm(x)^T v on the probe batch (Jm from obs_jacobian or a "
                        f"finite difference): max difference {np.abs(got - ref).max():.3g}",
                    )
        else:
            if obs_jacobian is not None or obs_vjp is not None:
                raise ParameterError(
                    "obs_jacobian" if obs_jacobian is not None else "obs_vjp",
                    "is only used with obs= (H is its own Jacobian)",
                )
            H = as_float_array("H", H)
            if H.ndim != 2 or H.shape[1] != d_x:
                raise _shape_error("H", f"(d_y, {d_x})", H)
            H = check_obs_matrix("H", H, d_x)
            d_y = H.shape[0]
        if (R is None) == (sigma_y is None):
            raise ParameterError(
                "R", "give exactly one of R (d_y, d_y) and sigma_y (R = sigma_y^2 I)"
            )
        if R is None:
            R = std_to_cov("sigma_y", sigma_y, d_y)
        else:
            R = as_float_array("R", R)
            if R.shape != (d_y, d_y):
                raise _shape_error("R", f"({d_y}, {d_y})", R)
        observation = make_observation(
            d_x=d_x,
            d_y=d_y,
            R=R,
            H=H,
            mean=obs,
            jacobian=obs_jacobian,
            noise=obs_noise,
            nu=nu,
            name="user_sde",
            vjp=obs_vjp,
        )
        super().__init__(times=t, h=h, d_x=d_x, obs=observation)

        if geometry is not None:
            if not isinstance(geometry, str) or geometry != "ring":
                raise ParameterError("geometry", f"must be None or 'ring', got {geometry!r}")
            if obs_positions is None:
                raise ParameterError("obs_positions", "is required with geometry='ring'")
            self.geometry = ("ring", d_x)
            self.obs_positions = check_vector("obs_positions", obs_positions, d_y)

        self.d_x, self.d_w = d_x, d_w
        self.noise_type = noise_type
        self.additive = additive
        self.scheme = scheme
        self.x0 = None if x0 is None else x0.copy()
        self.prior_mean = prior_mean.copy()
        self.prior_std = ps
        as_generator(rng)  # validated; the model itself has no random parts
        self.params = {
            "drift": qualified_name(drift),
            "diffusion": diff_desc,
            "diffusion_dx": None if diffusion_dx is None else qualified_name(diffusion_dx),
            "d_x": d_x,
            "d_w": d_w,
            "noise_type": noise_type,
            "obs": None if obs is None else qualified_name(obs),
            "obs_jacobian": None if obs_jacobian is None else qualified_name(obs_jacobian),
            "obs_vjp": None if obs_vjp is None else qualified_name(obs_vjp),
            "H": None if H is None else np.asarray(H).tolist(),
            "R": np.asarray(self.R).tolist(),
            "obs_noise": obs_noise,
            "nu": float(nu) if obs_noise == "student_t" else None,
            "x0": None if x0 is None else x0.tolist(),
            "prior_mean": self.prior_mean.tolist(),
            "prior_std": ps.tolist(),
            "times": self.times.tolist(),
            "h": h,
            "scheme": scheme,
        }

    # -- the SDE -------------------------------------------------------------------------------
    def drift(self, x: np.ndarray, t: float) -> np.ndarray:
        return self._drift(x, t)

    def diffusion(self, x: np.ndarray, t: float):
        return self._sigma(x, t) if callable(self._sigma) else self._sigma

    def fused_kernel(self, scheme: str, **params):
        """The fused Euler-Maruyama of a numba-compiled drift with additive scalar or diagonal
        noise (:class:`UserEulerMaruyama`, docs/performance.md#user-drift); else None."""
        if scheme != "euler_maruyama" or params or self.noise_type not in ("scalar", "diagonal"):
            return None
        if not self.additive:
            return None
        from ._user_sde_numba import is_numba_function

        return UserEulerMaruyama(self) if is_numba_function(self._drift) else None

    @property
    def has_diffusion_dx(self) -> bool:
        return self._diffusion_dx is not None

    def diffusion_dx(self, x: np.ndarray, t: float) -> np.ndarray:
        """ds_i/dx_i (N, d_x) of a diagonal multiplicative diffusion (the user's function)."""
        if self._diffusion_dx is None:
            raise NotImplementedError("user_sde was given no diffusion_dx")
        return self._diffusion_dx(x, t)

    # -- prior and truth -------------------------------------------------------------------------
    def sample_prior(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return self.prior_mean + self.prior_std * rng.standard_normal((n, self.d_x))

    def prior_logpdf(self, x: np.ndarray) -> np.ndarray:
        live = self.prior_std > 0
        s = self.prior_std[live]
        z = (x[:, live] - self.prior_mean[live]) / s
        return (
            -0.5 * np.einsum("ij,ij->i", z, z) - np.log(s).sum() - 0.5 * s.size * np.log(2 * np.pi)
        )

    def initial_truth(self, rng: np.random.Generator) -> np.ndarray:
        """x0 when given, else one draw from pi_0 (from ``rng``)."""
        if self.x0 is not None:
            return self.x0.copy()
        return self.sample_prior(1, rng)[0]


class UserEulerMaruyama:
    """Euler-Maruyama with the user's ``@njit`` drift fused in: one numba call per window.

    Row blocks of particles run in parallel (one per thread), each particle drawing from its own
    stream in the order step, component like the generic ``euler_maruyama`` kernel (the same
    numbers). With an ``extra_drift`` (a constraint's numpy drift) it runs the generic kernel;
    the ``barrier`` constraint takes :meth:`propagate_barrier` instead, the barrier drift fused
    in with the built-in Lorenz-96's products (docs/performance.md#user-drift).
    """

    name = "euler_maruyama"
    fused = True

    def __init__(self, model: UserSDE):
        from ._user_sde_numba import user_em_kernel

        self.model = model
        self._em = user_em_kernel(model._drift, model.d_x)
        self._em_serial = user_em_kernel(model._drift, model.d_x, serial=True)
        self._s = np.ascontiguousarray(np.broadcast_to(model._sigma, (model.d_x,)), dtype=float)
        self._operators: dict = {}  # prepared forms of H by (H, precision)

    def propagate(
        self,
        x: np.ndarray,
        t0: float,
        t1: float,
        rng: np.random.Generator,
        *,
        extra_drift=None,
        noise: bool = True,
    ) -> np.ndarray:
        from cpfw.kernels import start_window
        from cpfw.streams import particle_streams
        from cpfw.threads import region_threads, serial_region

        m = self.model
        if extra_drift is not None:
            from cpfw_plugins.schemes.euler_maruyama import EulerMaruyama

            return EulerMaruyama(m).propagate(x, t0, t1, rng, extra_drift=extra_drift, noise=noise)
        out, t0, t1, J, h = start_window(m, x, t0, t1)
        n = out.shape[0]
        # the generic kernel seeds the streams even where s = 0; so does this one
        states = particle_streams(rng, n) if noise else np.zeros((n, 4), dtype=np.uint64)
        work = out.size * J
        if serial_region(work):  # one thread: the serial twin (the same bits)
            self._em_serial(out, J, t0, h, self._s, states, bool(noise), 1)
        else:
            with region_threads(work) as n_threads:  # one row block per thread
                self._em(out, J, t0, h, self._s, states, bool(noise), min(n_threads, n))
        return out

    def propagate_barrier(
        self,
        x: np.ndarray,
        t0: float,
        t1: float,
        rng: np.random.Generator,
        *,
        H: np.ndarray,
        w: np.ndarray,
        c_start: np.ndarray,
        c_end: np.ndarray,
        mu: float,
        k: float,
        p: float,
        noise: bool = True,
        precision: str = "double",
        guided: bool = False,
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """EM with the moving-centre barrier drift, fused with the user's ``@njit`` drift.

        The drift a(x, t) + mu s^2 zeta_t(x) H^T diag(w) (c(t) - H x) of the ``barrier``
        constraint (docs/method.md#barrier), c(t) moving linearly from ``c_start`` at t0 to
        ``c_end`` at t1 (left end of each step), as the built-in Lorenz-96's
        ``propagate_barrier``: the same arguments, the same fixed row tiles (the same numbers
        for any thread count), two BLAS products with H per step and tile, and for
        ``precision`` "mixed" (or "auto" on a large dominant H) the split H = D + E with the E
        products in float32. A sparse H runs the dense double products here. ``guided=True``
        also returns the Girsanov log-weights (N,). The draws are the generic kernel's (one
        stream per particle, order step, component): the fused and the generic barrier paths
        agree to rounding.
        """
        from cpfw.errors import ParameterError
        from cpfw.kernels import start_window
        from cpfw.streams import particle_streams
        from cpfw.threads import window_call

        from ._lorenz96_numba import barrier_tiles
        from ._user_sde_numba import user_barrier_kernels
        from .lorenz96 import PRECISIONS, barrier_operator, packed_operands

        if precision not in PRECISIONS:
            raise ParameterError("precision", f"must be one of {PRECISIONS}, got {precision!r}")
        if not isinstance(guided, bool):
            raise ParameterError("guided", f"must be True or False, got {guided!r}")
        m = self.model
        out, t0, t1, J, h = start_window(m, x, t0, t1)
        kind, ops = barrier_operator(self._operators, H, precision)
        if kind == "csr":
            kind, ops = "double", (np.ascontiguousarray(H, dtype=np.float64),)
        if (
            kind == "mixed"
        ):  # + E and E^T packed once, as the built-in's (docs/performance.md#speed)
            ops = (*ops, *packed_operands(self._operators, ops[2], ops[3]))
        n = out.shape[0]
        noisy = bool(noise)
        if guided and not (noisy and np.any(self._s > 0)):
            raise ParameterError("guided", "the Girsanov weight needs the noise (noise=True)")
        states = particle_streams(rng, n) if noisy else np.zeros((n, 4), dtype=np.uint64)
        s = self._s
        tail = (
            np.ascontiguousarray(w, dtype=np.float64),
            np.ascontiguousarray(c_start, dtype=np.float64),
            np.ascontiguousarray(c_end, dtype=np.float64),
            float(mu) * s * s,  # coef: u = mu s s^T zeta H^T W r
            float(mu) * s,  # u / s, for the Girsanov weight
            float(k),
            float(p),
            states,
            noisy,
        )
        logw = np.zeros(n if guided else 0)
        tiles = barrier_tiles(n)  # fixed tiles: the same numbers for any thread count
        work = out.size * J if tiles > 1 else 0
        i = int(kind == "mixed")  # (double, mixed); one thread: the serial twins (the same bits)
        pair = (
            user_barrier_kernels(m._drift, m.d_x)[i],
            user_barrier_kernels(m._drift, m.d_x, True)[i],
        )
        window_call(work, *pair, out, J, t0, h, s, *ops, *tail, tiles, logw)
        return (out, logw) if guided else out


@hookimpl
def cpfw_models():
    return [
        PluginSpec(
            "user_sde",
            UserSDE,
            "Your own SDE from functions: drift, diffusion (additive or multiplicative), obs m(x) or H",
        )
    ]
