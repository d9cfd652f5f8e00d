"""The bootstrap particle filter, and ``constrained``: the same filter with the barrier constraint.

Propagate through K_n (or K^_n with a constraint), weight by g_n in log space, resample when
ESS / N < ess_threshold (docs/method.md#continuous-discrete-model). The CPF is not a copy of the PF: it is
``make_filter("bootstrap", model, constraint="barrier")``.
"""

from __future__ import annotations

import inspect

from cpfw import hookimpl
from cpfw.particle import ParticleFilter
from cpfw.protocols import PluginSpec


class BootstrapPF(ParticleFilter):
    """The bootstrap PF; see :class:`cpfw.particle.ParticleFilter` for the parameters."""

    name = "bootstrap"


def constrained(
    model, *, mu: float = 50.0, k: float = 100.0, p: float = 8.0, tame: bool = True, **params
):
    """The CPF preset: exactly ``BootstrapPF(model, constraint=Barrier(mu=mu, k=k, p=p,
    tame=tame), **params)`` (``tame``: docs/method.md#barrier-step)."""
    if "constraint" in params:
        from cpfw.errors import ParameterError

        raise ParameterError("constraint", "the constrained preset is the barrier; use bootstrap")
    from cpfw import make_constraint

    return BootstrapPF(
        model, constraint=make_constraint("barrier", mu=mu, k=k, p=p, tame=tame), **params
    )


def _preset_signature(preset, base) -> inspect.Signature:
    """The preset's own keywords plus those of ``base`` it forwards through ``**params``, so the
    registry and the spec validator can name a typo'd key before anything is built."""
    own = [p for p in inspect.signature(preset).parameters.values() if p.kind != p.VAR_KEYWORD]
    taken = {p.name for p in own} | {"self", "constraint"}
    forwarded = [
        p.replace(kind=p.KEYWORD_ONLY)
        for p in inspect.signature(base).parameters.values()
        if p.name not in taken and p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
    ]
    return inspect.Signature(own + forwarded)


constrained.__signature__ = _preset_signature(constrained, ParticleFilter.__init__)


@hookimpl
def cpfw_filters():
    return [
        PluginSpec(
            "bootstrap",
            BootstrapPF,
            "Bootstrap particle filter (takes constraint= for the constrained PF)",
        ),
        PluginSpec("constrained", constrained, "The CPF: bootstrap PF with the barrier constraint"),
    ]
