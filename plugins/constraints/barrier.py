"""The barrier constraint (plugin ``barrier``): the approximate K^_n of the CPF experiments.

docs/method.md#barrier. Within [t_{n-1}, t_n] a centre in observation space moves linearly,

    c(t) = c_{n-1} + (t - t_{n-1}) / (t_n - t_{n-1}) (y_n - c_{n-1}),

c_0 = H mean(x^i) of the particles passed in, c_{n-1} = y_{n-1} for n >= 2 (a component missing in
y_{n-1} takes H mean(x) instead; the mean is weighted by the filter's weights and over the finite
particles only, so a non-finite particle of weight 0 cannot make the centre NaN), evaluated at the left end of each Euler-Maruyama step. With
J_t(x) = 1/2 ||c(t) - H_o x||^2_{R_oo^{-1}} over the components o observed in y_n,

    zeta_t(x) = expit(k (J_t(x) - p)),   B_t(x) = (1/k) log(1 + exp(k (J_t(x) - p))),   grad B = zeta grad J,
    dX = [a(X) - mu s s^T grad B_t(X)] dt + s dW,

which for additive isotropic noise s = sigma_x I and R = sigma_y^2 I is the fast path
a(X) + mu (sigma_x^2 / sigma_y^2) zeta_t(X) H^T (c(t) - H X). A kernel with a fused barrier step
(``propagate_barrier``, e.g. Lorenz-96's numba kernel) is used when it has one; otherwise the drift
goes through the kernel's ``extra_drift`` option (generic numpy, any noise type). With a fixed
``region`` the barrier uses that set's level function and bound instead of the moving J_t.

A nonlinear observation mean m(x) or a non-Gaussian density (docs/method.md#nonlinear-observations)
takes the generic path with J_t(x) = J(c(t) - m_o(x)) and grad J_t = -Jm_o(x)^T phi(c(t) - m_o(x))
(Gaussian: phi = R_oo^{-1} r); the centre stays in observation space, c_0 = mean_i m_o(x^i).

The weights stay g_n: the barrier defines the constrained model, it is not a proposal. The option
``as_proposal=True`` (named ``barrier_proposal`` in outputs) uses the same drift as a proposal for
the *unconstrained* model, with the Girsanov path weight (s general: u = s v, v = -mu s^T grad B)

    log w = sum_j [ -sqrt(h) <v_j, Z_j> - h ||v_j||^2 / 2 ]
          = sum_j [ -<u_j, sigma sqrt(h) Z_j> / sigma^2 - h ||u_j||^2 / (2 sigma^2) ]   (s = sigma I),

returned as Propagation.log_weight, so the filter targets pi_n (of the Euler-Maruyama model with
step h: the proposal runs its own EM loop, since it needs the increments Z_j).

Alone that weight is unbounded: paths the barrier pushes away from (those leaving its tube) carry
posterior mass but have vanishing proposal probability, and the estimates stay biased at every N
one can run. The guided barrier is therefore a *defensive mixture* (docs/method.md#defensive-mixture):
each path is drawn from the plain dynamics P with probability ``defensive`` = alpha (default 0.2)
and from the barrier proposal Q otherwise, and weighted by the mixture density,

    log w = -log(alpha + (1 - alpha) dQ/dP),   log dQ/dP = sum_j [ sqrt(h) <v_j, Zhat_j> - h ||v_j||^2 / 2 ],

with Zhat_j the path's plain-dynamics increments (Z_j for a path of P, Z_j + sqrt(h) v_j for one of
Q): w <= 1 / alpha. ``defensive=0`` is the unbounded weight above.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.special import expit

from cpfw import hookimpl
from cpfw.errors import ParameterError
from cpfw.kernels import start_window
from cpfw.protocols import Kernel, Model, PluginSpec, Propagation, Window
from cpfw.streams import fill_normals, particle_streams
from cpfw.validation import check_choice, check_nonnegative, check_positive

from ._stiffness import nudging_rate, tamed_mu
from .base import ConstraintBase
from .level import ObservationLevelSet
from .sets import ConstraintSet, LikelihoodFamily, LikelihoodSet

#: Sets with a centre in observation space that the barrier moves from c_{n-1} to y_n.
_MOVING = (LikelihoodSet, ObservationLevelSet)

#: Arithmetic of a fused barrier kernel (Barrier ``precision``).
PRECISIONS = ("auto", "double", "mixed")

__all__ = ["Barrier", "BarrierKernel", "GuidedBarrierKernel", "sst_times", "st_times"]


# -- s s^T g and s^T g for every noise type ---------------------------------------------------------
def st_times(model: Model, s, g: np.ndarray) -> np.ndarray:
    """s^T g per particle for g (N, d_x); returns (N, d_w)."""
    if model.noise_type in ("scalar", "diagonal"):
        return s * g
    s = np.asarray(s)
    if s.ndim == 2:
        return g @ s
    return np.einsum("nij,ni->nj", s, g)


def sst_times(model: Model, s, g: np.ndarray) -> np.ndarray:
    """s s^T g per particle for g (N, d_x); returns (N, d_x)."""
    if model.noise_type in ("scalar", "diagonal"):
        return (s * s) * g
    s = np.asarray(s)
    if s.ndim == 2:
        return (g @ s) @ s.T
    return np.einsum("nij,nj->ni", s, np.einsum("nij,ni->nj", s, g))


def supports_extra_drift(kernel: Kernel, model: Model) -> bool:
    """True when ``kernel.propagate`` accepts an extra drift (probed on an empty batch, own RNG)."""
    t0 = float(model.times[0])
    try:
        kernel.propagate(
            np.zeros((0, model.d_x)),
            t0,
            t0 + model.h,
            np.random.default_rng(0),
            extra_drift=lambda x, t: np.zeros_like(x),
        )
    except (ParameterError, TypeError, NotImplementedError):
        return False
    return True


class Barrier(ConstraintBase):
    """The barrier constraint; see the module docstring.

    Parameters
    ----------
    mu : float >= 0
        Barrier strength (default 50; mu = 0 is the unconstrained kernel).
    k : float > 0
        Sharpness of the softplus switch (default 100).
    p : float > 0
        Level of C_n = {log g_n > -p} (default 8 as the seed text; the authors' code uses 4).
    prior_side, prior_box, region
        See :class:`~.base.ConstraintBase` (C_0 and a fixed C_n).
    as_proposal : bool
        False (default): the constrained model pi^_n (weights g_n). True: a proposal for the
        unconstrained model with the Girsanov weight (targets pi_n); the prior stays pi_0.
    defensive : float in [0, 1)
        With ``as_proposal=True``: the fraction alpha of paths drawn from the plain dynamics in
        the defensive mixture (default 0.2), which bounds the weight by 1 / alpha
        (docs/method.md#defensive-mixture). 0 gives the unbounded Girsanov weight of the bare
        barrier proposal, biased at every practical N; alpha > 0 takes the numpy path, not a
        kernel's fused barrier step.
    fused : bool
        Use a kernel's fused ``propagate_barrier`` when it has one (default True).
    h_drop : float >= 0
        Off by default (0: exact). Entries ``|H_ij| <= h_drop`` are dropped from H *in the barrier
        drift only* (the sets' membership, the ``inside`` figure and the weights keep the exact H).
        An explicit approximation of the constrained model for speed: with the paper's
        H = rows of (I + V), sigma_v = 5e-4, h_drop = 0.01 leaves the selection rows, and the fused
        Lorenz-96 kernel then costs O(d_y) instead of O(d_x d_y) per particle-step.
    precision : "auto" (default), "double" or "mixed"
        Arithmetic of a fused kernel's ``propagate_barrier`` for a dense H (Lorenz-96, and
        ``user_sde`` with an ``@njit`` drift; no effect on the generic path or the CSR kernel). "double": two double products with H per EM
        step. "mixed": H = D + E, D the largest entry of each row (kept exact: O(d_y) gathers and
        scatters in double), E the rest, whose products E x and E^T R run in float32 (twice the
        GEMM throughput); everything else stays double. The float32 error in r = c - H x is at
        most ``(d_x + 2) eps_32 (|E| |x|)_o``, eps_32 = 2^-24, likewise ``(d_y + 2) eps_32 (|E|^T |R|)``
        in the drift (Lorenz-96's kernel sends the R entries below 1e-20 to the float32 product as 0,
        keeping subnormals out of it: at most ``1e-20 d_y max|E|`` more): for the paper's H = rows of (I + V), sigma_v = 5e-4 (``|E x|`` ~ 0.05) about
        1e-8 typically and 1e-5 at worst in r, far below the Euler-Maruyama error and below the
        spread the stiff switch (k = 100, mu = 50) already gives any two orderings of the double
        sums (~2e-4 on paths). "auto": mixed when every row has a dominant entry,
        ``max|E| <= 1e-2 min|D|`` (true for that H), and H has at least 6,000 entries (d_x >= 100
        for the paper's d_y = 3 d_x / 5), where mixed is the faster; else double.
    tame : bool
        True (default): each window steps with mu_h = mu min(1, 1 / kappa),
        kappa = h mu lambda_max(W^{1/2} H_o S H_o^T W^{1/2}): mu itself while the explicit Euler
        step of the nudging is monotone (kappa <= 1, e.g. the paper's 0.05), a step that is stable
        for any h beyond (docs/method.md#barrier-step). False: mu at every h (the explicit step
        diverges once kappa > 2).
    """

    def __init__(
        self,
        *,
        mu: float = 50.0,
        k: float = 100.0,
        p: float = 8.0,
        prior_side: float | None = 3.0,
        prior_box: Any = None,
        region: ConstraintSet | None = None,
        as_proposal: bool = False,
        defensive: float = 0.2,
        fused: bool = True,
        h_drop: float = 0.0,
        precision: str = "auto",
        tame: bool = True,
    ):
        self.mu = check_nonnegative("mu", mu)
        if not isinstance(tame, bool):
            raise ParameterError("tame", f"must be True or False, got {tame!r}")
        self.tame = tame
        self.h_drop = check_nonnegative("h_drop", h_drop)
        self.k = check_positive("k", k)
        for name, val in (("as_proposal", as_proposal), ("fused", fused)):
            if not isinstance(val, bool):
                raise ParameterError(name, f"must be True or False, got {val!r}")
        check_choice("precision", precision, PRECISIONS)
        self.precision = precision
        self.defensive = check_nonnegative("defensive", defensive)
        if self.defensive >= 1.0:
            raise ParameterError("defensive", f"must lie in [0, 1), got {defensive!r}")
        self.as_proposal = as_proposal
        self.needs_weights = as_proposal  # Girsanov log-weights correct the proposal
        self.keeps_target = as_proposal  # ... so the filter still targets pi_n
        self.fused = fused
        if as_proposal:
            prior_side, prior_box = None, None  # a proposal for pi_n starts from pi_0
        super().__init__(p=p, prior_side=prior_side, prior_box=prior_box, region=region)
        self.name = "barrier_proposal" if as_proposal else "barrier"
        self.params.update(
            mu=self.mu,
            k=self.k,
            as_proposal=as_proposal,
            defensive=self.defensive if as_proposal else None,
            fused=fused,
            h_drop=self.h_drop,
            precision=precision,
            tame=tame,
        )

    def constrain(self, kernel: Kernel, model: Model) -> BarrierKernel:
        self.check_model(model)
        if self.region is not None and not self.region.smooth:
            raise ParameterError(
                "region", f"the barrier needs a smooth set; {type(self.region).__name__} is not"
            )
        if not supports_extra_drift(kernel, model):
            raise ParameterError(
                "kernel",
                f"the barrier adds a drift; kernel {getattr(kernel, 'name', kernel)!r} takes no "
                "extra_drift (use kernel='euler_maruyama')",
            )
        cls = GuidedBarrierKernel if self.as_proposal else BarrierKernel
        return cls(self, kernel, model)


class BarrierKernel:
    """K^_n by the barrier drift (constrained model; no log-weight)."""

    def __init__(self, barrier: Barrier, kernel: Kernel, model: Model):
        self.barrier = barrier
        self.kernel = kernel
        self.model = model
        self.family: LikelihoodFamily | None = barrier.family(model)
        fused = getattr(kernel, "propagate_barrier", None)
        self._fused = fused if (barrier.fused and callable(fused)) else None

    # -- the sets of a window --------------------------------------------------------------------
    def window_set(self, window: Window) -> ConstraintSet | None:
        """C_n of the window (None: no observation, the window is unconstrained)."""
        if self.barrier.region is not None:
            return self.barrier.region
        if window.y_next is None:
            return None
        return self.family.at(window.y_next)

    def drift_set(self, cset: ConstraintSet) -> ConstraintSet:
        """The set whose level function drives the drift: ``cset``, or its H with h_drop applied."""
        if self.barrier.h_drop == 0 or not isinstance(cset, LikelihoodSet):
            return cset
        H = np.where(np.abs(cset.H_o) > self.barrier.h_drop, cset.H_o, 0.0)
        return LikelihoodSet(cset.idx, H, cset.W, cset.w_diag, cset.centre, cset.bound, cset.d_x)

    @staticmethod
    def start_centre(
        lset, x: np.ndarray, y_prev: np.ndarray | None, weights: np.ndarray | None = None
    ) -> np.ndarray:
        """c_{n-1} (d_o,): y_{n-1} on the components of C_n, H mean(x) where y_{n-1} is missing.

        For a nonlinear observation mean the missing components take mean_i m_o(x^i) instead
        (``lset.mean_obs``; docs/method.md#nonlinear-observations). The mean is over the finite
        particles, weighted by ``weights`` (N,) when the filter passes them (Window.weights):
        a particle of weight 0 or a non-finite one does not move the centre."""
        if y_prev is not None:
            c = np.asarray(y_prev, dtype=float)[lset.idx]
            miss = np.isnan(c)
            if not miss.any():
                return c
        hm = lset.mean_obs(x, weights)
        return hm if y_prev is None else np.where(miss, hm, c)

    def step_mu(self, cset: ConstraintSet, x: np.ndarray, t0: float, t1: float) -> float:
        """The barrier strength of the window's steps: mu tamed for the step h of [t0, t1]
        (``tame``; docs/method.md#barrier-step), else mu."""
        b, m = self.barrier, self.model
        if not b.tame or b.mu == 0 or t1 <= t0:
            return b.mu
        h = (t1 - t0) / m.n_steps(t0, t1)
        rates = self.__dict__.setdefault("_rates", {})  # per set: nudging_rate's cache
        return tamed_mu(b.mu, nudging_rate(cset, m, x, t0, rates), h)

    def drift(
        self,
        cset: ConstraintSet,
        c_start: np.ndarray | None,
        t0: float,
        t1: float,
        mu: float | None = None,
    ):
        """The extra drift u(x, t) = -mu s s^T zeta_t grad J_t (an ExtraDrift); ``mu`` defaults
        to the barrier's."""
        b, m = self.barrier, self.model
        mu = b.mu if mu is None else mu
        moving = isinstance(cset, _MOVING) and c_start is not None
        span = t1 - t0

        def u(x: np.ndarray, t: float) -> np.ndarray:
            if moving:
                s = (t - t0) / span
                cs = cset.recentred(c_start + s * (cset.centre - c_start))
            else:
                cs = cset
            J, g = cs.level_grad(x)
            z = expit(b.k * (J - cs.bound))
            return -mu * sst_times(m, m.diffusion(x, t), z[:, None] * g)

        return u

    def propagate_window(
        self, x: np.ndarray, window: Window, rng: np.random.Generator
    ) -> Propagation:
        cset = self.window_set(window)
        if cset is None or self.barrier.mu == 0:
            out = self.kernel.propagate(x, window.t0, window.t1, rng)
        else:
            out = self.move(x, window, rng, cset)
        return Propagation(out, None, {"inside": _inside(cset, out)})

    def _fusable(self, cset: ConstraintSet) -> bool:
        """Whether the kernel's fused barrier step takes ``cset`` (linear H, diagonal R)."""
        return (
            self._fused is not None and isinstance(cset, LikelihoodSet) and cset.w_diag is not None
        )

    def _fused_move(self, x, window: Window, rng, cset: LikelihoodSet, c_start, mu, **kw):
        """The kernel's fused ``propagate_barrier`` over the window, c(t) from c_start to y_n,
        with strength ``mu`` (:meth:`step_mu`)."""
        b = self.barrier
        return self._fused(
            x,
            window.t0,
            window.t1,
            rng,
            H=cset.H_o,
            w=cset.w_diag,
            c_start=c_start,
            c_end=cset.centre,
            mu=mu,
            k=b.k,
            p=cset.bound,
            precision=b.precision,
            **kw,
        )

    def move(
        self,
        x: np.ndarray,
        window: Window,
        rng: np.random.Generator,
        cset: ConstraintSet,
        c_start: np.ndarray | None = None,
    ) -> np.ndarray:
        """The barrier path from ``x`` over the window (``c_start`` overrides c_{n-1})."""
        b = self.barrier
        moving = isinstance(cset, _MOVING) and b.region is None
        if moving and c_start is None:
            c_start = self.start_centre(cset, x, window.y_prev, window.weights)
        cset = self.drift_set(cset)
        mu = self.step_mu(cset, x, window.t0, window.t1)
        if moving and self._fusable(cset):
            return self._fused_move(x, window, rng, cset, c_start, mu)
        u = self.drift(cset, c_start if moving else None, window.t0, window.t1, mu)
        return self.kernel.propagate(x, window.t0, window.t1, rng, extra_drift=u)


class GuidedBarrierKernel(BarrierKernel):
    """The barrier as a proposal for the unconstrained model, with the Girsanov log-weight."""

    def propagate_window(
        self, x: np.ndarray, window: Window, rng: np.random.Generator
    ) -> Propagation:
        cset = self.window_set(window)
        if cset is None or self.barrier.mu == 0:
            out = self.kernel.propagate(x, window.t0, window.t1, rng)
            return Propagation(out, None, {"inside": _inside(cset, out)})
        out, logw = self.guided_path(x, window, rng, cset)
        return Propagation(out, logw, {"inside": _inside(cset, out)})

    def guided_path(
        self, x: np.ndarray, window: Window, rng: np.random.Generator, cset: ConstraintSet
    ) -> tuple[np.ndarray, np.ndarray]:
        """EM paths of the defensive mixture and their weights (docs/method.md#defensive-mixture).

        A path follows the plain dynamics P with probability alpha = ``defensive`` and the
        barrier drift u = s v, v = -mu s^T zeta grad J (the proposal Q) otherwise. Returns the
        end points (N, d_x) and log dP/dM of each path (N,), M = alpha P + (1 - alpha) Q
        (alpha = 0: log dP/dQ, the bare Girsanov weight).
        """
        b, m = self.barrier, self.model
        moving = isinstance(cset, _MOVING) and b.region is None
        c_start = self.start_centre(cset, x, window.y_prev, window.weights) if moving else None
        cset = self.drift_set(cset)
        mu = self.step_mu(cset, x, window.t0, window.t1)
        alpha = b.defensive
        if alpha == 0 and moving and self._fusable(cset):  # the numba path, same draws
            return self._fused_move(x, window, rng, cset, c_start, mu, guided=True)
        out, t0, t1, J, dt = start_window(m, x, window.t0, window.t1)
        n = out.shape[0]
        # which paths follow Q (1) or P (0): drawn before the paths' streams
        on_q = (rng.random(n) >= alpha).astype(float) if alpha > 0 else np.ones(n)
        sq = np.sqrt(dt)
        log_qp = np.zeros(n)  # log dQ/dP along each path
        z = np.empty((n, m.d_w))
        states = particle_streams(rng, n)  # the draws of the generic EM kernel
        from cpfw_plugins.schemes.euler_maruyama import apply_diffusion

        for j in range(J):
            t = t0 + j * dt
            if moving:
                cs = cset.recentred(c_start + (j / J) * (cset.centre - c_start))
            else:
                cs = cset
            lev, g = cs.level_grad(out)
            zeta = expit(b.k * (lev - cs.bound))
            s = m.diffusion(out, t)
            v = -mu * st_times(m, s, zeta[:, None] * g)  # (N, d_w)
            fill_normals(states, z)
            vq = on_q[:, None] * v  # the drift shift this path takes
            # Zhat = z + sqrt(h) vq: log dQ/dP += sqrt(h) <v, Zhat> - h |v|^2 / 2
            vz, vv = np.einsum("ij,ij->i", v, z), np.einsum("ij,ij->i", v, v)
            log_qp += sq * vz + dt * (on_q - 0.5) * vv
            out += dt * (m.drift(out, t) + apply_diffusion(m, s, vq)) + sq * apply_diffusion(
                m, s, z
            )
        if alpha == 0:
            return out, -log_qp
        return out, -np.logaddexp(np.log(alpha), np.log1p(-alpha) + log_qp)


def _inside(cset: ConstraintSet | None, x: np.ndarray) -> float:
    """Fraction of the particles in C_n at t_n (NaN when the window has no constraint)."""
    if cset is None:
        return float("nan")
    return float(np.mean(cset.contains(x)))


@hookimpl
def cpfw_constraints():
    return [
        PluginSpec(
            "barrier",
            Barrier,
            "Moving-centre softplus barrier drift (approximate K^_n; as_proposal=True: Girsanov-"
            "weighted proposal for pi_n)",
        )
    ]
