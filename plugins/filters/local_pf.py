"""Local particle filters: ``lpf`` (Penny and Miyoshi 2016) and ``local_constrained`` (the same with
the barrier drift as its dynamics, the localised CPF); docs/method.md#local-particle-filter.

One observation cycle, with rho the taper of the distance between component i and observation k
on the model's geometry (Gaspari-Cohn, cut off at ``loc_radius`` grid points)::

    predict:  x^j ~ K_n(x^j, .)                 (K^_n, the barrier drift, for local_constrained)
    weights:  lambda_i^j = sum_k rho(d(i, p_k)) log g_k(y_k | x^j),  w_i^j ∝ exp(lambda_i^j)
    estimate: mean_i = sum_j w_i^j x_i^j, var_i likewise             (before resampling)
    resample: a_i^j = F_i^{-1}(u_j), one set of uniforms u for every component i
              (``ancestry="min_adjustment"``, the default: then each surviving particle keeps
              its own slot, the spare copies fill the others; docs/method.md#lpf-ancestry)
    assemble: x_i^j <- mean over |l - i| <= smoothing of x_i^{a_l^j}   (weight smoothing)
    jitter:   x_i^j += s_i * xi,  xi ~ N(0, 1),
              s_i^2 = min(jitter^2 var_i (1 - ESS_i / N), max(var_f,i - var_i, 0))
              (``jitter_bound="forecast"``, var_f the forecast variance; "none": jitter^2 var_i)

Draw order per cycle (one Generator): the move's particle streams, the resampler's uniforms
(exactly those of the ``resampler`` plugin), then the jitter's particle streams (only when
``jitter > 0``). With ``taper="none"`` and a radius covering the state every component has the
global weights, so with ``smoothing=0`` and ``jitter=0`` the LPF draws and returns the same
numbers as the bootstrap PF with ``ess_threshold=1`` and the same resampler when
``ancestry="inverse_cdf"`` (same particles bit for bit; the weighted means agree to rounding of the
sum order); with ``"min_adjustment"`` its particles are those of the bootstrap PF's resampling
permuted among the slots (the same analysis, other noise streams afterwards).

The local weights are not a likelihood: ``log_likelihood`` is NaN at every step
(``estimates_log_likelihood = False``); ``local_log_normaliser_mean`` records the mean over
components of the local log normaliser log (1/N) sum_j exp(lambda_i^j), a diagnostic.

Example::

    f = cpfw.make_filter("lpf", model, N=100, rng=1, loc_radius=6, jitter=0.65)
    out = f.batch_filter(data["y"])
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.special import gammaln

from cpfw import hookimpl
from cpfw.errors import ParameterError
from cpfw.numerics import LOGLIK_LIMIT
from cpfw.particle import ParticleFilter
from cpfw.protocols import Constraint, Kernel, Model, PluginSpec
from cpfw.rng import RngLike
from cpfw.streams import particle_streams
from cpfw.threads import serial_region, thread_limit
from cpfw.validation import check_choice, check_float, check_int

from ._filter_checks import check_loc_radius, model_ring_or_line, refuse_weighting_constraint
from ._localisation import gaspari_cohn, grid_distances
from ._lpf_numba import (
    local_assemble,
    local_assemble_serial,
    local_jitter,
    local_jitter_serial,
    local_weights_resample,
    local_weights_resample_serial,
    minimise_adjustment,
    minimise_adjustment_serial,
)

__all__ = [
    "LocalPF",
    "local_constrained",
    "local_structure",
    "local_weight_sets",
    "observation_terms",
    "resampler_uniforms",
    "jitter_variance",
]

TAPERS = ("gaspari_cohn", "none")
#: ``forecast``: the jitter bounded by the variance the analysis removed (docs/method.md#lpf-jitter).
JITTER_BOUNDS = ("forecast", "none")
#: How the N ancestors of a component fill its N slots (docs/method.md#lpf-ancestry).
ANCESTRIES = ("inverse_cdf", "min_adjustment")
#: The resamplers that are an inverse CDF at N uniforms: one set of uniforms serves every component.
LOCAL_RESAMPLERS = ("multinomial", "systematic", "stratified")
_LOG2PI = math.log(2.0 * math.pi)


def resampler_uniforms(name: str, N: int, rng: np.random.Generator) -> np.ndarray:
    """The N uniforms in [0, 1) of the resampler plugin ``name`` (drawn exactly as it draws them).

    multinomial: N i.i.d. U(0, 1); systematic: (U + j) / N with one U; stratified: (U_j + j) / N.
    """
    if name == "multinomial":
        return rng.random(N)
    if name == "systematic":
        return (rng.random() + np.arange(N)) / N
    return (rng.random(N) + np.arange(N)) / N


def _check_geometry(model: Model) -> tuple[str, int]:
    geometry = model_ring_or_line(model)
    if geometry is None:
        raise ParameterError(
            "model",
            f"a local particle filter needs the model's geometry, ('ring', d_x) or ('line', d_x) "
            f"with d_x = {model.d_x}, to measure distances; {getattr(model, 'name', model)!r} "
            f"declares geometry = {getattr(model, 'geometry', None)!r}",
        )
    return geometry


def local_structure(model: Model) -> tuple[tuple[str, int], np.ndarray]:
    """The model's geometry and the grid position of each observation, (d_y,) floats.

    The positions are ``model.obs_positions`` when the model declares them; else, for a linear
    observation y = H x, the column of each row's largest ``|H_kj|`` when every nonzero of the row
    lies within d_x / 4 grid points of it (compact support). Any other model is refused: its
    observations are not local, and a local filter would weight them wrongly.
    """
    geometry = _check_geometry(model)
    pos = getattr(model, "obs_positions", None)
    if pos is not None:
        pos = np.asarray(pos, dtype=float)
        if pos.shape != (model.d_y,) or not np.all(np.isfinite(pos)):
            raise ParameterError("model", f"obs_positions must be {model.d_y} finite numbers")
        return geometry, pos
    H = getattr(model, "H", None)
    if H is None:
        raise ParameterError(
            "model",
            f"{model.name!r} has a nonlinear observation mean and no obs_positions: a local "
            "particle filter needs the position of each observation (set model.obs_positions)",
        )
    H = np.asarray(H, dtype=float)
    centre = np.argmax(np.abs(H), axis=1)
    rows, cols = np.nonzero(H)
    reach = np.abs(centre[rows] - cols).astype(float)
    if geometry[0] == "ring":
        reach = np.minimum(reach, model.d_x - reach)
    if reach.size and reach.max() > model.d_x / 4:
        k = int(rows[np.argmax(reach)])
        raise ParameterError(
            "model",
            f"observation {k} of {model.name!r} is not local: its row of H reaches "
            f"{reach.max():g} grid points from its centre (more than d_x / 4); give "
            "model.obs_positions for a model whose observations are local",
        )
    return geometry, centre.astype(float)


def local_weight_sets(
    geometry: tuple[str, int], positions: np.ndarray, loc_radius: float, taper: str
) -> tuple[np.ndarray, np.ndarray]:
    """Each component's local observations: ``idx`` (d_x, m) and taper weights ``rho`` (d_x, m).

    ``gaspari_cohn``: rho = GC(d, loc_radius / 2), zero from d >= loc_radius (as the LETKF's);
    ``none``: rho = 1 for d <= loc_radius (all observations for loc_radius = inf). Padding entries
    have rho = 0 (index 0).
    """
    d_x = int(geometry[1])
    dist = grid_distances(np.arange(d_x, dtype=float), positions, geometry)
    if taper == "gaspari_cohn":
        rho = gaspari_cohn(dist, loc_radius / 2.0)
    else:
        rho = (dist <= loc_radius).astype(float)
    keep = rho > 0.0
    counts = keep.sum(axis=1)
    m = max(int(counts.max()) if counts.size else 0, 1)
    order = np.argsort(~keep, axis=1, kind="stable")[:, :m]
    valid = np.arange(m)[None, :] < counts[:, None]
    idx = np.where(valid, order, 0).astype(np.int64)
    w = np.where(valid, np.take_along_axis(rho, order, axis=1), 0.0)
    return np.ascontiguousarray(idx), np.ascontiguousarray(w)


def jitter_variance(
    jitter: float, var: np.ndarray, var_f: np.ndarray, ess: np.ndarray, N: int, bound: str
) -> np.ndarray:
    """The variance of the jitter added to component i after the local resampling, (d_x,).

    ``bound="forecast"`` (docs/method.md#lpf-jitter)::

        s_i^2 = min(jitter^2 var_i (1 - ESS_i / N),  max(var_f,i - var_i, 0))

    zero where the local weights are equal (ESS_i = N, var_i = var_f,i), and never more than the
    variance the analysis removed, so that the jittered analysis spread var_i + s_i^2 does not
    exceed the forecast spread var_f,i; ``bound="none"``: jitter^2 var_i (unbounded).
    var, var_f, ess (d_x,) from :func:`local_weights_resample`.
    """
    if bound == "none":
        return jitter * jitter * var
    degeneracy = np.clip(1.0 - ess / N, 0.0, 1.0)
    return np.minimum(jitter * jitter * var * degeneracy, np.maximum(var_f - var, 0.0))


def check_observation_terms(model: Model) -> None:
    """Refuse a model whose log g(y | x) is not a sum of per-observation terms (ParameterError)."""
    noise = getattr(model, "obs_noise", "gaussian")
    R = np.asarray(model.R)
    if noise not in ("gaussian", "student_t"):
        raise ParameterError(
            "model", f"a local particle filter knows Gaussian and Student-t noise, got {noise!r}"
        )
    if not np.all(R == np.diag(np.diag(R))):
        raise ParameterError(
            "model",
            "a local particle filter needs independent observation errors (a diagonal R): "
            "its weights are sums of per-observation terms",
        )


def observation_terms(model: Model, z: np.ndarray, x: np.ndarray) -> np.ndarray:
    """log g_k(z_k | x^j) for every particle and observation, (N, d_y); 0 where z_k is missing.

    Their sum over k is ``model.loglik(z, x)`` (independent components: Gaussian with a diagonal
    R, or the Student-t density of docs/method.md#nonlinear-observations).
    """
    with np.errstate(over="ignore", invalid="ignore"):
        r = z[None, :] - model.obs_mean(x)
        s2 = np.diag(np.asarray(model.R))
        if getattr(model, "obs_noise", "gaussian") == "gaussian":
            out = -0.5 * (r * r / s2 + (_LOG2PI + np.log(s2)))
        else:
            nu = float(model.obs.nu)
            const = gammaln(0.5 * (nu + 1.0)) - gammaln(0.5 * nu) - 0.5 * math.log(nu * math.pi)
            out = const - 0.5 * np.log(s2) - 0.5 * (nu + 1.0) * np.log1p(r * r / (nu * s2))
    missing = np.isnan(z)
    if missing.any():
        out[:, missing] = 0.0
    return np.ascontiguousarray(out)


class LocalPF(ParticleFilter):
    """The local particle filter (Penny and Miyoshi 2016); see the module docstring.

    Parameters
    ----------
    model : Model
        With a geometry and local observations (``obs_positions``, or an H whose rows have compact
        support), independent observation errors (diagonal R), Gaussian or Student-t noise.
    N, rng, kernel, threads
        As :class:`cpfw.particle.ParticleFilter`.
    constraint : None, str or Constraint
        A constraint on the dynamics (the barrier: the localised CPF). One that changes the weights
        (a guided proposal, a likelihood truncation) is refused: its weights are not local.
    loc_radius : float > 0 or inf
        The localisation cut-off in grid points: observations farther than it do not weight a
        component.
    taper : {"gaspari_cohn", "none"}
        The weight of an observation at distance d: Gaspari-Cohn with half-width loc_radius / 2,
        or 1 within the radius.
    smoothing : int >= 0
        Half-width, in components, of the weight smoothing (0: plain local resampling).
    jitter : float >= 0
        Standard deviation of the Gaussian jitter after resampling, in units of the local
        posterior standard deviation sqrt(var_i) (0: none), scaled down by the local weight
        degeneracy and bounded by ``jitter_bound``.
    jitter_bound : {"forecast", "none"}
        ``forecast``: s_i^2 = min(jitter^2 var_i (1 - ESS_i / N), var_f,i - var_i), so that the
        jitter is zero where the local weights are equal and the jittered analysis spread never
        exceeds the forecast spread (docs/method.md#lpf-jitter); ``none``: s_i^2 = jitter^2 var_i
        (the first version's, unbounded).
    resampler : {"systematic", "multinomial", "stratified"}
        The uniforms of the local resampling (one set for all components); systematic by default
        (Farchi and Bocquet's SU sampling: its counts vary least between neighbours).
    ancestry : {"min_adjustment", "inverse_cdf"}
        How a component's N ancestors fill its N slots: ``inverse_cdf``, slot j takes
        F_i^{-1}(u_j); ``min_adjustment`` (Farchi and Bocquet 2018), the same ancestors with each
        surviving particle kept in its own slot, so that fewer particles are pieced together from
        different ancestors at neighbouring components (docs/method.md#lpf-ancestry).

    Attributes
    ----------
    ess : float
        Mean over components of the local ESS 1 / sum_j (w_i^j)^2 (``ess_min``: the smallest).
    log_likelihood : float
        NaN: the LPF does not estimate log p(y) (``estimates_log_likelihood = False``).
    """

    name = "lpf"
    keeps_genealogy = (
        False  # local resampling: no global ancestors (the particle smoothers refuse it)
    )
    estimates_log_likelihood = False
    log_likelihood_target = (
        "none: a local particle filter does not estimate log p(y_1:n) (NaN); "
        "local_log_normaliser_mean is a diagnostic"
    )

    def __init__(
        self,
        model: Model,
        *,
        N: int = 100,
        rng: RngLike = 0,
        kernel: str | Kernel | None = None,
        constraint: str | Constraint | None = None,
        loc_radius: float = 6.0,
        taper: str = "gaspari_cohn",
        smoothing: int = 0,
        jitter: float = 0.65,
        resampler: str = "systematic",
        jitter_bound: str = "forecast",
        ancestry: str = "min_adjustment",
        threads: int | None = None,
    ):
        self.loc_radius = check_loc_radius(loc_radius)
        check_choice("taper", taper, TAPERS)
        self.taper = taper
        self.smoothing = check_int("smoothing", smoothing, minimum=0)
        self.jitter = check_float("jitter", jitter)
        if self.jitter < 0:
            raise ParameterError("jitter", f"must be a finite number >= 0, got {jitter!r}")
        self.jitter_bound = check_choice("jitter_bound", jitter_bound, JITTER_BOUNDS)
        self.ancestry = check_choice("ancestry", ancestry, ANCESTRIES)
        if not isinstance(resampler, str) or resampler not in LOCAL_RESAMPLERS:
            raise ParameterError(
                "resampler",
                f"a local particle filter resamples by an inverse CDF at shared uniforms: one of "
                f"{LOCAL_RESAMPLERS}, got {resampler!r}",
            )
        self.geometry, self.positions = local_structure(model)
        check_observation_terms(model)
        from cpfw.filtering import resolve_constraint

        constraint = resolve_constraint(constraint)
        refuse_weighting_constraint(
            constraint,
            " by a term of the whole state, which a local filter cannot split: use a constraint "
            "on the dynamics (barrier)",
        )
        super().__init__(
            model,
            N=N,
            rng=rng,
            kernel=kernel,
            constraint=constraint,
            resampler=resampler,
            ess_threshold=1.0,
            threads=threads,
        )
        if self.smoothing > 0 and 2 * self.smoothing + 1 > model.d_x:
            raise ParameterError(
                "smoothing", f"2 smoothing + 1 must be <= d_x = {model.d_x}, got {smoothing!r}"
            )
        self.idx, self.rho = local_weight_sets(
            self.geometry, self.positions, self.loc_radius, self.taper
        )
        self.ess_min = float(self.N)
        self.log_likelihood = float("nan")
        self.log_likelihood_total = float("nan")
        self._logz_mean = float("nan")
        self._anc = np.empty((model.d_x, self.N), dtype=np.int64)

    def update(self, z: np.ndarray | None) -> None:
        """The local analysis of ``z`` (d_y,; NaN entries missing, None: no observation)."""
        z = self._check_z(z)
        self.resampled = False
        self.failed = False
        self.log_likelihood = float("nan")
        self._logz_mean = float("nan")
        if self._proposal_logw is not None:
            raise ParameterError(
                "constraint",
                f"{self.constraint.name!r} returned proposal log-weights, which a local filter "
                "cannot split over components",
            )
        if z is None:
            self._no_analysis(z)
            return
        x = self.particles
        d_x = self.model.d_x
        ll = observation_terms(self.model, z, x)
        dead = np.zeros(self.N, dtype=np.bool_) if self._nonfinite is None else self._nonfinite
        u = resampler_uniforms(self.resampler_name, self.N, self.rng)
        mean, var, ess, logz, var_f = (np.empty(d_x) for _ in range(5))
        anc = self._anc
        with thread_limit(self.threads):
            serial = serial_region(math.inf)  # one thread, or the deferred warm-up: the twins
            (local_weights_resample_serial if serial else local_weights_resample)(
                x, ll, dead, self.idx, self.rho, u, LOGLIK_LIMIT, anc, mean, var, ess, logz, var_f
            )
        if not (ess > 0).all() or not (np.isfinite(mean).all() and np.isfinite(var).all()):
            self._fail()
            self._no_analysis(z)
            return
        out = np.empty_like(x)
        with thread_limit(self.threads):
            if self.ancestry == "min_adjustment":
                (minimise_adjustment_serial if serial else minimise_adjustment)(anc)
            assemble = local_assemble_serial if serial else local_assemble
            assemble(x, anc, self.smoothing, self.geometry[0] == "ring", out)
            if self.jitter > 0:
                states = particle_streams(self.rng, self.N)
                sd2 = jitter_variance(self.jitter, var, var_f, ess, self.N, self.jitter_bound)
                (local_jitter_serial if serial else local_jitter)(out, np.sqrt(sd2), states)
        self._z_prev = z
        self.ess = float(ess.mean())
        self.ess_min = float(ess.min())
        self._logz_mean = float(logz.mean())
        self.particles = out
        self._set_log_weights(self._uniform_logw)
        self.x = self.x_post = mean
        self._src = self._post_src = (out, self._w, mean)
        self._var = var
        self._kept_src = (out, self.log_weights)
        self.resampled = True

    def keep_history(self) -> None:
        """Refused: a local particle filter has no genealogy (each component of a particle has its
        own ancestor), so the particle smoothers cannot run on it."""
        raise RuntimeError(
            "a local particle filter has no genealogy (each component of a particle has its own "
            "ancestor): the particle smoothers need a global filter such as bootstrap"
        )

    def _no_analysis(self, z: np.ndarray | None) -> None:
        """A step without observation, or a failed one: the predicted particles and estimates."""
        self._finish_update(z, resample=False)
        self.ess_min = self.ess
        self.log_likelihood = float("nan")
        self.log_likelihood_total = float("nan")

    def _record(self) -> dict[str, Any]:
        rec = super()._record()
        rec["ess_min"] = self.ess_min
        rec["local_log_normaliser_mean"] = self._logz_mean
        return rec

    def config(self) -> dict[str, Any]:
        cfg = super().config()
        cfg.pop("ess_threshold", None)
        cfg.update(
            loc_radius=self.loc_radius,
            taper=self.taper,
            smoothing=self.smoothing,
            jitter=self.jitter,
            jitter_bound=self.jitter_bound,
            ancestry=self.ancestry,
        )
        return cfg


def local_constrained(
    model: Model,
    *,
    mu: float = 50.0,
    k: float = 100.0,
    p: float = 8.0,
    jitter: float = 1.0,
    **params,
) -> LocalPF:
    """The localised CPF: ``LocalPF(model, constraint=Barrier(mu=mu, k=k, p=p), **params)``.

    Its default ``jitter`` is 1.0 (the LPF's 0.65): the barrier-drift dynamics leave a narrower
    forecast, which the tuning (docs/method.md#lpf-tuning) found needs more jitter to keep its
    90 % coverage inside 0.80-0.95.

    The barrier drift is the dynamics (docs/method.md#localised-cpf): the filter is the LPF of the
    constrained model, whose transition is the barrier-drift kernel K^_n.
    """
    if "constraint" in params:
        raise ParameterError(
            "constraint", "the local_constrained preset is the barrier; use lpf for another"
        )
    from cpfw import make_constraint

    return LocalPF(
        model, constraint=make_constraint("barrier", mu=mu, k=k, p=p), jitter=jitter, **params
    )


def _signature():
    from .bootstrap import _preset_signature

    return _preset_signature(local_constrained, LocalPF.__init__)


local_constrained.__signature__ = _signature()


@hookimpl
def cpfw_filters():
    return [
        PluginSpec(
            "lpf",
            LocalPF,
            "Local particle filter (Penny-Miyoshi): tapered local weights, local resampling "
            "(loc_radius, taper, smoothing, jitter, jitter_bound)",
        ),
        PluginSpec(
            "local_constrained",
            local_constrained,
            "The localised CPF: the local particle filter with the barrier drift as dynamics",
        ),
    ]
