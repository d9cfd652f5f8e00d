"""Tuning a filter's parameters on identical data: ``cpfw tune`` and :func:`cpfw.tune`.

    import cpfw
    cpfw.tune("spec.toml", out="tuned/")      # the spec's [tune] table; resumes a killed study

Tuning drives the harness (cells, executors, stores) and is not part of it. See
:mod:`cpfw.tuning.study` for the ``[tune]`` table, :mod:`cpfw.tuning.spec` for its checks,
:mod:`cpfw.tuning.plot` for the figures and :mod:`cpfw.tuning.cli` for the command.
"""

from __future__ import annotations

from . import cli as _cli

__all__ = ["tune"]

_cli.register_commands()  # cpfw tune (Optuna is imported on use)


def tune(spec, out, **kwargs):
    """Tune a filter's parameters on identical data: see :func:`cpfw.tuning.study.tune`."""
    from .study import tune as _tune

    return _tune(spec, out, **kwargs)
