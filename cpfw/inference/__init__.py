"""Parameter inference for continuous-discrete models: PMMH (correlated or not) and IF2.

docs/inference.md. ::

    import cpfw
    idata = cpfw.infer("spec.toml", out="post/")   # the spec's [infer] table; an InferenceData

Modules: :mod:`~cpfw.inference.spec` (the ``[infer]`` table), :mod:`~cpfw.inference.priors`
(scipy.stats priors), :mod:`~cpfw.inference.likelihood` (the estimators of p(y | theta)),
:mod:`~cpfw.inference.correlated` (the PF driven by given normals), :mod:`~cpfw.inference.pmmh`,
:mod:`~cpfw.inference.if2`, :mod:`~cpfw.inference.batched`, :mod:`~cpfw.inference.output`
(ArviZ), :mod:`~cpfw.inference.run` and :mod:`~cpfw.inference.cli`.
"""

from __future__ import annotations

from . import cli as _cli

__all__ = ["infer"]

_cli.register_commands()


def infer(spec, out=None, **kwargs):
    """Infer a spec's ``[infer]`` parameters: see :func:`cpfw.inference.run.infer`."""
    from .run import infer as _infer

    return _infer(spec, out, **kwargs)
