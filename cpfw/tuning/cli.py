"""The ``cpfw tune`` command (added to :mod:`cpfw.cli` through ``_EXTRA_COMMANDS``).

.. code-block:: text

    cpfw tune spec.toml --out DIR [--storage URL] [--trials N]
                        [--executor processes|serial|dask] [--scheduler ADDR] [--workers N] [--quiet]
    cpfw tune erdogan2026-barrier [--quick] [--out DIR] ...

Prints one line per trial (stderr), then the best trial and its ``[filters.LABEL]`` table (the
content of ``DIR/best.toml``). Exits with status 1 when no trial completed.
"""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["register_commands"]


def _cmd_tune(args) -> int:
    from ..cli import UsageError
    from .spec import TUNINGS, tuning_spec_path
    from .study import last_report, tune

    if args.spec in TUNINGS and not Path(args.spec).exists():
        spec = tuning_spec_path(args.spec, quick=args.quick)
        out = args.out or f"{args.spec}-tune" + ("-quick" if args.quick else "")
    else:
        if args.quick:
            raise UsageError(f"--quick is for the shipped tunings ({', '.join(TUNINGS)})")
        if args.out is None:
            raise UsageError("--out DIR is required (the study and its results go there)")
        spec, out = args.spec, args.out
    if args.scheduler and args.executor != "dask":
        raise UsageError("--scheduler needs --executor dask")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if args.trials is not None and args.trials < 0:
        raise UsageError(f"--trials must be >= 0, got {args.trials}")
    tune(
        spec,
        out=out,
        storage=args.storage,
        trials=args.trials,
        executor=args.executor,
        scheduler=args.scheduler,
        max_workers=args.workers,
        quiet=args.quiet,
    )
    rep = last_report
    tspec = rep["tspec"]
    best = rep["best"]
    print(f"{out}: {rep['n_finished']} finished trials")
    for p in rep["paths"]:
        print(f"wrote {p}")
    if best is None:
        print("cpfw: no trial completed, so there is no best value", file=sys.stderr)
        return 1
    print(f"best: trial {best.number}, {tspec.objective} = {best.value:.6g}")
    print(rep["best_toml"], end="")
    return 0


def _add_commands(sub) -> None:
    t = sub.add_parser(
        "tune",
        help="tune a filter's parameters on identical data (a spec with a [tune] table)",
    )
    t.add_argument("spec", help="a TOML spec with a [tune] table, or a shipped tuning name")
    t.add_argument("--out", default=None, help="directory of the study and its results")
    t.add_argument("--storage", default=None, help="an Optuna RDB URL for a shared study")
    t.add_argument("--trials", type=int, default=None, help="finished trials to reach")
    t.add_argument("--quick", action="store_true", help="the small variant of a shipped tuning")
    t.add_argument(
        "--executor",
        choices=("processes", "serial", "dask"),
        default="processes",
        help="where the cells of a trial run (default: local processes, one per core)",
    )
    t.add_argument("--scheduler", default=None, help="dask scheduler address")
    t.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    t.add_argument("--quiet", action="store_true", help="no line per trial")
    t.set_defaults(func=_cmd_tune)


def register_commands() -> None:
    """Append ``tune`` to ``cpfw.cli._EXTRA_COMMANDS`` (once)."""
    from ..cli import add_extra_commands

    add_extra_commands(_add_commands)
