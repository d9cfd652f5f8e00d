"""Files written by cpfw: atomic writes, and operating-system errors turned into one clear line.

Every file cpfw writes (a cell file, ``spec.json``, ``results.nc``, ``cpfw simulate --out``) is
written to a temporary name in the destination folder and then renamed onto its name, so a reader
sees the old file or the complete new one, never a partial file. A destination that exists and is
not a regular file is never replaced: a character device or a FIFO (``/dev/null``, a named pipe)
is written through, anything else (a socket, a block device) is refused. An operating-system error becomes
a :class:`~cpfw.errors.StorageError` that names the path and says what to do, e.g. ``no space left
on device: results/cells/CPF__run0003.nc (free some space and run again; finished cells are
kept)`` (docs/architecture.md#storage).
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .errors import ParameterError, StorageError

__all__ = ["os_error_reason", "storage_error", "write_atomic", "ensure_dir"]

_WHAT = {
    errno.ENOSPC: ("no space left on device", "free some space and run again"),
    errno.EDQUOT: ("disk quota exceeded", "free some space and run again"),
    errno.EROFS: ("read-only file system", "choose a writable output folder"),
    errno.EACCES: ("permission denied", "choose a writable output folder"),
    errno.EPERM: ("operation not permitted", "choose a writable output folder"),
    errno.ENOTDIR: ("a part of the path is a file, not a folder", "choose another path"),
    errno.EISDIR: ("is a folder, not a file", "choose a file name"),
    errno.ENOENT: ("no such file or folder", "check the path (create its folder first)"),
    errno.ENAMETOOLONG: ("file name too long", "shorten the path"),
}


def os_error_reason(exc: OSError) -> tuple[str, str]:
    """(what went wrong, what to do) for an OSError, e.g. ("no space left on device", "free ...")."""
    return _WHAT.get(exc.errno, (exc.strerror or str(exc) or type(exc).__name__, ""))


def storage_error(exc: OSError, path: str | Path, note: str = "") -> StorageError:
    """A one-line :class:`StorageError` for ``exc`` raised while touching ``path``.

    ``note`` is appended to the advice (e.g. "finished cells are kept").
    """
    if isinstance(exc, StorageError):
        return exc
    what, advice = os_error_reason(exc)
    advice = "; ".join(a for a in (advice, note) if a)
    err = StorageError(f"{what}: {path}" + (f" ({advice})" if advice else ""))
    err.errno = exc.errno
    return err


def _disk_full(folder: Path, margin: int = 1 << 20) -> bool:
    """Less than ``margin`` bytes free under ``folder`` (False when that cannot be told)."""
    import shutil

    try:
        return shutil.disk_usage(folder).free < margin
    except OSError:
        return False


def ensure_dir(path: str | Path, note: str = "") -> Path:
    """Create the output folder ``path`` (and its parents).

    A file in the way (``path`` itself or one of its parents) is a usage error,
    :class:`ParameterError` on ``out``; an OS error is a :class:`StorageError` naming the path.
    """
    path = Path(path)
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                raise ParameterError(
                    "out", f"{p} exists and is not a folder (choose another output folder)"
                )
            break
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise storage_error(exc, path, note) from exc
    return path


@contextlib.contextmanager
def _local_write_lock() -> Iterator[None]:
    """Let xarray lock a netCDF write with a lock of this process, not of a dask scheduler.

    xarray takes its write lock from the active dask scheduler: with a ``distributed.Client``
    active (``cpfw run --executor dask``, in its workers too) that is a lock held on the scheduler,
    many round trips a file (139-174 ms for a 15 KB cell file against 10.7 ms without a Client,
    issue 23). A temporary file of this process is written by this process alone, so the local
    (threaded) scheduler's lock is enough; dask's configuration is untouched when dask is not
    imported (then no Client exists).
    """
    dask = sys.modules.get("dask")
    if dask is None or not hasattr(dask, "config"):
        yield
        return
    with dask.config.set(scheduler="synchronous"):
        yield


def _special_kind(path: Path) -> str | None:
    """None for a new path or a regular file (through symlinks); else what ``path`` is."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISCHR(mode):
        return "character device"
    if stat.S_ISFIFO(mode):
        return "FIFO"
    if stat.S_ISDIR(mode):
        return "folder"
    if stat.S_ISBLK(mode):
        return "block device"
    if stat.S_ISSOCK(mode):
        return "socket"
    return "special file"


def _payload_bytes(payload: bytes | Any) -> bytes:
    """The bytes of ``payload`` (a Dataset is written as netCDF4 in a private temporary folder)."""
    if isinstance(payload, bytes | bytearray):
        return bytes(payload)
    with tempfile.TemporaryDirectory(prefix="cpfw-") as d:
        tmp = Path(d) / "payload.nc"
        with _local_write_lock():
            payload.to_netcdf(tmp, engine="netcdf4")
        return tmp.read_bytes()


def _write_through(path: Path, payload: bytes | Any, kind: str, note: str) -> None:
    """Write into an existing character device or FIFO in place (never replace the node)."""
    if kind not in ("character device", "FIFO"):
        err = StorageError(
            f"{path} is a {kind}, not a regular file: cpfw writes regular files, character "
            "devices and FIFOs only (choose a file name)"
        )
        err.errno = errno.EISDIR if kind == "folder" else errno.EINVAL
        raise err
    try:
        data = _payload_bytes(payload)
        with open(path, "wb", buffering=0) as f:
            view = memoryview(data)
            while view:
                n = f.write(view)
                view = view[n:]
    except OSError as exc:
        raise storage_error(exc, path, note) from exc


def write_atomic(path: str | Path, payload: bytes | Any, note: str = "") -> None:
    """Write ``payload`` (bytes, or an ``xarray.Dataset`` as netCDF4) to ``path`` atomically.

    The data go to ``.<name>.tmp-<pid>`` in the same folder, which is then renamed onto ``path``;
    the temporary file is removed on any error. An existing character device or FIFO is written
    through instead (it is never replaced), any other non-regular ``path`` is a StorageError. An OS error (disk full, read-only folder) is a
    :class:`StorageError` naming ``path``; ``path`` itself is untouched by a failed write.
    """
    path = Path(path)
    kind = _special_kind(path)
    if kind is not None:
        _write_through(path, payload, kind, note)
        return
    # plain os calls: a small cell file's Path methods and the unlink of a renamed temporary
    # file cost twice the system calls themselves (issue 23)
    folder, name = os.path.split(os.fspath(path))
    tmp = os.path.join(folder, f".{name[:200]}.tmp-{os.getpid()}")
    renamed = False
    try:
        if isinstance(payload, bytes | bytearray):
            _write_new(tmp, payload)
        else:
            with _local_write_lock():
                payload.to_netcdf(tmp, engine="netcdf4")
        os.replace(tmp, path)
        renamed = True
    except OSError as exc:
        if exc.errno in (errno.EACCES, errno.EPERM) and _disk_full(path.parent):
            # netCDF/HDF5 report a file it could not create on a full disk as EACCES
            raise storage_error(OSError(errno.ENOSPC, "no space"), path, note) from exc
        raise storage_error(exc, path, note) from exc
    except RuntimeError as exc:  # the netCDF/HDF5 library reports a full disk as "HDF error"
        if _disk_full(path.parent):
            raise storage_error(OSError(errno.ENOSPC, "no space"), path, note) from exc
        raise StorageError(f"cannot write {path} ({exc})" + (f" ({note})" if note else "")) from exc
    finally:
        if not renamed:
            try:
                os.unlink(tmp)
            except OSError:
                pass


_NEW_FILE = (
    os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
)


def _write_new(path: str, data: bytes | bytearray) -> None:
    """Write ``data`` to ``path`` (created or truncated), as ``Path.write_bytes`` does."""
    fd = os.open(path, _NEW_FILE, 0o666)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view) :]
    finally:
        os.close(fd)
