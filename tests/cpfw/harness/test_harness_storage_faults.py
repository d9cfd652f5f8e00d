"""Storage faults (docs/architecture.md#storage): damaged cell files, corrupt spec.json and
results.nc, a full disk, a read-only or misplaced --out, two runs on one directory, a stale lock,
and spec content that tries to place files outside --out.

In every scenario the finished cells on disk are checked: untouched ones keep their bytes and
mtime, recomputed ones give the same numbers.
"""

import errno
import hashlib
import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import cpfw
from cpfw import _fileio
from cpfw.errors import LockedError, StorageError, StorageWarning
from cpfw.harness import last_summary, open_cell
from cpfw.harness.lock import LOCK_NAME, DirLock
from cpfw.harness.store import read_metrics

SPEC = {
    "seed": 3,
    "n_runs": 3,
    "model": {"name": "lorenz96", "d_x": 8, "n_obs": 3},
    "filters": {"pf": {"filter": "bootstrap", "N": 10}},
}


def snapshot(cells_dir):
    return {
        p.name: (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
        for p in sorted(cells_dir.glob("*.nc"))
    }


def nmse_of(path):
    return float(read_metrics(path)["nmse"])


@pytest.fixture
def done(tmp_path):
    """A finished experiment directory: (out, snapshot of its 3 cells, nmse by file name)."""
    out = tmp_path / "out"
    cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
    cells = out / "cells"
    snap = snapshot(cells)
    assert len(snap) == 3
    return out, snap, {n: nmse_of(cells / n) for n in snap}


def assert_intact(out, snap, nmse, damaged=()):
    """Untouched cells keep bytes and mtime; damaged ones were recomputed to the same numbers."""
    now = snapshot(out / "cells")
    assert set(now) == set(snap)
    for name in snap:
        if name in damaged:
            assert nmse_of(out / "cells" / name) == pytest.approx(nmse[name], rel=0, abs=0)
        else:
            assert now[name] == snap[name], name
    assert not [p for p in (out / "cells").iterdir() if p.name.startswith(".")]  # no temp file


def rerun_warns(out, match):
    with pytest.warns(StorageWarning, match=match) as rec:
        cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
    return rec


# -- damaged cell files: recomputed with a warning naming the file ------------------------------


@pytest.mark.parametrize(
    "damage",
    [
        pytest.param(
            lambda p, other: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]), id="truncated"
        ),
        pytest.param(lambda p, other: p.write_bytes(b""), id="empty"),
        pytest.param(
            lambda p, other: p.write_bytes(b"\x89HDF\r\n\x1a\n" + os.urandom(4000)), id="corrupt"
        ),
        pytest.param(lambda p, other: p.write_bytes(other.read_bytes()), id="swapped"),
    ],
)
def test_damaged_cell_is_recomputed_with_a_warning(done, damage):
    out, snap, nmse = done
    names = sorted(snap)
    victim, other = out / "cells" / names[1], out / "cells" / names[0]
    assert nmse[names[0]] != nmse[names[1]]  # a swap would change the numbers
    damage(victim, other)
    rec = rerun_warns(out, "not trusted")
    assert len(rec) == 1 and str(victim) in str(rec[0].message)
    assert last_summary["computed"] == 1 and last_summary["skipped"] == 2
    assert_intact(out, snap, nmse, damaged={victim.name})
    res = cpfw.load(out)
    assert sorted(res["nmse"].values.ravel()) == sorted(nmse.values())


def test_cell_of_another_spec_is_recomputed(done, tmp_path):
    # same cell key, other seed: a valid file whose spec hash is not this spec's
    out, snap, nmse = done
    other = tmp_path / "other"
    cpfw.compare({**SPEC, "seed": 4}, out=other, executor="serial", quiet=True)
    name = sorted(snap)[2]
    (out / "cells" / name).write_bytes((other / "cells" / name).read_bytes())
    rec = rerun_warns(out, "spec hash")
    assert name in str(rec[0].message)
    assert_intact(out, snap, nmse, damaged={name})


def test_open_cell_refuses_a_swapped_cell(done):
    out, snap, _ = done
    a, b = (out / "cells" / n for n in sorted(snap)[:2])
    b.write_bytes(a.read_bytes())
    run = int(xr.open_dataset(b).attrs["run"])  # the run recorded inside: not the file's own
    with pytest.raises(StorageError, match="records the cell"):
        open_cell(out, "pf", run=1 - run if run < 2 else 0)


# -- corrupt spec.json and results.nc: one line saying what to do ---------------------------------


def test_corrupt_spec_json_is_one_line_with_advice(done):
    out, snap, nmse = done
    (out / "spec.json").write_text('{"spec": {"seed": 3, "n_r')
    with pytest.raises(StorageError) as info:
        cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
    msg = str(info.value)
    assert "\n" not in msg and str(out / "spec.json") in msg and "corrupt" in msg
    assert "delete it" in msg
    assert_intact(out, snap, nmse)
    (out / "spec.json").unlink()  # the advice: every cell is checked against the spec hash
    cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
    assert last_summary["computed"] == 0 and last_summary["skipped"] == 3
    assert_intact(out, snap, nmse)


def test_corrupt_results_nc_is_one_line_and_a_rerun_rebuilds_it(done):
    out, snap, nmse = done
    good = cpfw.load(out)
    results = out / "results.nc"
    results.write_bytes(results.read_bytes()[:100])
    with pytest.raises(StorageError) as info:
        cpfw.load(out)
    msg = str(info.value)
    assert "\n" not in msg and str(results) in msg and "cpfw run" in msg
    cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
    assert last_summary["computed"] == 0
    assert np.array_equal(cpfw.load(out)["nmse"].values, good["nmse"].values)
    assert_intact(out, snap, nmse)


# -- full disk, read-only --out, --out in the wrong place -----------------------------------------


def _failing_to_netcdf(monkeypatch, err, after):
    """Netcdf writes fail after ``after`` of them: xarray's (results.nc, a netCDF4 cell) and the
    classic cell files' bytes (cells/.*.tmp-*), each leaving a partial temporary file."""
    calls = {"n": 0}
    real = xr.Dataset.to_netcdf
    real_bytes = _fileio._write_new

    def fail(path):
        calls["n"] += 1
        if calls["n"] > after:
            # a partial temporary file, then the error, as a full disk does
            with open(path, "wb") as f:
                f.write(b"CDF partial")
            raise OSError(err, os.strerror(err))

    def to_netcdf(self, path=None, *args, **kwargs):
        fail(path)
        return real(self, path, *args, **kwargs)

    def write_bytes(path, data):
        if Path(path).parent.name == "cells":  # a cell file's temporary name
            fail(path)
        return real_bytes(path, data)

    monkeypatch.setattr(xr.Dataset, "to_netcdf", to_netcdf)
    monkeypatch.setattr(_fileio, "_write_new", write_bytes)


def test_disk_full_during_a_cell_write(tmp_path, monkeypatch):
    out = tmp_path / "out"
    _failing_to_netcdf(monkeypatch, errno.ENOSPC, after=2)
    with pytest.raises(StorageError) as info:
        cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
    msg = str(info.value)
    assert msg.startswith("no space left on device: ") and str(out / "cells") in msg
    assert "finished cells are kept" in msg and "\n" not in msg
    snap = snapshot(out / "cells")
    assert len(snap) == 2 and not (out / "results.nc").exists()
    assert not list((out / "cells").glob(".*"))  # the partial temporary file is gone
    monkeypatch.undo()
    cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
    assert last_summary["computed"] == 1 and last_summary["skipped"] == 2
    now = snapshot(out / "cells")
    assert all(now[n] == snap[n] for n in snap)


def test_disk_full_reported_by_the_hdf5_library(tmp_path, monkeypatch):
    # netCDF4 reports a full disk as a RuntimeError ("NetCDF: HDF error"), not an OSError; a
    # cell that the classic format cannot hold exactly is written as netCDF4 (record_bytes None)
    import shutil

    from cpfw.harness import record

    out = tmp_path / "out"
    monkeypatch.setattr(record, "record_bytes", lambda rec: None)
    monkeypatch.setattr(record, "sealed_bytes", lambda rec: None)

    def to_netcdf(self, path=None, *args, **kwargs):
        raise RuntimeError("NetCDF: HDF error")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", to_netcdf)
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage._replace(free=0))
    with pytest.raises(StorageError, match=r"^no space left on device: .*cells"):
        cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage)
    with pytest.raises(StorageError, match=r"^cannot write .*NetCDF: HDF error"):
        cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
    assert not list((out / "cells").iterdir())


def test_disk_full_while_writing_results_keeps_every_cell(done, monkeypatch):
    out, snap, nmse = done
    (out / "results.nc").unlink()
    _failing_to_netcdf(monkeypatch, errno.ENOSPC, after=0)
    with pytest.raises(StorageError, match=r"^no space left on device: .*results\.nc"):
        cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
    assert not (out / "results.nc").exists()
    assert_intact(out, snap, nmse)


@pytest.mark.parametrize(
    ("err", "text"), [(errno.EROFS, "read-only file system"), (errno.EACCES, "permission denied")]
)
def test_read_only_out(done, monkeypatch, err, text):
    # root ignores chmod, so the file system's refusal is injected at the rename
    out, snap, nmse = done
    (out / "cells" / sorted(snap)[0]).unlink()
    del snap[sorted(snap)[0]]

    def replace(src, dst):
        raise OSError(err, os.strerror(err), str(dst))

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(StorageError) as info:
        cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
    msg = str(info.value)
    assert msg.startswith(f"{text}: {out}") and "writable" in msg
    now = snapshot(out / "cells")
    assert now == snap  # nothing lost, nothing half-written
    assert not list((out / "cells").glob(".*"))


def test_read_only_out_folder_cannot_be_created(tmp_path, monkeypatch):
    from pathlib import Path

    def mkdir(self, *args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(self))

    monkeypatch.setattr(Path, "mkdir", mkdir)
    with pytest.raises(StorageError, match="read-only file system: .*new"):
        cpfw.compare(SPEC, out=tmp_path / "new", executor="serial", quiet=True)


def test_out_naming_a_file_or_below_a_file(tmp_path):
    f = tmp_path / "data.nc"
    f.write_bytes(b"keep me")
    # a usage error (exit 2 on the command line), raised before any work
    with pytest.raises(cpfw.ParameterError, match=f"out: {f} exists and is not a folder"):
        cpfw.compare(SPEC, out=f, executor="serial", quiet=True)
    with pytest.raises(cpfw.ParameterError, match="not a folder") as info:
        cpfw.compare(SPEC, out=f / "sub", executor="serial", quiet=True)
    assert str(f) in str(info.value)
    assert f.read_bytes() == b"keep me"


def test_simulate_out_into_a_missing_folder_is_refused(tmp_path):
    from cpfw.cli import main

    target = tmp_path / "no_such_dir" / "data.nc"
    with pytest.raises(StorageError, match="does not exist: create it first"):
        from cpfw.cli import _write_netcdf

        _write_netcdf(xr.Dataset({"a": 1}), str(target))
    status = main(
        [
            "simulate",
            "--model",
            "lorenz96",
            "--param",
            "d_x=8",
            "--param",
            "n_obs=2",
            "--out",
            str(target),
        ]
    )
    assert status != 0 and not target.parent.exists()
    ok = tmp_path / "data.nc"
    assert (
        main(
            [
                "simulate",
                "--model",
                "lorenz96",
                "--param",
                "d_x=8",
                "--param",
                "n_obs=2",
                "--out",
                str(ok),
            ]
        )
        == 0
    )
    assert xr.open_dataset(ok)["truth"].shape[1] == 8


# -- locks: one run per --out; a dead run's lock is taken over ------------------------------------

HOLD = """
import sys, time
from cpfw.harness.lock import DirLock
DirLock(sys.argv[1]).acquire()
print("locked", flush=True)
time.sleep(120)
"""


def _hold_lock(out):
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(out)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_second_run_on_one_out_is_refused_then_a_dead_holder_is_taken_over(done):
    out, snap, nmse = done
    holder = _hold_lock(out)
    try:
        with pytest.raises(LockedError) as info:
            cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
        msg = str(info.value)
        assert f"pid {holder.pid}" in msg and str(out / LOCK_NAME) in msg and "\n" not in msg
        assert_intact(out, snap, nmse)
    finally:
        holder.kill()  # kill -9: its lock file stays, naming a dead pid
        holder.wait()
    assert json.loads((out / LOCK_NAME).read_text())["pid"] == holder.pid
    cpfw.compare(SPEC, out=out, executor="serial", quiet=True)  # the stale lock is taken over
    assert last_summary["skipped"] == 3
    assert_intact(out, snap, nmse)


def test_cli_run_refused_while_locked(done, tmp_path):
    out, snap, nmse = done
    spec = tmp_path / "spec.toml"
    spec.write_text(
        textwrap.dedent(
            """\
            seed = 3
            n_runs = 3
            [model]
            name = "lorenz96"
            d_x = 8
            n_obs = 3
            [filters.pf]
            filter = "bootstrap"
            N = 10
            """
        )
    )
    holder = _hold_lock(out)
    try:
        res = subprocess.run(
            [
                sys.executable,
                "-m",
                "cpfw.cli",
                "run",
                str(spec),
                "--out",
                str(out),
                "--executor",
                "serial",
                "--quiet",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        holder.kill()
        holder.wait()
    assert res.returncode != 0
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and f"pid {holder.pid}" in lines[0] and "in use" in lines[0], res.stderr
    assert_intact(out, snap, nmse)


def test_stale_lock_file_of_a_dead_process_is_taken_over(done):
    out, snap, nmse = done
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (out / LOCK_NAME).write_text(json.dumps({"pid": dead.pid, "host": os.uname().nodename}))
    cpfw.compare(SPEC, out=out, executor="serial", quiet=True)
    assert last_summary["skipped"] == 3
    assert_intact(out, snap, nmse)
    with DirLock(out):  # and it is free again afterwards
        pass


# -- no file outside --out -------------------------------------------------------------------------

KWARGS_PLUGIN = """
import cpfw
from cpfw import _fileio
from cpfw.particle import ParticleFilter
from cpfw.protocols import PluginSpec


def kwargs_filter(model, N=10, rng=0, **options):
    return ParticleFilter(model, N=N, rng=rng)


@cpfw.hookimpl
def cpfw_filters():
    return [PluginSpec("kwargs_test_filter", kwargs_filter, "takes any keyword (tests)")]
"""


def _all_files(root):
    return {p for p in root.rglob("*") if p.is_file()}


def _plugin(tmp_path, monkeypatch):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "cpfw_test_kwargs_plugin.py").write_text(KWARGS_PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path / "pkg"))


def _escape_spec(filters):
    return {
        "seed": 1,
        "n_runs": 1,
        "plugins": ["cpfw_test_kwargs_plugin"],
        "model": {"name": "lorenz96", "d_x": 8, "n_obs": 3},
        "filters": filters,
    }


@pytest.mark.parametrize("key", ["../../../../X", "..", "X\\..\\..", "a b", ".hidden", "é"])
def test_a_sweep_key_that_is_no_name_is_refused_before_any_file(tmp_path, monkeypatch, key):
    _plugin(tmp_path, monkeypatch)
    out = tmp_path / "a" / "b" / "c" / "out"
    spec = _escape_spec({"esc": {"filter": "kwargs_test_filter", "N": 10, key: [1, 2]}})
    before = _all_files(tmp_path)
    with pytest.raises(cpfw.harness.SpecError) as info:
        cpfw.compare(spec, out=out, executor="serial", quiet=True)
    assert info.value.parameter == f"filters.esc.{key}" and "identifier" in str(info.value)
    assert _all_files(tmp_path) == before and not (tmp_path / "a").exists()


def test_spec_content_cannot_place_a_file_outside_out(tmp_path, monkeypatch):
    _plugin(tmp_path, monkeypatch)
    out = tmp_path / "a" / "b" / "c" / "out"
    long_label = "L" * 300
    # a non-swept option whose name is a path goes to the filter and names no file
    spec = _escape_spec(
        {
            "esc": {"filter": "kwargs_test_filter", "N": 10, "../../../../X": 1, "k": [1, 2]},
            long_label: {"filter": "bootstrap", "N": 10},
        }
    )
    before = _all_files(tmp_path)
    written = []
    real = os.replace

    def spy(src, dst):
        written.append((Path(src), Path(dst)))
        return real(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    res = cpfw.compare(spec, out=out, executor="serial", quiet=True)
    assert int(res["failed"].sum()) == 0
    new = _all_files(tmp_path) - before
    outside = [p for p in new if out.resolve() not in p.resolve().parents]
    assert not outside, outside
    cells = sorted((out / "cells").iterdir())
    assert len(cells) == 3 and all(len(p.name) <= 120 and "\\" not in p.name for p in cells)
    assert all(p.parent == out / "cells" for p in cells)
    for src, dst in written:  # temporary files too stayed inside
        for p in (src, dst):
            assert out.resolve() in p.resolve().parents, p
    snap = snapshot(out / "cells")
    cpfw.compare(spec, out=out, executor="serial", quiet=True)  # hashed names are stable
    assert last_summary["skipped"] == 3 and snapshot(out / "cells") == snap
    with open_cell(out, long_label, run=0) as c:
        assert c.attrs["label"] == long_label
    with open_cell(out, "esc", run=0, k=2) as c:
        assert json.loads(c.attrs["filter_point"]) == [1]
    assert any("~" in p.name for p in cells)  # the 300-character label: prefix and hash


def test_plain_cell_names_are_kept():
    from cpfw.harness import Spec
    from cpfw.harness.cells import CellKey
    from cpfw.harness.store import cell_stem

    spec = Spec.from_dict({**SPEC, "model": {**SPEC["model"], "d_x": [8, 9]}})
    assert cell_stem(spec, CellKey("pf", (1,), (), 3)) == "pf__run0003__d_x-1"


def test_run_help_says_a_spec_is_trusted_like_code(capsys):
    from cpfw.cli import main

    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "A spec is as trusted as code" in text and "imported" in text


# -- dask: an unreachable scheduler ---------------------------------------------------------------


def test_unreachable_scheduler_is_a_clear_error_within_the_timeout():
    pytest.importorskip("distributed")
    import socket

    from cpfw.harness.executors import SchedulerUnreachableError

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    with pytest.raises(SchedulerUnreachableError) as info:
        cpfw.compare(
            SPEC,
            executor="dask",
            scheduler=f"tcp://127.0.0.1:{port}",
            scheduler_timeout=1,
            quiet=True,
        )
    assert time.monotonic() - t0 < 30
    msg = str(info.value)
    assert f"tcp://127.0.0.1:{port}" in msg and "could not be reached within 1 s" in msg
    assert isinstance(info.value, StorageError)
