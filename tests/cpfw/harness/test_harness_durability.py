"""Durability: a killed run resumes without recomputing finished cells; another spec is refused;
a filter that raises is recorded as failed and the sweep goes on."""

import hashlib
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import cpfw
from cpfw.harness import SpecMismatchError, open_cell

KILL_SPEC = """\
seed = 5
n_runs = 5

[model]
name = "lorenz96"
d_x = [10, 12]
n_obs = 20
h = 0.0001

[filters.pf]
filter = "bootstrap"
N = 200
"""


def cpfw_cmd(*args):
    return [sys.executable, "-m", "cpfw.cli", *args]


def snapshot(cells_dir):
    return {
        p.name: (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
        for p in sorted(cells_dir.glob("*.nc"))
    }


def test_sigkill_then_rerun_resumes(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(KILL_SPEC)
    out = tmp_path / "run"
    cells = out / "cells"
    # the default executor (processes); its own session, so the kill reaches the workers too
    proc = subprocess.Popen(
        cpfw_cmd("run", str(spec), "--out", str(out), "--quiet"),
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and len(list(cells.glob("*.nc"))) < 3:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    time.sleep(0.2)
    before = snapshot(cells)
    assert 3 <= len(before) < 10, "the kill came too late to test a resume"
    assert not (out / "results.nc").exists()

    res = subprocess.run(
        cpfw_cmd("run", str(spec), "--out", str(out), "--quiet"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert (
        f"{10 - len(before)} computed, {len(before)} skipped (resumed), 0 failed; wall"
        in res.stdout
    )
    after = snapshot(cells)
    assert len(after) == 10
    for name, stamp in before.items():  # finished cells were not recomputed nor rewritten
        assert after[name] == stamp, name

    resumed = cpfw.load(out)
    fresh = cpfw.compare(spec, out=tmp_path / "fresh", executor="serial")
    for v in ("nmse", "rmse", "ess", "failed"):
        assert np.array_equal(resumed[v].values, fresh[v].values, equal_nan=True), v


def test_changed_spec_is_refused(tmp_path):
    spec = {
        "n_runs": 1,
        "model": {"name": "lorenz96", "d_x": 8, "n_obs": 3},
        "filters": {"pf": {"filter": "bootstrap", "N": 10}},
    }
    cpfw.compare(spec, out=tmp_path, executor="serial")
    changed = {**spec, "filters": {"pf": {"filter": "bootstrap", "N": 11}}}
    with pytest.raises(SpecMismatchError) as info:
        cpfw.compare(changed, out=tmp_path, executor="serial")
    msg = str(info.value)
    assert "filters.pf.N" in msg and "different spec" in msg and "new --out" in msg
    # the same spec with another title is the same experiment: everything is skipped
    cpfw.compare({**spec, "title": "renamed"}, out=tmp_path, executor="serial")
    assert cpfw.harness.last_summary["skipped"] == 1


PLUGIN = """
import cpfw
from cpfw.particle import ParticleFilter
from cpfw.protocols import PluginSpec


class Raising(ParticleFilter):
    name = "raising_test_filter"

    def update(self, z):
        if self.n == 3:
            raise RuntimeError("boom from the test plugin at n = 3")
        super().update(z)


@cpfw.hookimpl
def cpfw_filters():
    return [PluginSpec("raising_test_filter", Raising, "raises at the third update (tests)")]
"""


def test_failing_filter_is_recorded_and_others_complete(tmp_path, monkeypatch):
    # The test plugin is an importable module named in the spec's `plugins`, so the worker
    # processes import it too (a cpfw.register in this process would not reach them).
    (tmp_path / "cpfw_test_raising_plugin.py").write_text(textwrap.dedent(PLUGIN))
    monkeypatch.syspath_prepend(str(tmp_path))
    spec = {
        "seed": 2,
        "n_runs": 2,
        "plugins": ["cpfw_test_raising_plugin"],
        "model": {"name": "lorenz96", "d_x": [8, 10], "n_obs": 6},
        "filters": {
            "pf": {"filter": "bootstrap", "N": 20},
            "bad": {"filter": "raising_test_filter", "N": 20},
        },
    }
    out = tmp_path / "out"
    res = cpfw.compare(spec, out=out, executor="processes", max_workers=2)
    bad, good = res.sel(filter="bad"), res.sel(filter="pf")
    assert bad["failed"].values.tolist() == [[1, 1], [1, 1]]
    assert np.all(np.isnan(bad["nmse"])) and np.all(np.isnan(bad["rmse"]))
    for text in bad["error"].values.ravel():
        assert "Traceback" in text and "boom from the test plugin at n = 3" in text
    assert good["failed"].sum() == 0 and np.all(np.isfinite(good["nmse"]))
    assert all(t == "" for t in good["error"].values.ravel())
    with open_cell(out, "bad", run=1, d_x=10) as cell:
        assert int(cell["failed"]) == 1 and "RuntimeError" in str(cell["error"].values)
    # a rerun keeps the failure record; retry_failed recomputes those cells only
    cpfw.compare(spec, out=out, executor="serial")
    assert cpfw.harness.last_summary["computed"] == 0
    cpfw.compare(spec, out=out, executor="serial", retry_failed=True)
    assert cpfw.harness.last_summary["computed"] == 4
    assert cpfw.harness.last_summary["failed"] == 4


def _alive(pids):
    """The pids of ``pids`` still running (zombies waiting for a reaper count as gone)."""
    try:
        import psutil
    except ImportError:  # read /proc instead
        alive = []
        for pid in pids:
            try:
                with open(f"/proc/{pid}/stat") as f:
                    state = f.read().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if state not in ("Z", "X"):
                alive.append(pid)
        return alive
    alive = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                alive.append(pid)
        except psutil.NoSuchProcess:
            pass
    return alive


def _descendants(pid):
    try:
        import psutil

        return [c.pid for c in psutil.Process(pid).children(recursive=True)]
    except ImportError:
        out = subprocess.run(["ps", "-o", "pid=,ppid=", "-e"], capture_output=True, text=True)
        kids = {}
        pairs = [tuple(map(int, ln.split())) for ln in out.stdout.strip().splitlines()]
        for child, parent in pairs:
            kids.setdefault(parent, []).append(child)
        found, todo = [], [pid]
        while todo:
            for c in kids.get(todo.pop(), []):
                found.append(c)
                todo.append(c)
        return found


def test_sigkill_of_the_parent_leaves_no_worker_behind(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(KILL_SPEC)
    out = tmp_path / "run"
    cells = out / "cells"
    proc = subprocess.Popen(
        cpfw_cmd("run", str(spec), "--out", str(out), "--quiet", "--workers", "2"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and not list(cells.glob("*.nc")):
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.01)
    workers = _descendants(proc.pid)
    assert len(workers) >= 2, "the pool's workers should be running"
    before = snapshot(cells)
    os.kill(proc.pid, signal.SIGKILL)  # the parent only, as a crash or the OOM killer does
    proc.wait(timeout=30)
    deadline = time.monotonic() + 5
    while _alive(workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = _alive(workers)
    for pid in left:  # do not leak them into the rest of the test session
        os.kill(pid, signal.SIGKILL)
    assert not left, f"worker processes {left} outlived their parent by 5 s"
    after = snapshot(cells)
    assert all(after[n] == s for n, s in before.items())  # finished cells are intact
    from cpfw.harness.lock import DirLock

    with DirLock(out):  # the killed run's lock does not block the next run
        pass
