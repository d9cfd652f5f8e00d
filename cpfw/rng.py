"""Random streams.

Every random draw in cpfw comes from an explicit :class:`numpy.random.Generator`. Streams for
independent pieces of work are spawned from a :class:`numpy.random.SeedSequence` keyed by what
they are for (sweep point, run, role; docs/architecture.md#shapes-and-seeding), so a number never depends on the order
in which work is done or on how many other pieces there are.
"""

from __future__ import annotations

import zlib

import numpy as np

from .errors import ParameterError

RngLike = int | np.random.Generator | np.random.SeedSequence | None

__all__ = ["RngLike", "as_generator", "keyed_generator", "keyed_seed_sequence", "role_key"]


def as_generator(rng: RngLike, name: str = "rng") -> np.random.Generator:
    """Return a Generator from an int seed, a SeedSequence or a Generator (returned as is).

    ``None`` is refused: an implicit seed would make the result irreproducible.
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, np.random.SeedSequence):
        return np.random.default_rng(rng)
    if isinstance(rng, int | np.integer) and not isinstance(rng, bool):
        if rng < 0:
            raise ParameterError(name, f"a seed must be >= 0, got {rng}")
        return np.random.default_rng(int(rng))
    raise ParameterError(
        name, f"expected an int seed, a numpy SeedSequence or a numpy Generator, got {rng!r}"
    )


def role_key(role: str | int) -> int:
    """A stable 32-bit integer for a role name (CRC-32; Python's hash() is salted per process)."""
    if isinstance(role, int | np.integer):
        return int(role)
    return zlib.crc32(str(role).encode("utf-8"))


def keyed_seed_sequence(seed: int, *keys: str | int) -> np.random.SeedSequence:
    """A SeedSequence for ``seed`` whose spawn key is ``keys`` (strings hashed with CRC-32).

    ``keyed_seed_sequence(s, "data", 3, 0)`` is the same stream on every machine and in every process.
    """
    return np.random.SeedSequence(int(seed), spawn_key=tuple(role_key(k) for k in keys))


def keyed_generator(seed: int, *keys: str | int) -> np.random.Generator:
    """``np.random.default_rng(keyed_seed_sequence(seed, *keys))``: the same Generator (its
    PCG64 state and its SeedSequence), made in one compiled pass instead of numpy's calls
    (:mod:`cpfw._seedseq`; a harness cell makes three, issue 23)."""
    from ._seedseq import keyed_generator as made

    return made(int(seed), tuple(role_key(k) for k in keys))
