"""The harness commands of ``cpfw`` (added to :mod:`cpfw.cli` through ``_EXTRA_COMMANDS``)::

    cpfw run spec.toml --out DIR [--executor processes|serial|dask] [--scheduler ADDR]
                                 [--scheduler-timeout S] [--workers N] [--threads T] [--quiet]
                                 [--retry-failed]
                                 [--check | --update-expected]
    cpfw filter spec.toml --data FILE --out DIR [--time COL] [--columns A,B] [exec options]
    cpfw plot DIR
    cpfw reproduce erdogan2026 [--quick] [--out DIR] [--executor ...] [--quiet]
                               [--check | --update-expected [--from DIR]]
    cpfw reproduce lorenz96-benchmark [--quick] (the same options)

``run`` and ``reproduce`` exit with status 1 when some cells failed (their tracebacks are in the
cell files and in the ``error`` variable of results.nc), 0 otherwise; the other statuses are those
of every command (:data:`cpfw.cli.EXIT_STATUS_HELP`): 2 for a bad spec or usage, 1 for a runtime
fault, 130 for Ctrl-C, each with one line on stderr.
``--check`` compares the
run with the spec's ``[expected]`` table (:mod:`cpfw.harness.expected`) and exits with status 1
on any DRIFT row; ``--update-expected`` rewrites that table from the run and prints the diff
(with ``--from DIR``: from the finished cells of an earlier reproduce, read only, no run).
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
    p.add_argument(
        "--scheduler-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds to wait for the dask scheduler to answer (default: 10)",
    )
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        metavar="T",
        help="threads of each cell's filter (default 1; workers x threads should not exceed the "
        "cores; the numbers do not depend on it)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--retry-failed", action="store_true", help="recompute cells recorded as failed")


def _add_expected_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--check",
        action="store_true",
        help="compare the mean NMSE with the spec's [expected] table; exit 1 on any drift",
    )
    g.add_argument(
        "--update-expected",
        action="store_true",
        help="rewrite the spec's [expected] table from this run and print the diff",
    )


def _expected_step(args, spec_file, spec, ds, out) -> int:
    """After a run: the --check table (status 1 on drift) or the --update-expected rewrite."""
    from .expected import check_run, format_rows, update_spec_file

    if args.check:
        rows = check_run(spec, ds, out)
        for line in format_rows(spec, rows):
            print(line)
        drift = [r for r in rows if not r.ok]
        if drift:
            print(
                f"cpfw: DRIFT in {len(drift)} of {len(rows)} rows of the [expected] table of "
                f"{spec_file}: " + ", ".join(f"{r.label} {r.value}" for r in drift),
                file=sys.stderr,
            )
            return 1
        print(f"check: {len(rows)} rows ok ({spec_file})")
        return 0
    if args.update_expected:
        if int(ds["failed"].sum()):
            print(f"cpfw: cells failed; {spec_file} left unchanged", file=sys.stderr)
            return 1
        diff = update_spec_file(spec_file, spec, ds)
        print(diff if diff else f"{spec_file}: [expected] unchanged", end="" if diff else "\n")
    return 0


def _exec_kwargs(args) -> dict:
    if args.scheduler and args.executor != "dask":
        from ..cli import UsageError

        raise UsageError("--scheduler needs --executor dask")
    if not 0 < args.scheduler_timeout < float("inf"):
        from ..cli import UsageError

        raise UsageError(f"--scheduler-timeout must be > 0 seconds, got {args.scheduler_timeout}")
    if args.workers is not None and args.workers < 1:
        from ..cli import UsageError

        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if args.threads < 1:
        from ..cli import UsageError

        raise UsageError(f"--threads must be >= 1, got {args.threads}")
    return dict(
        threads=args.threads,
        executor=args.executor,
        scheduler=args.scheduler,
        scheduler_timeout=args.scheduler_timeout,
        max_workers=args.workers,
        quiet=args.quiet,
        retry_failed=args.retry_failed,
    )


def _report(out, summary, first: list[str] | None = None) -> int:
    """The summary line on stdout; with failed cells one line on stderr (the first failure) and 1."""
    from .progress import summary_line

    print(summary_line(summary, str(out)))
    if summary["failed"]:
        where = f" (first: {first[0].strip()})" if first else ""
        print(
            f"cpfw: {summary['failed']} cells failed{where}; tracebacks in the cell files and in "
            f"the 'error' variable of {out}/results.nc",
            file=sys.stderr,
        )
        return 1
    return 0


def _failed_lines(ds, limit=5) -> list[str]:
    lines = []
    dims = ds["error"].dims
    err = ds["error"].stack(cell=dims)
    for c in err["cell"].values:
        text = str(err.sel(cell=c).values)
        if text:
            last = text.strip().splitlines()[-1] if text.strip() else ""
            where = ", ".join(f"{d}={v}" for d, v in zip(dims, c, strict=True))
            lines.append(f"  {where}: {last}")
        if len(lines) >= limit:
            break
    return lines


def _cmd_run(args) -> int:
    from . import compare, last_summary
    from .spec import load_spec

    spec = load_spec(args.spec)
    if args.check and not spec.expected:
        from ..cli import UsageError

        raise UsageError(f"--check: {args.spec} has no [expected] table")
    ds = compare(spec, out=args.out, **_exec_kwargs(args))
    status = _report(args.out, last_summary, _failed_lines(ds, limit=1))
    return max(status, _expected_step(args, args.spec, spec, ds, args.out))


def _data_spec(args):
    """The spec of ``cpfw filter``: the file's [data] table with ``--data`` (and ``--time``,
    ``--columns``) in place of its file."""
    from pathlib import Path

    from .spec import Spec, load_spec

    spec = load_spec(args.spec)
    d = spec.to_dict()
    data = {k: v for k, v in spec.data.items() if k not in ("file", "sha256")}
    data["file"] = str(Path(args.data).resolve())
    if args.time is not None:
        data["time"] = args.time
    if args.columns is not None:
        data["columns"] = [c.strip() for c in args.columns.split(",") if c.strip()]
    d["data"] = data
    return Spec.from_dict(d, source=spec.source)


def predictive_table(ds) -> list[str]:
    """Rows of the predictive scores per filter (means over runs and sweep points)."""
    names = ("pred_log_density", "crps_obs", "innovation_mean", "innovation_var")
    head = f"{'filter':>12} {'log p(y)':>12} {'CRPS':>10} {'innov mean':>11} {'innov var':>10}"
    rows = [head]
    other = [d for d in ds["crps_obs"].dims if d != "filter"]
    for f in ds["filter"].values:
        vals = [float(ds[v].sel(filter=f).mean(other, skipna=False)) for v in names]
        rows.append(
            f"{str(f):>12} {vals[0]:>12.6g} {vals[1]:>10.4g} {vals[2]:>11.3f} {vals[3]:>10.3f}"
        )
    return rows


def _cmd_filter(args) -> int:
    from . import compare, last_summary

    spec = _data_spec(args)
    ds = compare(spec, out=args.out, **_exec_kwargs(args))
    status = _report(args.out, last_summary, _failed_lines(ds, limit=1))
    for line in predictive_table(ds):
        print(line)
    print(
        "log p(y): nan where the filter's log-likelihood is not an estimate of log p(y) of the model"
    )
    return status


def _cmd_plot(args) -> int:
    from .reproduce import plot_any

    notes: list[str] = []
    for p in plot_any(args.dir, name="DIR", notes=notes):
        print(f"wrote {p}")
    for note in notes:
        print(f"cpfw: {note}", file=sys.stderr)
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
    checked = _expected_specs(args) if args.check or args.update_expected else {}
    if args.from_dir is not None:
        return _update_from_dir(args, checked)
    from .progress import summary_line

    res = reproduce(args.experiment, quick=args.quick, out=args.out, **kw)
    tags = [k for k in res if k not in ("out", "pngs", "summary")]
    failed = int(res["summary"]["failed"])
    if args.experiment == "lorenz96-benchmark":  # NMSE / CRPS / 90 % coverage per case
        from .benchmark import summary_table

        for t in tags:
            print(f"{t}: NMSE / CRPS / coverage of the 90 % interval (means over the runs)")
            for line in summary_table(res[t]):
                print(line)
    else:
        for line in _nmse_table(res[tags[0]]):
            print(line)
    out = res["out"]
    print("results: " + ", ".join(str(out / t / "results.nc") for t in tags))
    for p in res["pngs"]:
        print(f"wrote {p}")
    print(summary_line(res["summary"], str(out)))
    status = 0
    if failed:
        print(f"cpfw: {failed} cells failed (see the 'error' variable)", file=sys.stderr)
        status = 1
    for tag, (path, spec) in checked.items():
        status = max(status, _expected_step(args, path, spec, res[tag], out / tag))
    return status


def _update_from_dir(args, checked) -> int:
    """--update-expected --from DIR: measure from DIR's finished cells; compute and write nothing
    there."""
    from pathlib import Path

    from .expected import finished_results, update_spec_file

    if not args.update_expected:
        from ..cli import UsageError

        raise UsageError("--from is only used with --update-expected")
    for tag, (path, spec) in checked.items():
        ds, complete = finished_results(Path(args.from_dir) / tag, spec)
        if complete < spec.n_runs:
            print(
                f"{args.from_dir}/{tag}: runs 0..{complete - 1} of {spec.n_runs} have finished; "
                f"the table is measured over those {complete} (runs = {complete})"
            )
        diff = update_spec_file(path, spec, ds, runs=complete)
        print(diff if diff else f"{path}: [expected] unchanged", end="" if diff else "\n")
    return 0


def _expected_specs(args) -> dict:
    """{tag: (spec file, Spec)} of the experiment's specs that --check / --update-expected use:
    those with an [expected] table (--update-expected: every spec with n_runs >= 2)."""
    from .reproduce import EXPERIMENTS, spec_path
    from .spec import Spec

    found = {}
    for stem in EXPERIMENTS[args.experiment]:
        path = spec_path(stem + ("_quick" if args.quick else ""))
        spec = Spec.from_toml(path)
        if spec.expected or (args.update_expected and spec.n_runs >= 2):
            found[stem.rsplit("_", 1)[1]] = (path, spec)
    if not found:
        from ..cli import UsageError

        raise UsageError(f"--check: no spec of {args.experiment} has an [expected] table")
    return found


def _add_commands(sub) -> None:
    from ..cli import EXIT_STATUS_HELP
    from .reproduce import EXPERIMENTS

    r = sub.add_parser(
        "run",
        help="run an experiment spec (TOML) into an output directory",
        description=(
            "Run every cell of an experiment spec into --out; a rerun resumes it, reusing the "
            "cell files that check out. One run at a time per --out (a lock file refuses a "
            "second one). A spec is as trusted as code: its 'plugins' list names Python "
            "modules that are imported (in this process and in every worker), so run only "
            "specs whose source you trust."
        ),
        epilog=EXIT_STATUS_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    r.add_argument("spec", help="the experiment spec, a TOML file (trusted like code: see above)")
    r.add_argument(
        "--out", required=True, help="output directory (created if missing; a rerun resumes it)"
    )
    _add_exec_args(r)
    _add_expected_args(r)
    r.set_defaults(func=_cmd_run)
    f = sub.add_parser(
        "filter",
        help="run every filter of a spec on observations read from a file",
        description=(
            "Filter the observations in --data (netCDF, CSV or Parquet; a time column plus one "
            "column per component of y, NaN or an empty cell for a missing value) with every "
            "filter of the spec, into --out. The scores are predictive (no truth): the "
            "one-step-ahead log density, the CRPS of the observations, the normalised "
            "innovations' mean and variance, and the ESS. The spec's model sets the window "
            "(t_0, t_M] that the file's times must lie in; its [data] table, if any, gives the "
            "other options. Trusted like code (see cpfw run)."
        ),
        epilog=EXIT_STATUS_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    f.add_argument("spec", help="the experiment spec, a TOML file")
    f.add_argument("--data", required=True, metavar="FILE", help="the observations file")
    f.add_argument("--out", required=True, help="output directory (a rerun resumes it)")
    f.add_argument("--time", default=None, metavar="COL", help="the time column (default: time)")
    f.add_argument(
        "--columns", default=None, metavar="A,B", help="observation columns, in the order of y"
    )
    _add_exec_args(f)
    f.set_defaults(func=_cmd_filter)
    p = sub.add_parser("plot", help="draw the figures of an experiment directory (PNG)")
    p.add_argument(
        "dir",
        metavar="DIR",
        help="an experiment directory (cpfw run) or a directory of them (cpfw reproduce)",
    )
    p.set_defaults(func=_cmd_plot)
    q = sub.add_parser(
        "reproduce",
        help="run a published experiment and draw its figures",
        epilog=EXIT_STATUS_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    q.add_argument("experiment", choices=sorted(EXPERIMENTS), help="which experiment")
    q.add_argument("--quick", action="store_true", help="a small version (about a minute)")
    q.add_argument("--out", default=None, help="output directory (default: ./<experiment>[-quick])")
    _add_exec_args(q)
    _add_expected_args(q)
    q.add_argument(
        "--from",
        dest="from_dir",
        default=None,
        metavar="DIR",
        help="with --update-expected: measure from the finished cells of DIR (an earlier "
        "reproduce --out DIR), computing and writing nothing there",
    )
    q.set_defaults(func=_cmd_reproduce)
    from .export import add_export_command

    add_export_command(sub)


def register_commands() -> None:
    """Append the harness commands to ``cpfw.cli._EXTRA_COMMANDS`` (once)."""
    from ..cli import add_extra_commands

    add_extra_commands(_add_commands)
