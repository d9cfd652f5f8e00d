"""The truncated normal draws of the constrained prior: their law, the open box, O(1) memory."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from cpfw_plugins.constraints.sets import Box
from scipy import stats

from cpfw.truncnorm import truncnorm_rows

# (a, b): the default box (normal proposal), narrow two-sided (uniform), a one-sided tail, a far
# narrow tail (uniform), a far left tail (exponential, mirrored), a wide right interval, no bound
CASES = [
    (-1.5, 1.5),
    (-0.3, 0.2),
    (2.0, np.inf),
    (5.0, 5.5),
    (3.0, 3.01),
    (-np.inf, -4.0),
    (0.5, 3.0),
    (-8.0, -7.9),
    (-np.inf, np.inf),
]
N_DRAWS = 20_000


@pytest.mark.parametrize("a,b", CASES)
def test_law_matches_scipy_truncnorm(a, b):
    """KS against scipy.stats.truncnorm, mean and variance within 4 standard errors."""
    out = np.empty((N_DRAWS, 1))
    rng = np.random.default_rng(CASES.index((a, b)))
    truncnorm_rows([0.0], [1.0], [a], [b], [True], out, rng)
    z = out[:, 0]
    law = stats.truncnorm(a, b)
    assert stats.kstest(z, law.cdf).pvalue > 1e-4  # about a 4-sigma event under the law
    mean, var = law.mean(), law.var()
    mu4 = law.expect(lambda x: (x - mean) ** 4)
    assert abs(z.mean() - mean) < 4 * np.sqrt(var / N_DRAWS)
    assert abs(z.var() - var) < 4 * np.sqrt((mu4 - var**2) / N_DRAWS)
    assert np.all((z > a) & (z < b))


def test_box_prior_scaled_inside_and_deterministic():
    """Box.sample_truncnorm: location-scale per coordinate, strictly inside, one seed one draw."""
    m = np.array([1.0, -2.0, 0.0, 5.0])
    s = np.array([2.0, 0.5, 0.0, 1.0])  # coordinate 2 has std 0: the point m_2
    box = Box([0.0, -2.2, -1.0, 5.0], [2.0, 10.0, 1.0, 5.0])  # coordinate 3 has zero width
    x = box.sample_truncnorm(m, s, 20_000, np.random.default_rng(5))
    again = box.sample_truncnorm(m, s, 20_000, np.random.default_rng(5))
    np.testing.assert_array_equal(x, again)
    assert np.all(box.contains(x))
    assert np.all(x[:, 2] == 0.0) and np.all(x[:, 3] == 5.0)
    for j in (0, 1):
        law = stats.truncnorm(
            (box.lower[j] - m[j]) / s[j], (box.upper[j] - m[j]) / s[j], loc=m[j], scale=s[j]
        )
        assert stats.kstest(x[:, j], law.cdf).pvalue > 1e-4
        assert abs(x[:, j].mean() - law.mean()) < 4 * law.std() / np.sqrt(x.shape[0])


def test_prior_draw_takes_no_memory_beyond_its_output():
    """The old scipy draw held about 200 bytes a draw; the streams hold 32 bytes a row."""
    d, n = 200, 2000
    box = Box.around(np.zeros(d), np.ones(d), 3.0)
    box.sample_truncnorm(np.zeros(d), np.ones(d), 4, np.random.default_rng(0))  # compile
    tracemalloc.start()
    x = box.sample_truncnorm(np.zeros(d), np.ones(d), n, np.random.default_rng(1))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < x.nbytes + 64 * n + 64 * d + 100_000
