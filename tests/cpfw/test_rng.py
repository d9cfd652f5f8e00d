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


def test_keyed_generator_is_default_rng_of_the_keyed_seed_sequence():
    """keyed_generator (one compiled pass, issue 23 round 7) gives numpy's Generator of
    default_rng(keyed_seed_sequence(seed, *keys)): the same PCG64 state and draws, and a
    SeedSequence with the same entropy, spawn key, pool and children, over seeds and keys of
    one to three 32-bit words, zeros, empty keys, long keys and role names."""
    import pickle

    from cpfw._seedseq import _CHECKED, same_generator
    from cpfw.rng import keyed_generator

    rng = np.random.default_rng(3)
    cases = [
        (0, ()),
        (0, (0,)),
        (2**32, ("data", 0)),
        (2**64 + 3, (5, "PF")),
        (7, tuple(range(12))),
    ]
    cases.append((123, (2**40, 0, 2**32 - 1, 2**96)))
    for _ in range(300):
        seed = int(rng.integers(0, 2**63)) >> int(rng.integers(0, 63))
        keys = [int(rng.integers(0, 2**32)) >> int(rng.integers(0, 32)) for _ in range(5)]
        cases.append((seed, tuple(keys[: int(rng.integers(0, 6))]) + ("filter", "CPF")[:1]))
    for seed, keys in cases:
        mine, want = (
            keyed_generator(seed, *keys),
            np.random.default_rng(keyed_seed_sequence(seed, *keys)),
        )
        assert same_generator(mine, want), (seed, keys)
        assert mine.spawn(1)[0].random() == want.spawn(1)[0].random()
        assert pickle.loads(pickle.dumps(mine)).random(4).tobytes() == want.random(4).tobytes()
    assert _CHECKED == [True]  # the process's own check against numpy passed
