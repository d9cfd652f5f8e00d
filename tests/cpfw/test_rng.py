import numpy as np
import pytest

from cpfw.errors import ParameterError
from cpfw.rng import as_generator, keyed_seed_sequence, role_key


def test_as_generator_accepts_seed_sequence_generator():
    g = np.random.default_rng(3)
    assert as_generator(g) is g
    a = as_generator(5).standard_normal(4)
    b = as_generator(np.random.SeedSequence(5)).standard_normal(4)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("bad", [None, -1, 1.5, "x", True])
def test_as_generator_refuses(bad):
    with pytest.raises(ParameterError, match="rng"):
        as_generator(bad)


def test_keyed_streams_are_stable_and_distinct():
    a = np.random.default_rng(keyed_seed_sequence(7, "data", 0, 1)).random(3)
    b = np.random.default_rng(keyed_seed_sequence(7, "data", 0, 1)).random(3)
    c = np.random.default_rng(keyed_seed_sequence(7, "data", 1, 0)).random(3)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert role_key("bootstrap") == role_key("bootstrap") != role_key("auxiliary")
