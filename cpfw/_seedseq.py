"""numpy's ``default_rng(SeedSequence(entropy, spawn_key=keys))`` in fewer calls.

A harness cell makes three keyed streams (its simulation's, its filter's, its scores'); each
``SeedSequence`` coerces every key to 32-bit words with numpy calls and hashes them, and each
``default_rng`` asks it for the PCG64 seed through ``generate_state``: about a third of a
small cell's harness time beside its file (issue 23, round 7;
docs/performance.md#per-cell-round-7). :func:`keyed_generator` computes the same words, the
same pool (O'Neill's ``seed_seq`` mixing as numpy's ``SeedSequence.mix_entropy``) and the same
PCG64 seed in one compiled pass, and gives back a Generator whose bit generator has the
state, and whose ``seed_seq`` is a :class:`numpy.random.SeedSequence` with the entropy, spawn
key and pool, that numpy's own construction gives (tested key by key; the first use in a
process checks one key against numpy and falls back to numpy's construction if they differ).
"""

from __future__ import annotations

import numpy as np
from numpy.random.bit_generator import ISeedSequence

from ._jitcache import njit_cached

__all__ = ["keyed_generator"]

# numpy's SeedSequence constants (bit_generator.pyx, from O'Neill's seed_seq)
_INIT_A = 0x43B0D7E5
_MULT_A = 0x931E8875
_INIT_B = 0x8B51F9DD
_MULT_B = 0x58F38DED
_MIX_MULT_L = 0xCA01F9DD
_MIX_MULT_R = 0x4973F715
_POOL_SIZE = 4
_M32 = 0xFFFFFFFF


@njit_cached
def _pool_and_seed(words, pool, seed):
    """Fill ``pool`` (4,) uint32 with ``mix_entropy`` of the assembled entropy ``words``
    (uint64 holding 32-bit words) and ``seed`` (8,) uint32 with ``generate_state(8)``: the
    32-bit arithmetic of numpy's Cython code, done in 64 bits and masked."""
    m = np.uint64(_M32)
    h = np.uint64(_INIT_A)
    mult_a = np.uint64(_MULT_A)
    shift = np.uint64(16)
    n = words.size
    mixer = np.empty(_POOL_SIZE, dtype=np.uint64)
    for i in range(_POOL_SIZE):
        v = words[i] if i < n else np.uint64(0)
        v ^= h
        h = (h * mult_a) & m
        v = (v * h) & m
        v ^= v >> shift
        mixer[i] = v
    for i_src in range(_POOL_SIZE + max(n - _POOL_SIZE, 0)):
        for i_dst in range(_POOL_SIZE):
            if i_src < _POOL_SIZE:
                if i_src == i_dst:
                    continue
                v = mixer[i_src]
            else:
                v = words[i_src]
            v ^= h
            h = (h * mult_a) & m
            v = (v * h) & m
            v ^= v >> shift
            r = (np.uint64(_MIX_MULT_L) * mixer[i_dst] - np.uint64(_MIX_MULT_R) * v) & m
            r ^= r >> shift
            mixer[i_dst] = r
    for i in range(_POOL_SIZE):
        pool[i] = mixer[i]
    h = np.uint64(_INIT_B)
    for i in range(seed.size):
        v = mixer[i % _POOL_SIZE] ^ h
        h = (h * np.uint64(_MULT_B)) & m
        v = (v * h) & m
        v ^= v >> shift
        seed[i] = v


def _words(value: int, out: list[int]) -> None:
    """numpy's ``_int_to_uint32_array``: ``value`` >= 0 as little-endian 32-bit words."""
    if value == 0:
        out.append(0)
    while value > 0:
        out.append(value & _M32)
        value >>= 32


class _Seeded(ISeedSequence):
    """The PCG64 seed computed here, handed to PCG64's constructor (it asks for 4 uint64)."""

    __slots__ = ("seed",)

    def __init__(self, seed: np.ndarray):
        self.seed = seed

    def generate_state(self, n_words, dtype=np.uint32):
        if n_words != 4 or np.dtype(dtype) != np.uint64:  # pragma: no cover - PCG64's request
            raise ValueError("the keyed seed is PCG64's 4 uint64 words")
        return self.seed


def _fast(entropy: int, spawn_key: tuple[int, ...]) -> np.random.Generator:
    run: list[int] = []
    _words(entropy, run)
    keys: list[int] = []
    for k in spawn_key:
        _words(k, keys)
    if keys and len(run) < _POOL_SIZE:  # numpy pads the run entropy before a spawn key
        run += [0] * (_POOL_SIZE - len(run))
    pool = np.empty(_POOL_SIZE, dtype=np.uint32)
    seed = np.empty(8, dtype=np.uint32)
    _pool_and_seed(np.array(run + keys, dtype=np.uint64), pool, seed)
    ss = np.random.SeedSequence.__new__(np.random.SeedSequence)
    # the fields numpy's construction sets: (entropy, n_children_spawned, pool, pool_size,
    # spawn_key), as its pickle restores them
    ss.__setstate__((entropy, 0, pool, _POOL_SIZE, spawn_key))
    bg = np.random.PCG64(_Seeded(seed.view(np.uint64)))
    bg.__setstate__((bg.state, ss))  # the same state, with the SeedSequence as its seed_seq
    return np.random.Generator(bg)


def _slow(entropy: int, spawn_key: tuple[int, ...]) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=spawn_key))


def same_generator(a: np.random.Generator, b: np.random.Generator) -> bool:
    """Whether two Generators have the same PCG64 state and SeedSequence fields."""
    sa, sb = a.bit_generator.seed_seq, b.bit_generator.seed_seq
    return (
        type(a.bit_generator) is type(b.bit_generator)
        and a.bit_generator.state == b.bit_generator.state
        and type(sa) is type(sb)
        and sa.entropy == sb.entropy
        and sa.spawn_key == sb.spawn_key
        and sa.pool_size == sb.pool_size
        and sa.n_children_spawned == sb.n_children_spawned
        and sa.pool.dtype == sb.pool.dtype
        and sa.pool.tobytes() == sb.pool.tobytes()
    )


_CHECKED: list[bool] = []  # [True]: the fast construction matched numpy's in this process


def keyed_generator(entropy: int, spawn_key: tuple[int, ...]) -> np.random.Generator:
    """``np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=spawn_key))``: the
    same state and seed sequence, for ``entropy`` and the keys ints >= 0."""
    entropy = int(entropy)
    spawn_key = tuple(int(k) for k in spawn_key)
    if entropy < 0 or any(k < 0 for k in spawn_key):
        return _slow(entropy, spawn_key)  # numpy's own error
    if not _CHECKED:
        try:
            probe = (2026, (7, 2**33 + 5, 0, 123456789))
            ok = same_generator(_fast(*probe), _slow(*probe))
        except Exception:  # noqa: BLE001 - another numpy's internals: its own construction
            ok = False
        _CHECKED.append(ok)
    if _CHECKED[0]:
        return _fast(entropy, spawn_key)
    return _slow(entropy, spawn_key)
