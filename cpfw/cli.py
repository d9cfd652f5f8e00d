"""The ``cpfw`` command line.

    cpfw plugins
    cpfw simulate --model lorenz96 --param d_x=100 --seed 0 --out data.nc
    cpfw new plugin NAME [--out DIR]

Argument errors exit with status 2 and one line on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from .errors import CpfwError

__all__ = ["main", "parse_param"]


class UsageError(Exception):
    """A command-line argument is wrong (exit status 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one clear line, status 2
        raise UsageError(message)


def parse_param(text: str) -> tuple[str, Any]:
    """``key=value`` with value read as JSON where it parses (numbers, lists, true/false), else a string."""
    if "=" not in text:
        raise UsageError(f"--param expects key=value, got {text!r}")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key.isidentifier():
        raise UsageError(f"--param: {key!r} is not a parameter name")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key, value


def _cmd_plugins(args: argparse.Namespace) -> int:
    from .registry import plugins

    for kind, entries in plugins().items():
        print(f"{kind}:")
        if not entries:
            print("  (none)")
        width = max((len(e.name) for e in entries), default=0)
        for e in sorted(entries, key=lambda e: e.name):
            print(f"  {e.name:<{width}}  {e.description}  [{e.provider}]")
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    import cpfw

    params = dict(parse_param(p) for p in args.param)
    model = cpfw.make_model(args.model, rng=args.seed, **params)
    ds = cpfw.simulate(model, rng=args.seed + 1)
    ds.to_netcdf(args.out)
    print(f"wrote {args.out}: truth {tuple(ds['truth'].shape)}, y {tuple(ds['y'].shape)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="cpfw", description="Constrained particle filters for continuous-discrete models"
    )
    p.add_argument("--version", action="store_true", help="print the version and exit")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)
    sp = sub.add_parser("plugins", help="list every registered plugin by kind")
    sp.set_defaults(func=_cmd_plugins)
    ss = sub.add_parser("simulate", help="simulate truth and observations to a netCDF file")
    ss.add_argument("--model", required=True, help="model plugin name, e.g. lorenz96")
    ss.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a model parameter (repeatable); values are read as JSON",
    )
    ss.add_argument("--seed", type=int, default=0, help="seed of the model (data use seed + 1)")
    ss.add_argument("--out", required=True, help="output netCDF path")
    ss.set_defaults(func=_cmd_simulate)
    for extra in _EXTRA_COMMANDS:
        extra(sub)
    return p


#: Functions ``(subparsers) -> None`` that add more commands (the harness adds run/plot/reproduce).
_EXTRA_COMMANDS: list = []


def _add_new_command(sub) -> None:  # cpfw new plugin NAME (cpfw.scaffold)
    from .scaffold import add_commands

    add_commands(sub)


_EXTRA_COMMANDS.append(_add_new_command)


def main(argv: Sequence[str] | None = None) -> int:
    try:
        from . import harness  # noqa: F401  (registers its commands when present)
    except ImportError:
        pass
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.version:
            from ._version import __version__

            print(f"cpfw {__version__}")
            return 0
        if args.command is None:
            raise UsageError("a command is required: " + ", ".join(_command_names(parser)))
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"cpfw: error: {exc}", file=sys.stderr)
        return 2
    except CpfwError as exc:
        print(f"cpfw: error: {exc}", file=sys.stderr)
        return 2


def _command_names(parser: argparse.ArgumentParser) -> list[str]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return list(action.choices)
    return []


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
