"""A cell's results as plain arrays until assembly, and its file (docs/architecture.md#storage).

A small cell (d_x = 2, 5 observations, N = 50) filters in about 9 ms of CPU time; building an
``xarray.Dataset`` of its two dozen results one variable at a time, sealing it and writing it with
``to_netcdf`` (HDF5) cost ten times that (issue 23). A :class:`CellRecord` holds the same content
as plain numpy arrays: data variables (dims, values), dimension coordinates and the cell's
attributes. The harness keeps cells as records from the cell to :func:`~.store.assemble`, which
reads them as it reads a Dataset (``c["nmse"]``, ``"crps" in c``, ``c.coords``, ``float``,
``int``, ``.values``); :meth:`CellRecord.to_dataset` gives the Dataset where one is wanted
(:func:`~.cells.run_cell`).

A record is written (:func:`write_record`) as a netCDF file of the classic 64-bit-offset format
by scipy's pure-Python writer: one header and the raw values, no HDF5 (about 3 ms a cell file here
against 15-60 ms). Its checksums (:func:`seal_record`) are those of :mod:`.integrity`, computed on
the arrays themselves, and every reader (``xarray.open_dataset``, :func:`~.store.read_cell`,
:func:`~.integrity.verify`) reads the file as before. The classic format has no 64-bit integers:
integer variables in the 32-bit range are stored as int32 (the checksums compare integers, not
their width); a record it cannot hold exactly (larger integers, other kinds, non-ASCII attribute
text) is written by xarray as netCDF4 instead.
"""

from __future__ import annotations

import functools
import hashlib
import json
import struct
from collections.abc import Iterable, Iterator, Mapping
from typing import Any

import numpy as np

from .integrity import IDENTITY_ATTRS, file_digest, values_digest

_quoted = json.encoder.encode_basestring_ascii  # json.dumps' own quoting of a str

__all__ = [
    "CellVar",
    "CellRecord",
    "RecordBatch",
    "seal_record",
    "record_bytes",
    "sealed_bytes",
    "write_record",
    "write_sealed",
]


class CellVar:
    """One variable of a :class:`CellRecord`: ``dims`` (tuple of names), ``values`` (ndarray),
    ``attrs`` (dict). ``float(v)``, ``int(v)`` and ``np.asarray(v)`` behave as on a DataArray."""

    __slots__ = ("dims", "values", "attrs")

    def __init__(self, dims: Iterable[str], values: Any, attrs: Mapping | None = None):
        self.values = np.asarray(values)
        self.dims = (dims,) if isinstance(dims, str) else tuple(dims)
        if len(self.dims) != self.values.ndim:
            raise ValueError(f"dims {self.dims} do not match the shape {self.values.shape}")
        self.attrs = dict(attrs or {})

    @classmethod
    def _checked(cls, dims: tuple[str, ...], values: np.ndarray, attrs: dict) -> CellVar:
        """A CellVar of parts already checked (those of another CellVar); ``attrs`` is kept."""
        v = cls.__new__(cls)
        v.dims, v.values, v.attrs = dims, values, attrs
        return v

    @property
    def shape(self) -> tuple[int, ...]:
        return self.values.shape

    @property
    def dtype(self) -> np.dtype:
        return self.values.dtype

    def __float__(self) -> float:
        return float(self.values)

    def __int__(self) -> int:
        return int(self.values)

    def __array__(self, dtype=None, copy=None):
        return np.asarray(self.values, dtype=dtype)

    def __repr__(self) -> str:
        return f"CellVar({self.dims}, {self.values!r})"


def _copy(v: CellVar) -> CellVar:
    """A CellVar of the same dims and values with its own attrs (as ``_var`` of a CellVar)."""
    return CellVar._checked(v.dims, v.values, dict(v.attrs))


def _var(value: Any) -> CellVar:
    """A CellVar from ``(dims, values[, attrs])``, a CellVar, or a scalar (dims ())."""
    if isinstance(value, CellVar):
        return CellVar(value.dims, value.values, value.attrs)
    if isinstance(value, tuple):
        return CellVar(*value)
    return CellVar((), value)


class CellRecord:
    """A cell's results: ``data_vars`` and ``coords`` (name -> :class:`CellVar`), ``attrs``.

    ``data_vars`` values may be given as ``(dims, values)``, ``(dims, values, attrs)`` or a
    scalar; ``coords`` as 1-d arrays (a dimension coordinate named after its dim) or the same
    tuples. Indexing by a name gives a :class:`CellVar` (data variable or coordinate), by a list
    of names a record of those variables and the coordinates of their dims.
    """

    __slots__ = ("data_vars", "coords", "attrs")

    def __init__(
        self,
        data_vars: Mapping[str, Any] | None = None,
        coords: Mapping[str, Any] | None = None,
        attrs: Mapping[str, Any] | None = None,
    ):
        self.data_vars: dict[str, CellVar] = {k: _var(v) for k, v in (data_vars or {}).items()}
        self.coords: dict[str, CellVar] = {
            k: _var(v) if isinstance(v, tuple | CellVar) else CellVar((k,), v)
            for k, v in (coords or {}).items()
        }
        self.attrs: dict[str, Any] = dict(attrs or {})

    def __contains__(self, name: object) -> bool:
        return name in self.data_vars or name in self.coords

    def __iter__(self) -> Iterator[str]:
        return iter(self.data_vars)

    def __len__(self) -> int:
        return len(self.data_vars)

    def __getitem__(self, name):
        if isinstance(name, list):
            return self.subset(name)
        if name in self.data_vars:
            return self.data_vars[name]
        return self.coords[name]

    def __setitem__(self, name: str, value: Any) -> None:
        self.data_vars[name] = _var(value)

    def variables(self) -> dict[str, CellVar]:
        """Data variables and coordinates, in that order."""
        return {**self.data_vars, **self.coords}

    @property
    def sizes(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for v in self.variables().values():
            out.update(zip(v.dims, v.shape, strict=True))
        return out

    def subset(self, names: Iterable[str]) -> CellRecord:
        """The variables ``names`` with the coordinates of their dims and every attribute."""
        data = {n: _copy(self.data_vars[n]) for n in names}
        dims = {d for v in data.values() for d in v.dims}
        coords = {c: _copy(v) for c, v in self.coords.items() if c in dims}
        return CellRecord._of(data, coords, dict(self.attrs))

    @classmethod
    def from_arrays(cls, data_vars: Mapping[str, Any], coords: Mapping[str, Any]) -> CellRecord:
        """The record ``CellRecord(data_vars, coords)`` makes, for ``data_vars`` values given as
        ``(dims, values)`` with ``dims`` a tuple of names (any other form goes through
        ``CellRecord``'s own conversion), and ``coords`` as 1-d arrays: the same record and
        checks in fewer calls (a harness makes one a cell, issue 23)."""
        made: dict[str, CellVar] = {}
        for name, value in data_vars.items():
            if type(value) is tuple and len(value) == 2 and type(value[0]) is tuple:
                dims, values = value
                values = np.asarray(values)
                if len(dims) != values.ndim:
                    raise ValueError(f"dims {dims} do not match the shape {values.shape}")
                made[name] = CellVar._checked(dims, values, {})
            elif isinstance(value, float | int | str | np.generic):  # a scalar: dims ()
                made[name] = CellVar._checked((), np.asarray(value), {})
            else:
                made[name] = _var(value)
        axes = {}
        for name, values in coords.items():
            if isinstance(values, tuple | CellVar):
                axes[name] = _var(values)
                continue
            values = np.asarray(values)
            if values.ndim != 1:
                raise ValueError(f"dims {(name,)} do not match the shape {values.shape}")
            axes[name] = CellVar._checked((name,), values, {})
        return cls._of(made, axes, {})

    @classmethod
    def _of(cls, data_vars: dict, coords: dict, attrs: dict) -> CellRecord:
        """A record of CellVars already made (kept, not copied)."""
        rec = cls.__new__(cls)
        rec.data_vars, rec.coords, rec.attrs = data_vars, coords, attrs
        return rec

    def to_dataset(self):
        """The record as an ``xarray.Dataset`` (one construction, no per-variable merge)."""
        import xarray as xr

        def as_xr(v: CellVar):
            return xr.Variable(v.dims, v.values, dict(v.attrs))

        return xr.Dataset(
            {k: as_xr(v) for k, v in self.data_vars.items()},
            coords={k: as_xr(v) for k, v in self.coords.items()},
            attrs=dict(self.attrs),
        )

    @classmethod
    def from_dataset(cls, ds) -> CellRecord:
        """A record of a Dataset's data variables, dimension coordinates and attributes."""
        return cls(
            {k: CellVar(v.dims, v.values, v.attrs) for k, v in ds.data_vars.items()},
            {k: CellVar(v.dims, v.values, v.attrs) for k, v in ds.coords.items()},
            ds.attrs,
        )

    def __repr__(self) -> str:
        return f"CellRecord({list(self.data_vars)}, coords={list(self.coords)})"


def seal_record(rec: CellRecord) -> CellRecord:
    """A copy of ``rec`` with the checksums of :func:`.integrity.seal`: a ``sha256`` attribute on
    every variable (of its values) and one of the whole cell in ``attrs``."""
    digests: dict[str, str] = {}
    data, coords = {}, {}
    for target, source in ((data, rec.data_vars), (coords, rec.coords)):
        for name, v in source.items():
            d = values_digest(v.values)
            target[name] = CellVar._checked(v.dims, v.values, {**v.attrs, "sha256": d})
            digests[name] = d
    attrs = {**rec.attrs, "sha256": file_digest(rec.attrs, digests)}
    return CellRecord._of(data, coords, attrs)


_INT32 = np.iinfo(np.int32)


def _classic(values: np.ndarray) -> np.ndarray | None:
    """``values`` in a type of the classic netCDF format (None: it has none that is exact)."""
    kind = values.dtype.kind
    if kind == "f" and values.dtype.itemsize == 8:
        return values
    if values.dtype == np.int8:
        return values
    if kind in "iu":
        if values.size and (values.min() < _INT32.min or values.max() > _INT32.max):
            return None
        return values.astype(np.int32)
    return None


def _attr(value: Any) -> Any:
    """An attribute value the classic writer stores exactly, or None."""
    if isinstance(value, str):
        return value if value.isascii() else None
    if isinstance(value, bool | np.bool_):
        return None
    if isinstance(value, int | np.integer):
        return np.int32(value) if _INT32.min <= int(value) <= _INT32.max else None
    if isinstance(value, float | np.floating):
        return np.float64(value)
    return None


def _attrs(attrs: Mapping[str, Any]) -> dict[str, Any] | None:
    """``attrs`` as the classic writer stores them (:func:`_attr`), or None if one cannot be."""
    out = {}
    for k, v in attrs.items():
        # the common values first: hex digests and other ASCII text, float64 scalars
        a = v if type(v) is str and v.isascii() else _attr(v)
        if a is None:
            return None
        out[k] = a
    return out


def _chars(values: np.ndarray) -> tuple[np.ndarray, int]:
    """Text as xarray writes it to a classic file: UTF-8 bytes as a char array (..., n)."""
    encoded = [str(s).encode("utf-8") for s in np.asarray(values).ravel().tolist()]
    n = max([1] + [len(b) for b in encoded])
    fixed = np.array(encoded, dtype=f"S{n}").reshape(values.shape)
    return fixed.reshape(fixed.shape + (1,)).view("S1").reshape(values.shape + (n,)), n


def record_bytes(rec: CellRecord) -> bytes | None:
    """The netCDF (classic, 64-bit offset) file of ``rec``, or None when that format cannot hold
    it exactly (then write it as netCDF4 through xarray).

    The bytes are those ``scipy.io.netcdf_file(version=2)`` writes for the same variables and
    attributes (tests/cpfw/harness/test_cell_record.py compares them), encoded here in one pass
    (:func:`classic_bytes`): scipy's pure-Python writer cost about 2.4 ms of a small cell's
    15 ms (issue 23).
    """
    attrs = _attrs(rec.attrs)
    if attrs is None:
        return None
    variables = rec.variables()
    sizes = rec.sizes
    planned = []
    for name, v in variables.items():
        vattrs = _attrs(v.attrs)
        if vattrs is None or "_FillValue" in vattrs:
            return None
        if v.values.dtype.kind in "OUS":
            if any(not isinstance(s, str) for s in v.values.ravel().tolist()):
                return None
            chars, n = _chars(v.values)
            strdim = f"string{n}"
            if strdim in sizes and sizes[strdim] != n:
                return None
            sizes[strdim] = n
            planned.append((name, v.dims + (strdim,), chars, {**vattrs, "_Encoding": "utf-8"}))
            continue
        values = _classic(v.values)
        if values is None:
            return None
        if values.dtype.kind == "f":
            vattrs = {"_FillValue": np.float64(np.nan), **vattrs}  # as xarray writes floats
        planned.append((name, v.dims, values, vattrs))
    return classic_bytes(sizes, planned, attrs)


# netCDF classic type tags by (numpy type char, item size), and the fill bytes that pad a
# variable's data to 4 bytes (netCDF's default fill values; floats and int32 never need one)
_NC_TYPE = {
    ("b", 1): b"\x00\x00\x00\x01",
    ("c", 1): b"\x00\x00\x00\x02",
    ("S", 1): b"\x00\x00\x00\x02",
    ("i", 4): b"\x00\x00\x00\x04",
    ("d", 8): b"\x00\x00\x00\x06",
}
_PAD = {"b": b"\x81", "c": b"\x00", "S": b"\x00"}
_ABSENT = b"\x00" * 8
_INT = struct.Struct(">i")
_ONE = _INT.pack(1)


@functools.lru_cache(maxsize=4096)  # the same variable and attribute names in every cell
def _name_bytes(name: str) -> bytes:
    b = name.encode("latin1")
    return _INT.pack(len(b)) + b + b"\x00" * (-len(b) % 4)


@functools.lru_cache(maxsize=4096)
def _var_head(name: str, dim_ids: tuple[int, ...]) -> bytes:
    """A variable's name, rank and dimension ids."""
    return b"".join([_name_bytes(name), _INT.pack(len(dim_ids)), *map(_INT.pack, dim_ids)])


@functools.lru_cache(maxsize=64)
def _big_endian(dtype: np.dtype) -> np.dtype:
    return dtype.newbyteorder(">")


_SCALAR = {  # numpy scalar type -> (netCDF type tag, big-endian struct of one value)
    np.float64: (_NC_TYPE["d", 8], struct.Struct(">d")),
    np.int32: (_NC_TYPE["i", 4], _INT),
}


def _att_bytes(value: Any) -> bytes:
    """One attribute's type, count and values (a str, or a numpy int8/int32/float64 scalar)."""
    if isinstance(value, str):
        b = value.encode("ascii") or b"\x00"  # numpy's "S" of "" is one NUL byte
        return _NC_TYPE["c", 1] + _INT.pack(len(b)) + b + b"\x00" * (-len(b) % 4)
    scalar = _SCALAR.get(type(value))
    if scalar is not None:  # the bytes of numpy's big-endian copy, without the array
        return scalar[0] + _ONE + scalar[1].pack(value)
    a = np.asarray(value)
    data = a.astype(a.dtype.newbyteorder(">")).tobytes()
    return (
        _NC_TYPE[a.dtype.char, a.dtype.itemsize]
        + _INT.pack(a.size)
        + data
        + b"\x00" * (-len(data) % 4)
    )


def _att_list(attrs: Mapping[str, Any]) -> bytes:
    if not attrs:
        return _ABSENT
    parts = [b"\x00\x00\x00\x0c", _INT.pack(len(attrs))]
    for k, a in attrs.items():
        parts.append(_name_bytes(k))
        if type(a) is str and a and len(a) % 4 == 0:  # a hex digest: no padding, no NUL
            parts += [_NC_TYPE["c", 1], _INT.pack(len(a)), a.encode("ascii")]
        else:
            parts.append(_att_bytes(a))
    return b"".join(parts)


def classic_bytes(
    sizes: Mapping[str, int], planned: list[tuple[str, tuple, np.ndarray, dict]], attrs: Mapping
) -> bytes:
    """A netCDF classic file (64-bit offset, no record dimension) of ``planned`` variables
    ``(name, dims, values, attrs)`` over dimensions ``sizes`` with global ``attrs``.

    ``values``: float64, int32, int8 or char ("S1", the last dim the string length) arrays;
    attribute values: str, numpy int32 or float64 scalars. The layout is scipy's (variables
    sorted by shape, largest first, stably; data in that order; each padded to 4 bytes with the
    type's fill value), so the file is byte for byte the one ``scipy.io.netcdf_file`` writes.
    """
    dim_ids = {d: i for i, d in enumerate(sizes)}
    order = sorted(range(len(planned)), key=lambda i: planned[i][2].shape, reverse=True)
    head = [b"CDF\x02", _INT.pack(0)]
    if sizes:
        head += [b"\x00\x00\x00\x0a", _INT.pack(len(sizes))]
        for d, n in sizes.items():
            head += [_name_bytes(d), _INT.pack(int(n))]
    else:
        head.append(_ABSENT)
    head.append(_att_list(attrs))
    if not planned:
        return b"".join([*head, _ABSENT])
    head += [b"\x00\x00\x00\x0b", _INT.pack(len(planned))]
    metas, datas, vsizes = [], [], []
    for i in order:
        name, dims, values, vattrs = planned[i]
        dtype = values.dtype
        data = values.astype(_big_endian(dtype), copy=False).tobytes()
        pad = -len(data) % 4
        vsize = len(data) + pad
        datas.append(data + _PAD.get(dtype.char, b"") * pad if pad else data)
        vsizes.append(vsize)
        metas.append(
            b"".join(
                (
                    _var_head(name, tuple(dim_ids[d] for d in dims)),
                    _att_list(vattrs),
                    _NC_TYPE[dtype.char, dtype.itemsize],
                    _INT.pack(vsize),
                )
            )
        )
    begin = sum(map(len, head)) + sum(len(m) + 8 for m in metas)
    for meta, vsize in zip(metas, vsizes, strict=True):
        head += [meta, begin.to_bytes(8, "big")]
        begin += vsize
    return b"".join(head + datas)


def write_record(path, rec: CellRecord, note: str = "") -> None:
    """Write ``rec`` (sealed or not, as given) to ``path`` atomically: a classic netCDF file
    (:func:`record_bytes`), else netCDF4 through xarray (:func:`cpfw._fileio.write_atomic`)."""
    from .._fileio import write_atomic

    data = record_bytes(rec)
    write_atomic(path, data if data is not None else rec.to_dataset(), note=note)


# -- a cell's file sealed and encoded in one pass (issue 23, round 6) ------------------------

_SHA_ATT = _name_bytes("sha256") + _NC_TYPE["c", 1] + _INT.pack(64)  # a hex digest's head
_FILL_ATT = _name_bytes("_FillValue") + _att_bytes(np.float64(np.nan))  # as xarray writes floats
_ENCODING_ATT = _name_bytes("_Encoding") + _att_bytes("utf-8")
_F8, _I4 = np.dtype(">f8"), np.dtype(">i4")
_TAG = {"d": _NC_TYPE["d", 8], "i": _NC_TYPE["i", 4], "b": _NC_TYPE["b", 1], "S": _NC_TYPE["S", 1]}


class _Layout:
    """What the files of one layout (each variable's name, dims, shape and netCDF type, in
    record order) share: the dimension list, the variables' order in the file and each one's
    header bytes before and after its digest. None of it depends on the values."""

    __slots__ = ("dims", "order", "heads", "tails", "vsizes", "pads", "meta_size", "count")

    def __init__(self, sizes: dict[str, int], planned: list[tuple[str, tuple, tuple, str]]):
        # planned: (name, file dims, file shape, netCDF type char "d", "i", "b" or "S")
        ids = {d: i for i, d in enumerate(sizes)}
        dims = [b"\x00\x00\x00\x0a", _INT.pack(len(sizes))] if sizes else [_ABSENT]
        dims += [_name_bytes(d) + _INT.pack(int(n)) for d, n in sizes.items()]
        self.dims = b"".join(dims)
        # scipy's order: sorted by shape, largest first, stably (as classic_bytes)
        self.order = sorted(range(len(planned)), key=lambda i: planned[i][2], reverse=True)
        self.heads, self.tails, self.vsizes, self.pads = [], [], [], []
        for i in self.order:
            name, vdims, shape, char = planned[i]
            nbytes = int(np.prod(shape, dtype=np.int64)) * {"d": 8, "i": 4, "b": 1, "S": 1}[char]
            pad = -nbytes % 4
            n_atts, before, after = {"d": (2, _FILL_ATT, b""), "S": (2, b"", _ENCODING_ATT)}.get(
                char, (1, b"", b"")
            )
            self.heads.append(
                _var_head(name, tuple(ids[d] for d in vdims))
                + b"\x00\x00\x00\x0c"
                + _INT.pack(n_atts)
                + before
                + _SHA_ATT
            )
            self.tails.append(after + _TAG[char] + _INT.pack(nbytes + pad))
            self.vsizes.append(nbytes + pad)
            self.pads.append(_PAD.get(char, b"") * pad)
        self.count = _INT.pack(len(planned))
        self.meta_size = sum(
            len(h) + 64 + len(t) + 8 for h, t in zip(self.heads, self.tails, strict=True)
        )


#: layout key -> its _Layout, or None when the classic format cannot hold it (string dims clash)
_LAYOUTS: dict[tuple, _Layout | None] = {}


def _layout(key: tuple) -> _Layout | None:
    """The :class:`_Layout` of ``key`` ((name, dims, shape, type char, string length) a
    variable), the sizes as :attr:`CellRecord.sizes` and :func:`record_bytes` give them."""
    got = _LAYOUTS.get(key, False)
    if got is not False:
        return got
    sizes: dict[str, int] = {}
    for _, dims, shape, _, _ in key:
        sizes.update(zip(dims, shape, strict=True))
    planned = []
    for name, dims, shape, char, n in key:
        if char == "S":
            strdim = f"string{n}"
            if strdim in sizes and sizes[strdim] != n:
                planned = None
                break
            sizes[strdim] = n
            dims, shape = dims + (strdim,), shape + (n,)
        planned.append((name, dims, shape, char))
    got = _Layout(sizes, planned) if planned else None
    if len(_LAYOUTS) >= 1024:
        _LAYOUTS.clear()
    _LAYOUTS[key] = got
    return got


@functools.lru_cache(maxsize=1024)
def _digest_head(kind: str, shape: tuple[int, ...]) -> bytes:
    """The bytes :func:`.integrity.values_digest` hashes before an array's values."""
    return f"{kind}|{shape}|".encode()


#: int dtypes whose every value fits int32 (no range check) and those that need one
_NARROW_INTS = frozenset(np.dtype(t) for t in ("i1", "i2", "i4", "u1", "u2"))
_WIDE_INTS = frozenset(np.dtype(t) for t in ("i8", "u4"))  # exact in int64; may leave int32
_FLOAT64 = np.dtype(np.float64)


class _Plan:
    """How :func:`sealed_bytes` seals and encodes the records of one signature (each
    variable's name, dims, shape and dtype, in record order): which variables are float64,
    integers or text, their digest heads, the names in the file digest's order, and the
    :class:`_Layout` of each length of the text variables."""

    __slots__ = ("floats", "fheads", "fends", "ints", "iheads", "iends", "int8", "wide", "texts",
                 "key", "names", "layouts", "digest_text", "by_name")  # fmt: skip

    def __init__(self, sig: tuple):
        self.names = [name for name, _, _, _ in sig]
        self.floats, self.ints, self.int8, self.texts, key = [], [], [], [], []
        self.wide = False
        for i, (name, dims, shape, dtype) in enumerate(sig):
            if dtype == _FLOAT64:
                self.floats.append(i)
                char = "d"
            elif dtype in _NARROW_INTS or dtype in _WIDE_INTS:
                self.ints.append(i)
                self.wide = self.wide or dtype in _WIDE_INTS
                char = "b" if dtype == np.int8 else "i"
                if char == "b":
                    self.int8.append(i)
            else:  # str: the kind "U" (the signature admits nothing else)
                self.texts.append(i)
                char = "S"
            key.append((name, dims, shape, char))
        self.key = key
        sizes = [int(np.prod(sig[i][2], dtype=np.int64)) for i in range(len(sig))]
        # each digest's head hashed once: a copy of it costs half a new SHA-256 (1.0 us
        # against 2.2 us here, OpenSSL 3.0)
        self.fheads = [hashlib.sha256(_digest_head("f", sig[i][2])) for i in self.floats]
        self.fends = np.cumsum([8 * sizes[i] for i in self.floats]).tolist()
        self.iheads = [hashlib.sha256(_digest_head("i", sig[i][2])) for i in self.ints]
        self.iends = np.cumsum([sizes[i] for i in self.ints]).tolist()
        self.layouts: dict[tuple[int, ...], _Layout | None] = {}
        # the text of integrity.file_digest: json.dumps({"attrs": ident, "vars": digests},
        # sort_keys=True), its variables part written out once (json's own quoting of each name,
        # sorted; a digest is hex) and the identity attributes and digests filled in
        self.by_name = sorted(range(len(sig)), key=lambda i: self.names[i])
        names = [_quoted(self.names[i]).replace("%", "%%") for i in self.by_name]
        self.digest_text = '{"attrs": %s, "vars": {' + ", ".join(f'{n}: "%s"' for n in names) + "}}"

    def layout(self, lengths: tuple[int, ...]) -> _Layout | None:
        """The layout with text variables of ``lengths`` (their string dimension's size)."""
        got = self.layouts.get(lengths, False)
        if got is False:
            key = list(self.key)
            for i, n in zip(self.texts, lengths, strict=True):
                key[i] = (*key[i], n)
            for i, k in enumerate(key):
                if len(k) == 4:
                    key[i] = (*k, 0)
            got = self.layouts[lengths] = _layout(tuple(key))
        return got


_TEXT_HEAD = hashlib.sha256(b"T|()|")  # values_digest's head of one text
_EMPTY_SHA256 = hashlib.sha256()
#: record signature -> its _Plan
_PLANS: dict[tuple, _Plan] = {}


def _signature(rec: CellRecord) -> tuple | None:
    """(name, dims, shape, dtype) of each variable, data variables then coordinates; None for
    a record that :func:`sealed_bytes` leaves to the two steps (variable attributes, a dtype
    other than float64, int8-int64, uint8-uint32 and str)."""
    sig = []
    for group in (rec.data_vars, rec.coords):
        for name, v in group.items():
            a = v.values
            dt = a.dtype
            if v.attrs or not (dt == _FLOAT64 or dt in _NARROW_INTS or dt in _WIDE_INTS
                               or dt.kind == "U"):  # fmt: skip
                return None
            sig.append((name, v.dims, a.shape, dt))
    return tuple(sig)


def sealed_bytes(rec: CellRecord) -> bytes | None:
    """``record_bytes(seal_record(rec))``: the same bytes (or None), sealed and encoded with
    what the records of its signature share kept per process (:class:`_Plan`, :class:`_Layout`):
    the float64 variables canonicalised for their digests and byte-swapped for the file in one
    array, the integers widened for theirs and narrowed to int32 in another, and the file
    digest's JSON (that of :func:`.integrity.file_digest`) filled into a text made per plan.

    A record whose variables carry attributes of their own or have another dtype (objects,
    bytes, bools, float32, uint64), which already has a ``sha256`` attribute, has no variables
    or names a variable twice takes the two steps (tests/cpfw/harness/test_cell_record.py
    compares the bytes). Issue 23, rounds 6 and 7: docs/performance.md#per-cell-round-7.
    """
    attrs = _attrs(rec.attrs)
    if attrs is None:
        return None
    data_vars, coords = rec.data_vars, rec.coords
    sig = None
    if "sha256" not in attrs and (data_vars or coords) and data_vars.keys().isdisjoint(coords):
        sig = _signature(rec)
    if sig is None:
        return record_bytes(seal_record(rec))
    plan = _PLANS.get(sig)
    if plan is None:
        if len(_PLANS) >= 1024:
            _PLANS.clear()
        plan = _PLANS[sig] = _Plan(sig)
    values = [v.values for v in data_vars.values()]
    values += [v.values for v in coords.values()]
    digests: list[str] = [""] * len(values)
    datas: list[bytes] = [b""] * len(values)
    if plan.floats:  # values_digest's bytes (NaN canonicalised) and the file's (big-endian)
        flat = np.concatenate([values[i] for i in plan.floats], axis=None)
        canonical = np.where(np.isnan(flat), np.nan, flat).tobytes()
        stored = flat.astype(_F8).tobytes()
        start = 0
        for i, head, end in zip(plan.floats, plan.fheads, plan.fends, strict=True):
            h = head.copy()
            h.update(canonical[start:end])
            digests[i] = h.hexdigest()
            datas[i] = stored[start:end]
            start = end
    if plan.ints:  # values_digest's integers (their int64 bytes); the file's int32 or int8
        flat = np.concatenate([values[i] for i in plan.ints], axis=None, dtype=np.int64)
        if plan.wide and flat.size and (flat.min() < _INT32.min or flat.max() > _INT32.max):
            return None
        wide = flat.tobytes()
        stored = flat.astype(_I4).tobytes()
        start = 0
        for i, head, end in zip(plan.ints, plan.iheads, plan.iends, strict=True):
            h = head.copy()
            h.update(wide[8 * start : 8 * end])
            digests[i] = h.hexdigest()
            datas[i] = stored[4 * start : 4 * end]
            start = end
        for i in plan.int8:
            datas[i] = values[i].tobytes()
    lengths = []
    for i in plan.texts:
        a = values[i]
        if a.ndim == 0:  # one text (a cell's error): values_digest's and _chars' bytes
            b = a.item().encode("utf-8")
            n = len(b) or 1
            h = _TEXT_HEAD.copy()
            h.update(f"[{_quoted(a.item())}]".encode())
            digests[i], datas[i] = h.hexdigest(), b or b"\x00"
        else:
            digests[i] = values_digest(a)
            chars, n = _chars(a)
            datas[i] = chars.tobytes()
        lengths.append(n)
    layout = plan.layout(tuple(lengths))
    if layout is None:
        return None
    ident = {k: str(rec.attrs[k]) for k in IDENTITY_ATTRS if k in rec.attrs}
    text = plan.digest_text % (
        json.dumps(ident, sort_keys=True),
        *[digests[i] for i in plan.by_name],
    )
    h = _EMPTY_SHA256.copy()
    h.update(text.encode("utf-8"))
    attrs["sha256"] = h.hexdigest()  # file_digest's
    head = b"".join(
        [
            b"CDF\x02\x00\x00\x00\x00",
            layout.dims,
            _att_list(attrs),
            b"\x00\x00\x00\x0b",
            layout.count,
        ]
    )
    begin = len(head) + layout.meta_size
    parts = [head]
    for i, h, t, vsize in zip(layout.order, layout.heads, layout.tails, layout.vsizes, strict=True):
        parts += (h, digests[i].encode("ascii"), t, begin.to_bytes(8, "big"))
        begin += vsize
    for i, pad in zip(layout.order, layout.pads, strict=True):
        parts.append(datas[i])
        if pad:
            parts.append(pad)
    return b"".join(parts)


def write_sealed(path, rec: CellRecord, note: str = "") -> None:
    """Write ``rec`` with its checksums (those of :func:`seal_record`) to ``path`` atomically:
    the classic file of :func:`sealed_bytes`, else netCDF4 through xarray."""
    from .._fileio import write_atomic

    data = sealed_bytes(rec)
    write_atomic(path, data if data is not None else seal_record(rec).to_dataset(), note=note)


class RecordBatch(list):
    """The ``[(key, CellRecord), ...]`` of one worker task, pickled by columns.

    A worker sends its task's records back to the parent in one pickle. Numpy's own pickle of
    each record's 18 small arrays, one by one, was most of a worker's time between two tasks
    (about 9 ms of CPU for 25 small cells) and the parent's loading 3-4 ms (issue 23, round 6;
    docs/performance.md#per-cell-round-6-pool). Here the records of the same layout (variable
    names, dims, types and shapes, no variable attributes) are stacked into one array a variable,
    and unpickled as views of those arrays (each cell its own row); any other record is pickled
    as it is. Unpickling gives a plain list of the same pairs in the same order, the same
    dims, types, values (bit for bit) and attributes.
    """

    __slots__ = ()

    def __reduce__(self):
        return _batch_unpacked, (_batch_packed(self),)


def _stacking(rec: CellRecord) -> tuple | None:
    """The stacking signature of ``rec`` (None: pickle it as it is)."""
    sig = []
    for group in (rec.data_vars, rec.coords):
        for name, v in group.items():
            dt = v.values.dtype
            if v.attrs or dt.hasobject or dt.fields is not None or dt.subdtype is not None:
                return None
            sig.append((name, v.dims, dt.str, v.values.shape))
        sig.append(None)  # the end of the data variables, then of the coordinates
    return tuple(sig)


def _batch_packed(items: list) -> tuple[list, list]:
    """``items`` as ([(layout, positions, keys, attrs, columns)], [(position, key, record)])."""
    groups: dict[tuple, list[int]] = {}
    loose = []
    for i, (key, rec) in enumerate(items):
        sig = _stacking(rec)
        if sig is None:
            loose.append((i, key, rec))
        else:
            groups.setdefault(sig, []).append(i)
    packed = []
    for sig, where in groups.items():
        recs = [items[i][1] for i in where]
        rows = [[v.values for g in (r.data_vars, r.coords) for v in g.values()] for r in recs]
        columns = [np.stack(col) for col in zip(*rows, strict=True)]
        packed.append((sig, where, [items[i][0] for i in where], [r.attrs for r in recs], columns))
    return packed, loose


def _batch_unpacked(parts: tuple[list, list]) -> list:
    """The list of pairs of :func:`_batch_packed`."""
    packed, loose = parts
    n = sum(len(p[1]) for p in packed) + len(loose)
    out: list = [None] * n
    for sig, where, keys, attrs, columns in packed:
        split = sig.index(None)
        names = [e for e in sig if e is not None]
        for j, i in enumerate(where):
            made = [
                CellVar._checked(entry[1], col[j, ...], {})
                for entry, col in zip(names, columns, strict=True)
            ]
            rec = CellRecord._of(
                {e[0]: v for e, v in zip(names[:split], made[:split], strict=True)},
                {e[0]: v for e, v in zip(names[split:], made[split:], strict=True)},
                attrs[j],
            )
            out[i] = (keys[j], rec)
    for i, key, rec in loose:
        out[i] = (key, rec)
    return out
