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
import struct
from collections.abc import Iterable, Iterator, Mapping
from typing import Any

import numpy as np

from .integrity import file_digest, values_digest

__all__ = ["CellVar", "CellRecord", "seal_record", "record_bytes", "write_record"]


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
