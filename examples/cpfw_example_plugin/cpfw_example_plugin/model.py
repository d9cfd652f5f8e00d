"""Model plugin ``example_ou``: a d_x-dimensional Ornstein-Uhlenbeck process, fully observed.

    dX = -theta (X - m) dt + sigma dW,   y_n = X(t_n) + U_n,   U_n ~ N(0, sigma_y^2 I)

The factory receives the parameters of the spec's ``[model]`` table (or of ``cpfw.make_model``)
as keyword arguments, plus ``rng``. :class:`cpfw.model.SDEModel` supplies the observation times,
the step h and the linear-Gaussian observation model (``H``, ``R``, ``obs_mean``, ``loglik``,
``sample_obs``); the subclass supplies the SDE, the prior and the initial truth.
"""

from __future__ import annotations

import numpy as np

import cpfw
from cpfw.model import SDEModel, observation_times
from cpfw.rng import RngLike
from cpfw.validation import check_int, check_positive


class OrnsteinUhlenbeck(SDEModel):
    """Isotropic OU process around ``mean``; see the module docstring.

    Parameters
    ----------
    d_x : int >= 1
        State dimension (every component is observed, H = I).
    theta, sigma, sigma_y : float > 0
        Mean-reversion rate, diffusion and observation noise standard deviation.
    mean : float
        Long-run mean m of every component; the prior is N(m, prior_std^2 I).
    dt_obs, n_obs, h : observation spacing, number of observations, integration step.
    scheme : str
        The default scheme plugin (used by ``simulate`` and by filters given no kernel).
    """

    name = "example_ou"
    noise_type = "scalar"  # diffusion() returns a float
    additive = True  # ... that does not depend on the state

    def __init__(
        self,
        *,
        d_x: int = 2,
        theta: float = 1.0,
        sigma: float = 0.5,
        sigma_y: float = 0.3,
        mean: float = 0.0,
        prior_std: float = 1.0,
        dt_obs: float = 0.1,
        n_obs: int = 50,
        h: float = 0.01,
        scheme: str = "euler_maruyama",
        rng: RngLike = 0,
    ):
        # validate before any work: ParameterError names the parameter and the accepted values
        self.d_x = self.d_w = check_int("d_x", d_x, minimum=1)
        self.theta = check_positive("theta", theta)
        self.sigma = check_positive("sigma", sigma)
        sigma_y = check_positive("sigma_y", sigma_y)
        prior_std = check_positive("prior_std", prior_std)
        self.mean = float(mean)
        super().__init__(
            times=observation_times(None, dt_obs, n_obs),
            h=h,
            H=np.eye(self.d_x),
            R=sigma_y**2 * np.eye(self.d_x),
            d_x=self.d_x,
        )
        self.scheme = scheme
        self.prior_mean = np.full(self.d_x, self.mean)
        self.prior_std = np.full(self.d_x, prior_std)
        # JSON-serialisable provenance, written into the results' attributes
        self.params = {
            "d_x": self.d_x,
            "theta": self.theta,
            "sigma": self.sigma,
            "sigma_y": sigma_y,
            "mean": self.mean,
            "prior_std": prior_std,
            "dt_obs": dt_obs,
            "n_obs": n_obs,
            "h": self.h,
            "scheme": scheme,
        }

    def drift(self, x: np.ndarray, t: float) -> np.ndarray:
        """a(x, t) = -theta (x - m) for a batch (N, d_x); returns (N, d_x)."""
        return -self.theta * (x - self.mean)

    def diffusion(self, x: np.ndarray, t: float) -> float:
        """s(x, t) = sigma (a scalar: noise_type "scalar")."""
        return self.sigma

    def sample_prior(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n draws from pi_0 = N(m, prior_std^2 I); (n, d_x)."""
        return self.prior_mean + self.prior_std * rng.standard_normal((n, self.d_x))

    def initial_truth(self, rng: np.random.Generator) -> np.ndarray:
        """X(t_0), a draw from pi_0; (d_x,)."""
        return self.sample_prior(1, rng)[0]


@cpfw.hookimpl
def cpfw_models():
    return [cpfw.PluginSpec("example_ou", OrnsteinUhlenbeck, "OU process, H = I")]
