"""Constraint sets C_n, separate from the plugins that enforce them (docs/method.md#constraint-sets).

Every set is written as a sublevel set of a level function,

    C = {x : level(x) < bound},

and answers membership for a batch of states (N, d_x) -> (N,) bool. A smooth set also gives the
level function and its gradient (N, d_x), which the barrier plugin uses. The sets:

- :class:`LikelihoodSet`: the superlevel set of the unnormalised log-likelihood,
  C_n = {x : log g_n(x) > -p} = {x : 1/2 ||y_n - H x||^2_{R^{-1}} < p}; with R = sigma_y^2 I this is
  ||y_n - H x||^2 / (2 sigma_y^2) < p. NaN components of y_n are missing and left out. With
  d_y < d_x it is unbounded along ker(H).
- :class:`Ellipsoid`: {x : 1/2 (x - c)^T L (x - c) < bound}, L symmetric positive definite.
- :class:`Box`: {x : lower < x < upper} (the hypercube C_0; not smooth). It also samples the
  coordinate-wise truncated normal that realises the constrained prior pi^_0 = 1_{C_0} pi_0 / pi_0(C_0)
  for a product-Gaussian prior (never joint rejection, whose acceptance is 0.866^{d_x}).

The sets live with the constraint plugins (not in the cpfw core): they are the plugins' geometry,
and a third-party constraint can import them from ``cpfw_plugins.constraints.sets``.
"""

from __future__ import annotations

import numpy as np

from cpfw.errors import ParameterError
from cpfw.truncnorm import truncnorm_rows
from cpfw.validation import check_matrix, check_positive, check_spd, check_vector


def finite_weighted_mean(v: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """sum_i w_i v_i / sum_i w_i over the rows of ``v`` (N, d) that are finite and have w_i > 0.

    ``w`` (N,) are weights (None: equal); returns (d,), NaN when no row is left. With equal weights
    and every row finite this is ``v.mean(axis=0)``, to the bit. The barrier's starting centre
    (docs/method.md#barrier): one non-finite particle of weight 0 must not move it.
    """
    keep = np.isfinite(v).all(axis=1)
    if w is not None:
        w = np.asarray(w, dtype=float)
        keep &= np.isfinite(w) & (w > 0)
    if keep.all() and (w is None or np.all(w == w[0])):
        return v.mean(axis=0)
    if not keep.any():
        return np.full(v.shape[1], np.nan)
    if w is None:
        return v[keep].mean(axis=0)
    wk = w[keep]
    return (wk @ v[keep]) / wk.sum()


__all__ = [
    "finite_weighted_mean",
    "observed_components",
    "ConstraintSet",
    "Box",
    "Ellipsoid",
    "LikelihoodFamily",
    "LikelihoodSet",
    "likelihood_set",
]


def observed_components(y, d_y: int) -> tuple[np.ndarray, np.ndarray]:
    """``y`` as a float (d_y,) array and its observed (non-NaN) mask; a wrong shape or no
    observed component is a ParameterError naming ``y``."""
    y = np.asarray(y, dtype=float)
    if y.shape != (d_y,):
        raise ParameterError("y", f"expected shape ({d_y},), got {y.shape}")
    mask = ~np.isnan(y)
    if not mask.any():
        raise ParameterError("y", "has no observed (non-NaN) component")
    return y, mask


class ConstraintSet:
    """Base class: C = {x : level(x) < bound} in R^{d_x}.

    Attributes
    ----------
    d_x : int
        Dimension of the states the set is made for.
    smooth : bool
        True when :meth:`level` and :meth:`grad` exist (the barrier needs them).
    bound : float
        The level's threshold.
    """

    d_x: int
    smooth: bool = False
    bound: float = 0.0

    def contains(self, x: np.ndarray) -> np.ndarray:
        """Membership of each row of ``x`` (N, d_x); returns (N,) bool."""
        return self.level(x) < self.bound

    def level(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        """The level function for a batch (N, d_x); returns (N,)."""
        raise NotImplementedError(f"{type(self).__name__} has no smooth level function")

    def grad(self, x: np.ndarray) -> np.ndarray:
        """Gradient of :meth:`level` for a batch (N, d_x); returns (N, d_x)."""
        return self.level_grad(x)[1]

    def level_grad(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        """(level (N,), gradient (N, d_x)) in one pass."""
        raise NotImplementedError(f"{type(self).__name__} has no smooth level function")

    def check_dim(self, d_x: int, name: str) -> None:
        """Raise ParameterError(``name``) unless the set is made for states of dimension ``d_x``."""
        if self.d_x != d_x:
            raise ParameterError(
                name,
                f"the set {type(self).__name__} is for states of dimension {self.d_x}, "
                f"but the model has d_x = {d_x}",
            )


class Box(ConstraintSet):
    """The open box {x : lower < x < upper} (lower < upper componentwise)."""

    smooth = False

    def __init__(self, lower, upper):
        lo = check_vector("lower", lower)
        hi = check_vector("upper", upper, lo.size)
        if np.any(hi < lo):
            raise ParameterError("upper", "must be >= lower in every component")
        self.lower, self.upper = lo, hi
        self.d_x = lo.size

    @classmethod
    def around(cls, centre, std, side: float = 3.0) -> Box:
        """The hypercube of side ``side`` std around ``centre``: centre +- (side / 2) std."""
        side = check_positive("prior_side", side)
        c = check_vector("centre", centre)
        s = check_vector("std", std, c.size)
        half = 0.5 * side * s
        return cls(c - half, c + half)

    def contains(self, x: np.ndarray) -> np.ndarray:
        # a degenerate coordinate (lower == upper) holds the single point
        inside = ((x > self.lower) & (x < self.upper)) | (x == self.lower) & (
            self.lower == self.upper
        )
        return np.all(inside, axis=1)

    def sample_truncnorm(self, mean, std, n: int, rng: np.random.Generator) -> np.ndarray:
        """n draws of the product of truncated normals N(mean_i, std_i^2) restricted to the box.

        This is 1_box N(mean, diag(std^2)) / N(mean, diag(std^2))(box) exactly, drawn coordinate by
        coordinate by exact rejection samplers in per-row streams seeded from ``rng``
        (:mod:`cpfw.truncnorm`, docs/method.md#truncated-prior; O(1) memory a draw); a coordinate
        with std 0 is the point mean_i (which must lie in the box). Returns (n, d_x).
        """
        m = check_vector("mean", mean, self.d_x)
        s = check_vector("std", std, self.d_x)
        out = np.empty((n, self.d_x))
        flat = (s > 0) & (self.lower == self.upper)  # a zero-width side (e.g. a tiny prior_side)
        out[:, flat] = self.lower[flat]  # the limit of the truncated normal: that point
        live = (s > 0) & ~flat
        if np.any((s <= 0) & ~flat):
            pt = (s <= 0) & ~flat
            if np.any((m[pt] < self.lower[pt]) | (m[pt] > self.upper[pt])):
                raise ParameterError("prior_box", "a zero-variance prior coordinate lies outside")
            out[:, pt] = m[pt]
        if np.any(live):
            truncnorm_rows(m, s, self.lower, self.upper, live, out, rng)
        return out


class Ellipsoid(ConstraintSet):
    """{x : 1/2 (x - centre)^T precision (x - centre) < bound}; level 1/2 d^T L d, gradient L d."""

    smooth = True

    def __init__(self, centre, precision, bound: float = 1.0):
        self.centre = check_vector("centre", centre)
        self.d_x = self.centre.size
        self.precision = check_spd("precision", precision, self.d_x)
        self.bound = check_positive("bound", bound)

    def level_grad(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = x - self.centre
        Ld = d @ self.precision
        return 0.5 * np.einsum("ij,ij->i", d, Ld), Ld

    def level(self, x: np.ndarray) -> np.ndarray:
        return self.level_grad(x)[0]


class LikelihoodFamily:
    """The sets C_n = {x : 1/2 ||y_n - H x||^2_{R^{-1}} < p} of one observation model, for any y_n.

    H and R are validated once; the factors of R_oo per missing-data pattern are cached, so
    :meth:`at` costs O(d_y) per window.
    """

    def __init__(self, H, R, p: float = 8.0):
        self.H = check_matrix("H", H, (None, None))
        self.d_y, self.d_x = self.H.shape
        self.R = check_spd("R", R, self.d_y)
        self.p = check_positive("p", p)
        self._cache: dict[bytes, tuple] = {}

    @classmethod
    def from_model(cls, model, p: float) -> LikelihoodFamily:
        """The family of a model with a linear observation mean (``model.H``)."""
        if getattr(model, "H", None) is None:
            raise ParameterError(
                "model",
                f"the likelihood set needs a linear observation mean H; {model.name!r} has none",
            )
        return cls(model.H, model.R, p)

    def at(self, y) -> LikelihoodSet:
        """C_n for the observation ``y`` (d_y,); NaN components are left out."""
        y, mask = observed_components(y, self.d_y)
        key = mask.tobytes()
        got = self._cache.get(key)
        if got is None:
            idx = np.flatnonzero(mask)
            H_o = np.ascontiguousarray(self.H[idx])
            R_oo = self.R[np.ix_(idx, idx)]
            if np.all(R_oo == np.diag(np.diag(R_oo))):
                w_diag = 1.0 / np.diag(R_oo)
                W = np.diag(w_diag)
            else:
                w_diag = None
                W = np.linalg.inv(R_oo)
                W = 0.5 * (W + W.T)
            got = (idx, H_o, W, w_diag)
            if len(self._cache) < 64:
                self._cache[key] = got
        idx, H_o, W, w_diag = got
        return LikelihoodSet(idx, H_o, W, w_diag, y[idx].copy(), self.p, self.d_x)


class LikelihoodSet(ConstraintSet):
    """C = {x : J(x) < p}, J(x) = 1/2 (c - H_o x)^T W (c - H_o x), W = R_oo^{-1}.

    Made by :meth:`LikelihoodFamily.at` (or :func:`likelihood_set`) from an observation y: the
    centre is c = y_o over the observed components o (the non-NaN ones). J is the negative
    unnormalised log-likelihood -log g(y | x) up to its constant, so the set is the likelihood
    superlevel set {log g > -p}. The gradient is grad J = -H_o^T W (c - H_o x).

    Attributes
    ----------
    idx : (d_o,) int, observed components; H_o : (d_o, d_x); W : (d_o, d_o); w_diag : (d_o,) or
    None (W not diagonal); centre : (d_o,); bound : p.
    """

    smooth = True

    def __init__(self, idx, H_o, W, w_diag, centre, p, d_x):
        self.idx, self.H_o, self.W, self.w_diag = idx, H_o, W, w_diag
        self.centre = np.asarray(centre, dtype=float)
        self.bound = float(p)
        self.d_x = int(d_x)

    @property
    def p(self) -> float:
        return self.bound

    def recentred(self, centre: np.ndarray) -> LikelihoodSet:
        """The same set around another centre (d_o,) in observation space (the barrier's c(t))."""
        return LikelihoodSet(self.idx, self.H_o, self.W, self.w_diag, centre, self.bound, self.d_x)

    def mean_obs(self, x: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
        """H_o mean(x) (d_o,): the barrier's starting centre c_0 from the particles ``x`` (N, d_x),
        weighted by ``w`` (N,) when given, over the finite particles of positive weight."""
        return self.H_o @ finite_weighted_mean(x, w)

    def weigh(self, r: np.ndarray) -> np.ndarray:
        """W r for residuals r (N, d_o)."""
        return r * self.w_diag if self.w_diag is not None else r @ self.W

    def residual(self, x: np.ndarray) -> np.ndarray:
        """c - H_o x for a batch (N, d_x); returns (N, d_o)."""
        return self.centre - x @ self.H_o.T

    def level(self, x: np.ndarray) -> np.ndarray:
        r = self.residual(x)
        return 0.5 * np.einsum("ij,ij->i", r, self.weigh(r))

    def level_grad(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = self.residual(x)
        Wr = self.weigh(r)
        return 0.5 * np.einsum("ij,ij->i", r, Wr), -(Wr @ self.H_o)


def likelihood_set(H, R, y, p: float = 8.0) -> LikelihoodSet:
    """C = {x : 1/2 ||y - H x||^2_{R^{-1}} < p} for one observation ``y`` (NaN: missing)."""
    return LikelihoodFamily(H, R, p).at(y)
