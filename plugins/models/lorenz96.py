"""Stochastic Lorenz-96 with partial, noisy linear observations (docs/method.md#lorenz96).

    dX_i = [X_{i-1} (X_{i+1} - X_{i-2}) - X_i + F] dt + sigma_x dW_i,   i = 1..d_x (periodic)
    y_n  = H X(t_n) + U_n,  U_n ~ N(0, sigma_y^2 I),  H = rows m_1..m_{d_y} of (I + V), V_ij ~ N(0, sigma_v^2)

``sensor="tanh"`` reads the observed components through a saturating gauge instead:
y_{n,k} = a tanh(X_{m_k}(t_n) / a) + U_{n,k}, a = ``sensor_scale`` (V is drawn but not used, so
the observed indices and the truth are those of the linear model of the same seed;
docs/method.md#lorenz96).

The random parts of the model (observed indices, V, the spun-up initial state) come from the
Generator given to the factory, so one seed gives one model.
"""

from __future__ import annotations

import numpy as np

from cpfw import hookimpl
from cpfw.errors import ParameterError
from cpfw.kernels import start_window
from cpfw.model import SDEModel, check_window_steps, observation_times
from cpfw.obs_models import NOISE_KINDS, make_observation
from cpfw.protocols import ExtraDrift, PluginSpec
from cpfw.rng import RngLike, as_generator
from cpfw.streams import particle_streams
from cpfw.threads import window_call
from cpfw.validation import (
    check_choice,
    check_dimension,
    check_int,
    check_nonnegative,
    check_plugin_name,
    check_positive,
    check_std,
    check_vector,
)

from ._lorenz96_numba import (
    barrier_tiles,
    l96_barrier_window,
    l96_barrier_window_csr,
    l96_barrier_window_csr_serial,
    l96_barrier_window_mixed,
    l96_barrier_window_mixed_serial,
    l96_barrier_window_serial,
    l96_em_window,
    l96_em_window_serial,
    l96_rk4_window,
    l96_rk4_window_serial,
)
from ._sgemm_packed import AVAILABLE as PACKED_SGEMM
from ._sgemm_packed import MR, pack_rows

PRECISIONS = ("auto", "double", "mixed")
#: "auto" takes the mixed path when max|E| <= DOMINANCE * min|D| (see :func:`split_dominant`).
DOMINANCE = 1e-2


def l96_drift(x: np.ndarray, F: float) -> np.ndarray:
    """Lorenz-96 drift with np.roll, for a batch (N, d_x) (the numpy reference)."""
    return (np.roll(x, -1, axis=-1) - np.roll(x, 2, axis=-1)) * np.roll(x, 1, axis=-1) - x + F


def split_dominant(H: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """H = D + E with D the largest ``|H_oj|`` of each row o (the selection of H = rows of I + V).

    Returns ``col`` (d_o,) int64, ``dval`` (d_o,) = H[o, col[o]], ``E`` (d_o, d_x) = H with those
    entries zeroed, and ``dominant``: every row has such an entry, max|E| <= DOMINANCE min|D|
    (the condition under which ``precision="auto"`` takes the mixed path).
    """
    H = np.asarray(H, dtype=np.float64)
    rows = np.arange(H.shape[0])
    col = np.argmax(np.abs(H), axis=1).astype(np.int64)
    dval = H[rows, col].copy()
    E = H.copy()
    E[rows, col] = 0.0
    dmin = np.abs(dval).min() if dval.size else 0.0
    dominant = bool(dmin > 0 and np.abs(E).max(initial=0.0) <= DOMINANCE * dmin)
    return col, dval, E, dominant


#: Smallest H (d_o x d_x entries) for which "auto" takes the mixed kernel: below it the float32
#: conversions cost as much as the faster products save. Measured crossover of the particle-minor
#: kernels (2-core Intel Xeon @ 2.00GHz, N = 100, one thread, CPU ms a CPF cycle, min of 5
#: interleaved rounds, paper's H): 48 x 80 = 3,840 entries double 12.5 vs mixed 12.9 (a tie);
#: 6,000 (d_x = 100) 18.1 vs 14.4; 13,500 (150) 54.6 vs 27.4; 24,000 (200) 54.4 vs 39.1;
#: 37,500 (250) 80.5 vs 60.7 (docs/performance.md#speed).
MIXED_MIN_SIZE = 6_000


def resolve_precision(precision: str, H: np.ndarray) -> str:
    """The kernel for ``precision`` in PRECISIONS: "double" or "mixed".

    "auto" is mixed when H has a dominant entry per row (:func:`split_dominant`) and at least
    MIXED_MIN_SIZE entries, where mixed is the faster; else double.
    """
    check_choice("precision", precision, PRECISIONS)
    if precision == "auto":
        big = np.size(H) >= MIXED_MIN_SIZE
        return "mixed" if big and split_dominant(H)[3] else "double"
    return precision


def barrier_operator(cache: dict, H: np.ndarray, precision: str) -> tuple[str, tuple]:
    """The fused barrier kernel's kind and the prepared form of H, kept in ``cache``.

    A sparse H (< 10% nonzeros, e.g. the selection rows of the ``h_drop`` option) gives the
    O(nnz) CSR kernel's (indptr, indices, data); otherwise "mixed" gives the split H = D + E
    (col, dval, E, E^T in float32) when ``precision`` asks for it (see :func:`resolve_precision`
    for "auto"), and "double" the contiguous H. A constraint passes the same H object every
    window with the same observed components, so this runs once per pattern (``cache``: a dict
    owned by the kernel's model; user_sde's fused kernel uses it too).
    """
    key = (id(H), precision)
    got = cache.get(key)
    if got is not None and got[0] is H:  # the array itself is held, so its id is not reused
        return got[1]
    Hd = np.asarray(H, dtype=np.float64)
    nz = Hd != 0
    if nz.mean() < 0.1:
        rows, cols = np.nonzero(nz)
        indptr = np.zeros(Hd.shape[0] + 1, dtype=np.int64)
        np.cumsum(np.bincount(rows, minlength=Hd.shape[0]), out=indptr[1:])
        prepared = (
            "csr",
            (indptr, cols.astype(np.int64), np.ascontiguousarray(Hd[rows, cols])),
        )
    elif resolve_precision(precision, Hd) == "mixed":
        col, dval, E, _ = split_dominant(Hd)
        E32 = (E.astype(np.float32), np.ascontiguousarray(E.T, dtype=np.float32))
        prepared = ("mixed", (col, dval, *E32))
    else:
        prepared = ("double", (np.ascontiguousarray(Hd),))
    if len(cache) >= 64:
        cache.clear()
    cache[key] = (H, prepared)
    return prepared


def packed_operands(cache: dict, E32: np.ndarray, ET32: np.ndarray, packed: bool = PACKED_SGEMM):
    """E and E^T packed once for the mixed kernel's micro-kernel products (``_sgemm_packed``),
    kept in ``cache`` beside :func:`barrier_operator`'s entries; both empty ((0, 0, MR)), so that
    the kernel calls BLAS, where ``packed`` is False (no AVX-512 on this CPU)."""
    if not packed:
        empty = np.zeros((0, 0, MR), dtype=np.float32)
        return empty, empty
    key = ("packed", id(E32))
    got = cache.get(key)
    if got is not None and got[0] is E32:
        return got[1]
    ops = (pack_rows(E32), pack_rows(ET32))
    if len(cache) >= 64:
        cache.clear()
    cache[key] = (E32, ops)
    return ops


def check_window_steps_spinup(spinup: float, h: float) -> None:
    """The spin-up is one window [0, spinup]: refuse one needing too many steps of h."""
    check_window_steps("spinup", np.array([0.0, spinup]), h)


class Lorenz96(SDEModel):
    """The stochastic Lorenz-96 model; see the module docstring and docs/method.md#lorenz96.

    Parameters
    ----------
    d_x : int
        State dimension (>= 4).
    d_y : int or None
        Number of observed components (default 3 d_x / 5, drawn from rng).
    observed : list of int or None
        The observed component indices instead of a random draw.
    F : float
        Forcing (default 8).
    sigma_x : float
        Additive state noise (default sqrt(1/2)).
    sigma_y : float
        Observation noise standard deviation, or the Student-t scale (default sqrt(1/2)).
    sigma_v : float
        Spread of the perturbation V of H = rows of (I + V) (default 5e-4).
    h : float
        Integration step (default 1e-3).
    dt_obs, n_obs : float, int
        A uniform observation grid (defaults 0.1, 100).
    times : (M + 1,) or None
        Irregular observation times instead of dt_obs, n_obs.
    spinup : float
        Spin-up time of the initial truth from U(0, 1)^d_x (0: give x0).
    x0 : (d_x,) or None
        The initial truth when spinup = 0.
    prior_std : float or None
        Prior standard deviation around x0 (default sigma_x).
    scheme : str
        Default scheme plugin (euler_maruyama, fused).
    obs_noise : {"gaussian", "student_t"}
        Observation density (docs/method.md#nonlinear-observations).
    sensor : {"linear", "tanh"}
        The observation mean: H x, or the saturating gauge a tanh(x_{m_k} / a) of the observed
        components (V unused).
    sensor_scale : float > 0
        The gauge's saturation level a (default 4), in state units: the gauge reads values in (-a, a).
    nu : float
        Student-t degrees of freedom.
    rng : int, SeedSequence or Generator
        Source of the random parts (observed indices, V, spin-up).
    """

    name = "lorenz96"
    noise_type = "scalar"
    additive = True

    def __init__(
        self,
        *,
        d_x: int = 100,
        d_y: int | None = None,
        observed=None,
        F: float = 8.0,
        sigma_x: float = 0.5**0.5,
        sigma_y: float = 0.5**0.5,
        sigma_v: float = 5e-4,
        h: float = 1e-3,
        dt_obs: float = 0.1,
        n_obs: int = 100,
        times=None,
        spinup: float = 5.0,
        x0=None,
        prior_std: float | None = None,
        scheme: str = "euler_maruyama",
        obs_noise: str = "gaussian",
        nu: float = 4.0,
        sensor: str = "linear",
        sensor_scale: float = 4.0,
        rng: RngLike = 0,
    ):
        d_x = check_dimension("d_x", d_x, minimum=4)
        check_choice("obs_noise", obs_noise, NOISE_KINDS)
        check_positive("nu", nu)
        check_choice("sensor", sensor, SENSORS)
        sensor_scale = check_positive("sensor_scale", sensor_scale)
        if observed is not None:
            try:
                observed = np.asarray(observed)
            except (TypeError, ValueError):  # ragged nested lists
                raise ParameterError(
                    "observed", "must be a 1-D list of integer state indices"
                ) from None
            if observed.ndim != 1 or not np.issubdtype(observed.dtype, np.integer):
                raise ParameterError("observed", "must be a 1-D list of integer state indices")
            if observed.size == 0 or observed.min() < 0 or observed.max() >= d_x:
                raise ParameterError("observed", f"indices must lie in 0..{d_x - 1}")
            if np.unique(observed).size != observed.size:
                raise ParameterError("observed", "indices must be distinct")
            if d_y is not None and int(d_y) != observed.size:
                raise ParameterError("d_y", f"is {d_y} but {observed.size} indices are observed")
            d_y = observed.size
        elif d_y is None:
            d_y = (3 * d_x) // 5
        d_y = check_int("d_y", d_y, minimum=1)
        if d_y > d_x:
            raise ParameterError("d_y", f"must be <= d_x = {d_x}, got {d_y}")
        F = float(check_vector("F", F, 1)[0])
        sigma_x = check_std("sigma_x", sigma_x, allow_zero=True)
        sigma_y = check_std("sigma_y", sigma_y)
        sigma_v = check_std("sigma_v", sigma_v, allow_zero=True)
        h = check_positive("h", h)
        t = observation_times(times, dt_obs, n_obs, h=h)
        spinup = check_nonnegative("spinup", spinup)
        if spinup > 0:
            check_window_steps_spinup(spinup, h)
        prior_std = (
            sigma_x if prior_std is None else check_std("prior_std", prior_std, allow_zero=True)
        )
        check_plugin_name("scheme", scheme, "schemes")
        if spinup == 0:
            if x0 is None:
                raise ParameterError("x0", "is required when spinup = 0 (the initial state)")
            x0 = check_vector("x0", x0, d_x)
        elif x0 is not None:
            raise ParameterError("x0", "is only used with spinup = 0; give one or the other")
        gen = as_generator(rng)

        self.d_x = d_x
        self.d_w = d_x
        self.F = F
        self.sigma_x = sigma_x
        self.sigma_y = sigma_y
        self.sigma_v = sigma_v
        self.scheme = scheme
        # Random parts, in a fixed order: observed indices, V, spin-up.
        if observed is None:
            observed = np.sort(gen.choice(d_x, size=d_y, replace=False))
        self.observed = observed.astype(np.int64)
        V = gen.normal(0.0, sigma_v, size=(d_x, d_x)) if sigma_v > 0 else np.zeros((d_x, d_x))
        H = (np.eye(d_x) + V)[self.observed]
        # obs_noise="student_t": independent t_nu errors of scale sigma_y
        # (docs/method.md#nonlinear-observations); "gaussian" keeps the linear-Gaussian model
        if sensor == "tanh":
            gauge = SaturatingSensor(self.observed, sensor_scale, d_x)
            obs = make_observation(
                d_x=d_x, d_y=d_y, R=sigma_y**2 * np.eye(d_y), mean=gauge, jacobian=gauge.jacobian,
                vjp=gauge.vjp, noise=obs_noise, nu=nu, name="lorenz96",
            )  # fmt: skip
        else:
            obs = make_observation(
                d_x=d_x, d_y=d_y, R=sigma_y**2 * np.eye(d_y), H=H, noise=obs_noise, nu=nu,
                name="lorenz96",
            )  # fmt: skip
        super().__init__(times=t, h=h, d_x=d_x, obs=obs)
        self.geometry = ("ring", d_x)
        self.obs_positions = self.observed.astype(float)
        if spinup > 0:
            x0 = self._spin_up(spinup, gen)
        self.x0 = np.array(x0, dtype=float)
        self.prior_mean = self.x0.copy()
        self.prior_std = np.full(d_x, prior_std)
        self.params = {
            "d_x": d_x,
            "d_y": d_y,
            "observed": self.observed.tolist(),
            "F": F,
            "sigma_x": sigma_x,
            "sigma_y": sigma_y,
            "sigma_v": sigma_v,
            "h": h,
            "times": self.times.tolist(),
            "spinup": spinup,
            "prior_std": prior_std,
            "scheme": scheme,
        }
        if obs_noise != "gaussian":
            self.params.update(obs_noise=obs_noise, nu=float(nu))
        if sensor != "linear":
            self.params.update(sensor=sensor, sensor_scale=sensor_scale)

    def _spin_up(self, spinup: float, gen: np.random.Generator) -> np.ndarray:
        """U(0,1)^d_x integrated for ``spinup`` time units with the model's scheme (docs/architecture.md#public-api),
        stopped at a uniformly drawn step of the second half (docs/method.md#lorenz96)."""
        total = self.n_steps(0.0, spinup)
        stop = int(gen.integers(total // 2, total + 1))
        x = gen.uniform(0.0, 1.0, size=(1, self.d_x))
        if self.scheme == "euler_maruyama":  # the fused kernel, without a registry round trip
            states = particle_streams(gen, 1)
            # one particle: the serial twin, so numba's threading layer stays down (a harness
            # that prepares this model can then fork its workers)
            l96_em_window_serial(
                x, stop, spinup / total, self.F, self.sigma_x, states, self.sigma_x > 0
            )
        else:
            from cpfw.kernels import make_kernel

            x = make_kernel(self.scheme, self).propagate(x, 0.0, stop * spinup / total, gen)
        if not np.all(np.isfinite(x)):
            raise ParameterError(
                "h",
                f"the spin-up with scheme {self.scheme!r} at h = {self.h} diverged; use a smaller h",
            )
        return x[0]

    # -- the SDE -------------------------------------------------------------------------------
    def drift(self, x: np.ndarray, t: float) -> np.ndarray:
        return l96_drift(x, self.F)

    def diffusion(self, x: np.ndarray, t: float) -> float:
        return self.sigma_x

    # -- prior and truth -------------------------------------------------------------------------
    def sample_prior(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return self.prior_mean + self.prior_std * rng.standard_normal((n, self.d_x))

    def prior_logpdf(self, x: np.ndarray) -> np.ndarray:
        s = self.prior_std
        z = (x - self.prior_mean) / s
        return (
            -0.5 * np.einsum("ij,ij->i", z, z)
            - np.log(s).sum()
            - 0.5 * self.d_x * np.log(2 * np.pi)
        )

    def initial_truth(self, rng: np.random.Generator) -> np.ndarray:
        return self.x0.copy()

    def fused_kernel(self, scheme: str, **params):
        if scheme == "euler_maruyama" and not params:
            return Lorenz96EulerMaruyama(self)
        if scheme == "rk4" and set(params) <= {"stochastic"}:
            return Lorenz96RK4(self, stochastic=params.get("stochastic", True))
        return None


SENSORS = ("linear", "tanh")


class SaturatingSensor:
    """The gauge m_k(x) = a tanh(x_{o_k} / a) of the observed components o (docs/method.md#lorenz96),
    with its Jacobian (1 - tanh^2(x_{o_k} / a)) at (k, o_k) and the product Jm(x)^T v the barrier
    needs, both O(N d_y).

    ``observed`` (d_y,) distinct component indices, a > 0; states x (N, d_x), readings (N, d_y).
    """

    def __init__(self, observed: np.ndarray, a: float, d_x: int):
        self.observed = np.asarray(observed, dtype=np.int64)
        self.a = float(a)
        self.d_x = int(d_x)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.a * np.tanh(x[:, self.observed] / self.a)

    def _slope(self, x: np.ndarray) -> np.ndarray:
        return 1.0 - np.tanh(x[:, self.observed] / self.a) ** 2

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """(N, d_y, d_x)."""
        d_y = self.observed.size
        J = np.zeros((x.shape[0], d_y, self.d_x))
        J[:, np.arange(d_y), self.observed] = self._slope(x)
        return J

    def vjp(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Jm(x)^T v per state, v (N, d_y); returns (N, d_x)."""
        out = np.zeros((x.shape[0], self.d_x))
        out[:, self.observed] = self._slope(x) * v
        return out


def _no_streams(n: int) -> np.ndarray:
    """Placeholder states (n, 4) for a noise-free call (nothing is drawn from them)."""
    return np.zeros((n, 4), dtype=np.uint64)


class Lorenz96EulerMaruyama:
    """Fused Euler-Maruyama for Lorenz-96: one numba call per observation window.

    An ``extra_drift`` callable cannot be fused; with one, this kernel runs the generic numpy
    path of the ``euler_maruyama`` scheme (constraint plugins provide fused drifts of their own).
    """

    name = "euler_maruyama"
    fused = True

    def __init__(self, model: Lorenz96):
        self.model = model
        self._operators: dict[tuple, tuple[np.ndarray, tuple]] = {}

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
        m = self.model
        if extra_drift is not None:  # the generic kernel checks x and the window
            from cpfw_plugins.schemes.euler_maruyama import EulerMaruyama

            return EulerMaruyama(m).propagate(x, t0, t1, rng, extra_drift=extra_drift, noise=noise)
        out, t0, t1, J, h = start_window(m, x, t0, t1)
        noisy = bool(noise and m.sigma_x > 0)
        # one stream per particle, seeded from rng (none drawn without noise)
        states = particle_streams(rng, out.shape[0]) if noisy else _no_streams(out.shape[0])
        # small windows (one particle, simulate): the serial twin
        args = (out, J, h, m.F, m.sigma_x, states, noisy)
        window_call(out.size * J, l96_em_window, l96_em_window_serial, *args)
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
        """EM with the moving-centre barrier drift, fused (the ``barrier`` constraint's fast path).

        Drift a(x) + mu sigma_x^2 zeta_t(x) H^T diag(w) (c(t) - H x), zeta_t = expit(k (J_t - p)),
        J_t = 1/2 sum_o w_o (c(t) - H x)_o^2, c(t) moving linearly from ``c_start`` at t0 to
        ``c_end`` at t1 (evaluated at the left end of each step); docs/method.md#barrier.
        ``H`` (d_o, d_x), ``w`` (d_o,) the diagonal of R_oo^{-1}. Returns the states at t1.
        A dense H runs step-major with two BLAS products per step; an H with < 10% nonzeros (e.g.
        the selection rows of the barrier's ``h_drop`` option) runs the O(nnz) CSR kernel.
        Otherwise ``precision`` ("double", "mixed" or "auto", see :func:`resolve_precision`)
        picks the all-double kernel or the split H = D + E with the E products in float32
        (:func:`split_dominant`; error bound in the Barrier docstring).

        ``guided=True`` (the barrier as a proposal, docs/method.md#guided-barrier) also returns
        the Girsanov log-weight of every path, (N,): ``(states, log_weights)``. The draws are
        those of the generic Euler-Maruyama kernel (one stream per particle, seeded from
        ``rng``), so the fused and the generic guided paths agree to rounding. A sparse H runs
        the dense kernel here (the CSR kernel has no log-weight).
        """
        check_choice("precision", precision, PRECISIONS)
        m = self.model
        out, t0, t1, J, h = start_window(m, x, t0, t1)
        if not isinstance(guided, bool):
            raise ParameterError("guided", f"must be True or False, got {guided!r}")
        kind, ops = self._barrier_operator(H, precision)
        if guided and kind == "csr":
            kind, ops = "double", (np.ascontiguousarray(H, dtype=np.float64),)
        if kind == "mixed":  # + E and E^T packed once (docs/performance.md#packed-products)
            ops = (*ops, *packed_operands(self._operators, ops[2], ops[3]))
        tail = (
            np.ascontiguousarray(w, dtype=np.float64),
            np.ascontiguousarray(c_start, dtype=np.float64),
            np.ascontiguousarray(c_end, dtype=np.float64),
            float(mu) * m.sigma_x**2,
            float(k),
            float(p),
        )
        noisy = bool(noise and m.sigma_x > 0)
        n = out.shape[0]
        if guided and not noisy:
            raise ParameterError("guided", "the Girsanov weight needs the noise (noise=True)")
        states = particle_streams(rng, n) if noisy else _no_streams(n)
        args = (out, J, h, m.F, m.sigma_x, *ops, *tail, states, noisy)
        logw = np.zeros(n if guided else 0)
        # one parallel region per window: over particles (CSR) or over whole tiles, so one tile
        # (N < 128) runs on one thread (docs/performance.md#threads-under-load)
        tiles = barrier_tiles(n)
        work = out.size * J if kind == "csr" or tiles > 1 else 0
        # one thread: the serial twins (the same bits)
        if kind == "csr":
            window_call(work, l96_barrier_window_csr, l96_barrier_window_csr_serial, *args)
        elif kind == "mixed":
            pair = (l96_barrier_window_mixed, l96_barrier_window_mixed_serial)
            window_call(work, *pair, *args, tiles, logw)
        else:
            pair = (l96_barrier_window, l96_barrier_window_serial)
            window_call(work, *pair, *args, tiles, logw)
        return (out, logw) if guided else out

    def _barrier_operator(self, H: np.ndarray, precision: str) -> tuple[str, tuple]:
        """The kernel kind and the prepared form of H (:func:`barrier_operator`), cached per H
        object and precision."""
        return barrier_operator(self._operators, H, precision)


class Lorenz96RK4:
    """Fused RK4 (deterministic, or the Hansen-Penland stochastic RK4) for Lorenz-96.

    One parallel numba call per window (:func:`l96_rk4_window`); with an ``extra_drift`` it runs
    the generic numpy ``rk4`` scheme, which draws from the same streams.
    """

    name = "rk4"
    fused = True

    def __init__(self, model: Lorenz96, *, stochastic: bool = True):
        self.model = model
        self.stochastic = stochastic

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
        m = self.model
        if extra_drift is not None:  # the generic kernel checks x and the window
            from cpfw_plugins.schemes.rk4 import RK4

            return RK4(m, stochastic=self.stochastic).propagate(
                x, t0, t1, rng, extra_drift=extra_drift, noise=noise
            )
        out, t0, t1, J, h = start_window(m, x, t0, t1)
        noisy = bool(noise and self.stochastic and m.sigma_x > 0)
        states = particle_streams(rng, out.shape[0]) if noisy else _no_streams(out.shape[0])
        args = (out, J, h, m.F, m.sigma_x, states, noisy)
        window_call(4 * out.size * J, l96_rk4_window, l96_rk4_window_serial, *args)  # 4 stages
        return out


@hookimpl
def cpfw_models():
    return [
        PluginSpec(
            "lorenz96",
            Lorenz96,
            "Stochastic Lorenz-96 with partial noisy linear observations (the CPF paper's benchmark)",
        )
    ]
