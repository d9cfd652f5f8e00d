"""Ensemble Kalman analysis steps, vectorised over members (no per-member Python loop).

Notation (filterpy orientation, z = H x): E (N, d) the forecast ensemble, xbar its mean, A = E - xbar
the anomalies; HE (N, m) the observed ensemble m(E) restricted to the m observed components, ybar its
mean, Y = HE - ybar; R (m, m) the observation-error covariance of those components, R = L L^T.
Whitened quantities: Yw = Y L^{-T}, dw = L^{-1} (z - ybar). S = Y^T Y / (N - 1) + R is the
ensemble estimate of the innovation covariance.

Every function returns the analysis ensemble (N, d) (a new array) and the Gaussian innovation
log-likelihood log N(z; ybar, S), this step's increment of the log marginal likelihood estimate
(docs/method.md#ensemble-filters: the normalised density, comparable with the Kalman filter's).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular

__all__ = [
    "ObsNoise",
    "cho_factor_jittered",
    "enkf_analysis",
    "etkf_analysis",
    "letkf_analysis",
    "etkf_factors",
]

_LOG2PI = np.log(2.0 * np.pi)


class ObsNoise:
    """R restricted to the observed components: its Cholesky factor and whitening (cached per mask)."""

    def __init__(self, R: np.ndarray, idx: np.ndarray):
        self.idx = idx
        self.R = R[np.ix_(idx, idx)]
        self.diagonal = bool(np.all(self.R == np.diag(np.diag(self.R))))
        if self.diagonal:
            self.std = np.sqrt(np.diag(self.R))
            self.L = np.diag(self.std)
            self.logdet = float(2.0 * np.log(self.std).sum())
        else:
            self.L = np.linalg.cholesky(self.R)
            self.logdet = float(2.0 * np.log(np.diag(self.L)).sum())

    def whiten(self, v: np.ndarray) -> np.ndarray:
        """L^{-1} v for v (..., m) along the last axis."""
        if self.diagonal:
            return v / self.std
        return solve_triangular(self.L, v.T, lower=True).T

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n draws from N(0, R), shape (n, m)."""
        z = rng.standard_normal((n, self.idx.size))
        return z * self.std if self.diagonal else z @ self.L.T


def cho_factor_jittered(S: np.ndarray, max_tries: int = 8) -> tuple[tuple, float]:
    """(scipy cho_factor of S, jitter): the Cholesky factor of the (m, m) covariance S, or, when S
    is numerically indefinite, of its symmetric part plus jitter I (docs/architecture.md#failures).

    The jitter starts at m ulp of max diag(S) and grows tenfold per try; after ``max_tries`` (or
    for a non-finite S) a ``LinAlgError`` is raised, which an ensemble filter records as a failed
    analysis.
    """
    if not np.all(np.isfinite(S)):
        raise np.linalg.LinAlgError("the innovation covariance is not finite")
    try:
        return cho_factor(S, lower=True, check_finite=False), 0.0
    except np.linalg.LinAlgError:
        pass
    S = 0.5 * (S + S.T)
    m = S.shape[0]
    jitter = m * np.finfo(float).eps * max(float(np.abs(np.diag(S)).max()), np.finfo(float).tiny)
    for _ in range(max_tries):
        try:
            return cho_factor(S + jitter * np.eye(m), lower=True, check_finite=False), jitter
        except np.linalg.LinAlgError:
            jitter *= 10.0
    raise np.linalg.LinAlgError("the innovation covariance is not positive definite")


def enkf_analysis(
    E: np.ndarray,
    HE: np.ndarray,
    z: np.ndarray,
    noise: ObsNoise,
    rng: np.random.Generator,
    info: dict | None = None,
    centre: bool = False,
) -> tuple[np.ndarray, float]:
    """Stochastic EnKF with perturbed observations (Burgers et al. 1998).

        E_a = E + (z + eps - HE) S^{-1} Y^T A / (N - 1),   eps^i ~ N(0, R) i.i.d.

    i.e. every member gets x^i + K (z + eps^i - H x^i) with the ensemble gain K = P_xy S^{-1}.
    ``centre=True`` subtracts the perturbations' ensemble mean first (eps^i - mean_j eps^j, as
    DAPPER's ``EnKF('PertObs')``), so the analysis mean is exactly xbar + K (z - ybar).
    Cost O(N m d + N m^2 + m^3); S is factored once by Cholesky (:func:`cho_factor_jittered`;
    ``info["jitter"]`` receives the jitter added to S, 0 when S was positive definite).
    """
    N = E.shape[0]
    xbar = E.mean(axis=0)
    ybar = HE.mean(axis=0)
    A = E - xbar
    Y = HE - ybar
    S = Y.T @ Y / (N - 1) + noise.R
    cf, jitter = cho_factor_jittered(S)
    if info is not None:
        info["jitter"] = jitter
    eps = noise.sample(N, rng)
    if centre:
        eps -= eps.mean(axis=0)
    innov = (z + eps) - HE  # (N, m)
    G = cho_solve(cf, innov.T, check_finite=False).T  # (N, m): (z + eps - HE) S^{-1}
    Ea = E + G @ ((Y.T @ A) / (N - 1))
    d = z - ybar
    q = float(d @ cho_solve(cf, d, check_finite=False))
    logdet = 2.0 * float(np.log(np.diag(cf[0])).sum())
    loglik = -0.5 * (q + logdet + d.size * _LOG2PI)
    return Ea, loglik


def etkf_factors(Yw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal U (N, r) and eigenvalues lam (r,) with Yw Yw^T = U diag(lam) U^T.

    N <= m: the symmetric eigen-decomposition of the N x N matrix Yw Yw^T (r = N). N > m: the thin
    SVD Yw = U s V^T (r = m, lam = s^2), never forming an N x N matrix (the "SVD path").
    """
    N, m = Yw.shape
    if N > m:
        U, s, _ = np.linalg.svd(Yw, full_matrices=False)
        return U, s * s
    lam, U = np.linalg.eigh(Yw @ Yw.T)
    return U, np.clip(lam, 0.0, None)


def _etkf_update(
    xbar: np.ndarray, A: np.ndarray, U: np.ndarray, lam: np.ndarray, g: np.ndarray
) -> np.ndarray:
    """E_a = xbar + w A + T A from the factors, with g = Yw dw (N,) (Hunt et al. 2007).

        w = U diag(1 / (N - 1 + lam)) U^T g                       (the mean weights, P~_a Yw dw)
        T = I + U diag(sqrt((N - 1) / (N - 1 + lam)) - 1) U^T     (= sqrt(N - 1) P~_a^{1/2}, symmetric)

    On the complement of span(U) T is the identity, so the thin factors of the SVD path suffice.
    """
    N = A.shape[0]
    denom = (N - 1) + lam
    w = U @ ((U.T @ g) / denom)
    f1 = np.sqrt((N - 1) / denom) - 1.0
    return xbar + (w @ A) + A + U @ (f1[:, None] * (U.T @ A))


def _loglik_from_factors(
    U: np.ndarray, lam: np.ndarray, g: np.ndarray, dw: np.ndarray, N: int, logdet_R: float
) -> float:
    """log N(d; 0, S) from the ETKF factors (matrix determinant lemma and Woodbury).

    log det S = log det R + sum log(1 + lam / (N - 1)); d^T S^{-1} d = |dw|^2 - sum b^2 / (N - 1 + lam)
    with b = U^T g.
    """
    b = U.T @ g
    q = float(dw @ dw - np.sum(b * b / ((N - 1) + lam)))
    logdet = logdet_R + float(np.log1p(lam / (N - 1)).sum())
    return -0.5 * (q + logdet + dw.size * _LOG2PI)


def etkf_analysis(
    E: np.ndarray, HE: np.ndarray, z: np.ndarray, noise: ObsNoise
) -> tuple[np.ndarray, float]:
    """Deterministic ETKF with the symmetric square root (Hunt, Kostelich & Szunyogh 2007).

    Analysis mean xbar + w A and anomalies T A, with P~_a = [(N - 1) I + Yw Yw^T]^{-1}; the analysis
    sample covariance equals the Kalman update of the forecast sample covariance exactly for a
    linear observation model. See :func:`etkf_factors` for the SVD path (N > m).
    """
    N = E.shape[0]
    xbar = E.mean(axis=0)
    ybar = HE.mean(axis=0)
    A = E - xbar
    Yw = noise.whiten(HE - ybar)
    dw = noise.whiten(z - ybar)
    U, lam = etkf_factors(Yw)
    g = Yw @ dw
    Ea = _etkf_update(xbar, A, U, lam, g)
    return Ea, _loglik_from_factors(U, lam, g, dw, N, noise.logdet)


def _local_obs_space(YlT, dl, x, a0):
    """Mean weights w (B, N) and transformed anomalies T x (B, N) from the m_loc x m_loc Gram."""
    lam, V = np.linalg.eigh(YlT @ np.transpose(YlT, (0, 2, 1)))  # (B, m_loc), (B, m_loc, m_loc)
    lam = np.clip(lam, 0.0, None)
    sq = np.sqrt(a0 + lam)
    phi = -1.0 / (sq * (np.sqrt(a0) + sq))
    cw = np.einsum("bij,bj->bi", V, np.einsum("bji,bj->bi", V, dl) / (a0 + lam))
    vx = np.einsum("bji,bj->bi", V, np.einsum("bjn,bn->bj", YlT, x))
    ct = np.einsum("bij,bj->bi", V, phi * vx)
    return np.einsum("bjn,bj->bn", YlT, cw), x + np.einsum("bjn,bj->bn", YlT, ct)


def _local_ensemble_space(YlT, dl, x, a0):
    """As :func:`_local_obs_space` from the N x N matrix Yl Yl^T (used when m_loc > N)."""
    Yl = np.transpose(YlT, (0, 2, 1))  # (B, N, m_loc)
    lam, U = np.linalg.eigh(Yl @ YlT)  # (B, N), (B, N, N)
    lam = np.clip(lam, 0.0, None)
    g = np.einsum("bnm,bm->bn", Yl, dl)
    w = np.einsum("bnr,br->bn", U, np.einsum("bnr,bn->br", U, g) / (a0 + lam))
    f1 = np.sqrt(a0 / (a0 + lam)) - 1.0
    return w, x + np.einsum("bnr,br->bn", U, f1 * np.einsum("bnr,bn->br", U, x))


def letkf_analysis(
    E: np.ndarray,
    HE: np.ndarray,
    z: np.ndarray,
    noise: ObsNoise,
    local_idx: np.ndarray,
    sqrt_rho: np.ndarray,
    chunk: int = 100,
) -> tuple[np.ndarray, float]:
    """LETKF (Hunt et al. 2007): one ETKF per state component on its tapered local observations.

    ``local_idx`` (d, m_loc) indexes the observed components near each state component and
    ``sqrt_rho`` (d, m_loc) is the square root of their Gaspari-Cohn weight (0 for padding); the
    local whitened observations are Yl = Yw[:, idx] sqrt(rho), i.e. R_loc^{-1} = diag(rho) R^{-1}
    (R must be diagonal), and dl = dw[idx] sqrt(rho).

    The local ETKF is computed from the small m_loc x m_loc Gram matrix Yl^T Yl = V diag(lam) V^T
    (batched eigh over a chunk of components; the N x N matrix Yl Yl^T when m_loc > N) instead of
    an SVD of the N x m_loc matrix Yl. With
    a = N - 1 and the ETKF formulas of :func:`_etkf_update` rewritten through Yl U = Yl V:

        w    = Yl V diag(1 / (a + lam)) V^T dl
        T x  = x + Yl V diag(phi) V^T Yl^T x,   phi = (sqrt(a / (a + lam)) - 1) / lam
             = -1 / (sqrt(a + lam) (sqrt(a) + sqrt(a + lam)))   (finite at lam = 0)

    The Python loop runs over chunks of components, never over members. The log-likelihood is
    the global (unlocalised) Gaussian innovation likelihood.
    """
    N, d = E.shape
    xbar = E.mean(axis=0)
    ybar = HE.mean(axis=0)
    A = E - xbar
    Yw = noise.whiten(HE - ybar)  # (N, m)
    dw = noise.whiten(z - ybar)  # (m,)
    Ea = np.empty_like(E)
    m_loc = local_idx.shape[1]
    if m_loc == 0:
        Ea[:] = E
    a0 = float(N - 1)
    YwT = np.ascontiguousarray(Yw.T)  # (m, N)
    # bound the chunk's work arrays to about 2e6 floats (a large radius means a large m_loc)
    chunk = max(1, min(chunk, int(2e6 // max(1, m_loc * max(N, m_loc)))))
    for c0 in range(0, d if m_loc else 0, chunk):
        c = slice(c0, min(d, c0 + chunk))
        idx, sr = local_idx[c], sqrt_rho[c]  # (B, m_loc)
        YlT = YwT[idx] * sr[:, :, None]  # (B, m_loc, N)
        dl = dw[idx] * sr  # (B, m_loc)
        x = A[:, c].T  # (B, N) the anomalies of each component
        if m_loc <= N:  # the local observation space is the smaller one
            w, Tx = _local_obs_space(YlT, dl, x, a0)
        else:
            w, Tx = _local_ensemble_space(YlT, dl, x, a0)
        Ea[:, c] = (xbar[c] + np.einsum("bn,bn->b", w, x))[None, :] + Tx.T
    U, lam = etkf_factors(Yw)
    return Ea, _loglik_from_factors(U, lam, Yw @ dw, dw, N, noise.logdet)
