"""No special file is replaced by a write (issue 25, item 2).

``cpfw simulate --out /dev/null`` run as root replaced the device node with a regular file (the
atomic rename). Property: for any payload, a character device or a FIFO at the destination is
written through and is still the same node afterwards; a socket is refused; a full device reads
"no space left on device". The tests use private device nodes (``os.mknod`` in a temporary
folder, the numbers of /dev/null and /dev/full), never the system's.
"""

from __future__ import annotations

import os
import socket
import stat
import threading

import numpy as np
import pytest
import xarray as xr
from hypothesis import given, settings
from hypothesis import strategies as st

from cpfw._fileio import write_atomic
from cpfw.cli import main
from cpfw.errors import StorageError

NULL, FULL = os.makedev(1, 3), os.makedev(1, 7)
can_mknod = os.geteuid() == 0 and hasattr(os, "mknod")


def _node(path, dev):
    os.mknod(path, 0o666 | stat.S_IFCHR, dev)
    return os.stat(path)


def _same_node(path, before):
    after = os.stat(path)
    return (
        stat.S_ISCHR(after.st_mode)
        and after.st_rdev == before.st_rdev
        and after.st_ino == before.st_ino
    )


payloads = st.binary(max_size=5000) | st.integers(1, 20).map(
    lambda n: xr.Dataset({"x": ("t", np.arange(float(n)))})
)


@pytest.mark.skipif(not can_mknod, reason="making a device node needs root")
@settings(max_examples=15, deadline=None)
@given(payload=payloads)
def test_a_character_device_is_written_through_not_replaced(tmp_path_factory, payload):
    d = tmp_path_factory.mktemp("dev")
    before = _node(d / "null", NULL)
    write_atomic(d / "null", payload)
    assert _same_node(d / "null", before)
    assert sorted(p.name for p in d.iterdir()) == ["null"]  # no temporary file left either


@settings(max_examples=15, deadline=None)
@given(payload=st.binary(max_size=200_000))
def test_a_fifo_receives_the_bytes_and_stays_a_fifo(tmp_path_factory, payload):
    d = tmp_path_factory.mktemp("fifo")
    fifo = d / "pipe"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(open(fifo, "rb").read()), daemon=True)
    reader.start()
    write_atomic(fifo, payload)
    reader.join(10)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert got == [payload]


@pytest.mark.skipif(not can_mknod, reason="making a device node needs root")
def test_a_full_device_says_no_space_and_stays_a_device(tmp_path):
    before = _node(tmp_path / "full", FULL)
    with pytest.raises(StorageError, match="no space left on device"):
        write_atomic(tmp_path / "full", b"x" * 10)
    assert _same_node(tmp_path / "full", before)


def test_a_socket_is_refused_and_kept(tmp_path):
    path = tmp_path / "sock"
    s = socket.socket(socket.AF_UNIX)
    try:
        s.bind(str(path))
        with pytest.raises(StorageError, match="socket, not a regular file"):
            write_atomic(path, b"data")
        assert stat.S_ISSOCK(os.stat(path).st_mode)
    finally:
        s.close()


@pytest.mark.skipif(not can_mknod, reason="making a device node needs root")
def test_cpfw_simulate_out_a_device_keeps_the_device(tmp_path, capsys):
    before = _node(tmp_path / "null", NULL)
    rc = main(
        [
            "simulate",
            "--model",
            "ornstein_uhlenbeck",
            "--seed",
            "0",
            "--out",
            str(tmp_path / "null"),
        ]
    )
    assert rc == 0, capsys.readouterr().err
    assert _same_node(tmp_path / "null", before)
