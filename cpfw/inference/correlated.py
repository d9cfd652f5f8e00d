"""A bootstrap PF driven by given standard normals: the likelihood of correlated pseudo-marginal MCMC.

Correlated pseudo-marginal MCMC (Deligiannidis, Doucet & Pitt 2018; docs/inference.md#correlated-pm)
needs the log-likelihood estimate to be a deterministic function ``log p^(y | theta, u)`` of one
vector ``u`` of standard normals, continuous in ``u`` as far as possible, so that a Crank-Nicolson
move ``u' = rho u + sqrt(1 - rho^2) eps`` gives an estimate correlated with the current one. The
per-particle streams of :mod:`cpfw.streams` cannot serve: a stream is seeded by an integer and its
ziggurat draws jump with it. This filter therefore takes every Gaussian from ``u`` itself::

    u = [ prior (N, d_x) | window 1 | ... | window M | resampling (M,) ]
    window n:  Euler-Maruyama  (J_n, N, d_w) normals,  X_{j+1} = X_j + h a(X_j) + sqrt(h) s(X_j) Z_j
               exact_linear    (N, d_x) normals,        X' = F X + offset + L Z,  L L^T = Q

and resamples every step by *sorted systematic resampling*: the particles are sorted by
``sort_key`` (the first state component by default), then one uniform ``U_n = Phi(u_res[n])``
places the N points (U_n + i) / N. The estimate is the bootstrap PF's
``sum_n log (1/N) sum_i g_n(y_n | X_n^i)``, unbiased for p(y | theta) for any u law N(0, I).
Sorting makes the ancestors a monotone function of U_n in one dimension; in several dimensions a
one-dimensional key keeps the estimator valid (any deterministic order is) but the correlation of
successive estimates falls (the paper sorts along a Hilbert curve), which docs/inference.md
reports as measured.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.special import ndtr

from .._jitcache import njit_cached
from ..errors import ParameterError
from ..observation import LinearGaussianObservation
from ..protocols import Model
from ..validation import check_int

__all__ = ["NormalSource", "CorrelatedPF", "crank_nicolson", "SCHEMES"]

#: The schemes whose Gaussians this filter can take from ``u``.
SCHEMES = ("euler_maruyama", "exact_linear")


def crank_nicolson(u: np.ndarray, rho: float, rng: np.random.Generator) -> np.ndarray:
    """``rho u + sqrt(1 - rho^2) eps``, eps ~ N(0, I) from ``rng``: reversible for N(0, I)."""
    eps = rng.standard_normal(u.shape)
    if rho == 0.0:
        return eps
    return rho * u + math.sqrt(1.0 - rho * rho) * eps


class NormalSource:
    """A Generator stand-in that hands out consecutive blocks of a given vector of normals.

    Only ``standard_normal(shape)`` is offered (what a model's ``sample_prior`` draws from a
    Gaussian prior); anything else is a ParameterError naming the model.
    """

    def __init__(self, u: np.ndarray, what: str):
        self.u, self.k, self.what = u, 0, what

    def standard_normal(self, size=None, dtype=np.float64, out=None):
        shape = () if size is None else (size,) if np.isscalar(size) else tuple(size)
        n = int(np.prod(shape))
        if self.k + n > self.u.size:
            raise ParameterError("model", f"{self.what} draws more normals than its prior's N d_x")
        z = self.u[self.k : self.k + n].reshape(shape)
        self.k += n
        return z

    def __getattr__(self, name):
        raise ParameterError(
            "model",
            f"{self.what}: the correlated PF can only give a prior standard normals "
            f"(rng.standard_normal); the prior asked for rng.{name}",
        )


def _first_component(x: np.ndarray) -> np.ndarray:
    return x[:, 0]


@njit_cached
def _linear_gaussian_pf(x0, z, res, Ft, c, Lt, HT, Linv, logdet, ys):
    """The filter of :meth:`CorrelatedPF.log_likelihood` for an exact linear transition and
    y = H x + N(0, R) observed in full, sorted by the first component: one numba loop.

    x0 (N, d); z (M, N, d) the windows' normals; res (M,) the resampling uniforms; Ft, Lt (M, d, d)
    F^T and L^T; c (M, d) offsets; HT (d, d_y); Linv (d_y, d_y) = chol(R)^-1; ys (M, d_y).
    """
    N, d = x0.shape
    M, dy = ys.shape
    x = x0.copy()
    new = np.empty((N, d))
    logw = np.empty(N)
    r = np.empty(dy)
    total = 0.0
    for n in range(M):
        top = -np.inf
        for i in range(N):
            for a in range(d):
                s = c[n, a]
                for b in range(d):
                    s += x[i, b] * Ft[n, b, a] + z[n, i, b] * Lt[n, b, a]
                new[i, a] = s
            for k in range(dy):
                s = -ys[n, k]
                for a in range(d):
                    s += new[i, a] * HT[a, k]
                r[k] = s
            q = 0.0
            for k in range(dy):
                s = 0.0
                for j in range(k + 1):
                    s += Linv[k, j] * r[j]
                q += s * s
            lw = -0.5 * (q + logdet)
            if not np.isfinite(lw):
                lw = -np.inf
            logw[i] = lw
            if lw > top:
                top = lw
        if not np.isfinite(top):
            return -np.inf
        order = np.argsort(new[:, 0], kind="mergesort")
        cum = np.empty(N)
        acc = 0.0
        for k in range(N):
            acc += np.exp(logw[order[k]] - top)
            cum[k] = acc
        total += top + np.log(acc / N)
        j = 0
        for k in range(N):
            point = (res[n] + k) / N * acc
            while j < N - 1 and cum[j] <= point:
                j += 1
            for a in range(d):
                x[k, a] = new[order[j], a]
    return total


class CorrelatedPF:
    """Bootstrap PF of ``model`` with N particles whose randomness is the vector ``u``.

    Parameters
    ----------
    model : Model
        Its ``scheme`` must be one of :data:`SCHEMES`; its prior must draw N d_x standard normals.
    ys : ndarray (M, d_y)
        The observations y_1..y_M (a row of NaN: no observation there).
    N : int
    sort_key : callable ``(N, d_x) -> (N,)``
        The order of the particles before resampling (default: the first component).
    fast : bool
        With the default sort key, an exact linear transition and fully observed y = H x +
        N(0, R), run the filter as one numba loop (the same estimator; equal to the numpy path to
        rounding).
    """

    def __init__(
        self,
        model: Model,
        ys: np.ndarray,
        N: int,
        sort_key: Callable[[np.ndarray], np.ndarray] = _first_component,
        fast: bool = True,
    ):
        self.model, self.N = model, check_int("N", N, minimum=1)
        scheme = getattr(model, "scheme", None)
        if scheme not in SCHEMES:
            raise ParameterError(
                "scheme",
                f"the correlated PF integrates with {' or '.join(SCHEMES)} (it takes every normal "
                f"from u); model {model.name!r} uses {scheme!r}",
            )
        if scheme == "exact_linear" and not callable(getattr(model, "transition", None)):
            raise ParameterError(
                "scheme", f"exact_linear needs model.transition; {model.name!r} has none"
            )
        self.exact = scheme == "exact_linear"
        self._exact: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.ys = np.asarray(ys, dtype=float)
        M = self.ys.shape[0]
        if M != model.times.size - 1:
            raise ParameterError("ys", f"expected {model.times.size - 1} rows, got {M}")
        self.sort_key = sort_key
        t = model.times
        per = [
            (model.d_x if self.exact else model.n_steps(float(t[n]), float(t[n + 1])) * model.d_w)
            for n in range(M)
        ]
        sizes = [N * model.d_x] + [N * p for p in per] + [M]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)])
        #: length of u
        self.size = int(self.offsets[-1])
        self._fast = self._fast_path() if fast and sort_key is _first_component else None

    def _fast_path(self):
        """(F^T, c, L^T, H^T, chol(R)^-1, log det 2 pi R) per window for the numba loop, or None
        (not an exact linear transition, not y = H x + N(0, R), or missing observations)."""
        m = self.model
        obs = getattr(m, "obs", None)
        if not (self.exact and isinstance(obs, LinearGaussianObservation)):
            return None
        if np.isnan(self.ys).any():
            return None
        t = m.times
        parts = [self._transition(float(t[n]), float(t[n + 1])) for n in range(self.ys.shape[0])]
        Ft, c, Lt = (np.ascontiguousarray(np.stack(a)) for a in zip(*parts, strict=True))
        L = np.linalg.cholesky(obs.R)
        Linv = np.linalg.solve(L, np.eye(obs.d_y))
        logdet = obs.d_y * math.log(2 * math.pi) + 2.0 * float(np.log(np.diag(L)).sum())
        return Ft, c, Lt, np.ascontiguousarray(obs.H.T), Linv, logdet

    def _transition(self, t0: float, t1: float):
        """(F^T, offset, L^T) of the exact transition over [t0, t1], L L^T = Q (cached by length)."""
        m = self.model
        key = round(t1 - t0, 12)
        got = self._exact.get(key)
        if got is None:
            F, Q = m.transition(t0, t1)
            w, V = np.linalg.eigh(Q)
            offset = getattr(m, "transition_offset", None)
            c = np.zeros(m.d_x) if offset is None else np.asarray(offset(t0, t1), dtype=float)
            got = self._exact[key] = (F.T.copy(), c, (V * np.sqrt(np.clip(w, 0.0, None))).T.copy())
        return got

    def _block(self, u: np.ndarray, i: int) -> np.ndarray:
        return u[self.offsets[i] : self.offsets[i + 1]]

    def _move(self, x: np.ndarray, t0: float, t1: float, z: np.ndarray) -> np.ndarray:
        m, N = self.model, self.N
        if self.exact:
            Ft, c, Lt = self._transition(t0, t1)
            return x @ Ft + c + z.reshape(N, m.d_x) @ Lt
        J = m.n_steps(t0, t1)
        h = (t1 - t0) / J
        sq = math.sqrt(h)
        z = z.reshape(J, N, m.d_w)
        out = np.array(x, dtype=np.float64, copy=True)
        general = m.noise_type not in ("scalar", "diagonal")
        for j in range(J):
            tj = t0 + j * h
            s = m.diffusion(out, tj)
            if general:
                s = np.asarray(s)
                noise = z[j] @ s.T if s.ndim == 2 else np.einsum("nij,nj->ni", s, z[j])
            else:
                noise = s * z[j]
            out = out + h * m.drift(out, tj) + sq * noise
        return out

    def log_likelihood(self, u: np.ndarray) -> float:
        """log p^(y_1..y_M | theta, u) for u (size,) standard normals; -inf when every weight is 0."""
        m, N = self.model, self.N
        u = np.asarray(u, dtype=float)
        if u.shape != (self.size,):
            raise ParameterError("u", f"expected shape ({self.size},), got {u.shape}")
        src = NormalSource(self._block(u, 0), f"model {m.name!r}")
        x = np.asarray(m.sample_prior(N, src), dtype=np.float64)
        if src.k != N * m.d_x or x.shape != (N, m.d_x):
            raise ParameterError(
                "model",
                f"the correlated PF needs a prior that draws N d_x normals; {m.name!r} drew {src.k}",
            )
        res = ndtr(self._block(u, len(self.offsets) - 2))
        if self._fast is not None:
            M = self.ys.shape[0]
            z = u[self.offsets[1] : self.offsets[M + 1]].reshape(M, N, m.d_x)
            return float(_linear_gaussian_pf(x, z, res, *self._fast, self.ys))
        base = np.arange(N) / N
        total = 0.0
        t = m.times
        with np.errstate(over="ignore", invalid="ignore"):
            for n in range(self.ys.shape[0]):
                x = self._move(x, float(t[n]), float(t[n + 1]), self._block(u, n + 1))
                y = self.ys[n]
                if np.all(np.isnan(y)):
                    continue
                logg = np.asarray(m.loglik(y, x), dtype=float)
                logg = np.where(np.isfinite(logg) & np.isfinite(x).all(axis=1), logg, -np.inf)
                top = logg.max()
                if not np.isfinite(top):
                    return float("-inf")
                w = np.exp(logg - top)
                s = w.sum()
                total += float(top + math.log(s / N))
                order = np.argsort(self.sort_key(x), kind="stable")
                c = np.cumsum(w[order])
                c /= c[-1]
                idx = np.searchsorted(c, res[n] / N + base, side="right")
                x = x[order[np.minimum(idx, N - 1)]]
        return total
