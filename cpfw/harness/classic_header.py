"""A classic netCDF file's header checked against the file's length before libnetcdf reads it.

A classic (CDF-1) or 64-bit-offset (CDF-2) netCDF file opens with a header of counts, names,
attributes and each variable's size and offset (the format's specification, "The NetCDF
Classic Format"). A bit flipped in one of those counts can make the netCDF library spend a
minute before it gives up on the file; :func:`header_problem` walks the header in Python and
names the first count, length, type or offset that cannot fit the file, in microseconds.
:func:`~.store.read_cell` (resume, ``load_estimates``, ``open_cell``) refuses such a file at
once. What the header check lets through, the checksums catch (:mod:`.integrity`).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

__all__ = ["header_problem"]

#: bytes of a file read for its header (cell files' headers are a few KB)
HEAD_BYTES = 1 << 20

_I4 = struct.Struct(">i")
_U4 = struct.Struct(">I")
_I8 = struct.Struct(">q")
_SIZES = {1: 1, 2: 1, 3: 2, 4: 4, 5: 4, 6: 8}  # NC_BYTE, CHAR, SHORT, INT, FLOAT, DOUBLE
_DIM, _VAR, _ATT = 10, 11, 12


class _Bad(Exception):
    pass


class _Unchecked(Exception):
    """The header runs past the bytes read (a file with a header above :data:`HEAD_BYTES`)."""


def header_problem(path: str | Path) -> str:
    """'' when the classic netCDF header of the file ``path`` fits the file, else what does not.

    Files that are not classic netCDF (netCDF4/HDF5) give '' untouched: their checks are the
    HDF5 library's; so does a file that cannot be opened (its reader says why). Every count,
    name and attribute length must lie within the file, every type tag must be one of the six
    classic types, every dimension id must exist, and every variable's data (offset + size)
    must end within the file.
    """
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            data = f.read(HEAD_BYTES)
    except OSError:
        return ""
    return bytes_problem(data, size)


def bytes_problem(data: bytes, size: int | None = None) -> str:
    """:func:`header_problem` of a file's first bytes ``data`` (the whole file, or its first
    :data:`HEAD_BYTES`) when the file has ``size`` bytes (default ``len(data)``)."""
    if data[:3] != b"CDF" or data[3:4] not in (b"\x01", b"\x02"):
        return ""
    n = len(data) if size is None else size
    offset = _I4 if data[3] == 1 else _I8  # a variable's begin: 32-bit, or 64-bit offsets
    pos = 8  # magic, numrecs

    def take(field: struct.Struct) -> int:
        nonlocal pos
        if pos + field.size > n:
            raise _Bad(f"the header ends past the file's {n} bytes")
        if pos + field.size > len(data):
            raise _Unchecked
        (v,) = field.unpack_from(data, pos)
        pos += field.size
        return v

    def i4() -> int:
        return take(_I4)

    def count(what: str, item: int) -> int:
        v = i4()
        if v < 0 or pos + v * item > n:
            raise _Bad(f"its {what} count {v} at byte {pos - 4} cannot fit the file")
        return v

    def name(what: str) -> None:
        nonlocal pos
        size = count(f"{what} name length", 1)
        pos += size + (-size % 4)

    def items(what: str, expected: int, item: int, listed: str) -> int:
        """A list's tag and count: the count (0 for an absent list, two zeros)."""
        tag = i4()
        k = count(what, item)
        if not (tag == 0 and k == 0) and tag != expected:
            raise _Bad(f"{listed} has the tag {tag} at byte {pos - 8}")
        return k

    def attributes(where: str) -> None:
        nonlocal pos
        k = items(f"{where} attribute", _ATT, 12, f"a {where} attribute list")
        for _ in range(k):
            name(f"{where} attribute")
            t = i4()
            if t not in _SIZES:
                raise _Bad(f"a {where} attribute has the type {t} at byte {pos - 4}")
            m = count(f"{where} attribute value", _SIZES[t])
            size = m * _SIZES[t]
            pos += size + (-size % 4)

    try:
        n_dims = items("dimension", _DIM, 8, "the dimension list")
        for _ in range(n_dims):
            name("dimension")
            if i4() < 0:
                raise _Bad(f"a dimension length at byte {pos - 4} is negative")
        attributes("global")
        n_vars = items("variable", _VAR, 16, "the variable list")
        for _ in range(n_vars):
            name("variable")
            rank = count("dimension id", 4)
            for _ in range(rank):
                d = i4()
                if not 0 <= d < n_dims:
                    raise _Bad(f"a variable's dimension id {d} at byte {pos - 4} does not exist")
            attributes("variable")
            t = i4()
            if t not in _SIZES:
                raise _Bad(f"a variable has the type {t} at byte {pos - 4}")
            vsize = take(_U4)  # 2**32 - 1: a variable above 4 GiB
            begin = take(offset)
            end = begin + (0 if vsize == 0xFFFFFFFF else vsize)
            if begin < pos or end > n:
                raise _Bad(f"a variable's data ({vsize} bytes at {begin}) is not within the file")
    except _Bad as exc:
        return str(exc)
    except _Unchecked:
        return ""
    return ""
