"""The EM-discretised filter's bias is first order in h: |pi_n - pi_n^h| <= C_n h.

docs/method.md#continuous-discrete-model. A bootstrap PF with N = 20,000 particles and the
Euler-Maruyama kernel at h = 0.2, 0.1, ..., 0.00625 (1 to 32 steps per window) on a linear-Gaussian
model, against the exact Kalman filter pi_n (the SDE's exact transition). Two references:

- b(h) = RMS_n |mean pi_n^h - mean pi_n|, with pi_n^h the Kalman filter of the EM-discretised
  model (exactly linear-Gaussian), is the bias itself: its log-log slope is 1 +- 0.15;
- mc(h) = RMS_n |PF mean - mean pi_n^h| is the PF's Monte Carlo error alone (the floor).

The PF's error e(h) = RMS_n |PF mean - mean pi_n| then falls about linearly in h (fitted slope 1 +-
0.15 over the levels where the bias is at least 3 times the floor) and stops at the floor.
"""

from __future__ import annotations

import numpy as np
from kalman_reference import kalman_reference

import cpfw

A = np.array([[-0.5, 4.0], [-4.0, -0.5]])
HS = [0.2, 0.1, 0.05, 0.025, 0.0125, 0.00625]
N = 20_000


def em_transition(model):
    def step(t0, t1):
        J = model.n_steps(t0, t1)
        h = (t1 - t0) / J
        G = np.eye(model.d_x) + h * model.A
        F, Q = np.eye(model.d_x), np.zeros((model.d_x, model.d_x))
        for _ in range(J):
            F, Q = G @ F, G @ Q @ G.T + h * model.B @ model.B.T
        return F, Q

    return step


def rms(a) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def test_em_bias_is_first_order_until_the_monte_carlo_floor():
    b, e, mc = [], [], []
    for i, h in enumerate(HS):
        model = cpfw.make_model(
            "linear_gaussian", A=A, B=0.5 * np.eye(2), H=np.eye(1, 2), R=0.1 * np.eye(1),
            dt_obs=0.2, n_obs=10, h=h,
        )  # fmt: skip
        ys = cpfw.simulate(model, rng=1)["y"].values[1:]
        exact = kalman_reference(model, ys)
        disc = kalman_reference(model, ys, em_transition(model))
        pf = cpfw.make_filter("bootstrap", model, N=N, rng=100 + i, kernel="euler_maruyama")
        mean = pf.batch_filter(ys)["mean"].values
        b.append(rms(disc.mean - exact.mean))
        e.append(rms(mean - exact.mean))
        mc.append(rms(mean - disc.mean))
        sd = rms(np.sqrt(exact.var))
    b, e, mc = map(np.array, (b, e, mc))
    slope_b = np.polyfit(np.log(HS), np.log(b), 1)[0]
    assert abs(slope_b - 1.0) <= 0.15, b
    # the PF is consistent for pi^h: its error there is Monte Carlo size, a few sd / sqrt(N)
    assert np.all(mc < 5 * sd / np.sqrt(N)), (mc, sd / np.sqrt(N))
    floor = mc.max()
    above = b >= 3 * floor
    assert above.sum() >= 3, (b, floor)
    slope_e = np.polyfit(np.log(np.array(HS)[above]), np.log(e[above]), 1)[0]
    assert abs(slope_e - 1.0) <= 0.15, (e, floor)
    # and at the smallest h the error has reached the floor (not the bias)
    assert e[-1] <= b[-1] + 3 * floor
