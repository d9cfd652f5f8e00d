"""The resampler plugins: unbiased offspring counts, lower variance than multinomial, bad input.

Offspring counts O_i of particle i over R = 4000 independent draws: E[O_i] = N w_i for every scheme,
checked within 4 standard errors per particle (Bonferroni over 4 x 40 particles); multinomial's
per-particle variance is N w_i (1 - w_i), the others must have a lower total.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from cpfw_plugins.resamplers import check_weights, multinomial, residual, stratified, systematic

import cpfw
from cpfw.errors import ParameterError

warnings.simplefilter("ignore", cpfw.PluginLoadWarning)

SCHEMES = {
    "multinomial": multinomial,
    "systematic": systematic,
    "stratified": stratified,
    "residual": residual,
}
N, REPS = 40, 4000


@pytest.fixture(scope="module")
def weights():
    w = np.random.default_rng(0).gamma(0.7, size=N)
    w[[3, 17]] = 0.0  # never drawn
    w[5] = 5.0  # N w_5 > 1: several offspring
    return w / w.sum()


@pytest.fixture(scope="module")
def counts(weights):
    out = {}
    for k, (name, fn) in enumerate(SCHEMES.items()):
        rng = np.random.default_rng(100 + k)
        out[name] = np.stack([np.bincount(fn(weights, rng), minlength=N) for _ in range(REPS)])
    return out


@pytest.mark.parametrize("name", SCHEMES)
def test_unbiased_offspring_counts(weights, counts, name):
    c = counts[name]
    assert np.all(c.sum(axis=1) == N)
    mean = c.mean(axis=0)
    # standard error from the multinomial variance, an upper bound for every scheme here
    se = np.sqrt(N * weights * (1 - weights) / REPS)
    assert np.all(np.abs(mean - N * weights) <= 4 * se + 1e-12), np.max(
        np.abs(mean - N * weights) / se
    )
    assert np.all(c[:, [3, 17]] == 0)


@pytest.mark.parametrize("name", ["systematic", "stratified", "residual"])
def test_lower_offspring_variance_than_multinomial(weights, counts, name):
    v_mult = counts["multinomial"].var(axis=0).sum()
    assert v_mult == pytest.approx(np.sum(N * weights * (1 - weights)), rel=0.1)
    assert counts[name].var(axis=0).sum() < 0.8 * v_mult


def test_low_variance_schemes_keep_the_integer_part(weights, counts):
    lo, hi = np.floor(N * weights), np.ceil(N * weights)
    for name in ("systematic", "residual"):
        c = counts[name]
        assert np.all(c >= lo) if name == "residual" else np.all((c >= lo) & (c <= hi))


@pytest.mark.parametrize("name", SCHEMES)
def test_output_and_registry(weights, name):
    fn = cpfw.make_resampler(name)
    a = fn(weights, np.random.default_rng(1))
    assert a.shape == (N,) and a.dtype == np.int64 and a.min() >= 0 and a.max() < N
    b = SCHEMES[name](weights, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)  # the same stream gives the same ancestors
    assert np.all(fn(np.array([1.0]), np.random.default_rng(0)) == 0)
    one_hot = np.zeros(7)
    one_hot[6] = 1.0
    assert np.all(fn(one_hot, np.random.default_rng(0)) == 6)


@pytest.mark.parametrize("name", SCHEMES)
@pytest.mark.parametrize(
    "bad",
    [
        np.array([0.5, 0.4]),
        np.array([0.5, 0.6]),
        np.array([1.5, -0.5]),
        np.array([np.nan, 1.0]),
        np.ones((2, 2)) / 4,
        np.array([]),
    ],
)
def test_bad_weights_raise_naming_the_parameter(name, bad):
    with pytest.raises(ParameterError) as err:
        SCHEMES[name](bad, np.random.default_rng(0))
    assert err.value.parameter == "weights" and "weights" in str(err.value)


def test_check_weights_accepts_rounding():
    w = np.full(10_000, 1e-4)
    assert check_weights(w) is not None
