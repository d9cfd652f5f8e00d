"""Rejuvenation after resampling: kernel regularisation (jitter) or an exact resample-move step.

Resampling leaves copies of the same particle; with little or no model noise the copies stay
together and the cloud collapses. A particle filter built with one of these options acts on the
equally weighted particles right after each resampling:

``regularise = s > 0`` (docs/method.md#regularisation): the regularised PF of Musso, Oudjane and
Le Gland (2001). Each resampled particle (or, with ``regularise_which="duplicates"``, each one whose
ancestor was drawn more than once, as DAPPER's ``PartFilt(nuj=True)``) gets an independent draw

    x^i <- x^i + eps^i,   eps^i ~ N(0, (s h_opt)^2 C),   h_opt = A(d) N^(-1/(d + 4)),
    A(d) = (4 / (d + 2))^(1 / (d + 4))                        (the Gaussian kernel's optimal factor),

with C the weighted covariance of the particles *before* resampling, unbiased for reliability
weights: C = sum_i w_i (x_i - xbar)(x_i - xbar)^T / (1 - sum_i w_i^2) (equal weights when the
weights have collapsed onto one particle). The filter then samples a Gaussian-kernel smoothing of
its weighted sample: it is biased, by O(h^2), and the bias vanishes as N grows (h_opt -> 0).

``move = "imh"`` (docs/method.md#resample-move): a resample-move step (Gilks & Berzuini 2001)
with an independent Metropolis-Hastings kernel that proposes from the filter's own window kernel.
Particle i, with window-start parent u^i = x_{n-1}^{a_i} and end point x^i, proposes
x' ~ K(u^i, .) (the kernel of this filter: K_n, or K^_n with a constraint, with the same Window)
and accepts with probability min(1, exp(l(x') - l(x^i))), l the filter's log-weight increment of a
path (log g_n, plus a Propagation's log-weight and a truncation mask). It is exactly invariant for
the target's conditional K(u, dx) exp(l(x)) of the end point given the parent, hence for the
filter's joint target of (x_{n-1}, x_n) after resampling, whatever the kernel (any scheme, the
exact linear transition, a constrained or guided kernel): no transition density is needed, only
fresh draws from K. The acceptance rate of each resampling step is recorded as
``move_acceptance`` (NaN at a step without one). With deterministic dynamics (no model noise) K
is a point mass, the move is the identity and only ``regularise`` adds diversity.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .errors import ParameterError
from .validation import check_choice, check_int, check_nonnegative

if TYPE_CHECKING:  # pragma: no cover
    from .particle import ParticleFilter

__all__ = [
    "MOVES",
    "REGULARISE_WHICH",
    "Rejuvenation",
    "imh_move",
    "kernel_jitter",
    "mol_bandwidth",
    "reliability_covariance",
]

#: Accepted ``move`` values (None and "none": no move).
MOVES = ("none", "imh")
#: Accepted ``regularise_which`` values.
REGULARISE_WHICH = ("all", "duplicates")


def mol_bandwidth(N: int, d: int) -> float:
    """The optimal Gaussian-kernel bandwidth factor A(d) N^(-1/(d+4)) (Musso, Oudjane & Le Gland
    2001; docs/method.md#regularisation), A(d) = (4 / (d + 2))^(1/(d+4)), for N particles in d
    dimensions."""
    return float((4.0 / (d + 2.0)) ** (1.0 / (d + 4.0)) * N ** (-1.0 / (d + 4.0)))


def reliability_covariance(x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The weighted, bias-corrected covariance factor of particles x (N, d) with weights w (N,).

    Returns (anomalies (N, d), scale (N,)) with C = sum_i scale_i^2 a_i a_i^T =
    sum_i w_i (x_i - xbar)(x_i - xbar)^T / (1 - sum_i w_i^2); particles of weight 0 (non-finite
    ones among them) get scale 0 and anomaly 0. Equal weights over the positive-weight particles
    when 1 - sum w^2 < 1e-10 (a collapse onto one particle, whose weighted covariance is 0).
    """
    keep = w > 0
    w = np.where(keep, w, 0.0)
    w = w / w.sum()
    s2 = float(w @ w)
    if 1.0 - s2 < 1e-10:
        w = keep / keep.sum()
        s2 = float(w @ w)
    xk = np.where(keep[:, None], x, 0.0)
    a = xk - w @ xk
    a[~keep] = 0.0
    if s2 >= 1.0:  # a single particle: no spread to estimate
        return a, np.zeros_like(w)
    return a, np.sqrt(w / (1.0 - s2))


def kernel_jitter(
    n: int, x: np.ndarray, w: np.ndarray, h: float, rng: np.random.Generator
) -> np.ndarray:
    """n draws (n, d) from N(0, h^2 C), C the reliability-weighted covariance of (x, w).

    With N <= d positive-weight particles the draws are h Z S A (Z (n, N) standard normal, S A the
    scaled anomalies: exactly covariance h^2 C at cost O(n N d)); otherwise h Z L^T with L a
    square root of C from its eigendecomposition (C may be singular), Z (n, d).
    """
    a, scale = reliability_covariance(x, w)
    sa = a * scale[:, None]
    N, d = x.shape
    if int((scale > 0).sum()) <= d:
        return h * (rng.standard_normal((n, N)) @ sa)
    C = sa.T @ sa
    lam, V = np.linalg.eigh(0.5 * (C + C.T))
    L = V * np.sqrt(np.clip(lam, 0.0, None))
    return h * (rng.standard_normal((n, d)) @ L.T)


def imh_move(filt: ParticleFilter, x: np.ndarray, idx: np.ndarray, steps: int) -> float:
    """The IMH resample-move step on the resampled end points ``x`` (N, d_x), in place.

    ``idx`` (N,) are the ancestors just drawn; the parents u^i, the Window and the proposal
    log-weights come from the filter's last move (see the module docstring). Returns the
    acceptance rate over the N * ``steps`` proposals (NaN when the filter has no window yet).
    """
    start = filt._window_start
    if start is None:
        return float("nan")
    parents = start[idx]
    prop = None if filt._proposal_logw is None else np.asarray(filt._proposal_logw)[idx]
    bad = None if filt._nonfinite is None else filt._nonfinite[idx]
    z = filt._z_prev  # y_n: _finish_update stores it before resampling
    ell = filt._path_log_increment(z, x, prop, bad)
    if ell is None:
        ell = np.zeros(x.shape[0])
    accepted = 0
    for _ in range(steps):
        out = filt._repropagate(parents)
        bad_new = _nonfinite_or_none(out.x)
        ell_new = filt._path_log_increment(z, out.x, out.log_weight, bad_new)
        if ell_new is None:
            ell_new = np.zeros(x.shape[0])
        log_u = np.log(filt.rng.random(x.shape[0]))
        with np.errstate(invalid="ignore"):
            diff = ell_new - ell
        acc = (log_u < np.where(np.isnan(diff), -np.inf, diff)) & np.isfinite(ell_new)
        x[acc] = out.x[acc]
        ell[acc] = ell_new[acc]
        accepted += int(acc.sum())
    return accepted / (x.shape[0] * steps)


def _nonfinite_or_none(x: np.ndarray) -> np.ndarray | None:
    bad = ~np.all(np.isfinite(x), axis=1)
    return bad if bad.any() else None


class Rejuvenation:
    """The validated options of a particle filter's step after resampling.

    Parameters
    ----------
    regularise : float >= 0
        The user scale s on the optimal bandwidth (0: off).
    regularise_which : "all" or "duplicates"
        Jitter every resampled particle, or only those whose ancestor was drawn more than once.
    move : None, "none" or "imh"
        The exact resample-move step (None or "none": off).
    move_steps : int >= 1
        IMH proposals per particle at each resampling.
    """

    def __init__(
        self,
        regularise: float = 0.0,
        regularise_which: str = "all",
        move: str | None = None,
        move_steps: int = 1,
    ):
        self.regularise = check_nonnegative("regularise", regularise)
        self.regularise_which = check_choice("regularise_which", regularise_which, REGULARISE_WHICH)
        move = "none" if move is None else move
        self.move = check_choice("move", move, MOVES)
        self.move_steps = check_int("move_steps", move_steps, minimum=1)
        if self.regularise > 0 and self.move != "none":
            raise ParameterError(
                "move",
                "choose one of regularise (approximate jitter) and move (exact resample-move); "
                f"got regularise={self.regularise!r} and move={self.move!r}",
            )

    @property
    def active(self) -> bool:
        return self.regularise > 0 or self.move != "none"

    @property
    def moves(self) -> bool:
        return self.move != "none"

    def jitter(
        self,
        x: np.ndarray,
        idx: np.ndarray,
        x_before: np.ndarray,
        w_before: np.ndarray,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """Resampled particles ``x`` (N, d) = x_before[idx] with the kernel jitter added (in place).

        The bandwidth's covariance is that of the weighted sample (x_before, w_before) before
        resampling.
        """
        if self.regularise <= 0:
            return x
        N, d = x.shape
        h = self.regularise * mol_bandwidth(N, d)
        if self.regularise_which == "duplicates":
            sel = np.bincount(idx, minlength=x_before.shape[0])[idx] > 1
            if sel.any():
                x[sel] += kernel_jitter(int(sel.sum()), x_before, w_before, h, rng)
        else:
            x += kernel_jitter(N, x_before, w_before, h, rng)
        return x

    def config(self) -> dict:
        """The options for a filter's config (only those that are on)."""
        if self.regularise > 0:
            return {"regularise": self.regularise, "regularise_which": self.regularise_which}
        if self.moves:
            return {"move": self.move, "move_steps": self.move_steps}
        return {}
