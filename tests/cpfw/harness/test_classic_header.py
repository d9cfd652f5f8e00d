"""The classic netCDF header check (cpfw.harness.classic_header): valid files of every shape
pass, counts that cannot fit the file are named, and read_cell refuses such a file before the
netCDF library reads it (a flipped sign bit in an attribute's value count cost libnetcdf
40-80 s a file)."""

from __future__ import annotations

import struct

import numpy as np
import pytest
import xarray as xr
from scipy.io import netcdf_file

import cpfw
from cpfw.harness import cell_keys, load_spec
from cpfw.harness import classic_header as ch
from cpfw.harness.classic_header import bytes_problem, header_problem
from cpfw.harness.store import cell_path, read_cell

SPEC = {
    "seed": 1,
    "n_runs": 1,
    "model": {"name": "ornstein_uhlenbeck", "n_obs": 3},
    "filters": {"pf": {"filter": "bootstrap", "N": 10}},
    "output": {"keep": "estimates"},
}


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    out = tmp_path_factory.mktemp("exp")
    cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
    spec = load_spec(SPEC)
    key = cell_keys(spec)[0]
    return spec, key, cell_path(out, spec, key)


def _scipy_file(path, version):
    """A classic file with a record dimension, a scalar, and attributes of all six types."""
    with netcdf_file(path, "w", version=version) as f:
        f.createDimension("time", None)
        f.createDimension("x", 3)
        f.title = "a title"
        f.count = np.int32(7)
        f.scale = 2.5
        v = f.createVariable("v", "d", ("time", "x"))
        v[:] = np.arange(12.0).reshape(4, 3)
        v.units = "m"
        v.flags = np.array([1, 2], dtype="b")
        v.small = np.array([3, -4], dtype=">i2")
        v.ratio = np.array([0.5], dtype=">f4")
        s = f.createVariable("s", "i", ())
        s.data[...] = 5
        f.createVariable("c", "c", ("x",))[:] = np.array(list("abc"), dtype="S1")


@pytest.mark.parametrize("version", [1, 2])
def test_valid_classic_files_pass(tmp_path, version):
    path = tmp_path / "f.nc"
    _scipy_file(path, version)
    assert path.read_bytes()[:4] == b"CDF" + bytes([version])
    assert header_problem(path) == ""


def test_the_harness_cell_files_pass_and_other_formats_are_left_to_their_library(cell, tmp_path):
    spec, key, path = cell
    assert path.read_bytes()[:4] == b"CDF\x02"  # cells are written as classic files
    assert header_problem(path) == ""
    h5 = tmp_path / "h.nc"
    xr.Dataset({"a": ("x", np.arange(3.0))}).to_netcdf(h5, engine="netcdf4")
    assert header_problem(h5) == ""  # HDF5: the HDF5 library's own checks
    assert header_problem(tmp_path / "missing.nc") == ""  # the reader says why


def test_a_header_longer_than_what_is_read_is_not_refused(cell, monkeypatch):
    _, _, path = cell
    monkeypatch.setattr(ch, "HEAD_BYTES", 64)  # the header runs past the bytes read
    assert header_problem(path) == ""


def test_a_negative_attribute_value_count_is_named(tmp_path):
    # magic, numrecs, no dimensions (8 zero bytes), NC_ATTRIBUTE, one attribute: name "a",
    # NC_CHAR, its value count at byte 36, "xyz"; no variables
    head = b"CDF\x01" + bytes(4) + bytes(8) + struct.pack(">ii", 12, 1)
    head += struct.pack(">i", 1) + b"a\x00\x00\x00" + struct.pack(">i", 2)
    good = head + struct.pack(">i", 3) + b"xyz\x00" + bytes(8)
    path = tmp_path / "a.nc"
    path.write_bytes(good)
    assert header_problem(path) == ""
    with netcdf_file(path, "r") as f:  # an independent reader agrees it is a valid file
        assert f._attributes["a"] == b"xyz"
    bad = bytearray(good)
    bad[36] ^= 0x80
    assert "attribute value count -2147483645 at byte 36" in bytes_problem(bytes(bad))
    bad = bytearray(good)
    bad[32] ^= 0x80
    assert "a global attribute has the type -2147483646 at byte 32" in bytes_problem(bytes(bad))
    bad = bytearray(good)
    bad[38] = 0x7F  # a count that fits no file of this size
    assert "cannot fit the file" in bytes_problem(bytes(bad))
    # truncated inside the header: a count past the end, or the end inside a field
    assert "attribute count 1 at byte 20 cannot fit" in bytes_problem(good[:30])
    assert "ends past the file's 22 bytes" in bytes_problem(good[:22])


def test_sign_bit_flips_in_a_cell_file_are_named_and_refused_at_once(cell, tmp_path):
    """The sign bit of each 4-byte field of a cell file flipped: the check never raises, it
    names the flips of counts, and read_cell refuses a file it names with that reason (the
    rest is left to the checksums: tests/cpfw/harness/test_harness_integrity.py)."""
    spec, key, path = cell
    data = path.read_bytes()
    named = []
    for pos in range(8, len(data), 4):
        flipped = bytearray(data)
        flipped[pos] ^= 0x80
        problem = bytes_problem(bytes(flipped))
        if problem:
            named.append((pos, bytes(flipped), problem))
    # every name length, attribute count and attribute value count of the header has one
    kinds = {p.split(" count")[0].removeprefix("its ") for _, _, p in named}
    assert {"variable attribute value", "global attribute value", "variable name length"} <= kinds
    f = tmp_path / path.name
    for _, flipped, problem in named[::10]:
        f.write_bytes(flipped)
        m, reason = read_cell(f, spec, key)
        assert m is None and reason == f"its netCDF header is damaged ({problem})"
