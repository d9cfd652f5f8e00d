"""Checksums of the files an experiment writes, checked by every reader (docs/architecture.md#storage).

:func:`seal` stores a SHA-256 of each variable's values in that variable's ``sha256`` attribute
and one of the whole file (its cell key, spec hash and every variable's digest) in the Dataset's
``sha256`` attribute; :func:`verify` recomputes them. A cell file or ``results.nc`` whose digest
does not match (a flipped bit, a hand edit, a file of another cpfw version without checksums) is
not trusted: resume recomputes the cell, :func:`cpfw.load_estimates` leaves it out with a
:class:`~cpfw.errors.StorageWarning`, and :func:`cpfw.load` refuses ``results.nc`` naming it.

The digests are of the values as xarray reads them back (NaN canonicalised), so they survive the
netCDF round trip.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import xarray as xr

__all__ = ["seal", "verify", "values_digest", "file_digest", "IDENTITY_ATTRS"]

#: Dataset attributes covered by the file digest (those present).
IDENTITY_ATTRS = ("label", "run", "model_point", "filter_point", "spec_hash", "cell", "spec")


_NAN = np.array(np.nan).tobytes()  # the canonical NaN's bytes (np.where(isnan, nan, a))


def values_digest(values: np.ndarray) -> str:
    """SHA-256 (hex) of an array's kind, shape and values; NaN canonicalised, text by its items."""
    a = values if type(values) is np.ndarray else np.asarray(values)
    kind = a.dtype.kind
    # (tobytes gives the C-order bytes of any layout, as of a contiguous copy)
    if kind == "f":
        a = a.astype(np.float64, copy=False)
        if a.ndim == 0:  # a scalar without the two ufunc calls (a third of a small cell's digests)
            data = _NAN if a.item() != a.item() else a.tobytes()
        else:
            data = np.where(np.isnan(a), np.nan, a).tobytes()
    elif kind in "OUS":  # text, however netCDF stores it
        kind, data = "T", json.dumps([str(v) for v in a.ravel().tolist()]).encode("utf-8")
    elif kind in "biu":  # bools come back as int8 and vice versa: compare the integers
        kind, data = "i", a.astype(np.int64, copy=False).tobytes()
    else:  # complex, datetimes: their bytes
        data = a.tobytes()
    h = hashlib.sha256(f"{kind}|{a.shape}|".encode())
    h.update(data)
    return h.hexdigest()


def file_digest(attrs: dict, digests: dict[str, str]) -> str:
    """SHA-256 (hex) of a file: its identity attributes (``attrs``, those of IDENTITY_ATTRS
    present) and every variable's digest (``digests``, name -> hex)."""
    ident = {k: str(attrs[k]) for k in IDENTITY_ATTRS if k in attrs}
    text = json.dumps({"attrs": ident, "vars": digests}, sort_keys=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _file_digest(ds: xr.Dataset, digests: dict[str, str]) -> str:
    return file_digest(ds.attrs, digests)


def _names(ds: xr.Dataset) -> list[str]:
    return sorted(str(v) for v in (*ds.data_vars, *ds.coords))


def seal(ds: xr.Dataset) -> xr.Dataset:
    """A shallow copy of ``ds`` with the ``sha256`` attributes of every variable and of the file."""
    ds = ds.copy(deep=False)  # new Variable objects with copies of their attrs
    digests = {}
    for name in _names(ds):
        var = ds.variables[name]  # set in place: one merge per variable cost ~5 ms a cell
        d = values_digest(var.values)
        var.attrs["sha256"] = d
        digests[name] = d
    ds.attrs = {**ds.attrs, "sha256": _file_digest(ds, digests)}
    return ds


def verify(ds: xr.Dataset, names: list[str] | None = None) -> str:
    """ "" when the digests of ``ds`` (the variables ``names``, default all, and the file's) match
    its values, else the reason (loads the values checked)."""
    if "sha256" not in ds.attrs:
        return "it has no checksum (written by another program or an older cpfw)"
    digests = {}
    for name in _names(ds):
        stored = ds[name].attrs.get("sha256")
        if stored is None:
            return f"its variable {name!r} has no checksum"
        digests[name] = stored
        if names is None or name in names:
            if values_digest(ds[name].values) != stored:
                return f"its variable {name!r} does not match its checksum (the file was changed)"
    if _file_digest(ds, digests) != ds.attrs["sha256"]:
        return "its attributes or variables do not match its checksum (the file was changed)"
    return ""
