"""Linear-Gaussian SDE with linear observations: the model whose exact filter is the Kalman filter.

    dX = A X dt + B dW,   y_n = H X(t_n) + v_n,  v_n ~ N(0, R),   X(t_0) ~ N(m0, P0)

Over a window of length dt the exact transition is X(t+dt) = F X(t) + w, w ~ N(0, Q) with
F = expm(A dt) and Q = int_0^dt expm(A s) B B^T expm(A s)^T ds (Van Loan's block exponential).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from cpfw import hookimpl
from cpfw.model import SDEModel, observation_times
from cpfw.protocols import PluginSpec
from cpfw.rng import RngLike
from cpfw.validation import check_matrix, check_plugin_name, check_positive, check_spd, check_vector

_DEFAULT_A = [[-0.5, 1.0], [-1.0, -0.5]]  # a damped rotation


#: (F, Q) by (A, B B^T, dt): every model of a harness sweep point has the same matrices, and the
#: block exponential was a tenth of a small cell's harness time (issue 23). Read-only arrays.
_VAN_LOAN: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def van_loan(A: np.ndarray, BBt: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(F, Q) of the exact transition over ``dt`` for dX = A X dt + B dW (BBt = B B^T).

    Kept per (A, B B^T, dt) for the process (read-only arrays): the same numbers as computing
    them again."""
    A = np.ascontiguousarray(A, dtype=float)
    BBt = np.ascontiguousarray(BBt, dtype=float)
    key = (A.shape, A.tobytes(), BBt.tobytes(), float(dt))
    got = _VAN_LOAN.get(key)
    if got is None:
        got = _van_loan(A, BBt, dt)
        for a in got:
            a.setflags(write=False)
        if len(_VAN_LOAN) >= 256:
            _VAN_LOAN.clear()
        _VAN_LOAN[key] = got
    return got


def _van_loan(A: np.ndarray, BBt: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    d = A.shape[0]
    M = np.zeros((2 * d, 2 * d))
    M[:d, :d] = -A
    M[:d, d:] = BBt
    M[d:, d:] = A.T
    E = expm(M * dt)
    F = E[d:, d:].T
    Q = F @ E[:d, d:]
    return F, 0.5 * (Q + Q.T)


class LinearGaussian(SDEModel):
    """See the module docstring. Matrices follow filterpy's orientation: z = H x, H is (d_y, d_x)."""

    name = "linear_gaussian"
    noise_type = "general"
    additive = True

    def __init__(
        self,
        *,
        A=None,
        B=None,
        H=None,
        R=None,
        m0=None,
        P0=None,
        times=None,
        dt_obs: float = 0.1,
        n_obs: int = 50,
        h: float = 1e-2,
        scheme: str = "exact_linear",
        rng: RngLike = 0,
    ):
        A = check_matrix("A", _DEFAULT_A if A is None else A, (None, None))
        d_x = A.shape[0]
        A = check_matrix("A", A, (d_x, d_x))
        B = check_matrix("B", 0.5 * np.eye(d_x) if B is None else B, (d_x, None))
        H = check_matrix("H", np.eye(1, d_x) if H is None else H, (None, d_x))
        d_y = H.shape[0]
        R = check_spd("R", 0.1 * np.eye(d_y) if R is None else R, d_y)
        m0 = check_vector("m0", np.zeros(d_x) if m0 is None else m0, d_x)
        P0 = check_spd("P0", np.eye(d_x) if P0 is None else P0, d_x)
        t = observation_times(times, dt_obs, n_obs, h=check_positive("h", h))
        check_plugin_name("scheme", scheme, "schemes")
        super().__init__(times=t, h=h, H=H, R=R, d_x=d_x)
        self.A, self.B, self.m0, self.P0 = A, B, m0, P0
        self.d_x, self.d_w = d_x, B.shape[1]
        self.scheme = scheme
        self.prior_mean = m0.copy()
        self.prior_std = np.sqrt(np.diag(P0))
        self._chol_P0 = np.linalg.cholesky(P0)
        self._BBt = B @ B.T
        self._transitions: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self.params = {
            "A": A.tolist(),
            "B": B.tolist(),
            "H": H.tolist(),
            "R": R.tolist(),
            "m0": m0.tolist(),
            "P0": P0.tolist(),
            "times": self.times.tolist(),
            "h": self.h,
            "scheme": scheme,
        }

    def drift(self, x: np.ndarray, t: float) -> np.ndarray:
        return x @ self.A.T

    def diffusion(self, x: np.ndarray, t: float) -> np.ndarray:
        return self.B

    def drift_jacobian(self, x: np.ndarray, t: float) -> np.ndarray:
        """da/dx = A at every state of ``x`` (N, d_x); returns (N, d_x, d_x) (read by ``ekf``)."""
        return np.broadcast_to(self.A, (x.shape[0],) + self.A.shape)

    def sample_prior(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return self.m0 + rng.standard_normal((n, self.d_x)) @ self._chol_P0.T

    def prior_logpdf(self, x: np.ndarray) -> np.ndarray:
        z = np.linalg.solve(self._chol_P0, (x - self.m0).T)
        logdet = 2.0 * np.log(np.diag(self._chol_P0)).sum()
        return -0.5 * ((z * z).sum(axis=0) + logdet + self.d_x * np.log(2 * np.pi))

    def initial_truth(self, rng: np.random.Generator) -> np.ndarray:
        return self.sample_prior(1, rng)[0]

    def transition(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """(F_n, Q_n) of the exact transition from t0 to t1 (cached by the interval length)."""
        dt = round(float(t1 - t0), 12)
        got = self._transitions.get(dt)
        if got is None:
            got = van_loan(self.A, self._BBt, dt)
            self._transitions[dt] = got
        return got


@hookimpl
def cpfw_models():
    return [
        PluginSpec(
            "linear_gaussian",
            LinearGaussian,
            "Linear SDE dX = A X dt + B dW with linear Gaussian observations (Kalman reference)",
        )
    ]
