"""The harness commands of ``cpfw`` (added to :mod:`cpfw.cli` through ``_EXTRA_COMMANDS``)::

    cpfw run spec.toml --out DIR [--executor processes|serial|dask] [--scheduler ADDR]
                                 [--workers N] [--quiet] [--retry-failed]
    cpfw plot DIR
    cpfw reproduce erdogan2026 [--quick] [--out DIR] [--executor ...] [--quiet]

``run`` and ``reproduce`` exit with status 1 when some cells failed (their tracebacks are in the
cell files and in the ``error`` variable of results.nc), 0 otherwise.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["register_commands"]


def _add_exec_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--executor",
        choices=("processes", "serial", "dask"),
        default="processes",
        help="where cells run (default: local processes, one per core)",
    )
    p.add_argument(
        "--scheduler", default=None, help="dask scheduler address (with --executor dask)"
    )
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--retry-failed", action="store_true", help="recompute cells recorded as failed")


def _exec_kwargs(args) -> dict:
    if args.scheduler and args.executor != "dask":
        from ..cli import UsageError

        raise UsageError("--scheduler needs --executor dask")
    if args.workers is not None and args.workers < 1:
        from ..cli import UsageError

        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    return dict(
        executor=args.executor,
        scheduler=args.scheduler,
        max_workers=args.workers,
        quiet=args.quiet,
        retry_failed=args.retry_failed,
    )


def _report(out, summary) -> int:
    print(
        f"{out}: {summary['total']} cells ({summary['computed']} computed, "
        f"{summary['skipped']} skipped, {summary['failed']} failed)"
    )
    if summary["failed"]:
        print(
            f"cpfw: {summary['failed']} cells failed; tracebacks in the cell files and in "
            f"the 'error' variable of {out}/results.nc",
            file=sys.stderr,
        )
        return 1
    return 0


def _failed_lines(ds, limit=5) -> list[str]:
    lines = []
    err = ds["error"].stack(cell=ds["error"].dims)
    for c in err["cell"].values:
        text = str(err.sel(cell=c).values)
        if text:
            last = text.strip().splitlines()[-1] if text.strip() else ""
            lines.append(f"  {c}: {last}")
        if len(lines) >= limit:
            break
    return lines


def _cmd_run(args) -> int:
    from . import compare, last_summary

    ds = compare(args.spec, out=args.out, **_exec_kwargs(args))
    for line in _failed_lines(ds) if last_summary["failed"] else []:
        print(line, file=sys.stderr)
    return _report(args.out, last_summary)


def _cmd_plot(args) -> int:
    from .reproduce import plot_dir

    for p in plot_dir(args.dir):
        print(f"wrote {p}")
    return 0


def _nmse_table(ds) -> list[str]:
    dims = [d for d in ds["nmse"].dims if d not in ("filter", "run")]
    if len(dims) != 1:
        return []
    d = dims[0]
    mean = ds["nmse"].mean("run", skipna=True)
    head = f"{'mean NMSE':>12} " + " ".join(f"{d}={v:<6}" for v in ds[d].values)
    rows = [head]
    for f in ds["filter"].values:
        vals = " ".join(f"{float(v):<{len(d) + 7}.3g}" for v in mean.sel(filter=f).values)
        rows.append(f"{str(f):>12} {vals}")
    return rows


def _cmd_reproduce(args) -> int:
    from .reproduce import reproduce

    kw = _exec_kwargs(args)
    res = reproduce(args.experiment, quick=args.quick, out=args.out, **kw)
    failed = int(res["fig1"]["failed"].sum()) + int(res["fig2"]["failed"].sum())
    for line in _nmse_table(res["fig1"]):
        print(line)
    out = res["out"]
    print(f"results: {out / 'fig1' / 'results.nc'}, {out / 'fig2' / 'results.nc'}")
    for p in res["pngs"]:
        print(f"wrote {p}")
    if failed:
        print(f"cpfw: {failed} cells failed (see the 'error' variable)", file=sys.stderr)
        return 1
    return 0


def _add_commands(sub) -> None:
    from .reproduce import EXPERIMENTS

    r = sub.add_parser("run", help="run an experiment spec (TOML) into an output directory")
    r.add_argument("spec", help="the experiment spec, a TOML file")
    r.add_argument("--out", required=True, help="output directory (a rerun resumes it)")
    _add_exec_args(r)
    r.set_defaults(func=_cmd_run)
    p = sub.add_parser("plot", help="draw the figures of an experiment directory (PNG)")
    p.add_argument("dir", help="an experiment directory written by cpfw run")
    p.set_defaults(func=_cmd_plot)
    q = sub.add_parser("reproduce", help="run a published experiment and draw its figures")
    q.add_argument("experiment", choices=sorted(EXPERIMENTS), help="which experiment")
    q.add_argument("--quick", action="store_true", help="a small version (about a minute)")
    q.add_argument("--out", default=None, help="output directory (default: ./<experiment>[-quick])")
    _add_exec_args(q)
    q.set_defaults(func=_cmd_reproduce)


def register_commands() -> None:
    """Append the harness commands to ``cpfw.cli._EXTRA_COMMANDS`` (once)."""
    from .. import cli

    lists = [cli._EXTRA_COMMANDS]
    main = sys.modules.get("__main__")  # ``python -m cpfw.cli`` runs a second copy of cpfw.cli
    if getattr(getattr(main, "__spec__", None), "name", None) == "cpfw.cli":
        lists.append(main._EXTRA_COMMANDS)
    for extra in lists:
        if _add_commands not in extra:
            extra.append(_add_commands)
